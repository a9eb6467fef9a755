"""The HDS 7000 simulator: scenes of panels with breaks, exact ray casting, ground truth."""
