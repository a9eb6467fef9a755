"""The panel's reference surface: a robust plane, bent where the face is, and each
beam's depth below it.

The plane is found without a threshold by least median of squares over random
point triplets (the panel face must be more than half of the points), then
refined by least squares over the inliers, with the inlier band derived from the
measured surface noise. A bowed, cupped or twisted face then gets a smooth height
field over that plane (`surface.py`), fitted to the face with the breaks excluded
(the inlier band shrinks with the noise as the fit improves), and kept only where the
data say the face is curved: an F-test of the field against the plane on the same
points, and a departure from the plane of at least half a noise sigma (below that
no depth or detection changes). Depth is then measured along the surface's local
normal. It also gives each beam's "mouth": where the beam crosses the reference
surface, which is where a break's width is measured.

Plane coordinates (`basis`) stay those of the plane: on a curved face a width or a
length across a slope s reads shorter by cos(atan s) than along the surface.

A column seen far round its side is no height field over one plane: its face is then a
cylinder (`cylinder.py`), and its coordinates are the unrolled face's (arc length round
the axis, length along it), so widths, lengths and the depth map are on the surface and
depth is radial. Which of the two a face gets is decided by the data alone: the cylinder
is fitted on every face whose first circle departs from its chord by more than the
plane's (or field's) noise over the face, and it replaces the plane or the field only
where its robust residual sigma is below theirs by more than three standard errors of a
MAD sigma (1.17/sqrt(n) of it, n the smaller inlier count): the residual against the
noise the comparison itself carries. A flat face's circle departs from its chord by
less than the noise (no cylinder is fitted) and it keeps its plane; a bow or twist
that the field follows to the noise keeps its field (a circle follows a parabola only
approximately, and a concave bow would put the scanner inside the cylinder, which is
refused); a column the field cannot follow round
its side leaves the field millimetres of residual and gets its cylinder. The cylinder
has 5 parameters against the field's 17: on a tie the simpler plane wins, and on a near
tie the field is kept, so the planar and bowed faces are measured as before.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.stats import f as f_distribution

from crackwatch.daemon.measure.cylinder import Cylinder, CylinderFit, fit_cylinder
from crackwatch.daemon.measure.surface import MAX_DEGREE, HeightField, fit_height_field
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
# A height field replaces the plane when the plane's extra residual is this unlikely
# under the noise alone (F-test), and it departs from the plane by this many sigmas.
CURVATURE_P_VALUE = 1e-6
CURVATURE_SIGMAS = 0.5
# Fixed-point rounds of a beam's crossing of a curved surface: each shrinks the error
# by the slope times the tangent of the incidence, far below a micrometre after these.
_MOUTH_ROUNDS = 8
# A cylinder replaces the plane or its height field when its robust residual sigma is
# below theirs by this many standard errors of a MAD sigma (1.17 / sqrt(n) of it).
_SIGMA_MARGINS = 3.0
_MAD_SE = 1.17


@dataclass(frozen=True)
class ReferencePlane:
    """A plane `dot(n, p) = offset` with `n` pointing away from the scanner.

    Attributes:
        normal: (3,) unit normal, pointing into the panel (away from the scanner).
        origin: (3,) a point on the plane (the inliers' centroid), metres.
        noise_sigma_m: robust standard deviation of the inliers' residuals.
        n_inliers: points used in the final fit.
        height: the face's height field over the plane (None: the face is the plane).
        cylinder: the face's cylinder (None: a plane or a height field over it); `normal`
            and `origin` are then its inward normal and its point at the face's centre.
    """

    normal: FloatArray
    origin: FloatArray
    noise_sigma_m: float
    n_inliers: int
    height: HeightField | None = None
    cylinder: Cylinder | None = None

    def uv(self, points: FloatArray) -> FloatArray:
        """(n, 2) coordinates of (n, 3) points in the plane's basis, metres; on a
        cylinder its unrolled coordinates (arc length, axial)."""
        if self.cylinder is not None:
            return self.cylinder.uv(points)
        e1, e2 = self.basis()
        centred = points - self.origin
        return np.column_stack([centred @ e1, centred @ e2])

    def depth(self, points: FloatArray) -> FloatArray:
        """(n,) signed depth of (n, 3) points below the reference surface, metres
        (positive = deeper), along the surface's local normal."""
        if self.cylinder is not None:
            return self.cylinder.depth(points)
        along = (points - self.origin) @ self.normal
        if self.height is None:
            return along
        uv = self.uv(points)
        slope2 = np.sum(self.height.gradient(uv) ** 2, axis=1)
        return (along - self.height.value(uv)) / np.sqrt(1.0 + slope2)

    def point_at(self, uv: FloatArray) -> FloatArray:
        """(n, 3) points of the reference surface at (n, 2) plane coordinates, metres."""
        if self.cylinder is not None:
            return self.cylinder.point_at(uv)
        e1, e2 = self.basis()
        points = self.origin + uv[:, :1] * e1 + uv[:, 1:] * e2
        if self.height is None:
            return points
        return points + self.height.value(uv)[:, None] * self.normal

    def describe(self) -> dict[str, object]:
        """What was fitted, for the result: the kind, its degree and its departure."""
        if self.cylinder is not None:
            return {
                "surface": "cylinder",
                "surface_radius_mm": round(self.cylinder.radius_m * 1e3, 3),
                "surface_axis": np.round(self.cylinder.axis, 6).tolist(),
            }
        if self.height is None:
            return {"surface": "plane"}
        return {"surface": "polynomial", "surface_degree": self.height.degree}

    def frames(self, points: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(n, 3) each at (n, 3) points: the directions in which u and v grow and the
        normal into the face (the plane's own on a plane or a height field over it)."""
        if self.cylinder is not None:
            return self.cylinder.frames(points)
        e1, e2 = self.basis()
        shape = (len(points), 3)
        return tuple(np.broadcast_to(e, shape) for e in (e1, e2, self.normal))  # type: ignore[return-value]

    def basis(self) -> tuple[FloatArray, FloatArray]:
        """Two unit vectors spanning the plane: seen from the scanner, right and up when
        the normal is horizontal and z is up."""
        helper = np.eye(3)[int(np.argmin(np.abs(self.normal)))]
        e1 = np.cross(self.normal, helper)
        e1 /= np.linalg.norm(e1)
        return e1, np.cross(e1, self.normal)

    def mouth(self, points: FloatArray, scanner_position: FloatArray) -> FloatArray:
        """(n, 3) where the beam from the scanner through each point crosses the surface."""
        if self.cylinder is not None:
            return self.cylinder.mouth(points, scanner_position)
        rays = points - scanner_position
        along = rays @ self.normal
        base = (self.origin - scanner_position) @ self.normal
        t = base / along
        if self.height is not None:
            for _ in range(_MOUTH_ROUNDS):
                crossing = scanner_position + rays * t[:, None]
                t = (base + self.height.value(self.uv(crossing))) / along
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
    plane = ReferencePlane(
        normal=normal, origin=origin, noise_sigma_m=sigma, n_inliers=int(inliers.sum())
    )
    return _cylinder_where_better(_bent_where_curved(plane, points), points, origin_scanner, seed)


def _cylinder_where_better(
    surface: ReferencePlane, points: FloatArray, scanner_position: FloatArray, seed: int
) -> ReferencePlane:
    """`surface`, or the face's cylinder where it fits the face better than the noise
    of the comparison can explain (module docstring)."""
    try:
        fit = fit_cylinder(
            points, scanner_position, RESOLUTION_FLOOR_M, surface.noise_sigma_m, seed
        )
    except GeometryError:
        return surface
    if not fit.seen_from_outside:
        return surface
    n = min(fit.n_inliers, surface.n_inliers)
    if fit.noise_sigma_m >= surface.noise_sigma_m * (1.0 - _SIGMA_MARGINS * _MAD_SE / np.sqrt(n)):
        return surface
    return on_cylinder(fit)


def on_cylinder(fit: CylinderFit) -> ReferencePlane:
    """The reference surface of a fitted cylinder, its unrolled coordinates turned as
    the plane's basis at the face's centre would be (u right, v up)."""
    c = fit.cylinder
    normal = -c.toward
    plane = ReferencePlane(normal, c.centre_m + c.radius_m * c.toward, fit.noise_sigma_m, 0)
    e1, e2 = plane.basis()
    axis = c.axis if c.axis @ e2 >= 0 else -c.axis
    tangent = c.tangent if c.tangent @ e1 >= 0 else -c.tangent
    cylinder = Cylinder(c.centre_m, axis, c.toward, tangent, c.radius_m)
    return ReferencePlane(
        normal=normal,
        origin=plane.origin,
        noise_sigma_m=fit.noise_sigma_m,
        n_inliers=fit.n_inliers,
        cylinder=cylinder,
    )


def _bent_where_curved(plane: ReferencePlane, points: FloatArray) -> ReferencePlane:
    """`plane` with a height field where its face is curved (module docstring)."""
    uv = plane.uv(points)
    along = (points - plane.origin) @ plane.normal
    sigma = plane.noise_sigma_m
    inliers = np.abs(along) <= _INLIER_SIGMAS * sigma
    n_terms = len(fit_height_field(uv[:1], along[:1], MAX_DEGREE).coefficients)
    if inliers.sum() <= 4 * n_terms:
        return plane
    for _ in range(_REFINE_ROUNDS):
        field = fit_height_field(uv[inliers], along[inliers], MAX_DEGREE)
        residual = along - field.value(uv)
        sigma = max(_MAD_TO_SIGMA * float(np.median(np.abs(residual[inliers]))), RESOLUTION_FLOOR_M)
        inliers = np.abs(residual) <= _INLIER_SIGMAS * sigma
        if inliers.sum() <= 4 * n_terms:
            return plane
    field = fit_height_field(uv[inliers], along[inliers], MAX_DEGREE)
    flat = fit_height_field(uv[inliers], along[inliers], 1)
    rss_field = float(np.sum((along[inliers] - field.value(uv[inliers])) ** 2))
    rss_flat = float(np.sum((along[inliers] - flat.value(uv[inliers])) ** 2))
    n, extra = int(inliers.sum()), n_terms - 3
    statistic = (rss_flat - rss_field) / extra / max(rss_field / (n - n_terms), 1e-30)
    departure = float(np.max(np.abs(field.value(uv[inliers]) - flat.value(uv[inliers]))))
    curved = (
        statistic > f_distribution.isf(CURVATURE_P_VALUE, extra, n - n_terms)
        and departure > CURVATURE_SIGMAS * sigma
    )
    if not curved:
        return plane
    return ReferencePlane(
        normal=plane.normal,
        origin=plane.origin,
        noise_sigma_m=sigma,
        n_inliers=n,
        height=field,
    )
