"""Are the objects a plan names still where I⁺ saw them? The pre-motion re-check.

A plan is made on I⁺'s object map; by the time it comes back (seconds with a real model) a
person may have moved a block. Re-parsing the newest frame would answer that in 20 ms on an
idle core and 150 ms beside a busy capture thread; it need not be parsed at all. An object that
stayed put still covers its own footprint at its own height, so it is enough to compare the
depth of I⁺ and of the newest frame over each named object's mask: where a block left, the
table shows through (its height, 25-30 mm, lower); where it was covered, something higher
stands on it; where a hand hides it, depth is missing or nearer. A move of a fifth of a block's
width changes about that share of its footprint.

The mask is eroded first: a footprint's rim is where depth is least stable between frames.
"""

from __future__ import annotations

from collections.abc import Iterable

import cv2
import numpy as np

from assistd.types import Frame, ObjectMap

CHANGED_MM = 8.0
"""A footprint pixel whose depth moved more than this has changed (D435i noise at 0.5 m is
1-2 mm; a block is 25-30 mm tall)."""
MOVED_FRACTION = 0.2
"""An object whose footprint changed on more than this share of its pixels has moved."""
SEEN_FRACTION = 0.5
"""An object with depth now on less than this share of where I⁺ had it is out of sight."""
_ERODE = np.ones((5, 5), np.uint8)


def moved_since(
    before: Frame,
    after: Frame,
    objects: ObjectMap,
    ids: Iterable[int],
    *,
    changed_mm: float = CHANGED_MM,
    moved_fraction: float = MOVED_FRACTION,
) -> str:
    """Why ``after`` no longer shows the objects ``ids`` of ``objects`` (parsed on ``before``)
    where they were, or "" when every one is still in place."""
    if before.depth.shape != after.depth.shape:
        return "the camera's resolution changed since I+"
    for object_id in sorted(ids):
        if object_id not in objects:
            return f"object {object_id} is not in the map the plan was made on"
        obj = objects[object_id]
        x0, y0, x1, y1 = obj.box
        footprint = obj.mask[y0:y1, x0:x1].view(np.uint8)
        eroded = cv2.erode(footprint, _ERODE)
        inner = (eroded if eroded.sum() >= 0.25 * footprint.sum() else footprint).astype(bool)
        total = int(inner.sum())
        if total == 0:
            continue
        a = before.depth[y0:y1, x0:x1][inner].astype(np.float32) * before.depth_scale
        b = after.depth[y0:y1, x0:x1][inner].astype(np.float32) * after.depth_scale
        measured = a > 0  # where I+ itself had depth
        if not measured.any():
            continue
        valid = measured & (b > 0)
        if valid.sum() < SEEN_FRACTION * measured.sum():
            return f"object {object_id} is out of the camera's sight (covered or gone)"
        changed = float((np.abs(a[valid] - b[valid]) > changed_mm / 1000.0).mean())
        if changed > moved_fraction:
            return (
                f"object {object_id} has moved since I+ ({100 * changed:.0f} % of its "
                "footprint changed height)"
            )
    return ""
