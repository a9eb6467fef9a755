"""Which surface of a whole scan is the monitored face, when no region says so.

The reference fit (`reference.py`) takes the plane that holds most of the beams
(least median of squares: it needs more than half of them on the face). A scan
of a room, a plant or a facade has no such plane, and the fit then runs through
everything (a pump room: a "face" with 264 mm of noise, 40 "breaks" a metre
deep). What tells the two apart is the beams' own scatter: each sampled beam's
nearest neighbours lie on a small plane whatever the scene, and their residual
about it is the instrument's noise (plus roughness at the scale of a few
spacings). A reference surface whose robust residual is more than
`SINGLE_SURFACE_RATIO` times that scatter is not one surface.

Then the face is the largest plane: candidates are the planes of sampled beams'
neighbourhoods, each scored by the beams within three local-noise sigmas of it
(a sample of the scan), the best refitted on its beams by least squares, and
the reference (with its bend where the face is curved) fitted on the beams
near that plane alone. Every threshold is the local noise.

A scan that no surface holds but whose local normals turn steadily round one axis
(`cylinder.spreads_round_one_axis`) is a column's face too ragged (or too small)
for its cylinder: it is refused with the cylinder's residual against the local
noise, not measured on a strip of it.

Not done here: segmenting a scan into objects, or a choice among faces of similar
size (the one holding the most beams is taken, and the result says so).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree
from scipy.stats import chi2

from crackwatch.daemon.measure.cylinder import fit_cylinder, spreads_round_one_axis, turns_with
from crackwatch.daemon.measure.reference import (
    RESOLUTION_FLOOR_M,
    ReferencePlane,
    fit_reference_plane,
)
from crackwatch.drivers.arrays import FloatArray
from crackwatch.drivers.errors import GeometryError

# A reference whose robust residual is this many times the beams' local scatter
# holds more than one surface (a single face's residual is its noise, plus what
# its bend leaves: well inside this).
SINGLE_SURFACE_RATIO = 4.0
# Neighbours of a sampled beam for its local plane (itself included): a 3 x 3
# patch of the grid.
LOCAL_POINTS = 9
# Neighbours of a candidate plane's seed beam: a patch of some 6 x 6 spacings,
# wide enough that the noise tilts its normal little.
CANDIDATE_POINTS = 36
FACE_SIGMAS = 3.0
_NOISE_SAMPLE = 2000
_CANDIDATES = 256
_SCORE_SAMPLE = 4000
_REFINE_ROUNDS = 3


@dataclass(frozen=True)
class Face:
    """The monitored face of a scan.

    Attributes:
        plane: the reference surface fitted to the face.
        largest_plane: True where no surface held the scan (the largest plane was taken).
        share: fraction of the scan's beams within three local-noise sigmas of the face.
        local_noise_m: the beams' scatter about their neighbours' planes, metres.
    """

    plane: ReferencePlane
    largest_plane: bool
    share: float
    local_noise_m: float

    def statement(self) -> str:
        """What surface was taken, for the result."""
        if not self.largest_plane:
            return (
                "the dominant plane of the whole scan (least median of squares) and the beams "
                "within its outline; give --region to choose the monitored surface"
            )
        return (
            f"the largest plane of the scan ({self.share:.0%} of its beams within three "
            f"local-noise sigmas, {self.local_noise_m * 1e3:.2f} mm) and the beams within its "
            "outline: no single surface holds the scan; give --region to choose the monitored "
            "surface"
        )


def local_noise_m(points: FloatArray, tree: cKDTree, seed: int = 0) -> float:
    """The beams' scatter about the planes of their nearest neighbours, metres.

    For each sampled beam, the smallest eigenvalue of its `LOCAL_POINTS`
    neighbours' scatter is their residual about their own plane; its median,
    scaled by the chi-square median of that residual's degrees of freedom, is the
    noise sigma (the median keeps edges and corners, where a patch is no plane,
    out of it).
    """
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(points), size=min(len(points), _NOISE_SAMPLE), replace=False)
    _, near = tree.query(points[pick], k=LOCAL_POINTS)
    patch = points[near]
    centred = patch - patch.mean(axis=1, keepdims=True)
    scatter = np.einsum("kni,knj->kij", centred, centred)
    residual_ss = np.linalg.eigvalsh(scatter)[:, 0]
    dof = LOCAL_POINTS - 3
    return float(np.sqrt(np.median(residual_ss) / chi2.median(dof)))


def fit_face(points: FloatArray, scanner_position: FloatArray, seed: int = 0) -> Face:
    """The monitored face of (n, 3) points, metres (module docstring)."""
    plane = fit_reference_plane(points, scanner_position, seed)
    share = float(np.mean(np.abs(plane.depth(points)) <= FACE_SIGMAS * plane.noise_sigma_m))
    if len(points) < CANDIDATE_POINTS:
        # Too few beams for neighbourhoods: the reference fit's own residual is all there is.
        return Face(plane, False, share, plane.noise_sigma_m)
    tree = cKDTree(points)
    noise = max(local_noise_m(points, tree, seed), RESOLUTION_FLOOR_M)
    if plane.noise_sigma_m <= SINGLE_SURFACE_RATIO * noise:
        return Face(plane, False, share, noise)
    refusal = _no_column(points, scanner_position, noise, seed)
    if refusal is not None:
        raise GeometryError(refusal)
    normal, origin = _largest_plane(points, tree, noise, seed)
    on_face = np.abs((points - origin) @ normal) <= FACE_SIGMAS * noise
    if on_face.sum() < CANDIDATE_POINTS:
        raise GeometryError("no plane holds the scan's beams: give --region")
    plane = fit_reference_plane(points[on_face], scanner_position, seed)
    return Face(plane, True, float(on_face.mean()), noise)


def _no_column(
    points: FloatArray, scanner_position: FloatArray, noise_m: float, seed: int
) -> str | None:
    """Why a face that no surface holds but whose normals turn round one axis with the
    scanner outside it (a column's) has no cylinder; None for any other scan."""
    if not spreads_round_one_axis(points, seed):
        return None
    lead = "the face curves round one axis as a column does, but no cylinder fits it"
    try:
        fit = fit_cylinder(points, scanner_position, RESOLUTION_FLOOR_M, 0.0, seed)
    except GeometryError as error:
        return f"{lead}: {error}"
    if not fit.seen_from_outside or not turns_with(points, fit.cylinder, seed):
        return None
    return (
        f"{lead}: too ragged, its residual about the best cylinder is "
        f"{fit.noise_sigma_m * 1e3:.2f} mm against the beams' local noise of "
        f"{noise_m * 1e3:.2f} mm (more than {SINGLE_SURFACE_RATIO:g} times); give --region "
        "to measure a smoother part"
    )


def _largest_plane(
    points: FloatArray, tree: cKDTree, noise_m: float, seed: int
) -> tuple[FloatArray, FloatArray]:
    """Unit normal and a point of the plane holding the most beams within the band."""
    rng = np.random.default_rng(seed + 1)
    seeds = points[rng.choice(len(points), size=min(len(points), _CANDIDATES), replace=False)]
    _, near = tree.query(seeds, k=CANDIDATE_POINTS)
    patch = points[near]
    centres = patch.mean(axis=1)
    centred = patch - centres[:, None, :]
    normals = np.linalg.eigh(np.einsum("kni,knj->kij", centred, centred))[1][:, :, 0]
    sample = points[rng.choice(len(points), size=min(len(points), _SCORE_SAMPLE), replace=False)]
    band = FACE_SIGMAS * noise_m
    distance = np.abs(sample @ normals.T - np.einsum("ki,ki->k", normals, centres))
    best = int(np.argmax((distance <= band).sum(axis=0)))
    normal, origin = normals[best], centres[best]
    for _ in range(_REFINE_ROUNDS):
        inliers = points[np.abs((points - origin) @ normal) <= band]
        origin = inliers.mean(axis=0)
        centred_inliers = inliers - origin
        normal = np.linalg.eigh(centred_inliers.T @ centred_inliers)[1][:, 0]
    return normal, origin
