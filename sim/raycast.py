"""Exact ray casting from the scanner into a `Scene`: panel face, breaks, edges, background.

The panel is a box whose face is a height field: the face's roughness plus, inside each
break, its cross-section (rect, V or rounded) of the width and depth interpolated along
the centreline. A ray's first hit is the first point, inside the box, that is at or
below that height field. Rays near no break hit the plain face: directly, or by a
fixed-point iteration on the roughness that converges to machine precision. Rays near a
break are marched in steps finer than a quarter of the narrowest break until they are in
the wood, then bisected to below 1e-10 m; where the surface is smooth a last secant
step lands exactly on it, where it jumps (a vertical wall) the first point in the wood
is the hit. A broad-phase grid over the face keeps the break tests to the few segments
near each ray. Rays that miss the panel (or pass through a break that runs off its edge)
hit the background wall or the scene's surroundings (`crackwatch.sim.surroundings`), or
return nothing.

Limits: a solid sliver thinner than the march step (a quarter of the narrowest break,
at most 0.25 mm) can be stepped over; the incidence inside breaks comes from a central
difference of the height field. No noise, no footprint, no intensity here.
"""

from __future__ import annotations

import datetime as dt
import enum
import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from crackwatch.drivers.arrays import FloatArray, IntArray
from crackwatch.drivers.errors import InputError
from crackwatch.sim.scene import Scene
from crackwatch.sim.segments import Segments, break_depth, segment_table, slot_grid
from crackwatch.sim.surroundings import Plane, first_plane_hit, incidence_cos


class Surface(enum.IntEnum):
    """What a ray hit; the values are the int8 codes of `cast`.

    GROOVE_FLOOR is the deepest part of a break's cross-section (the flat floor of a rect
    break, the apex line of a V or rounded one); the rest of a break is GROOVE_WALL.
    """

    NONE = 0
    FACE = 1
    GROOVE_WALL = 2
    GROOVE_FLOOR = 3
    PANEL_SIDE = 4
    BACKGROUND = 5


_DEPTH_AXIS = 2
# Bracket width (metres along the ray) at which bisection hands over to exact steps.
_BRACKET_TOL_M = 1e-9
_SECANT_STEPS = 2
# Over the final bracket a smooth surface changes g = depth of ray - depth of surface by
# less than this many times the bracket (the steepest slope of a V or rounded wall plus
# one); more is a vertical wall.
_JUMP_SLOPE = 1000.0
_GRADIENT_STEP_M = 1e-6
_VOID_TOL_M = 1e-12
_FLOOR_MARGIN_M = 1e-6
_MAX_MARCH_STEP_M = 2.5e-4
_NEWTON_ITERATIONS = 12
_NEWTON_TOL_M = 1e-12


@dataclass(frozen=True, eq=False)
class Hits:
    """Per-ray results of `cast_detailed` / `cast_rays`.

    Attributes:
        range_m: (n,) distance from the ray's origin to the hit, NaN where nothing was hit.
        surface: (n,) int8 `Surface` codes.
        groove: (n,) int16 index of the groove hit (wall or floor), -1 elsewhere.
        cos_incidence: (n,) |cos| of the angle between ray and surface normal, 0 for no hit.
        face_ab_m: (n, 2) face coordinates (a, b) of panel hits, NaN elsewhere.
    """

    range_m: FloatArray
    surface: npt.NDArray[np.int8]
    groove: npt.NDArray[np.int16]
    cos_incidence: FloatArray
    face_ab_m: FloatArray


def cast(
    directions: npt.ArrayLike, scene: Scene, at: dt.datetime
) -> tuple[FloatArray, npt.NDArray[np.int8]]:
    """Range (metres, NaN for no return) and `Surface` code of each ray from the origin.

    `directions` is (n, 3), any non-zero length (normalized here); breaks are taken as
    they are at time `at`.
    """
    hits = cast_detailed(directions, scene, at)
    return hits.range_m, hits.surface


def cast_detailed(
    directions: npt.ArrayLike, scene: Scene, at: dt.datetime, origin_m: FloatArray | None = None
) -> Hits:
    """`cast` plus the groove index, the incidence and the face point of each hit; the rays
    start at `origin_m` (3,) (None: the scene's origin)."""
    d = _unit_directions(directions)
    origins = np.zeros_like(d) if origin_m is None else np.broadcast_to(origin_m, d.shape)
    return cast_rays(origins, d, scene, at)


