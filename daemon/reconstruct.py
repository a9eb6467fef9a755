"""Deprecated location of the alpha-shape engine: use `crackwatch.daemon.alpha`.

A re-export of the engine's front for one release, so that
`crackwatch.daemon.reconstruct.alpha_shape(points, alpha="auto")` keeps working.

What this module does not do: anything of its own.
"""

from __future__ import annotations

from crackwatch.daemon.alpha import (
    DEFAULT_QHULL_OPTIONS,
    AlphaComplex,
    AlphaOptions,
    AlphaShape,
    SearchStep,
    alpha_complex,
    alpha_shape,
)

__all__ = [
    "DEFAULT_QHULL_OPTIONS",
    "AlphaComplex",
    "AlphaOptions",
    "AlphaShape",
    "SearchStep",
    "alpha_complex",
    "alpha_shape",
]
