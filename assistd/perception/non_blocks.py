"""Things on the table that are not blocks: lower than any (a pen) or taller (a mug).

The segmenter looks for flat tops, one object each. A pen's rounded top has none, only
strips flat enough under the frame's depth noise, so a pen comes out as a string of pieces
(4 to 14 in the simulator, a different number each frame); a mug's rim is taller than the
gripper takes (``max_object_height_mm``), but its side, cut off the rim, is a handful of
thin pieces. Each piece would be an object for the planner, with its own mark, and one that
verification looks for after the arm moved a block and does not find again in the next
frame's pieces. So:

* pieces lower than ``low_object_height_mm`` that touch are one object
  (:func:`join_low_pieces`): it stays an obstacle for grounding, and is never read as a
  block (:func:`is_low`);
* a piece that stands connected to something too tall and is no block's size is part of
  that thing (:func:`tall_patches`, :func:`block_sized`), and like it no object; a block
  touching a mug, or a sleeve, stays one.

"Connected" is through pixels standing ``min_height_mm`` above the table plane.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from assistd.perception.arrays import BoolArray
from assistd.perception.object_measure import MeasuredObject
from assistd.perception.segmenter import Instance
from assistd.perception.table_plane import SceneGeometry

TALL_MIN_PX = 40
"""Tall pixels a patch needs, after a 3×3 erosion that removes the thin lines and specks of
depth noise: a mug's rim at 0.6 m is ~5 px wide and keeps ~3."""
BLOCK_SIDE_M = (0.020, 0.045)
"""A block's footprint, seen whole or up to a third hidden: the task's are 30 mm."""
_ERODE = np.ones((3, 3), np.uint8)
_TOUCH = np.ones((5, 5), np.uint8)
"""Pieces this close (2 px) touch: depth noise leaves gaps that narrow along a pen."""


def tall_patches(geo: SceneGeometry, min_height_m: float, max_height_m: float) -> BoolArray | None:
    """The patches standing ``min_height_m`` above the plane that hold something taller than
    ``max_height_m`` (None when none does; the patches are only labelled when one might)."""
    tall = geo.height_m > np.float32(max_height_m)
    if np.count_nonzero(tall) < TALL_MIN_PX:
        return None
    tall = cv2.erode(tall.view(np.uint8), _ERODE).view(np.bool_)
    if np.count_nonzero(tall) < TALL_MIN_PX:
        return None
    standing = (geo.height_m > np.float32(min_height_m)).view(np.uint8)
    count, patches = cv2.connectedComponents(standing, connectivity=8, ltype=cv2.CV_32S)
    hit = np.bincount(np.asarray(patches)[tall], minlength=count) >= TALL_MIN_PX
    hit[0] = False
    if not hit.any():
        return None
    parts: BoolArray = hit[patches]
    return parts


def is_low(obj: MeasuredObject, low_m: float) -> bool:
    return obj.size_m[2] < low_m


def block_sized(obj: MeasuredObject) -> bool:
    lo, hi = BLOCK_SIDE_M
    return lo <= min(obj.size_m[:2]) and max(obj.size_m[:2]) <= hi


def join_low_pieces(
    instances: Sequence[Instance], measured: Sequence[MeasuredObject | None], low_m: float
) -> list[Instance] | None:
    """``instances`` with the touching pieces lower than ``low_m`` joined (each group takes
    the place of its first piece), or None when nothing was joined."""
    low = [i for i, m in enumerate(measured) if m is not None and is_low(m, low_m)]
    parent = {i: i for i in low}

    def root(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    for a, i in enumerate(low):
        x0, y0, x1, y1 = instances[i].box
        window = (slice(max(0, y0 - 2), y1 + 2), slice(max(0, x0 - 2), x1 + 2))
        near = cv2.dilate(instances[i].mask[window].view(np.uint8), _TOUCH).view(np.bool_)
        for j in low[a + 1 :]:
            if root(i) != root(j) and np.any(near & instances[j].mask[window]):
                parent[root(j)] = root(i)
    groups: dict[int, list[int]] = {}
    for i in low:
        groups.setdefault(root(i), []).append(i)
    joined = {g[0]: g for g in groups.values() if len(g) > 1}
    if not joined:
        return None
    absorbed = {i for g in joined.values() for i in g[1:]}
    out: list[Instance] = []
    for k, instance in enumerate(instances):
        if k in absorbed:
            continue
        if k in joined:
            score = float(np.mean([instances[i].score for i in joined[k]]))
            instance = instance.with_parts([instances[i] for i in joined[k][1:]], round(score, 3))
        out.append(instance)
    return out
