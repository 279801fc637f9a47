"""Things on the table that are not blocks: lower than any (a pen) or taller (a mug).

The segmenter looks for flat tops, one object each. A pen's rounded top has none, only
strips flat enough under the frame's depth noise, so a pen comes out as a string of pieces
(4 to 14 in the simulator, a different number each frame); a mug's rim is taller than the
gripper takes (``max_object_height_mm``), but its side, cut off the rim, is a handful of
pieces of block height. Each piece would be an object for the planner, with its own mark,
and one that verification looks for after the arm moved a block and does not find again in
the next frame's pieces. So:

* pieces lower than ``low_object_height_mm`` that stand on one connected patch of the table
  are one object (:func:`join_low_pieces`): it stays an obstacle for grounding, and it has
  no symbol to read;
* what stands connected to something too tall is not an object (:func:`tall_parts`), like
  the tall thing itself.

"Connected" is through pixels standing ``min_height_mm`` above the table plane.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
import numpy.typing as npt

from assistd.perception.object_measure import MeasuredObject
from assistd.perception.segmenter import Instance
from assistd.perception.table_plane import SceneGeometry

BoolArray = npt.NDArray[np.bool_]
I32 = npt.NDArray[np.int32]

TALL_MIN_PX = 40
"""Tall pixels a patch needs, after an opening that removes the thin lines and specks depth
noise makes (a 3×3 erosion): a mug's rim at 0.6 m is ~5 px wide and keeps ~3."""
_ERODE = np.ones((3, 3), np.uint8)


def standing_patches(geo: SceneGeometry, min_height_m: float) -> I32:
    """Labels (0: table) of the connected patches standing ``min_height_m`` above the plane."""
    standing = (geo.height_m > np.float32(min_height_m)).view(np.uint8)
    _, labels = cv2.connectedComponents(standing, connectivity=8, ltype=cv2.CV_32S)
    return np.asarray(labels, np.int32)


def tall_parts(geo: SceneGeometry, patches: I32, max_height_m: float) -> BoolArray | None:
    """The patches holding something taller than ``max_height_m`` (None when none does)."""
    tall = geo.height_m > np.float32(max_height_m)
    if np.count_nonzero(tall) < TALL_MIN_PX:
        return None
    tall = cv2.erode(tall.view(np.uint8), _ERODE).view(np.bool_)
    if np.count_nonzero(tall) < TALL_MIN_PX:
        return None
    hit = np.bincount(patches[tall], minlength=int(patches.max()) + 1) >= TALL_MIN_PX
    hit[0] = False
    if not hit.any():
        return None
    parts: BoolArray = hit[patches]
    return parts


def join_low_pieces(
    instances: Sequence[Instance],
    measured: Sequence[MeasuredObject | None],
    low_m: float,
    patches: I32,
) -> list[Instance] | None:
    """``instances`` with the pieces lower than ``low_m`` that stand on one patch joined
    (each group takes the place of its first piece), or None when nothing was joined."""
    groups: dict[int, list[int]] = {}
    for i, piece in enumerate(measured):
        if piece is None or not piece.size_m[2] < low_m:
            continue
        labels = patches[instances[i].mask]
        labels = labels[labels > 0]
        if labels.size:
            groups.setdefault(int(np.bincount(labels).argmax()), []).append(i)
    joined = {g[0]: g for g in groups.values() if len(g) > 1}
    if not joined:
        return None
    absorbed = {i for g in joined.values() for i in g[1:]}
    out: list[Instance] = []
    for k, instance in enumerate(instances):
        if k in absorbed:
            continue
        if k in joined:
            mask = instance.mask.copy()
            for i in joined[k][1:]:
                mask |= instances[i].mask
            score = float(np.mean([instances[i].score for i in joined[k]]))
            instance = Instance.of(mask, round(score, 3))
        out.append(instance)
    return out
