"""A circular cylinder as the reference surface: the face of a column, and its unrolled
coordinates.

A column seen from a metre shows its side far round (at 0.15 m radius from 1 m, some
+/-80 degrees): no height field over one plane follows it. The cylinder does, with five
parameters (axis direction 2, axis position 2, radius 1). Its unrolled coordinates are
the arc length s = R theta round the axis (theta from the direction of the face's
centre) and z along the axis; the face's breaks are measured in them, so widths,
lengths and centrelines are on the surface, and depth is radial (R - r for a column
seen from outside).

The fit, on the face's points with breaks and background excluded by the data:

1. the axis is the direction most nearly perpendicular to every local normal (the least
   eigenvector of the scatter of the normals of small neighbourhoods, `LOCAL_POINTS`
   beams each); a cylinder's normals all lie perpendicular to its axis;
2. the section is a circle through the points projected along that axis, by least median
   of squares over random triplets (robust to breaks and to a minority of background);
3. all five parameters by `scipy.optimize.least_squares` (soft-L1 loss at the noise)
   over the points within three noise sigmas, iterated with the band as the noise
   estimate shrinks (breaks leave the band, as for the height field).

A face too small (fewer than `MIN_POINTS` points in the band) or whose circle cannot be
fitted raises `GeometryError`. Which surface a scan gets (plane, height field or
cylinder) is decided by the caller (`reference.py`). Not modelled: a cone, an elliptic
or faceted column (its residual shows it), a tunnel lining seen from inside.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.spatial import cKDTree

from crackwatch.drivers.arrays import FloatArray
from crackwatch.drivers.errors import GeometryError

# Points a cylinder is fitted to, at least: five parameters and a wide margin.
MIN_POINTS = 200
# A local normal from this many neighbours (a patch of some 6 x 6 spacings: wide enough
# that the noise tilts it little, small against any column's radius).
LOCAL_POINTS = 36
_MAD_TO_SIGMA = 1.4826
_INLIER_SIGMAS = 3.0
_SAMPLE = 4000
# Points the least squares runs on: a random sample of the face (the five parameters are
# set to micrometres by far fewer), the band and the sigma then taken on all.
_FIT_SAMPLE = 20000
_NORMAL_SAMPLE = 1500
_TRIALS = 256
_ROUNDS = 4


@dataclass(frozen=True)
class Cylinder:
    """A circular cylinder, with the frame of its unrolled face.

    Attributes:
        centre_m: (3,) the axis point nearest the face's centre, metres (z = 0 there).
        axis: (3,) unit axis direction (z grows along it).
        toward: (3,) unit vector perpendicular to the axis, from it to the face's centre
            (theta = 0).
        tangent: (3,) unit vector perpendicular to both (s grows along it at theta = 0).
        radius_m: the radius, metres.
    """

    centre_m: FloatArray
    axis: FloatArray
    toward: FloatArray
    tangent: FloatArray
    radius_m: float

    def polar(self, points: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(n,) radial distance r, angle theta and axial z of (n, 3) points."""
        rel = points - self.centre_m
        z = rel @ self.axis
        x, y = rel @ self.toward, rel @ self.tangent
        return np.hypot(x, y), np.arctan2(y, x), z

    def uv(self, points: FloatArray) -> FloatArray:
        """(n, 2) unrolled coordinates (s = R theta, z) of (n, 3) points, metres."""
        _, theta, z = self.polar(points)
        return np.column_stack([self.radius_m * theta, z])

    def depth(self, points: FloatArray) -> FloatArray:
        """(n,) radial depth below the face (positive: inside the column), metres."""
        return self.radius_m - self.polar(points)[0]

    def radial(self, theta: FloatArray) -> FloatArray:
        """(n, 3) unit outward radial directions at angles `theta`."""
        return np.cos(theta)[:, None] * self.toward + np.sin(theta)[:, None] * self.tangent

    def point_at(self, uv: FloatArray) -> FloatArray:
        """(n, 3) points of the face at (n, 2) unrolled coordinates."""
        theta = uv[:, 0] / self.radius_m
        return self.centre_m + uv[:, 1:] * self.axis + self.radius_m * self.radial(theta)

    def frames(self, points: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(n, 3) each: the face's unit directions of growing s and z at (n, 3) points,
        and its inward normal there."""
        theta = self.polar(points)[1]
        outward = self.radial(theta)
        along_s = -np.sin(theta)[:, None] * self.toward + np.cos(theta)[:, None] * self.tangent
        return along_s, np.broadcast_to(self.axis, outward.shape), -outward

    def mouth(self, points: FloatArray, scanner_position: FloatArray) -> FloatArray:
        """(n, 3) where the beam from the scanner through each point first meets the
        face; a beam that passes beside it is taken where it comes nearest the axis."""
        rays = points - scanner_position
        start = scanner_position - self.centre_m
        d_perp = rays - (rays @ self.axis)[:, None] * self.axis
        s_perp = start - (start @ self.axis) * self.axis
        a = np.sum(d_perp**2, axis=1)
        b = d_perp @ s_perp
        c = s_perp @ s_perp - self.radius_m**2
        t = (-b - np.sqrt(np.maximum(b * b - a * c, 0.0))) / a
        return scanner_position + rays * t[:, None]


def _local_normals(points: FloatArray, rng: np.random.Generator) -> tuple[FloatArray, FloatArray]:
    """(k, 3) centres and unit normals of the neighbourhoods of sampled points."""
    k = min(LOCAL_POINTS, len(points))
    pick = rng.choice(len(points), size=min(len(points), _NORMAL_SAMPLE), replace=False)
    _, near = cKDTree(points).query(points[pick], k=k)
    patch = points[near]
    centres = patch.mean(axis=1, keepdims=True)
    centred = patch - centres
    normals = np.linalg.eigh(np.einsum("kni,knj->kij", centred, centred))[1][:, :, 0]
    return centres[:, 0], normals


def spreads_round_one_axis(points: FloatArray, seed: int = 0) -> bool:
    """Whether the local normals of (n, 3) points turn steadily round one axis, as a
    column's do: spread along a great circle by more than six times their scatter off
    it, with no gap between neighbouring normals (the outer 1 % on either side aside)
    wider than three times that scatter (two or three planes, a room's walls and
    floor, leave gaps)."""
    if len(points) < LOCAL_POINTS:
        return False
    _, normals = _local_normals(points, np.random.default_rng(seed))
    axis = np.linalg.eigh(normals.T @ normals)[1][:, 0]
    u, w = _perpendiculars(axis)
    scatter = float(np.sqrt(np.mean((normals @ axis) ** 2)))
    # Normals are signless: fold them to the half circle about their mean direction.
    heading = np.arctan2(normals @ w, normals @ u)
    centre = float(np.arctan2(np.sin(2 * heading).sum(), np.cos(2 * heading).sum()) / 2)
    angle = np.sort((heading - centre + np.pi / 2) % np.pi - np.pi / 2)
    # A column's limbs, seen edge on, hold few beams each: their gaps do not count.
    lo, hi = np.quantile(angle, [0.01, 0.99])
    angle = angle[(angle >= lo) & (angle <= hi)]
    return bool(np.ptp(angle) > 6 * scatter and np.max(np.diff(angle)) <= 3 * scatter)


def turns_with(points: FloatArray, cylinder: Cylinder, seed: int = 0) -> bool:
    """Whether the local normals of (n, 3) points turn with `cylinder`'s radial direction:
    their median angle to it below a sixth of the face's spread round its axis (the factor
    of `spreads_round_one_axis`). A ragged column's normals tilt by its relief's slopes and
    turn with it; the walls, floor and pipes of a room turn on their own. A face seen from
    outside spans less than half the circle: more is no column's."""
    centres, normals = _local_normals(points, np.random.default_rng(seed))
    _, theta, _ = cylinder.polar(centres)
    off = np.arccos(np.clip(np.abs(np.sum(normals * cylinder.radial(theta), axis=1)), 0, 1))
    spread = float(np.ptp(np.quantile(theta, [0.01, 0.99])))
    return spread < np.pi and bool(np.median(off) < spread / 6)


