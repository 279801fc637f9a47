"""Side faces cut off their block: a lower piece that stands under a block's top joins it.

Seen from the camera's oblique view, a block's side faces lie below its top in the image. The
segmenter gives the sides to the top above them (:mod:`assistd.perception.instances`), but a
depth or colour cut across them can leave part of them as a piece of its own, standing lower
than the block: a sliver of the front face, or a wedge of two faces at a corner as wide as a
small object (18 x 15 mm in the closed loop). Kept as an object, it is one the planner is
shown and that verification looks for after the arm moved its neighbour, and never finds
again (the block it belonged to hides or takes it).

A piece is such a side face when it touches an object taller than itself and (almost) all of
its measured points stand *under that object's top*: inside its footprint on the table, a
few millimetres of depth noise wider. A side face can stand nowhere else, whatever its size.
Anything else stays an object: a pen lying against a block stands beside its footprint, a
block half under a card held above it stands mostly outside the card's, and an arm or a
forearm (taller than any object) takes nothing.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from assistd.perception.arrays import F64
from assistd.perception.object_measure import MeasuredObject
from assistd.perception.segmenter import Instance
from assistd.perception.table_plane import SceneGeometry, intersect_plane

_TOUCH = np.ones((3, 3), np.uint8)
_UNDER = 0.85
"""Share of a piece's measured points under the top: rims carry a few mixed depth pixels."""
_NOISE_M = 0.004
"""How much wider than the footprint a side face's points may stand (D435i depth noise at
0.6 m, seen sideways by the oblique camera, and the top's rim a pixel short)."""


def _footprint(geo: SceneGeometry, obj: MeasuredObject) -> F64:
    """The object's top outline in plane coordinates (4×2 metres)."""
    c = obj.top_corners_px
    corners = intersect_plane(geo.intrinsics, geo.plane, c[:, 0], c[:, 1], obj.top_height_m)
    return geo.plane.to_plane(corners)


def _share_under(geo: SceneGeometry, piece: Instance, footprint: F64) -> float:
    """Share of the piece's measured pixels whose points lie inside ``footprint``, widened by
    the depth noise (0 when none of them has depth)."""
    x0, y0, x1, y1 = piece.box
    window = (slice(y0, y1 + 1), slice(x0, x1 + 1))
    vs, us = np.nonzero(piece.mask[window] & geo.valid[window])
    if us.size == 0:
        return 0.0
    heights = geo.height_m[window][vs, us].astype(np.float64)
    points = geo.plane.to_plane(
        intersect_plane(geo.intrinsics, geo.plane, us + x0, vs + y0, heights)
    )
    centre = footprint.mean(axis=0)
    inside = np.ones(len(points), np.bool_)
    for a, b in zip(footprint, np.roll(footprint, -1, axis=0), strict=True):
        normal = np.array([a[1] - b[1], b[0] - a[0]])
        normal /= np.linalg.norm(normal) or 1.0
        if np.dot(centre - a, normal) < 0:
            normal = -normal  # inward, whichever way the corners turn
        inside &= (points - a) @ normal >= -_NOISE_M
    return float(np.count_nonzero(inside)) / len(points)


def absorb_slivers(
    instances: Sequence[Instance],
    measured: Sequence[MeasuredObject | None],
    geo: SceneGeometry,
    max_height_m: float,
) -> list[Instance] | None:
    """``instances`` with each side face joined to its block, or None when there is none.
    ``measured[i]`` is instance i measured (None: not measurable); objects taller than
    ``max_height_m`` (the arm, a forearm) take no pieces."""
    footprints: dict[int, F64] = {}
    parent: dict[int, int] = {}
    for i, piece in enumerate(measured):
        if piece is None:
            continue
        x0, y0, x1, y1 = instances[i].box
        window = (slice(max(0, y0 - 1), y1 + 2), slice(max(0, x0 - 1), x1 + 2))
        around = cv2.dilate(instances[i].mask[window].view(np.uint8), _TOUCH).view(np.bool_)
        best, best_share = None, _UNDER
        for j, block in enumerate(measured):
            if j == i or block is None or not piece.size_m[2] < block.size_m[2] <= max_height_m:
                continue
            if not np.any(around & instances[j].mask[window]):
                continue
            if j not in footprints:
                footprints[j] = _footprint(geo, block)
            share = _share_under(geo, instances[i], footprints[j])
            if share >= best_share:
                best, best_share = j, share
        if best is not None:
            parent[i] = best
    if not parent:
        return None

    def root(i: int) -> int:  # a side face of a side face: heights rise, so this ends
        while i in parent:
            i = parent[i]
        return i

    parts: dict[int, list[int]] = {}
    for i in parent:
        parts.setdefault(root(i), []).append(i)
    merged: list[Instance] = []
    for j, instance in enumerate(instances):
        if j in parent:
            continue
        if j in parts:
            instance = instance.with_parts([instances[i] for i in parts[j]])
        merged.append(instance)
    return merged
