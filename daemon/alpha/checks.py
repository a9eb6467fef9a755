"""The engine's one validator of points and one check of its arguments.

Every error names the argument and the value it got, prefixed by "alpha_shape:", and is an
`InputError` (a bad argument) or a `GeometryError` (points that cannot make a 3D shape).

What this module does not do: it computes no shape; it does not repair input.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from crackwatch.daemon.alpha.delaunay import DEFAULT_QHULL_OPTIONS
from crackwatch.daemon.alpha.kernels import flatness
from crackwatch.drivers.arrays import FloatArray
from crackwatch.drivers.errors import GeometryError, InputError

# Core points per tile for tiles="auto": a worker's memory then stays a few hundred MB.
DEFAULT_MAX_TILE_POINTS = 50_000

# Points per block in the whole-cloud flatness test: bounds temporaries to tens of MB
# whatever the size of the scan.
CHUNK_POINTS = 1_048_576

MODES = ("solid", "surface")

Mode = Literal["solid", "surface"]


@dataclass(frozen=True)
class AlphaOptions:
    """The knobs of `alpha_shape` beyond alpha, mode, tiles, workers and backend.

    Attributes:
        lam, mu: the paper's interval [lam * r_min, mu * r_max] for the automatic alpha.
        max_components: face-connected components of interior tetrahedra allowed ("auto").
        manifold: "auto" also needs a manifold boundary (untiled only).
        max_outside: fraction of the points allowed outside the solid ("auto").
        qhull_options: options of the Qhull backend.
        margin_m: tiles only: the margin around each tile's core, metres (>= alpha; for
            "auto" it bounds the search). None: alpha, or guessed and grown for "auto".
        max_tile_points: tiles only: core points per tile for tiles="auto".
        viewpoint_m: mode "surface" only: the point the surface faces (the scanner), in
            the points' frame, metres.

    Raises (on construction):
        InputError: any value out of its range, with its name.
    """

    lam: float = 0.6
    mu: float = 1.3
    max_components: int = 1
    manifold: bool = False
    max_outside: float = 0.0
    qhull_options: str = DEFAULT_QHULL_OPTIONS
    margin_m: float | None = None
    max_tile_points: int = DEFAULT_MAX_TILE_POINTS
    viewpoint_m: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        for name in ("lam", "mu"):
            value = getattr(self, name)
            if not (is_real(value) and np.isfinite(value) and value > 0):
                raise InputError(
                    f"alpha_shape: {name} must be a positive finite number, got {value!r}"
                )
        if not is_integer(self.max_components):
            raise InputError(
                f"alpha_shape: max_components must be an integer, got {self.max_components!r}"
            )
        if self.max_components < 1:
            raise InputError(f"alpha_shape: max_components must be >= 1, got {self.max_components}")
        if not (is_real(self.max_outside) and 0.0 <= self.max_outside < 1.0):
            raise InputError(
                f"alpha_shape: max_outside must be a fraction in [0, 1), got {self.max_outside!r}"
            )
        if not isinstance(self.manifold, bool):
            raise InputError(f"alpha_shape: manifold must be True or False, got {self.manifold!r}")
        margin = self.margin_m
        if margin is not None and not (is_real(margin) and np.isfinite(margin) and margin > 0):
            raise InputError(
                f"alpha_shape: margin_m must be finite and positive metres, got {margin!r}"
            )
        if not is_integer(self.max_tile_points):
            raise InputError(
                f"alpha_shape: max_tile_points must be an int, got {self.max_tile_points!r}"
            )
        if self.max_tile_points < 4:
            raise InputError(
                f"alpha_shape: max_tile_points must be >= 4, got {self.max_tile_points}"
            )

        view = self.viewpoint_m
        if not (
            isinstance(view, tuple)
            and len(view) == 3
            and all(is_real(x) and np.isfinite(x) for x in view)
        ):
            raise InputError(f"alpha_shape: viewpoint_m must be 3 finite metres, got {view!r}")

    @property
    def paper_interval(self) -> bool:
        """True for the default lam and mu, which never bind (every finite R lies inside)."""
        return self.lam == 0.6 and self.mu == 1.3


def is_real(value: Any) -> bool:
    """A real number that is not a bool."""
    return not isinstance(value, bool) and isinstance(value, int | float | np.floating | np.integer)


def is_integer(value: Any) -> bool:
    """An integer that is not a bool."""
    return not isinstance(value, bool) and isinstance(value, int | np.integer)


def checked_alpha(alpha: Any) -> float | Literal["auto"]:
    """alpha as given: "auto", or positive finite metres as a float."""
    if isinstance(alpha, str) and alpha == "auto":
        return "auto"
    if not is_real(alpha):
        raise InputError(f"alpha_shape: alpha must be 'auto' or metres, got {alpha!r}")
    if not (np.isfinite(alpha) and alpha > 0):
        raise InputError(f"alpha_shape: alpha must be positive and finite, got {alpha!r}")
    return float(alpha)


def checked_mode(mode: Any) -> Mode:
    """mode as given: "solid" or "surface"."""
    if not (isinstance(mode, str) and mode in MODES):
        raise InputError(f"alpha_shape: mode must be one of {', '.join(MODES)}, got {mode!r}")
    return mode  # type: ignore[return-value]


def checked_workers(workers: Any) -> int | None:
    """workers as given: None or a positive int."""
    if workers is None:
        return None
    if not is_integer(workers):
        raise InputError(f"alpha_shape: workers must be a positive int, got {workers!r}")
    if workers < 1:
        raise InputError(f"alpha_shape: workers must be >= 1, got {workers}")
    return int(workers)


def checked_tiles(tiles: Any) -> Literal["auto"] | tuple[int, int]:
    """tiles as given: "auto" or (nx, ny) positive ints."""
    if isinstance(tiles, str) and tiles == "auto":
        return "auto"
    if not (
        isinstance(tiles, tuple)
        and len(tiles) == 2
        and all(is_integer(k) and k >= 1 for k in tiles)
    ):
        raise InputError(
            f"alpha_shape: tiles must be 'auto' or (nx, ny) positive ints, got {tiles!r}"
        )
    return (int(tiles[0]), int(tiles[1]))


def validated_points(points: npt.ArrayLike, *, copy: bool) -> FloatArray:
    """`points` as an (n, 3) float64 array with n >= 4 finite points that have volume.

    With `copy=False` a float64 (n, 3) input is used as is (a mesh's vertices then share
    its memory). Flatness is judged on the singular values of the centred cloud, which come
    from a QR factorization block by block (the stacked R factors, factored again, have the
    cloud's singular values), so no centred (n, 3) copy is made.

    Raises:
        InputError: not a numeric (n, 3) array.
        GeometryError: fewer than 4 points, non-finite coordinates, a flat cloud.
    """
    try:
        pts = np.array(points, dtype=np.float64) if copy else np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"alpha_shape: points must be a numeric (n, 3) array ({exc})") from exc
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"alpha_shape: points must have shape (n, 3), got {pts.shape}")
    n = pts.shape[0]
    if n < 4:
        raise GeometryError(f"alpha_shape: need at least 4 points for a 3D shape, got {n}")
    bad = ~np.isfinite(pts).all(axis=1)
    if bad.any():
        raise GeometryError(
            f"alpha_shape: {int(bad.sum())} points have non-finite coordinates "
            f"(first: point {int(np.argmax(bad))})"
        )
    del bad
    mean = pts.mean(axis=0)
    r = np.empty((0, 3))
    for start in range(0, n, CHUNK_POINTS):
        r = np.linalg.qr(np.vstack([r, pts[start : start + CHUNK_POINTS] - mean]), mode="r")
    flat = flatness(np.linalg.svd(r, compute_uv=False))
    if flat is not None:
        raise GeometryError(f"alpha_shape: the points are {flat}; a 3D shape needs volume")
    return pts
