"""The crackwatch application: reconstruction, measurement, store, pipeline, daemon, CLI."""
