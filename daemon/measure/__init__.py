"""Break measurement: reference surface, segmentation, centreline, widths, depth.

`METHOD_VERSION` labels the measurement method: every stored measurement records
the version that made it, and it changes whenever a change to this package
changes the widths it reports, so that `crackwatch reprocess` can tell the old
rows from the new and history never mixes the two.

Versions: "1", the widths of the section fit (rows stored before method
versions were, and before cross-sections); "2", the same widths, each with its
binned cross-section, from which the store measures width changes.
"""

METHOD_VERSION = "2"