def cast_rays(origins: FloatArray, directions: FloatArray, scene: Scene, at: dt.datetime) -> Hits:
    """Cast rays `origins + t directions` (both (n, 3), scanner frame, unit directions)."""
    scene.validate_at(at)
    n_rays = directions.shape[0]
    frame, panel = scene.frame, scene.panel
    rotation = frame.rotation
    o_p = _rotate(origins - frame.origin_m, rotation)
    d_p = _rotate(directions, rotation)

    range_m = np.full(n_rays, np.nan)
    surface = np.zeros(n_rays, dtype=np.int8)
    groove = np.full(n_rays, -1, dtype=np.int16)
    cos_inc = np.zeros(n_rays)
    face_ab = np.full((n_rays, 2), np.nan)

    rough = scene.roughness
    z_top = -rough.bound_m if rough is not None else 0.0
    half = scene.face_half_m
    lo = np.array([-half[0], -half[1], z_top])
    hi = np.array([half[0], half[1], panel.thickness_m])
    t_in, t_out, axis_in = _slab(o_p, d_p, lo, hi)
    on_box = np.flatnonzero((t_in <= t_out) & (t_out > 0.0))
    o, d = o_p[on_box], d_p[on_box]
    t_in, t_out, axis_in = t_in[on_box], t_out[on_box], axis_in[on_box]
    if np.any(o[:, _DEPTH_AXIS] >= z_top):
        raise InputError("a ray starts inside the panel or behind its face")
    box = _BoxRays(o=o, d=d, t_in=t_in, t_out=t_out, axis_in=axis_in)

    # Where each ray meets the panel if it had no breaks: the side it enters through, or
    # the (rough) face; rays meeting the face inside a break's mouth are cast on into it.
    t_hit, code, normal = _face_or_side(box, scene)
    hit_groove = np.full(on_box.size, -1, dtype=np.int16)
    table = segment_table(scene, at)
    if table is not None:
        into = _into_breaks(box, t_hit, code, table, scene, at)
        if into is not None:
            rays, res = into
            t_hit[rays] = res.t
            code[rays] = res.surface
            normal[rays] = res.normal
            hit_groove[rays] = res.groove
    hit = code != Surface.NONE
    idx = on_box[hit]
    range_m[idx] = t_hit[hit]
    surface[idx] = code[hit]
    groove[idx] = hit_groove[hit]
    cos_inc[idx] = np.abs(np.einsum("ij,ij->i", d[hit], normal[hit]))
    face_ab[idx] = o[hit, :2] + t_hit[hit, None] * d[hit, :2]

    hits = Hits(
        range_m=range_m, surface=surface, groove=groove, cos_incidence=cos_inc, face_ab_m=face_ab
    )
    _hit_background(origins, directions, scene, hits)
    return hits


def _hit_background(origins: FloatArray, directions: FloatArray, scene: Scene, hits: Hits) -> None:
    """Rays that missed the panel onto the wall behind it and the surroundings, in place."""
    planes = scene.surroundings
    if scene.background_distance_m is not None:
        planes = (Plane((0.0, 1.0, 0.0), scene.background_distance_m), *planes)
    missed = np.flatnonzero(hits.surface == Surface.NONE)
    t_wall, which = first_plane_hit(origins[missed], directions[missed], planes)
    wall = missed[which >= 0]
    hits.range_m[wall] = t_wall[which >= 0]
    hits.surface[wall] = Surface.BACKGROUND
    hits.cos_incidence[wall] = incidence_cos(directions[wall], planes, which[which >= 0])


# --- the face and the sides -----------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _BoxRays:
    """Rays that meet the panel's box, in the panel's frame: origins and unit directions
    (n, 3), the parameters where they enter and leave the box and the axis of the
    entry slab."""

    o: FloatArray
    d: FloatArray
    t_in: FloatArray
    t_out: FloatArray
    axis_in: IntArray


