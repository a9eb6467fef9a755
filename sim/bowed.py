"""Exact scans of a bowed or twisted panel with one straight rectangular groove.

The simulator's panels are flat boxes; a real face bows, cups and twists. This module
casts an ideal beam (one exact ray per beam, Gaussian range noise) onto the height field
of such a face, closed form, so that the reference surface and the measurement can be
checked against a known bent face. It models no footprint, mixing or intensity, and one
groove only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from crackwatch.drivers.scan import Scan


@dataclass(frozen=True)
class BowedPanel:
    """A 0.5 x 0.2 m panel 1 m along +y whose face recedes by
    h = sag (1 - (2x/W)^2) + twist (2x/W)(2z/H), with one straight rectangular groove
    through (groove_x_m, 0) leaning `groove_tilt_rad` from the vertical (so that the grid
    crosses it at every phase), its walls square to the face's base plane."""

    sag_m: float = 0.0
    twist_m: float = 0.0
    groove_x_m: float = 0.05
    groove_width_m: float = 0.005
    groove_depth_m: float = 0.004
    groove_tilt_rad: float = 0.35


def bowed_panel_scan(
    panel: BowedPanel, *, step_rad: float = 2e-3, noise_m: float = 0.3e-3, seed: int = 0
) -> Scan:
    """An ideal-beam scan of `panel`. Rays are cast exactly: face, floor, or the far wall
    where the floor lies beyond it."""
    sag_m, twist_m, groove_x_m = panel.sag_m, panel.twist_m, panel.groove_x_m
    groove_width_m, groove_depth_m = panel.groove_width_m, panel.groove_depth_m
    groove_tilt_rad = panel.groove_tilt_rad
    width, height, distance = 0.5, 0.2, 1.0
    el, az = np.meshgrid(np.arange(-0.12, 0.12, step_rad), np.arange(-0.3, 0.3, step_rad),
                         indexing="ij")  # fmt: skip
    rays = np.stack([np.cos(el) * np.sin(az), np.cos(el) * np.cos(az), np.sin(el)], -1)
    cos, sin = np.cos(groove_tilt_rad), np.sin(groove_tilt_rad)

    def across(t: np.ndarray) -> np.ndarray:
        return (t * rays[..., 0] - groove_x_m) * cos - t * rays[..., 2] * sin

    def crossing(extra_m: float) -> np.ndarray:
        t = np.full(el.shape, distance)
        for _ in range(40):
            x, z = t * rays[..., 0], t * rays[..., 2]
            bend = sag_m * (1 - (2 * x / width) ** 2) + twist_m * (2 * x / width) * (2 * z / height)
            t = (distance + bend + extra_m) / rays[..., 1]
        return t

    t_face, t_floor = crossing(0.0), crossing(groove_depth_m)
    half = groove_width_m / 2
    mouth = np.abs(across(t_face)) < half
    floor = mouth & (np.abs(across(t_floor)) < half)
    wall = np.where(across(t_floor) >= half, half, -half)
    wall_t = (wall + groove_x_m * cos) / (rays[..., 0] * cos - rays[..., 2] * sin)
    t = np.where(floor, t_floor, np.where(mouth, wall_t, t_face))
    x, z = t * rays[..., 0], t * rays[..., 2]
    valid = (np.abs(x) <= width / 2) & (np.abs(z) <= height / 2)
    t = t + noise_m * np.random.default_rng(seed).standard_normal(t.shape)
    xyz = rays * t[..., None]
    xyz[~valid] = np.nan
    return Scan(xyz=xyz, intensity=np.where(valid, 0.5, 0.0), valid=valid)
