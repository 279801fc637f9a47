"""T⁺: measured objects → the ID-indexed object map, with IDs that read naturally.

IDs. Small positive integers in reading order: top to bottom in rows (objects whose centres
lie within half a top's height of the row's first), left to right within a row — so "1 2 3"
on the marked image runs the way a person reads the table. With a previous map, an object
that stayed put keeps its ID: previous and current objects are paired greedily, nearest
first, when their top centres are within ``id_match_mm`` and their symbols do not disagree;
the objects left over take the smallest free IDs, again in reading order. A plan and the
logs of consecutive events then refer to a block by the same number.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from assistd.perception.marks import MarkTarget, place_labels
from assistd.perception.object_measure import MeasuredObject
from assistd.perception.symbols import Reading
from assistd.types import ObjectInstance, ObjectMap


def reading_order(centres: Sequence[tuple[float, float]], row_px: float) -> list[int]:
    """Indices of ``centres`` (u, v) in reading order; a row spans ``row_px`` vertically."""
    by_v = sorted(range(len(centres)), key=lambda i: centres[i][1])
    rows: list[list[int]] = []
    for i in by_v:
        if rows and centres[i][1] - centres[rows[-1][0]][1] <= row_px:
            rows[-1].append(i)
        else:
            rows.append([i])
    return [i for row in rows for i in sorted(row, key=lambda j: centres[j][0])]


def match_previous(
    centroids: Sequence[tuple[float, float, float]],
    symbols: Sequence[str | None],
    previous: ObjectMap,
    match_m: float,
) -> dict[int, int]:
    """Current index → previous ID for the objects that stayed put (greedy, nearest first)."""
    pairs: list[tuple[float, int, int]] = []
    for index, (centroid, symbol) in enumerate(zip(centroids, symbols, strict=True)):
        for object_id, old in previous.objects.items():
            d = math.dist(centroid, old.centroid_cam)
            if d > match_m:
                continue
            if symbol is not None and old.symbol is not None and symbol != old.symbol:
                continue  # a different block put in the same place
            pairs.append((d, index, object_id))
    matched: dict[int, int] = {}
    taken: set[int] = set()
    for _, index, object_id in sorted(pairs):
        if index not in matched and object_id not in taken:
            matched[index] = object_id
            taken.add(object_id)
    return matched


def assign_ids(
    objects: Sequence[MeasuredObject],
    symbols: Sequence[str | None],
    previous: ObjectMap | None,
    match_m: float,
) -> list[int]:
    """One ID per object (see the module docstring)."""
    order = reading_order([o.centre_px for o in objects], _row_px(objects))
    matched = (
        match_previous([o.centroid_cam for o in objects], symbols, previous, match_m)
        if previous is not None and len(previous)
        else {}
    )
    ids: dict[int, int] = dict(matched)
    used = set(matched.values())
    free = (n for n in range(1, len(objects) + len(used) + 2) if n not in used)
    for index in order:
        if index not in ids:
            ids[index] = next(free)
    return [ids[i] for i in range(len(objects))]


def _row_px(objects: Sequence[MeasuredObject]) -> float:
    """Half the median image height of the tops: objects closer than that share a row."""
    if not objects:
        return 0.0
    heights = [float(np.ptp(o.top_corners_px[:, 1])) for o in objects]
    return 0.5 * float(np.median(heights))


def build_object_map(
    objects: Sequence[MeasuredObject],
    ids: Sequence[int],
    readings: Sequence[Reading],
    image_size: tuple[int, int],
) -> ObjectMap:
    """Assemble T⁺: anchors are placed here, once, for the marks and the planner alike."""
    anchors = place_labels(
        [MarkTarget(i, o.top_corners_px) for i, o in zip(ids, objects, strict=True)], image_size
    )
    entries: dict[int, ObjectInstance] = {}
    for object_id, obj, reading in zip(ids, objects, readings, strict=True):
        entries[object_id] = ObjectInstance(
            id=object_id,
            box=obj.box,
            mask=obj.mask,
            score=obj.score,
            anchor=anchors[object_id],
            centroid_cam=obj.centroid_cam,
            size_m=obj.size_m,
            grasp=obj.grasp,
            symbol=reading.symbol,
            symbol_confidence=reading.confidence,
            symbol_could_be=reading.could_be if reading.symbol is None else None,
        )
    return ObjectMap(dict(sorted(entries.items())))
