"""Registration of a scan to its target's reference scan: where is the scanner now?

A scanner left on a tripod or a bracket for months settles, is bumped, or is taken down
and put back. Break identity and history compare scans in one frame, the reference
scan's (the registered frame), so each scan is registered rigidly to it: the transform
that maps this scan's scanner-frame points onto the reference's.

The registration is small_gicp's point-to-plane ICP, coarse to fine, on the whole scan
less its breaks (the caller's mask: a widening break is not a motion).
A flat face alone cannot fix a shift along itself; its outline fixes it only to about a
point spacing, and a slide along the face costs nothing, so the geometry must hold all
six degrees of freedom: the panel's sides, a floor, a wall beside or behind it. Whether
it does is measured, not assumed: the fine pass is started again a few point spacings off
along the direction the scan holds least (the weakest eigenvector of the point-to-plane
normal equations' translation block), and the restarts must come back to the same
transform. Every scale is the data's: voxel sizes and correspondence distances are
multiples of the point spacing, the residual and the restarts' spread that say
"registered" are multiples of the noise.

A scan registers when its residual is within the noise bound, at least half of it
overlaps the reference, and the restarts agree; `Registration.problem` says why not.
A reference whose own geometry does not fix a pose (the same test, the reference
registered to itself) says so in `Reference.problem`: nothing can be registered to it.

What this module does not do: decide what a move means for the history (the pipeline
and the store do), or register scans of different stations (one scanner, one place).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from crackwatch.drivers.arrays import FloatArray
from crackwatch.drivers.errors import GeometryError, InputError

try:
    import small_gicp
except ImportError:  # the `registration` extra
    small_gicp = None

# Passes: (voxel, correspondence reach) in point spacings. The coarse pass catches a move
# of tens of spacings (a bump, a re-installation a few centimetres off); the last works
# at the grid's own scale.
PASSES_SPACINGS = ((8.0, 40.0), (3.0, 10.0), (1.0, 3.0))
MAX_ITERATIONS = 60
# Convergence: steps far below any move that matters (a micro-radian, a micrometre).
ROTATION_EPSILON_RAD = 1e-6
TRANSLATION_EPSILON_M = 1e-6
# Neighbours of a reference point that give its plane.
NORMAL_NEIGHBOURS = 10
# The median |point-to-plane distance| of a registered scan: two independent noisy
# surfaces differ by sqrt(2) sigma, whose median absolute value is 0.6745 of that; a
# scan registers within RESIDUAL_FACTOR times it.
_MEDIAN_OF_ABS_GAUSS = 0.6745
RESIDUAL_FACTOR = 3.0
# Less than half of the scan seen in the reference: the scanner looks at something else.
MIN_OVERLAP = 0.5
MIN_POINTS = 100
# The restarts of the fine pass start this many point spacings off (inside its reach),
# and must come back within this many noise sigmas (in translation, and in rotation
# over the scan's extent).
RESTART_SPACINGS = 2.0
RESTART_SIGMAS = 1.0


def available() -> bool:
    """Whether the registration backend (small_gicp) is installed."""
    return small_gicp is not None


@dataclass(frozen=True)
class Scales:
    """The data's scales: the point spacing and the surface noise sigma, metres."""

    spacing_m: float
    noise_sigma_m: float

    def __post_init__(self) -> None:
        for name in ("spacing_m", "noise_sigma_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise GeometryError(f"registration needs a positive {name}, got {value}")


@dataclass(frozen=True)
class MoveTolerance:
    """How far a scanner may move before its operator is told (the defaults: 2 mm, 1 mrad)."""

    translation_m: float = 2e-3
    rotation_rad: float = 1e-3


@dataclass(frozen=True)
class Registration:
    """A scan registered to its reference scan.

    Attributes:
        transform: (4, 4) maps this scan's scanner-frame points onto the reference's.
        residual_m: median |point-to-plane distance| of the registered scan to the
            reference's planes (the last pass's correspondences), metres.
        overlap: share of the scan's points (last pass) with a reference point within the
            last pass's reach once registered.
        spread_m: how far the fine pass's restarts ended from the transform: the largest
            displacement of a scan point between them, metres.
        residual_limit_m: the residual above which the scan does not register.
        spread_limit_m: the spread above which the scan's geometry does not fix it.
    """

    transform: FloatArray
    residual_m: float
    overlap: float
    spread_m: float
    residual_limit_m: float
    spread_limit_m: float

    @property
    def rotation_rad(self) -> float:
        """Angle of the transform's rotation."""
        cos = (np.trace(self.transform[:3, :3]) - 1.0) / 2.0
        return float(np.arccos(np.clip(cos, -1.0, 1.0)))

    @property
    def translation_m(self) -> float:
        """How far the scanner's origin is from the reference's."""
        return float(np.linalg.norm(self.transform[:3, 3]))

    def problem(self) -> str | None:
        """Why the scan does not register (None: it does)."""
        if not self.overlap >= MIN_OVERLAP:
            return f"overlap {self.overlap:.0%} with the reference scan, below {MIN_OVERLAP:.0%}"
        if not self.residual_m <= self.residual_limit_m:
            return (
                f"residual {self.residual_m * 1e3:.3f} mm above the noise bound "
                f"{self.residual_limit_m * 1e3:.3f} mm"
            )
        if not self.spread_m <= self.spread_limit_m:
            return (
                f"the scan does not fix the scanner's pose: restarts end "
                f"{self.spread_m * 1e3:.2f} mm apart (bound {self.spread_limit_m * 1e3:.3f} mm); "
                "a flat face alone cannot, its surroundings must be in the scan"
            )
        return None

    @property
    def registered(self) -> bool:
        return self.problem() is None

    def moved(self, tolerance: MoveTolerance) -> bool:
        return (
            self.translation_m > tolerance.translation_m
            or self.rotation_rad > tolerance.rotation_rad
        )

    def apply(self, points: FloatArray) -> FloatArray:
        """(n, 3) points of this scan in the reference's frame."""
        return points @ self.transform[:3, :3].T + self.transform[:3, 3]

    def describe(self) -> str:
        return (
            f"scanner moved {self.translation_m * 1e3:.1f} mm / "
            f"{self.rotation_rad * 1e3:.1f} mrad since its reference scan"
        )


@dataclass(frozen=True, eq=False)
class _Level:
    """The reference at one pass's scale: its voxel cloud (with normals) and tree."""

    cloud: object
    tree: object
    voxel_m: float
    reach_m: float


@dataclass(frozen=True, eq=False)
class Reference:
    """A reference scan prepared for registration (`prepare`): centred, at every scale.

    `problem` says why no scan can be registered to it (None: scans can): its own
    geometry does not fix a pose (registered to itself, the restarts disagree).
    """

    centroid_m: FloatArray
    levels: tuple[_Level, ...]
    scales: Scales
    n_points: int
    problem: str | None = None


def prepare(points: FloatArray, scales: Scales) -> Reference:
    """The reference scan's registration points (n, 3), at each pass's scale, and whether
    its geometry fixes a pose (the restart test of the scan registered to itself)."""
    backend = _backend()
    cloud = _usable(points, "reference scan")
    centroid = cloud.mean(axis=0)
    centred = np.ascontiguousarray(cloud - centroid)
    levels = []
    for voxel, reach in PASSES_SPACINGS:
        down, tree = backend.preprocess_points(
            centred, voxel * scales.spacing_m, num_neighbors=NORMAL_NEIGHBOURS
        )
        levels.append(_Level(down, tree, voxel * scales.spacing_m, reach * scales.spacing_m))
    reference = Reference(centroid, tuple(levels), scales, len(cloud))
    itself = register(reference, cloud, scales)
    if itself.spread_m <= itself.spread_limit_m:
        return reference
    why = (
        f"the reference scan does not fix the scanner's pose (registered to itself, restarts "
        f"end {itself.spread_m * 1e3:.2f} mm apart): a flat face alone cannot, its "
        "surroundings must be in the scan"
    )
    return dataclasses.replace(reference, problem=why)


def register(reference: Reference, points: FloatArray, scales: Scales) -> Registration:
    """Register a scan's registration points (n, 3) onto `reference`.

    `scales` are this scan's; the bounds take the larger noise of the two scans.
    Raises GeometryError when the scan has too few usable points, InputError when
    small_gicp is not installed.
    """
    backend = _backend()
    source = np.ascontiguousarray(_usable(points, "scan") - reference.centroid_m)
    noise_m = max(scales.noise_sigma_m, reference.scales.noise_sigma_m)
    local = np.eye(4)
    down = source
    for level in reference.levels:
        down = backend.voxelgrid_sampling(source, level.voxel_m)
        local = _align(backend, level, down, local, level.reach_m + 3.0 * noise_m)
    fine = reference.levels[-1]
    reach_m = fine.reach_m + 3.0 * noise_m
    moved_points = down.points()[:, :3]
    residual, overlap = fit_quality(fine, moved_points, local, reach_m)
    spread = _restart_spread(backend, fine, down, local, reach_m, scales.spacing_m)
    extent = float(np.sqrt(np.mean(np.sum(moved_points**2, axis=1))))
    shift = np.eye(4)
    shift[:3, 3] = reference.centroid_m
    unshift = np.eye(4)
    unshift[:3, 3] = -reference.centroid_m
    return Registration(
        transform=shift @ local @ unshift,
        residual_m=residual,
        overlap=overlap,
        spread_m=_displacement(spread, extent),
        residual_limit_m=RESIDUAL_FACTOR * math.sqrt(2.0) * _MEDIAN_OF_ABS_GAUSS * noise_m,
        spread_limit_m=RESTART_SIGMAS * noise_m,
    )


def _align(backend: object, level: _Level, source: object, init: FloatArray, reach_m: float):
    result = backend.align(  # type: ignore[attr-defined]
        level.cloud,
        source,
        level.tree,
        init_T_target_source=init,
        registration_type="PLANE_ICP",
        max_correspondence_distance=reach_m,
        max_iterations=MAX_ITERATIONS,
        rotation_epsilon=ROTATION_EPSILON_RAD,
        translation_epsilon=TRANSLATION_EPSILON_M,
    )
    return np.asarray(result.T_target_source, dtype=np.float64)


def _restart_spread(
    backend: object,
    level: _Level,
    source: object,
    transform: FloatArray,
    reach_m: float,
    spacing_m: float,
) -> list[FloatArray]:
    """The differences (4, 4) between `transform` and the fine pass started from it
    displaced both ways along the translation the scan holds least."""
    moved = source.points()[:, :3] @ transform[:3, :3].T + transform[:3, 3]  # type: ignore[attr-defined]
    tree = level.tree
    found = tree.batch_nearest_neighbor_search(moved)  # type: ignore[attr-defined]
    index = np.asarray(found[0], dtype=np.intp)
    normals = level.cloud.normals()[index, :3]  # type: ignore[attr-defined]
    weakest = np.linalg.eigh(normals.T @ normals)[1][:, 0]
    differences = []
    for sign in (-1.0, 1.0):
        start = transform.copy()
        start[:3, 3] += sign * RESTART_SPACINGS * spacing_m * weakest
        again = _align(backend, level, source, start, reach_m)
        differences.append(np.linalg.inv(transform) @ again)
    return differences


def _displacement(differences: list[FloatArray], extent_m: float) -> float:
    """The largest move of a point `extent_m` from the centre under any of `differences`."""
    worst = 0.0
    for d in differences:
        cos = (np.trace(d[:3, :3]) - 1.0) / 2.0
        angle = float(np.arccos(np.clip(cos, -1.0, 1.0)))
        worst = max(worst, float(np.linalg.norm(d[:3, 3])) + angle * extent_m)
    return worst


def fit_quality(
    level: _Level, points: FloatArray, transform: FloatArray, reach_m: float
) -> tuple[float, float]:
    """Median |point-to-plane distance| of the registered `points` to the reference's
    planes, and the share of them with a reference point within `reach_m`."""
    moved = points @ transform[:3, :3].T + transform[:3, 3]
    index, sq_distance = level.tree.batch_nearest_neighbor_search(moved)  # type: ignore[attr-defined]
    index = np.asarray(index, dtype=np.intp)
    matched = np.asarray(sq_distance) <= reach_m**2
    overlap = float(matched.mean()) if len(matched) else 0.0
    if not matched.any():
        return math.inf, overlap
    target = level.cloud.points()[index[matched], :3]  # type: ignore[attr-defined]
    normals = level.cloud.normals()[index[matched], :3]  # type: ignore[attr-defined]
    gaps = np.einsum("ij,ij->i", moved[matched] - target, normals)
    return float(np.median(np.abs(gaps))), overlap


def _usable(points: FloatArray, what: str) -> FloatArray:
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise GeometryError(f"the {what} must be an (n, 3) array of points, got {points.shape}")
    points = points[np.isfinite(points).all(axis=1)]
    if len(points) < MIN_POINTS:
        raise GeometryError(
            f"the {what} has {len(points)} points outside its breaks; registration needs "
            f"{MIN_POINTS}"
        )
    return points


def _backend():
    if small_gicp is None:
        raise InputError("registration needs small_gicp: pip install 'crackwatch[registration]'")
    return small_gicp
