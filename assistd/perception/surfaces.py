"""Where depth says one surface ends: occluding edges and steep (side) faces.

Both are cuts for the segmenter: a marker must come from the flat top of an object, never
straddle two objects or sit on a side face. Where depth is missing neither says anything;
the colour cues of :mod:`assistd.perception.top_faces` stand in there.
"""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt

from assistd.perception.arrays import F32, BoolArray

STEEP_M = 0.003
"""Height difference between pixels two apart above which a surface is a side: a side face
seen 30° off vertical drops ~1–2 mm per pixel, a top stays flat within the smoothed noise
(σ ≈ 1 mm)."""


def depth_jumps(depth: npt.NDArray[np.uint16], depth_scale: float, jump_m: float) -> BoolArray:
    """Occluding edges: depth steps over ``jump_m`` between pixels two apart (both valid).

    One block seen behind another joins it in the height map (both tops stand 30 mm high)
    but not in depth: the farther one's face is a centimetre or more behind the nearer
    one's edge. The 5×5 median removes single-pixel noise and keeps the step.
    """
    z = cv2.medianBlur(depth, 5)
    step = round(jump_m / depth_scale)
    jumps = np.zeros(depth.shape, np.bool_)
    a, b = z[2:, :], z[:-2, :]
    jumps[1:-1, :] = (a > 0) & (b > 0) & (cv2.absdiff(a, b) > step)
    a, b = z[:, 2:], z[:, :-2]
    jumps[:, 1:-1] |= (a > 0) & (b > 0) & (cv2.absdiff(a, b) > step)
    return jumps


def steep_surfaces(height: F32) -> BoolArray:
    """Pixels on a steep surface (a side face), from the height map averaged over 3×3.

    A side face seen obliquely can be as large in the image as a top, and a marker on it
    would split its block in two. Where depth is missing nothing is called steep.
    """
    valid = np.isfinite(height)
    filled = np.where(valid, height, np.float32(0.0))
    weight = cv2.boxFilter(valid.view(np.uint8), cv2.CV_32F, (3, 3), normalize=False)
    total = cv2.boxFilter(filled, -1, (3, 3), normalize=False)
    smooth = np.full(height.shape, np.nan, np.float32)
    enough = weight >= 4  # at least 4 of 9 pixels measured
    smooth[enough] = total[enough] / weight[enough]
    steep = np.zeros(height.shape, np.bool_)
    with np.errstate(invalid="ignore"):
        steep[1:-1, :] = np.abs(smooth[2:, :] - smooth[:-2, :]) > STEEP_M
        steep[:, 1:-1] |= np.abs(smooth[:, 2:] - smooth[:, :-2]) > STEEP_M
    return steep