def _circles_through(triplets: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Centres (k, 2) and radii (k,) of circles through (k, 3, 2) point triplets (NaN
    for collinear ones)."""
    a, b, c = triplets[:, 0], triplets[:, 1], triplets[:, 2]
    d = 2 * (a[:, 0] * (b[:, 1] - c[:, 1]) + b[:, 0] * (c[:, 1] - a[:, 1])
             + c[:, 0] * (a[:, 1] - b[:, 1]))  # fmt: skip
    d = np.where(d == 0, np.nan, d)
    sa, sb, sc = (np.sum(p**2, axis=1) for p in (a, b, c))
    ux = (sa * (b[:, 1] - c[:, 1]) + sb * (c[:, 1] - a[:, 1]) + sc * (a[:, 1] - b[:, 1])) / d
    uy = (sa * (c[:, 0] - b[:, 0]) + sb * (a[:, 0] - c[:, 0]) + sc * (b[:, 0] - a[:, 0])) / d
    centres = np.column_stack([ux, uy])
    return centres, np.linalg.norm(a - centres, axis=1)


def _perpendiculars(axis: FloatArray) -> tuple[FloatArray, FloatArray]:
    helper = np.eye(3)[int(np.argmin(np.abs(axis)))]
    u = np.cross(axis, helper)
    u /= np.linalg.norm(u)
    return u, np.cross(axis, u)


def _initial(points: FloatArray, rng: np.random.Generator) -> tuple[FloatArray, FloatArray, float]:
    """Axis direction, an axis point and the radius from local normals and a robust circle."""
    _, normals = _local_normals(points, rng)
    axis = np.linalg.eigh(normals.T @ normals)[1][:, 0]
    u, w = _perpendiculars(axis)
    flat = np.column_stack([points @ u, points @ w])
    sample = flat[rng.choice(len(flat), size=min(len(flat), _SAMPLE), replace=False)]
    centres, radii = _circles_through(flat[rng.integers(0, len(flat), size=(_TRIALS, 3))])
    ok = np.isfinite(radii)
    if not ok.any():
        raise GeometryError("the face's points are collinear across its axis: no cylinder")
    centres, radii = centres[ok], radii[ok]
    spread = np.abs(
        np.linalg.norm(sample[:, None, :] - centres[None, :, :], axis=2) - radii[None, :]
    )
    best = int(np.argmin(np.median(spread, axis=0)))
    return axis, centres[best, 0] * u + centres[best, 1] * w, float(radii[best])


def _refined(
    points: FloatArray, start: tuple[FloatArray, FloatArray, float], sigma_m: float
) -> tuple[FloatArray, FloatArray, float]:
    """Axis, axis point and radius by robust least squares from `start`."""
    axis0, centre0, radius0 = start
    u, w = _perpendiculars(axis0)

    def unpack(p: FloatArray) -> tuple[FloatArray, FloatArray, float]:
        axis = axis0 + p[0] * u + p[1] * w
        return axis / np.linalg.norm(axis), centre0 + p[2] * u + p[3] * w, float(p[4])

    def residual(p: FloatArray) -> FloatArray:
        axis, centre, radius = unpack(p)
        rel = points - centre
        return np.linalg.norm(rel - (rel @ axis)[:, None] * axis, axis=1) - radius

    fit = least_squares(
        residual, np.array([0.0, 0.0, 0.0, 0.0, radius0]), loss="soft_l1", f_scale=sigma_m,
        x_scale=np.array([1e-2, 1e-2, radius0 * 1e-2, radius0 * 1e-2, radius0 * 1e-2]),
    )  # fmt: skip
    return unpack(fit.x)


@dataclass(frozen=True)
class CylinderFit:
    """A cylinder fitted to a face: the surface, the robust sigma of its residual, the
    points within three of them, and whether the scanner is outside it (a column's face;
    inside, a lining's or a concave bow's, which the unrolled frame does not model)."""

    cylinder: Cylinder
    noise_sigma_m: float
    n_inliers: int
    seen_from_outside: bool


def fit_cylinder(
    points: FloatArray,
    scanner_position: FloatArray,
    floor_m: float,
    flat_below_m: float = 0.0,
    seed: int = 0,
) -> CylinderFit:
    """The cylinder of (n, 3) face points, metres (module docstring); `floor_m` the
    smallest noise sigma that can be measured.

    Raises GeometryError for a face too small to fit, a circle that cannot be found, or a
    face whose first circle departs from its chord by less than `flat_below_m` over the
    face (flat to the noise: the plane holds it).
    """
    points = np.asarray(points, dtype=np.float64)
    if len(points) < MIN_POINTS:
        raise GeometryError(
            f"a cylinder needs at least {MIN_POINTS} face points, got {len(points)}"
        )
    rng = np.random.default_rng(seed)
    axis, centre, radius = _initial(points, rng)
    off = _off_axis(points, axis, centre)
    residual = np.linalg.norm(off, axis=1) - radius
    mean = off.sum(axis=0) / np.linalg.norm(off.sum(axis=0))
    half_angle = float(
        np.percentile(np.arccos(np.clip(off @ mean / (residual + radius), -1, 1)), 99)
    )
    sagitta = radius * (1.0 - np.cos(min(half_angle, np.pi / 2)))
    if sagitta < flat_below_m:
        raise GeometryError(
            f"the face is flat to the noise: a {radius:.1f} m cylinder departs from its chord "
            f"by {sagitta * 1e3:.3f} mm over it"
        )
    sigma = max(_MAD_TO_SIGMA * float(np.median(np.abs(residual))), floor_m)
    inliers = np.ones(len(points), dtype=bool)
    in_sample = np.zeros(len(points), dtype=bool)
    in_sample[rng.choice(len(points), size=min(len(points), _FIT_SAMPLE), replace=False)] = True
    for _ in range(_ROUNDS):
        inliers = np.abs(residual) <= _INLIER_SIGMAS * sigma
        if inliers.sum() < MIN_POINTS:
            raise GeometryError(
                f"too few face points near the cylinder to fit it: {int(inliers.sum())} within "
                f"three noise sigmas ({sigma * 1e3:.2f} mm), at least {MIN_POINTS}"
            )
        fitted = points[inliers & in_sample]
        axis, centre, radius = _refined(fitted, (axis, centre, radius), sigma)
        residual = np.linalg.norm(_off_axis(points, axis, centre), axis=1) - radius
        sigma = max(_MAD_TO_SIGMA * float(np.median(np.abs(residual[inliers]))), floor_m)
    if not (np.isfinite(radius) and radius > 0):
        raise GeometryError(f"the cylinder fit did not converge (radius {radius})")
    outside = float(np.linalg.norm(_off_axis(scanner_position[None, :], axis, centre))) > radius
    return CylinderFit(
        _framed(points[inliers], axis, centre, radius), sigma, int(inliers.sum()), outside
    )


def _off_axis(points: FloatArray, axis: FloatArray, centre: FloatArray) -> FloatArray:
    rel = points - centre
    return rel - (rel @ axis)[:, None] * axis


def _framed(face: FloatArray, axis: FloatArray, centre: FloatArray, radius: float) -> Cylinder:
    """The cylinder with its unrolled frame at the face's centre: theta = 0 and z = 0 at
    the median direction and height of the face's points."""
    rel = face - centre
    z = rel @ axis
    foot = centre + float(np.median(z)) * axis
    radial = rel - z[:, None] * axis
    mean = radial.sum(axis=0)
    toward = mean / np.linalg.norm(mean)
    return Cylinder(foot, axis, toward, np.cross(axis, toward), radius)
