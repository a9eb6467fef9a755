"""The beams' angular grid of an unorganized cloud, recovered from its scanner position.

A terrestrial scanner sweeps its beam on a regular grid of azimuth (about its vertical
axis) and elevation; a cloud exported without that grid (LAS/LAZ, PLY, XYZ, PTS, an E57
without indices) still holds it in its points' directions from the scanner. This module
finds it again, so the measurement runs on the cloud as it does on a scan:

1. the scanner's axis: rows are circles of equal elevation, so the steps between
   neighbouring beams along a row are perpendicular to the axis; the axis is the
   direction least present in those steps (starting from the frame's z, which a
   georeferenced or registered cloud keeps within a few degrees);
2. the angular steps: the median elevation step between beams of one column and the
   median azimuth step between beams of one row (nearest neighbours in direction);
3. the grid's phase and step refined by least squares over every beam's row and column
   number, then each beam put in its cell.

A cell given two beams means the cloud is not one scan from that position (a cloud
merged from several stations, or a wrong position); more than `MAX_SHARED` of the beams
so is refused, naming the share, and the rest are dropped, keeping the beam nearest the
cell's centre. Geometry only: no files, no command line.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from crackwatch.drivers.arrays import FloatArray, IntArray
from crackwatch.drivers.errors import InputError
from crackwatch.drivers.scan import Scan

# A single station's beams fall one to a cell (angular jitter is far below a step); a
# tenth of them sharing cells is another station's points, or a wrong position.
MAX_SHARED = 0.1
# Neighbours per beam used to estimate the steps and the axis.
_NEIGHBOURS = 4
# At most this many beams are used for the estimates: a median needs no more.
_SAMPLE = 20000
_AXIS_ROUNDS = 3
# A pair is along a row (a column) where its step across is less than this share of its
# step along: loosely before the axis is known, tightly after (a pair that skips a
# missing beam diagonally is neither).
_LOOSE = 0.5
_TIGHT = 0.1
_REFINE_ROUNDS = 3


@dataclass(frozen=True)
class BeamGrid:
    """The recovered grid: axis and azimuth origin, steps, and each beam's cell.

    Attributes:
        axis: (3,) unit vector, the scanner's vertical axis (elevation +pi/2).
        zero: (3,) unit vector perpendicular to it, azimuth 0.
        step_elevation_rad, step_azimuth_rad: the grid's steps.
        origin_elevation_rad, origin_azimuth_rad: where the grid's lines lie: a beam of
            row k and column m points at elevation -(origin + k' step) and azimuth
            origin + m' step, k' and m' before the first row and column were made 0.
        row, col: (n,) each beam's cell; rows go down in elevation, columns up in azimuth.
    """

    axis: FloatArray
    zero: FloatArray
    step_elevation_rad: float
    step_azimuth_rad: float
    origin_elevation_rad: float
    origin_azimuth_rad: float
    row: IntArray
    col: IntArray


def angles(
    directions: FloatArray, axis: FloatArray, zero: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """(azimuth, elevation) radians of (n, 3) unit directions about `axis` from `zero`.

    Azimuth turns clockwise seen from above, as a compass does and as the columns of a
    PTX scan and of the simulator run."""
    side = np.cross(zero, axis)
    elevation = np.arcsin(np.clip(directions @ axis, -1.0, 1.0))
    azimuth = np.arctan2(directions @ side, directions @ zero)
    return azimuth, elevation


def _pairs(directions: FloatArray) -> tuple[IntArray, IntArray]:
    """Nearest neighbours in direction of a spread sample of beams: (i, j) index pairs."""
    sample = np.linspace(0, len(directions) - 1, min(len(directions), _SAMPLE)).astype(np.intp)
    k = min(_NEIGHBOURS + 1, len(directions))
    _, j = cKDTree(directions).query(directions[sample], k=k)
    i = np.repeat(sample, k - 1)
    return i, j[:, 1:].ravel()


def _split(
    d_az: FloatArray, d_el: FloatArray, elevation: FloatArray, ratio: float
) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.bool_]]:
    """Which neighbour pairs lie along a column and along a row: their step across is
    less than `ratio` times their step along."""
    across = np.abs(d_az) * np.cos(elevation)
    up = np.abs(d_el)
    return across < up * ratio, up < across * ratio


def _axis(directions: FloatArray, i: IntArray, j: IntArray) -> FloatArray:
    axis = np.array([0.0, 0.0, 1.0])
    for round_ in range(_AXIS_ROUNDS):
        zero = _zero(directions, axis)
        azimuth, elevation = angles(directions, axis, zero)
        d_az = np.angle(np.exp(1j * (azimuth[j] - azimuth[i])))
        # a tilted axis lifts a row's steps by the tilt (a few degrees): the first round
        # takes a loose split, the next ones, about a good axis, a tight one
        ratio = _LOOSE if round_ == 0 else _TIGHT
        _, along_row = _split(d_az, elevation[j] - elevation[i], elevation[i], ratio)
        steps = directions[j[along_row]] - directions[i[along_row]]
        if len(steps) < 3:
            break
        # the row steps span the plane perpendicular to the axis
        found = np.linalg.eigh(steps.T @ steps)[1][:, 0]
        axis = found if found @ axis > 0 else -found
    return axis


def _zero(directions: FloatArray, axis: FloatArray) -> FloatArray:
    """Azimuth 0 at the beams' mean direction, so that no scan of less than a full turn
    wraps across +-pi."""
    mean = directions.mean(axis=0)
    flat = mean - (mean @ axis) * axis
    if np.linalg.norm(flat) < 1e-9:  # beams all round the axis: any azimuth origin
        flat = np.cross(axis, np.eye(3)[int(np.argmin(np.abs(axis)))])
    return flat / np.linalg.norm(flat)


def _step(values: FloatArray, step: float) -> tuple[float, float, IntArray]:
    """The grid (origin, step) that `values` sit on, refined by least squares over their
    whole numbers, and those numbers."""
    origin = float(np.angle(np.mean(np.exp(2j * np.pi * values / step)))) * step / (2 * np.pi)
    for _ in range(_REFINE_ROUNDS):
        number = np.rint((values - origin) / step)
        a = np.column_stack([np.ones_like(number), number])
        origin, step = (float(v) for v in np.linalg.lstsq(a, values, rcond=None)[0])
    return origin, step, np.rint((values - origin) / step).astype(np.intp)


def recover_grid(directions: FloatArray) -> BeamGrid:
    """The beams' grid from (n, 3) unit directions seen from the scanner."""
    if len(directions) < 4:
        raise InputError(f"a cloud of {len(directions)} points holds no grid of beams")
    i, j = _pairs(directions)
    axis = _axis(directions, i, j)
    zero = _zero(directions, axis)
    azimuth, elevation = angles(directions, axis, zero)
    d_az = np.angle(np.exp(1j * (azimuth[j] - azimuth[i])))
    d_el = elevation[j] - elevation[i]
    in_column, in_row = _split(d_az, d_el, elevation[i], _TIGHT)
    if not in_column.any() or not in_row.any():
        raise InputError("the cloud's beams form no grid of rows and columns from this position")
    origin_el, step_el, row = _step(-elevation, float(np.median(np.abs(d_el[in_column]))))
    origin_az, step_az, col = _step(azimuth, float(np.median(np.abs(d_az[in_row]))))
    return BeamGrid(
        axis, zero, step_el, step_az, origin_el, origin_az, row - row.min(), col - col.min()
    )


def grid_cloud(scan: Scan, source: str) -> Scan:
    """The one-row cloud `scan` on the beams' grid seen from its scanner position."""
    points = scan.points
    rays = points - scan.scanner_position
    reach = np.linalg.norm(rays, axis=1)
    if (reach == 0).any():
        raise InputError(f"{source}: a point lies at the scanner position itself")
    directions = rays / reach[:, None]
    try:
        grid = recover_grid(directions)
    except InputError as exc:
        raise InputError(f"{source}: {exc}") from None
    shape = (int(grid.row.max()) + 1, int(grid.col.max()) + 1)
    cell = grid.row * shape[1] + grid.col
    # nearest the cell's centre first, so that of beams sharing a cell it is kept
    azimuth, elevation = angles(directions, grid.axis, grid.zero)
    order = np.argsort(_off_centre(azimuth, elevation, grid), kind="stable")
    _, first = np.unique(cell[order], return_index=True)
    kept = order[first]
    shared = len(points) - len(kept)
    if shared > MAX_SHARED * len(points):
        raise InputError(
            f"{source}: {shared} of {len(points)} points share a beam's direction with "
            "another seen from the scanner position: not one scan from there (a cloud merged "
            "from several stations, or a wrong --scanner-position)"
        )
    xyz = np.full((*shape, 3), np.nan)
    intensity = np.zeros(shape)
    valid = np.zeros(shape, dtype=bool)
    r, c = grid.row[kept], grid.col[kept]
    xyz[r, c] = points[kept]
    intensity[r, c] = scan.intensity[scan.valid][kept]
    valid[r, c] = True
    settings = dataclasses.replace(
        scan.settings, step_rad=grid.step_elevation_rad, scanner=f"{scan.settings.scanner}+grid"
    )
    return dataclasses.replace(scan, xyz=xyz, intensity=intensity, valid=valid, settings=settings)


def _off_centre(azimuth: FloatArray, elevation: FloatArray, grid: BeamGrid) -> FloatArray:
    """How far each beam is from its cell's centre, in steps (both axes summed)."""
    el_phase = (-elevation - grid.origin_elevation_rad) / grid.step_elevation_rad
    az_phase = (azimuth - grid.origin_azimuth_rad) / grid.step_azimuth_rad
    return np.abs(el_phase - np.rint(el_phase)) + np.abs(az_phase - np.rint(az_phase))
