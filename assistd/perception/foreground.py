"""What stands above the table: measured heights, and colour where depth is missing.

A pixel whose depth puts it ``min_height`` above the table plane is foreground; tape, the
tray mat and shadows lie on the plane and are not. Where the camera returned no depth
(stereo occlusion beside a block, dropout along edges, whole blobs of a bad frame) colour
decides: a histogram of this frame's foreground colours against its table colours is
back-projected onto the holes. A block that lost every depth pixel is still found, and the
model needs no training: it is learnt from the frame itself.
"""

from __future__ import annotations

from typing import cast

import cv2
import numpy as np
import numpy.typing as npt

from assistd.perception.arrays import U8, BoolArray
from assistd.perception.table_plane import SceneGeometry
from assistd.types import Frame

TABLE_BAND_M = 0.003
"""Measured pixels this close to the plane are the table's colour samples."""
_COLOUR_BITS = 4
"""16 levels per channel: 4096 bins, coarse enough to fill from one frame's pixels."""
_SAMPLE = 3
"""Colour samples are taken on every 3rd row and column: 1/9 of the pixels is plenty."""
_OPEN3 = np.ones((3, 3), np.uint8)


def foreground(frame: Frame, geo: SceneGeometry, min_height_m: float) -> BoolArray:
    """H×W: the pixels of objects standing on the table."""
    height = geo.height_m
    with np.errstate(invalid="ignore"):
        above = height > np.float32(min_height_m)
    holes = ~geo.valid
    if holes.any() and above.any():
        with np.errstate(invalid="ignore"):
            table = np.abs(height) < np.float32(TABLE_BAND_M)
        above |= colour_says_object(frame.color, above, table, holes)
    # Speckle (depth noise just over the threshold, stray pixels) is not an object.
    opened = cv2.morphologyEx(above.view(np.uint8), cv2.MORPH_OPEN, _OPEN3)
    return cast(BoolArray, opened.view(np.bool_))


def colour_says_object(
    color: U8, above: BoolArray, table: BoolArray, holes: BoolArray
) -> BoolArray:
    """The hole pixels whose colour is more often an object's than the table's here."""
    s = _SAMPLE
    sampled = np.ascontiguousarray(color[::s, ::s])  # strided fancy indexing is slow
    obj_hist = _histogram(sampled[above[::s, ::s]])
    if obj_hist.sum() == 0:  # objects too small for the subsample: use all their pixels
        obj_hist = _histogram(color[above])
    table_hist = _histogram(sampled[table[::s, ::s]])
    obj_hist /= max(float(obj_hist.sum()), 1.0)
    table_hist /= max(float(table_hist.sum()), 1.0)
    # Equal priors; the floor keeps colours seen in neither from becoming objects.
    ratio = obj_hist / (obj_hist + table_hist + np.float32(1e-4))
    # (x, y) of every hole, N×2 (N×1×2 in OpenCV 4); np.nonzero is 10× slower.
    points = np.asarray(cv2.findNonZero(holes.view(np.uint8)), np.int32).reshape(-1, 2)
    xs, ys = points[:, 0], points[:, 1]
    prob = np.zeros(holes.shape, np.float32)
    prob[ys, xs] = ratio[_bin(color[ys, xs])]
    # Per-pixel colour is noisy: decide on the mean over the hole pixels of the 5×5
    # neighbourhood. Measured object pixels must not vote, or the table seen through a thin
    # slot between two blocks (its depth lost at the edges) would join them.
    weight = cv2.blur(holes.view(np.uint8).astype(np.float32), (5, 5))
    smooth = cv2.blur(prob, (5, 5))
    return cast(BoolArray, (smooth > np.float32(0.5) * weight) & holes)


def _bin(pixels: U8) -> npt.NDArray[np.intp]:
    """Histogram bin of each BGR pixel (N×3): 4 bits per channel."""
    q = (pixels >> (8 - _COLOUR_BITS)).astype(np.intp)
    result: npt.NDArray[np.intp] = (q[:, 0] << (2 * _COLOUR_BITS)) | (q[:, 1] << _COLOUR_BITS)
    return result | q[:, 2]


def _histogram(pixels: U8) -> npt.NDArray[np.float32]:
    return np.bincount(_bin(pixels), minlength=1 << (3 * _COLOUR_BITS)).astype(np.float32)
