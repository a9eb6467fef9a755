"""Break measurement: reference surface, segmentation, centreline, widths, depth.

`METHOD_VERSION` labels the measurement method: every stored measurement records
the version that made it, and it changes whenever a change to this package
changes the widths it reports, so that `crackwatch reprocess` can tell the old
rows from the new and history never mixes the two.

Versions: "1", the widths of the section fit (rows stored before method
versions were, and before cross-sections); "2", the same widths, each with its
binned cross-section, from which the store measures width changes; "3", the
shape-free width: a continuous family of sections fitted to the collapsed beams
wherever a break is at least two spacings and three footprint sigmas across, the
depth integral over a depth-only section fit (no intensities) where it is
narrower, each with the sections the beams cannot tell apart in its sigma; "4",
the same widths, the family's width sigma the spread under the misfit's profile
over the width (every member the beams cannot tell apart weighed in), the
fallback's holding every one of the three shapes' widths on a section too narrow
to show its shape.
"""

METHOD_VERSION = "4"
