"""Side faces cut off their block: narrow pieces lower than the object they touch join it.

Seen from the camera's oblique view, a block's side face lies below its top in the image. The
segmenter gives a side to the top above it (:mod:`assistd.perception.instances`), but a depth
or colour cut across the side can leave its lower part as a piece of its own — a sliver a
few millimetres deep, standing lower than the block. Kept as an object, it is one the planner
is shown and that verification looks for after the arm moved its neighbour, and never finds
again (the block it belonged to hides or takes it).

A piece is such a sliver when its footprint is narrower than the smallest object
(``perception.min_object_mm``) *and* its top is lower than the object it touches. Anything
else stays an object: a thin pen on its own, a card held above a block (it is higher).
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from assistd.perception.object_measure import MeasuredObject
from assistd.perception.segmenter import Instance

_TOUCH = np.ones((3, 3), np.uint8)


def absorb_slivers(
    instances: Sequence[Instance],
    measured: Sequence[MeasuredObject | None],
    min_side_m: float,
) -> list[Instance] | None:
    """``instances`` with each sliver joined to the object it touches most, or None when
    there is none. ``measured[i]`` is instance i measured (None: not measurable)."""

    def narrow(m: MeasuredObject | None) -> bool:
        return m is not None and m.size_m[1] < min_side_m

    joined: dict[int, list[int]] = {}
    for i, sliver in enumerate(measured):
        if sliver is None or not narrow(sliver):
            continue
        x0, y0, x1, y1 = instances[i].box
        window = (slice(max(0, y0 - 1), y1 + 1), slice(max(0, x0 - 1), x1 + 1))
        around = cv2.dilate(instances[i].mask[window].astype(np.uint8), _TOUCH).astype(bool)
        best, best_touch = None, 0
        for j, other in enumerate(measured):
            if j == i or other is None or narrow(other):
                continue
            if other.size_m[2] <= sliver.size_m[2]:
                continue  # not lower than its neighbour: not that object's side
            touch = int(np.count_nonzero(around & instances[j].mask[window]))
            if touch > best_touch:
                best, best_touch = j, touch
        if best is not None:
            joined.setdefault(best, []).append(i)
    if not joined:
        return None
    absorbed = {i for parts in joined.values() for i in parts}
    merged: list[Instance] = []
    for j, instance in enumerate(instances):
        if j in absorbed:
            continue
        if j in joined:
            mask = instance.mask.copy()
            for i in joined[j]:
                mask |= instances[i].mask
            instance = Instance.of(mask, instance.score)
        merged.append(instance)
    return merged