def _face_or_side(
    box: _BoxRays, scene: Scene
) -> tuple[FloatArray, npt.NDArray[np.int8], FloatArray]:
    """Hit parameter, code and unit normal of rays in the box against the breakless panel:
    its side where they enter through one into wood, else its rough face."""
    o, d, t_in, t_out, axis_in = box.o, box.d, box.t_in, box.t_out, box.axis_in
    n = o.shape[0]
    rough = scene.roughness
    code = np.full(n, Surface.FACE, dtype=np.int8)
    side = axis_in != _DEPTH_AXIS
    if rough is not None and side.any():
        # A ray can enter the box enlarged by the roughness through a side above the face.
        entry = o[side] + t_in[side, None] * d[side]
        side[side] = entry[:, 2] + rough.height_m(entry[:, :2]) >= 0.0
    code[side] = Surface.PANEL_SIDE
    normal = np.zeros((n, 3))
    normal[side, axis_in[side]] = 1.0
    face = np.flatnonzero(~side)
    t = t_in.copy()
    oz, dz = o[face, 2], d[face, 2]
    t_face = -oz / dz
    if rough is not None and face.size:
        # Newton on z(t) + h(a(t), b(t)) = 0 from the nominal plane. The face is nearly
        # flat, so it converges quadratically: the error after a step is at most
        # |f''| / (2 f') x step^2, and iterating stops once that is below a picometre.
        o_ab, d_ab = o[face, :2], d[face, :2]
        # Per ray, so that a ray's result never depends on the others cast with it.
        curvature = 0.5 * rough.curvature_bound_per_m * (1.0 + np.sum(d_ab**2, axis=1) / dz**2)
        active = np.arange(face.size)
        slope = np.zeros((face.size, 2))
        for _ in range(_NEWTON_ITERATIONS):
            ab = o_ab[active] + t_face[active, None] * d_ab[active]
            h, grad = rough.height_and_gradient(ab)
            slope[active] = grad
            f = oz[active] + t_face[active] * dz[active] + h
            df = dz[active] + np.einsum("ij,ij->i", grad, d_ab[active])
            step = f / df
            t_face[active] -= step
            active = active[curvature[active] * step * step > _NEWTON_TOL_M]
            if active.size == 0:
                break
        tilt = np.column_stack([-slope, -np.ones(face.size)])
        normal[face] = tilt / np.linalg.norm(tilt, axis=1, keepdims=True)
    else:
        normal[face, _DEPTH_AXIS] = -1.0
    t[face] = t_face
    code[face[t_face > t_out[face]]] = Surface.NONE
    return t, code, normal


# --- breaks ---------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _InBreak:
    """Hits of rays cast on inside breaks (NaN t and code NONE for rays that left)."""

    t: FloatArray
    surface: npt.NDArray[np.int8]
    groove: npt.NDArray[np.int16]
    normal: FloatArray


@dataclass(frozen=True, eq=False)
class _NearBreaks:
    """Per ray, the rows of `table` that list the break segments near it (-1 padded)."""

    slots: IntArray
    table: Segments
    scene: Scene


def _into_breaks(
    box: _BoxRays,
    t_hit: FloatArray,
    code: npt.NDArray[np.int8],
    table: Segments,
    scene: Scene,
    at: dt.datetime,
) -> tuple[IntArray, _InBreak] | None:
    """The rays whose breakless hit lies in a break's void, cast on into the break."""
    o, d, t_in, t_out = box.o, box.d, box.t_in, box.t_out
    z_top = -scene.roughness.bound_m if scene.roughness is not None else 0.0
    half = scene.face_half_m
    # Past the deepest break floor by a margin, so that rounding cannot keep a ray that
    # reached the floor "in the void".
    z_bot = float(table.depth.max()) - z_top + _FLOOR_MARGIN_M
    t_bot = (z_bot - o[:, 2]) / d[:, 2]
    # The grid cell of a ray's breakless hit must list every segment along the rest of
    # its way down, which runs at most `reach` sideways.
    reach = (np.minimum(t_out, t_bot) - t_in) * np.hypot(d[:, 0], d[:, 1])
    # Rounded up to whole millimetres so that the chunks of one scan share one grid.
    margin_mm = math.ceil(float(reach.max(initial=0.0)) * 1e3)
    cell, n_a, n_b, slots = slot_grid(scene, at, margin_mm)
    hit = np.flatnonzero(code != Surface.NONE)
    ab = o[hit, :2] + t_hit[hit, None] * d[hit, :2]
    ia = np.clip(((ab[:, 0] + half[0]) / cell).astype(np.intp), 0, n_a - 1)
    ib = np.clip(((ab[:, 1] + half[1]) / cell).astype(np.intp), 0, n_b - 1)
    ray_slots = slots[ia * n_b + ib]
    near = ray_slots[:, 0] >= 0
    hit, ab, ray_slots = hit[near], ab[near], ray_slots[near]
    depth = break_depth(ab, ray_slots, table)[0]
    z = o[hit, 2] + t_hit[hit] * d[hit, 2]
    rough = scene.roughness.height_m(ab) if scene.roughness is not None else 0.0
    # In a void: the wood below this face point lies deeper than the ray is (by more than
    # the rounding of the face hit, so that face hits beside a break stay face hits).
    void = depth - rough > z + _VOID_TOL_M
    rays = hit[void]
    if rays.size == 0:
        return None
    t_end = np.minimum(t_out[rays], t_bot[rays])
    near = _NearBreaks(slots=ray_slots[void], table=table, scene=scene)
    return rays, _cast_in_breaks(o[rays], d[rays], t_hit[rays], t_end, near)


