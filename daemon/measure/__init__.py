"""Break measurement: reference surface, segmentation, centreline, widths, depth."""
