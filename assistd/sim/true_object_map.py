"""A ground-truth parser for the simulator: the object map the world *is*, not one segmented.

The closed loop's tests and benchmarks need an object map after every robot phase. The real
parser (:mod:`assistd.perception`) segments a rendered frame; this one reads the blocks' true
poses and projects them through the same calibration and intrinsics the camera uses, so
grounding, execution and verification can be measured without perception errors (or with
``noise_mm`` of Gaussian error on every position, to see how they cope with some).

The map follows the contract of :class:`~assistd.types.ObjectMap`: IDs are consecutive in the
image's reading order (rows of about one block height, top to bottom, then left to right) and
are *not* the world's block IDs, so code under test cannot match objects across observations
by ID; ``ObservedMap.block_of`` gives the truth for the test. Each entry's centroid is its top
face's centre in the camera frame, its grasp the same point with the image angle of the
block's own x axis (the jaws' closing axis convention of :mod:`assistd.execution.table_frame`),
its opening the block's width. Blocks that are not resting on the table (held by the gripper
or a hand) are left out, as a parser that only keeps objects standing on the table would.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

from assistd.geometry.calibration import Calibration
from assistd.sim.world import Block, World
from assistd.types import Grasp, Intrinsics, ObjectInstance, ObjectMap

_ROW_PX = 40.0
"""Rows of the reading order: a block is about 40–50 px tall in the nominal view."""


@dataclass(frozen=True)
class ObservedMap:
    """An object map with the ground truth behind it."""

    map: ObjectMap
    block_of: dict[int, int]
    """Map ID → world block ID."""

    def id_of(self, block_id: int) -> int:
        """The map ID of a world block (KeyError when it was not observed)."""
        for map_id, bid in self.block_of.items():
            if bid == block_id:
                return map_id
        raise KeyError(f"block {block_id} is not in the observed map")


def observe_world(
    world: World,
    calibration: Calibration,
    intrinsics: Intrinsics | None = None,
    *,
    noise_mm: float = 0.0,
    rng: np.random.Generator | None = None,
) -> ObservedMap:
    """The object map of ``world`` as the calibrated camera sees it."""
    k = calibration.resolve_intrinsics(intrinsics)
    rng = rng or np.random.default_rng(0)
    entries: list[tuple[tuple[float, float], Block, tuple[float, float, float]]] = []
    for block in world:
        if abs(block.z - world.table_z) > 1e-4:
            continue  # lifted: in the gripper or the hand
        offset = rng.normal(0.0, noise_mm / 1000.0, 2) if noise_mm > 0 else np.zeros(2)
        top = (block.x + float(offset[0]), block.y + float(offset[1]), block.top_z)
        cam = calibration.base_to_camera(np.array(top))
        if cam[2] <= 0:
            continue
        u, v = k.project(float(cam[0]), float(cam[1]), float(cam[2]))
        if not (0 <= u < k.width and 0 <= v < k.height):
            continue
        entries.append(((u, v), block, (float(cam[0]), float(cam[1]), float(cam[2]))))
    entries.sort(key=lambda e: (round(e[0][1] / _ROW_PX), e[0][0]))
    objects: dict[int, ObjectInstance] = {}
    block_of: dict[int, int] = {}
    for map_id, (anchor, block, top_cam) in enumerate(entries):
        objects[map_id] = _instance(map_id, block, top_cam, anchor, calibration, k)
        block_of[map_id] = block.id
    return ObservedMap(ObjectMap(objects), block_of)


def _instance(
    map_id: int,
    block: Block,
    cam: tuple[float, float, float],
    anchor: tuple[float, float],
    calibration: Calibration,
    k: Intrinsics,
) -> ObjectInstance:
    corners, _ = calibration.base_to_pixel(block.corners(), k)
    hull = cv2.convexHull(corners.astype(np.float32)).reshape(-1, 2)
    mask = np.zeros((k.height, k.width), np.uint8)
    cv2.fillConvexPoly(mask, np.rint(hull).astype(np.int32), 1)
    ys, xs = np.nonzero(mask)
    box = (
        (int(xs.min()), int(ys.min()), int(xs.max()) + 1, int(ys.max()) + 1)
        if len(xs)
        else (0, 0, 0, 0)
    )
    # The image angle of the block's own x axis at its top centre.
    along = np.array([math.cos(block.yaw), math.sin(block.yaw), 0.0]) * 0.01
    top = np.array(block.top_centre())
    (u0, v0), (u1, v1) = calibration.base_to_pixel(np.stack([top, top + along]), k)[0]
    yaw = math.atan2(float(v1 - v0), float(u1 - u0))
    return ObjectInstance(
        id=map_id,
        box=box,
        mask=mask.astype(np.bool_),
        score=1.0,
        anchor=(float(anchor[0]), float(anchor[1])),
        centroid_cam=cam,
        size_m=(block.size, block.size, block.height),
        grasp=Grasp(point_cam=cam, yaw=yaw, opening_m=block.size),
        symbol=block.symbol,
        symbol_confidence=1.0,
    )