def _height(ab: FloatArray, slots: IntArray, table: Segments, scene: Scene) -> FloatArray:
    """Depth of the surface below the nominal face at face points (n, 2)."""
    depth = break_depth(ab, slots, table)[0]
    if scene.roughness is not None:
        depth = depth - scene.roughness.height_m(ab)
    return depth


@dataclass(frozen=True, eq=False)
class _Bracket:
    """Rays (indices) whose hit lies in [lo, hi]: in a void at lo, in the wood at hi."""

    rays: IntArray
    lo: FloatArray
    hi: FloatArray


def _cast_in_breaks(
    o: FloatArray, d: FloatArray, t_start: FloatArray, t_end: FloatArray, near: _NearBreaks
) -> _InBreak:
    """March rays that are in a break's void at `t_start` until they are in wood (by
    `t_end` they are deeper than any break, unless they left the box), then bisect."""
    n = o.shape[0]
    slots, table, scene = near.slots, near.table, near.scene

    def g(t: FloatArray, idx: IntArray) -> FloatArray:
        p = o[idx] + t[:, None] * d[idx]
        return p[:, 2] - _height(p[:, :2], slots[idx], table, scene)

    lateral = (t_end - t_start) * np.hypot(d[:, 0], d[:, 1])
    bracket = _bracket_wood(g, t_start, t_end, lateral, table)
    t_hit, jump, wall_seg = _hit_in_bracket(g, o, d, bracket, near)
    rays = bracket.rays
    walls = np.flatnonzero(jump)
    p = o[rays] + t_hit[:, None] * d[rays]
    sl = slots[rays]
    depth_h, col_h, full_h = break_depth(p[:, :2], sl, table)
    seg = sl[np.arange(rays.size), col_h]
    seg[walls] = wall_seg
    floor = ~jump & (depth_h > 0.0) & (depth_h >= full_h * (1.0 - 1e-9))
    # A ray can leave a shallow void over its rim and land on the (rough) face beyond.
    on_face = ~jump & (depth_h <= 0.0)
    code = np.where(floor, Surface.GROOVE_FLOOR, Surface.GROOVE_WALL)
    surface = np.zeros(n, dtype=np.int8)
    surface[rays] = np.where(on_face, Surface.FACE, code)
    groove = np.full(n, -1, dtype=np.int16)
    groove[rays] = np.where(on_face, -1, table.groove[seg])
    normal = np.zeros((n, 3))
    normal[rays] = _surface_normals(p, sl, seg, jump, table, scene)
    t_all = np.full(n, np.nan)
    t_all[rays] = t_hit
    return _InBreak(t=t_all, surface=surface, groove=groove, normal=normal)


def _bracket_wood(
    g: Callable[[FloatArray, IntArray], FloatArray],
    t_start: FloatArray,
    t_end: FloatArray,
    lateral: FloatArray,
    table: Segments,
) -> _Bracket:
    """Brackets of the first wood along each ray: steps of at most a quarter of the
    narrowest break over the `lateral` way it runs, then bisection to _BRACKET_TOL_M."""
    n = t_start.shape[0]
    lo = t_start.copy()
    hi = np.full(n, np.nan)
    narrowest = float(np.minimum(table.width0, table.width1).min())
    step_m = min(_MAX_MARCH_STEP_M, narrowest / 4.0)
    # Steps and bisections per ray, so that a ray's result never depends on the others.
    n_steps = np.clip(np.ceil(lateral / step_m), 4, 4096)
    active = np.arange(n)
    j = 0
    while active.size:
        j += 1
        t = t_start[active] + (t_end[active] - t_start[active]) * (j / n_steps[active])
        inside = g(t, active) >= 0.0
        hi[active[inside]] = t[inside]
        lo[active[~inside]] = t[~inside]
        # Rays still in a void after their last step left the box through a side inside
        # a break: no panel hit.
        active = active[~inside & (j < n_steps[active])]
    bracket = np.flatnonzero(np.isfinite(hi))
    blo, bhi = lo[bracket], hi[bracket]
    active = np.flatnonzero(bhi - blo > _BRACKET_TOL_M)
    while active.size:
        mid = 0.5 * (blo[active] + bhi[active])
        inside = g(mid, bracket[active]) >= 0.0
        bhi[active[inside]] = mid[inside]
        blo[active[~inside]] = mid[~inside]
        active = active[bhi[active] - blo[active] > _BRACKET_TOL_M]
    return _Bracket(rays=bracket, lo=blo, hi=bhi)


