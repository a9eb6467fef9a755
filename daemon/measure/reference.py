"""The panel's reference surface: a robust plane, each beam's depth below it.

The plane is found without a threshold by least median of squares over random
point triplets (the panel face must be more than half of the points), then
refined by least squares over the inliers, with the inlier band derived from the
measured surface noise. It also gives each beam's "mouth": where the beam crosses
the reference plane, which is where a break's width is measured.

This module fits a plane only; a curved or warped face needs a low-order surface
(not done yet).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from crackwatch.drivers.arrays import FloatArray
from crackwatch.drivers.errors import GeometryError

# Coordinates in files are written to 1 µm; noise below that cannot be measured.
RESOLUTION_FLOOR_M = 1e-6
_LMEDS_TRIALS = 256
_LMEDS_SAMPLE = 4000
_REFINE_ROUNDS = 4
# Gaussian MAD to sigma.
_MAD_TO_SIGMA = 1.4826
_INLIER_SIGMAS = 3.0


@dataclass(frozen=True)
class ReferencePlane:
    """A plane `dot(n, p) = offset` with `n` pointing away from the scanner.

    Attributes:
        normal: (3,) unit normal, pointing into the panel (away from the scanner).
        origin: (3,) a point on the plane (the inliers' centroid), metres.
        noise_sigma_m: robust standard deviation of the inliers' residuals.
        n_inliers: points used in the final fit.
    """

    normal: FloatArray
    origin: FloatArray
    noise_sigma_m: float
    n_inliers: int

    def depth(self, points: FloatArray) -> FloatArray:
        """(n,) signed depth of (n, 3) points below the plane, metres (positive = deeper)."""
        return (points - self.origin) @ self.normal

    def basis(self) -> tuple[FloatArray, FloatArray]:
        """Two unit vectors spanning the plane: seen from the scanner, right and up when
        the normal is horizontal and z is up."""
        helper = np.eye(3)[int(np.argmin(np.abs(self.normal)))]
        e1 = np.cross(self.normal, helper)
        e1 /= np.linalg.norm(e1)
        return e1, np.cross(e1, self.normal)

    def mouth(self, points: FloatArray, scanner_position: FloatArray) -> FloatArray:
        """(n, 3) where the beam from the scanner through each point crosses the plane."""
        rays = points - scanner_position
        along = rays @ self.normal
        t = ((self.origin - scanner_position) @ self.normal) / along
        return scanner_position + rays * t[:, None]


def _plane_through(triplets: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Unit normals (k, 3) and offsets (k,) of planes through (k, 3, 3) point triplets."""
    normals = np.cross(triplets[:, 1] - triplets[:, 0], triplets[:, 2] - triplets[:, 0])
    norms = np.linalg.norm(normals, axis=1)
    norms[norms == 0] = np.nan
    normals /= norms[:, None]
    return normals, np.einsum("ij,ij->i", normals, triplets[:, 0])


def _least_squares_plane(points: FloatArray) -> tuple[FloatArray, FloatArray]:
    centroid = points.mean(axis=0)
    centred = points - centroid
    # The normal is the scatter matrix's least eigenvector: a 3x3 problem,
    # not an SVD of the whole (n, 3) cloud.
    return np.linalg.eigh(centred.T @ centred)[1][:, 0], centroid


def fit_reference_plane(
    points: FloatArray, scanner_position: FloatArray | None = None, seed: int = 0
) -> ReferencePlane:
    """Fit the panel face to (n, 3) points, metres; robust to breaks and background.

    Raises GeometryError for fewer than 3 points or points with no dominant plane.
    """
    points = np.asarray(points, dtype=np.float64)
    if len(points) < 3:
        raise GeometryError(f"a reference plane needs at least 3 points, got {len(points)}")
    origin_scanner = np.zeros(3) if scanner_position is None else scanner_position
    rng = np.random.default_rng(seed)
    sample = points[rng.choice(len(points), size=min(len(points), _LMEDS_SAMPLE), replace=False)]
    triplets = points[rng.integers(0, len(points), size=(_LMEDS_TRIALS, 3))]
    normals, offsets = _plane_through(triplets)
    ok = np.isfinite(normals).all(axis=1)
    if not ok.any():
        raise GeometryError("points are collinear: no reference plane")
    normals, offsets = normals[ok], offsets[ok]
    medians = np.median(np.abs(sample @ normals.T - offsets), axis=0)
    best = int(np.argmin(medians))
    normal, offset = normals[best], offsets[best]
    origin = normal * offset
    sigma = max(_MAD_TO_SIGMA * medians[best], RESOLUTION_FLOOR_M)
    inliers = np.ones(len(points), dtype=bool)
    for _ in range(_REFINE_ROUNDS):
        residual = (points - origin) @ normal
        inliers = np.abs(residual) <= _INLIER_SIGMAS * sigma
        if inliers.sum() < 3:
            raise GeometryError("no dominant plane in the points (too few inliers)")
        normal, origin = _least_squares_plane(points[inliers])
        residual = (points[inliers] - origin) @ normal
        sigma = max(_MAD_TO_SIGMA * float(np.median(np.abs(residual))), RESOLUTION_FLOOR_M)
    if (origin - origin_scanner) @ normal < 0:
        normal = -normal
    return ReferencePlane(
        normal=normal, origin=origin, noise_sigma_m=sigma, n_inliers=int(inliers.sum())
    )
