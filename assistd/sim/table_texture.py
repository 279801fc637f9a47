"""The bare table's colour: wood planks, the felt tray mat, tape corner marks and a ceiling light.

Computed once per renderer (it is the static background every frame starts from, see
:mod:`assistd.sim.render`), from seeded band-limited noise in table coordinates.
"""

from __future__ import annotations

from typing import cast

import cv2
import numpy as np
import numpy.typing as npt

from assistd.geometry.calibration_schema import Rect

F32 = npt.NDArray[np.float32]


def _smooth_noise(
    rng: np.random.Generator,
    x: F32,
    y: F32,
    cell: tuple[float, float],
    extent: tuple[float, float, float, float],
) -> F32:
    """Band-limited noise in table coordinates: a random grid sampled with cubic interpolation."""
    x0, x1, y0, y1 = extent
    nx = int((x1 - x0) / cell[0]) + 4
    ny = int((y1 - y0) / cell[1]) + 4
    grid = rng.standard_normal((ny, nx)).astype(np.float32)
    map_x = ((x - x0) / cell[0] + 1).astype(np.float32)
    map_y = ((y - y0) / cell[1] + 1).astype(np.float32)
    return cast(F32, cv2.remap(grid, map_x, map_y, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT))


def table_colour(
    px: F32, py: F32, valid: npt.NDArray[np.bool_], regions: dict[str, Rect], seed: int
) -> F32:
    """Wood planks running along base x, a felt tray mat and tape corners (float BGR 0–255)."""
    if not valid.any():  # the camera sees no table at all
        return np.full((*px.shape, 3), 40.0, np.float32)
    rng = np.random.default_rng([seed, 1])
    x = np.where(valid, px, 0).astype(np.float32)
    y = np.where(valid, py, 0).astype(np.float32)
    # Noise grids only over the visible part of the table (fine grids get large otherwise).
    extent = (
        float(x[valid].min()) - 0.05,
        float(x[valid].max()) + 0.05,
        float(y[valid].min()) - 0.05,
        float(y[valid].max()) + 0.05,
    )
    warp = _smooth_noise(rng, x, y, (0.05, 0.02), extent)
    fibre = _smooth_noise(rng, x, y, (0.012, 0.0006), extent)
    blotch = _smooth_noise(rng, x, y, (0.03, 0.03), extent)
    plank_w = 0.14
    plank = np.floor((y + 0.07) / plank_w)
    plank_offset = (np.sin(plank * 12.9898) * 43758.5453) % 1.0  # per-plank pseudo-random
    grain = np.sin(2 * np.pi * (y + 0.004 * warp + plank_offset * 0.01) / 0.0042)
    rings = np.sin(2 * np.pi * (y + 0.02 * warp + plank_offset * 0.05) / 0.031)
    tone = 1.0 + 0.035 * grain + 0.06 * rings + 0.04 * fibre + 0.03 * blotch
    tone *= 0.92 + 0.16 * plank_offset
    seam = np.abs(((y + 0.07) % plank_w) - plank_w / 2) > plank_w / 2 - 0.0012
    tone = np.where(seam, tone * 0.6, tone)
    wood = np.array([68.0, 112.0, 158.0], np.float32)
    colour = tone[..., None].astype(np.float32) * wood

    felt_noise = _smooth_noise(rng, x, y, (0.0008, 0.0008), extent)
    tray = regions["candidate_tray"]
    margin = 0.010
    in_mat = (
        (x > tray.min[0] - margin)
        & (x < tray.max[0] + margin)
        & (y > tray.min[1] - margin)
        & (y < tray.max[1] + margin)
    )
    inner = 0.004
    in_rim = in_mat & ~(
        (x > tray.min[0] - margin + inner)
        & (x < tray.max[0] + margin - inner)
        & (y > tray.min[1] - margin + inner)
        & (y < tray.max[1] + margin - inner)
    )
    felt = np.array([104.0, 88.0, 76.0], np.float32)
    felt_px = felt * (1.0 + 0.05 * felt_noise[..., None])
    colour = np.where(in_mat[..., None], felt_px, colour)
    colour = np.where(in_rim[..., None], felt_px * 0.7, colour)

    # Masking-tape L-marks just outside the work area's corners.
    work = regions["work_area"]
    tape = np.zeros_like(in_mat)
    w, arm, off = 0.008, 0.035, 0.006
    for cx, sx in ((work.min[0] - off, 1), (work.max[0] + off, -1)):
        for cy, sy in ((work.min[1] - off, 1), (work.max[1] + off, -1)):
            ax0, ax1 = sorted((cx - sx * w / 2, cx + sx * arm))
            ay0, ay1 = sorted((cy - sy * w / 2, cy + sy * w / 2))
            tape |= (x > ax0) & (x < ax1) & (y > ay0) & (y < ay1)
            bx0, bx1 = sorted((cx - sx * w / 2, cx + sx * w / 2))
            by0, by1 = sorted((cy - sy * w / 2, cy + sy * arm))
            tape |= (x > bx0) & (x < bx1) & (y > by0) & (y < by1)
    tape_px = np.array([150.0, 208.0, 226.0], np.float32) * (1 + 0.03 * fibre[..., None])
    colour = np.where(tape[..., None], tape_px, colour)

    # A ceiling light above the work area: brighter there, falling off towards the edges.
    cx, cy = work.centre
    r2 = (x - (cx + 0.05)) ** 2 + (y - cy) ** 2
    light = 0.78 + 0.3 * np.exp(-r2 / (2 * 0.3**2))
    colour *= light[..., None]
    colour[~valid] = (40.0, 40.0, 40.0)
    return colour.astype(np.float32)