def _hit_in_bracket(
    g: Callable[[FloatArray, IntArray], FloatArray],
    o: FloatArray,
    d: FloatArray,
    bracket: _Bracket,
    near: _NearBreaks,
) -> tuple[FloatArray, npt.NDArray[np.bool_], IntArray]:
    """The hit inside each bracket, whether it is on a vertical wall, and the wall's
    segment (for the wall hits, in their order)."""
    rays, blo, bhi = bracket.rays, bracket.lo.copy(), bracket.hi.copy()
    g_lo, g_hi = g(blo, rays), g(bhi, rays)
    jump = (g_hi - g_lo) > _JUMP_SLOPE * (bhi - blo)
    # Smooth surfaces: secant steps that keep the bracket converge to rounding.
    smooth = np.flatnonzero(~jump)
    for _ in range(_SECANT_STEPS):
        t_s = _secant(blo[smooth], bhi[smooth], g_lo[smooth], g_hi[smooth])
        g_s = g(t_s, rays[smooth])
        wood = g_s >= 0.0
        bhi[smooth[wood]], g_hi[smooth[wood]] = t_s[wood], g_s[wood]
        blo[smooth[~wood]], g_lo[smooth[~wood]] = t_s[~wood], g_s[~wood]
    t_hit = bhi.copy()
    t_hit[smooth] = _secant(blo[smooth], bhi[smooth], g_lo[smooth], g_hi[smooth])
    # Vertical walls: the exact crossing of the wall of the break the ray was in.
    walls = np.flatnonzero(jump)
    wall_rays = rays[walls]
    pb = o[wall_rays] + blo[walls, None] * d[wall_rays]
    _, col_b, _ = break_depth(pb[:, :2], near.slots[wall_rays], near.table)
    wall_seg = near.slots[wall_rays, col_b]
    t_wall = _wall_crossing(o[wall_rays], d[wall_rays], bhi[walls], wall_seg, near.table)
    good = (t_wall >= blo[walls] - _BRACKET_TOL_M) & (t_wall <= bhi[walls] + _BRACKET_TOL_M)
    t_hit[walls[good]] = t_wall[good]
    return t_hit, jump, wall_seg


def _secant(lo: FloatArray, hi: FloatArray, g_lo: FloatArray, g_hi: FloatArray) -> FloatArray:
    """The secant root of g over brackets [lo, hi] (g_lo < 0 <= g_hi), kept inside them."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t = lo - g_lo * (hi - lo) / (g_hi - g_lo)
    return np.where(np.isfinite(t), np.clip(t, lo, hi), hi)


def _wall_crossing(
    o: FloatArray, d: FloatArray, t_near: FloatArray, seg: IntArray, table: Segments
) -> FloatArray:
    """Where rays leave the void of segment `seg` through a vertical wall near `t_near`:
    its side (a plane, the width being linear along the segment), its square end (a
    plane) or, at a joint, the round end (a vertical cylinder)."""
    start, tangent, length = table.start[seg], table.tangent[seg], table.length[seg]
    across = np.column_stack([-tangent[:, 1], tangent[:, 0]])
    rel = o[:, :2] - start
    u0, ud = np.einsum("ij,ij->i", rel, tangent), np.einsum("ij,ij->i", d[:, :2], tangent)
    v0, vd = np.einsum("ij,ij->i", rel, across), np.einsum("ij,ij->i", d[:, :2], across)
    u_near, v_near = u0 + t_near * ud, v0 + t_near * vd
    half0, half1 = table.width0[seg] / 2, table.width1[seg] / 2
    sign = np.where(v_near >= 0.0, 1.0, -1.0)
    taper = (half1 - half0) / length
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (sign * (half0 + taper * u0) - v0) / (vd - sign * taper * ud)
        before, after = u_near < 0.0, u_near > length
        t = np.where(before & table.square_start[seg], -u0 / ud, t)
        t = np.where(after & table.square_end[seg], (length - u0) / ud, t)
        for end, round_end in (
            (0, before & ~table.square_start[seg]),
            (1, after & ~table.square_end[seg]),
        ):
            centre_u = np.where(end, length, 0.0)
            radius = np.where(end, half1, half0)
            cu = u0 - centre_u
            a = ud * ud + vd * vd
            b = cu * ud + v0 * vd
            c = cu * cu + v0 * v0 - radius * radius
            # The ray goes out of the round end: the larger root.
            exit_t = (-b + np.sqrt(np.maximum(b * b - a * c, 0.0))) / a
            t = np.where(round_end, exit_t, t)
    return t


def _surface_normals(
    p: FloatArray,
    slots: IntArray,
    seg: IntArray,
    is_jump: npt.NDArray[np.bool_],
    table: Segments,
    scene: Scene,
) -> FloatArray:
    """Unit normals at hits inside breaks: a vertical wall's, or the height field's from
    its gradient (central differences)."""
    n = p.shape[0]
    normal = np.zeros((n, 3))
    smooth = ~is_jump
    if smooth.any():
        ab = p[smooth, :2]
        sl = slots[smooth]
        step_a = np.array([_GRADIENT_STEP_M, 0.0])
        step_b = np.array([0.0, _GRADIENT_STEP_M])
        grad_a = (
            _height(ab + step_a, sl, table, scene) - _height(ab - step_a, sl, table, scene)
        ) / (2 * _GRADIENT_STEP_M)
        grad_b = (
            _height(ab + step_b, sl, table, scene) - _height(ab - step_b, sl, table, scene)
        ) / (2 * _GRADIENT_STEP_M)
        normal[smooth] = np.column_stack([grad_a, grad_b, -np.ones(grad_a.size)])
    wall = np.flatnonzero(is_jump)
    if wall.size:
        s = seg[wall]
        rel = p[wall, :2] - table.start[s]
        tangent = table.tangent[s]
        u_raw = np.einsum("ij,ij->i", rel, tangent)
        u = np.clip(u_raw, 0.0, table.length[s])
        radial = rel - u[:, None] * tangent
        end_wall = (table.square_start[s] & (u_raw <= 0.0)) | (
            table.square_end[s] & (u_raw >= table.length[s])
        )
        normal[wall, :2] = np.where(end_wall[:, None], tangent, radial)
    return normal / np.linalg.norm(normal, axis=1, keepdims=True)


# --- helpers --------------------------------------------------------------------------------


def _rotate(x: FloatArray, rotation: FloatArray) -> FloatArray:
    """x @ rotation.T for (n, 3) x, by broadcasting (BLAS threads do not pay off here)."""
    return (
        x[:, 0, None] * rotation[:, 0]
        + x[:, 1, None] * rotation[:, 1]
        + x[:, 2, None] * rotation[:, 2]
    )


def _unit_directions(directions: npt.ArrayLike) -> FloatArray:
    d = np.asarray(directions, dtype=np.float64)
    if d.ndim != 2 or d.shape[1] != 3:
        raise InputError(f"directions must be (n, 3), got {d.shape}")
    norm = np.linalg.norm(d, axis=1)
    if not np.all(np.isfinite(norm) & (norm > 0.0)):
        raise InputError("directions must be finite and non-zero")
    return d / norm[:, None]


def _slab(
    origin: FloatArray, d: FloatArray, lo: FloatArray, hi: FloatArray
) -> tuple[FloatArray, FloatArray, IntArray]:
    """Entry and exit parameters of rays `origin + t d` (both (n, 3)) through the box
    [lo, hi], with the axis of the entry slab; entry > exit means a miss."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo - origin) / d
        t2 = (hi - origin) / d
    t_near = np.minimum(t1, t2)
    t_far = np.maximum(t1, t2)
    # A ray parallel to a slab is inside it for all t or for none.
    parallel = d == 0.0
    inside = (origin >= lo) & (origin <= hi)
    t_near = np.where(parallel, np.where(inside, -np.inf, np.inf), t_near)
    t_far = np.where(parallel, np.where(inside, np.inf, -np.inf), t_far)
    axis_in = np.argmax(t_near, axis=1)
    t_in = np.take_along_axis(t_near, axis_in[:, None], 1)[:, 0]
    t_out = t_far.min(axis=1)
    return t_in, t_out, axis_in
