"""From cut-apart top faces to one labelled region per object.

1. **Rows of touching blocks.** Two blocks pushed together share a top as long as it is
   wide, crossed by a rim line too faint to cut everywhere (≈10 % darker at a 30° yaw).
   Along the long axis, the darkness of each cross-section peaks where the line is; a
   single block's top has no such peak away from its ends (:func:`split_rows`).
2. **Markers.** The distance transform of a convex top peaks once; where a piece still
   holds two objects joined by a narrow bridge, the bridge is shallower than the objects,
   so keeping what lies deeper than a fraction of the piece's peak separates them. A part
   of the foreground left without any marker (an object with no flat top: a ball) gets one
   from its own distance transform.
3. **Growth.** Each flat top takes its marker's label (a top is bounded by its valleys);
   the rest of the foreground (sides, cut lines) goes to the nearest labelled pixel, so a
   side face joins the top right above it. (A colour watershed would let the first top to
   reach a row of coplanar sides flood all of them.)
"""

from __future__ import annotations

from typing import cast

import cv2
import numpy as np

from assistd.perception.arrays import F32, I32, U8, U16, BoolArray
from assistd.perception.top_faces import flat_tops

MARKER_FRACTION = 0.62
"""Marker = deeper than 62 % of the piece's distance-transform peak. One convex top keeps a
single core; a bridge between two tops is at most about half as deep as they are."""
_MIN_MARKER_RADIUS = 2.0
"""Slivers (a strip cut off by a valley) seed nothing."""
_MIN_SPLIT_AREA = 150
_ELONGATION = 1.5
"""A top at least this many times longer than wide may be blocks side by side."""
_DIP = 0.08
"""Darkness of a cross-section (its 30th percentile, so that a glyph across the middle does
not count) that makes it the line between two blocks."""
_DIP_PERCENTILE = 0.3
_GROWTH_STEPS = 24
"""A marker is at most ~12 px from the edge of its top at 0.5 m."""
_SIDE_STEPS = 6
"""Geodesic steps into the sides before the nearest-label rule takes the rest: enough to
cross the occluding edge at a top's border the right way."""
_SQUARE3 = np.ones((3, 3), np.uint8)


def split_instances(
    color: U8,
    mask: BoolArray,
    cuts: BoolArray | None = None,
    steep: BoolArray | None = None,
    unmeasured: BoolArray | None = None,
) -> I32:
    """Label image (0 = background) of the objects in ``mask`` (see the module docstring).

    ``cuts`` are occluding edges from depth, ``steep`` the side faces depth sees, and
    ``unmeasured`` the pixels without depth, where colour stands in for both.
    """
    tops = flat_tops(color, mask, cuts, steep, unmeasured)
    filled = tops.filled
    split_rows(filled, tops.darkness, mask & ~tops.ink)
    markers = _markers(filled, mask)
    if markers.max() == 0:
        return np.zeros(mask.shape, np.int32)
    return _grow(markers, filled, mask).astype(np.int32)


def split_rows(filled: U8, darkness: F32, profile_mask: BoolArray) -> None:
    """Cut elongated pieces of ``filled`` (in place) at a dark line across them.

    Cross-sections are measured over ``profile_mask`` (the foreground less ink), so the
    pixels a valley cut already removed still count. A piece that was cut is looked at
    again (up to three times): three blocks in a row are cut twice.
    """
    count, pieces, stats, _ = cv2.connectedComponentsWithStats(filled, connectivity=4)
    todo = [(pieces, stats[i], i, 0) for i in range(1, count)]
    while todo:
        labels, stat, index, depth = todo.pop()
        x, y, w, h, area = (int(v) for v in stat)
        if area < _MIN_SPLIT_AREA or depth >= 3:
            continue
        window = (slice(y, y + h), slice(x, x + w))
        piece = labels[window] == index
        line = _crossing_line(piece, darkness[window], profile_mask[window])
        if line is None:
            continue
        filled[window][line] = 0
        rest = (piece & ~line).view(np.uint8)
        parts, part_labels, part_stats, _ = cv2.connectedComponentsWithStats(rest, connectivity=4)
        local = np.zeros(labels.shape, np.int32)
        local[window] = part_labels
        for j in range(1, parts):
            stat_j = part_stats[j].copy()
            stat_j[0] += x
            stat_j[1] += y
            todo.append((local, stat_j, j, depth + 1))


def _crossing_line(piece: BoolArray, darkness: F32, profile_mask: BoolArray) -> BoolArray | None:
    """The piece's pixels on the darkest line across its long axis, or None."""
    ys, xs = np.nonzero(piece)
    (cx, cy), (rw, rh), angle = cv2.minAreaRect(np.column_stack((xs, ys)).astype(np.float32))
    length, width = max(rw, rh), min(rw, rh)
    if length < _ELONGATION * max(width, 1.0):
        return None
    theta = np.radians(angle if rw >= rh else angle + 90.0)
    ux, uy = float(np.cos(theta)), float(np.sin(theta))
    my, mx = np.nonzero(profile_mask)
    t = (mx - cx) * ux + (my - cy) * uy
    s = (my - cy) * ux - (mx - cx) * uy
    inside = (np.abs(t) < length / 2) & (np.abs(s) < 0.35 * width)
    if not inside.any():
        return None
    bins = np.floor(t[inside] + length / 2).astype(np.int64)
    values = darkness[my[inside], mx[inside]]
    order = np.lexsort((values, bins))
    bins, values = bins[order], values[order]
    counts = np.bincount(bins)
    starts = np.concatenate(([0], np.cumsum(counts)[:-1]))
    profile = np.zeros(counts.size, np.float32)
    enough = counts >= 3
    profile[enough] = values[(starts + (counts * _DIP_PERCENTILE).astype(np.int64))[enough]]
    lo, hi = int(0.3 * length), min(int(np.ceil(0.7 * length)), counts.size)
    if hi <= lo:
        return None
    best = lo + int(np.argmax(profile[lo:hi]))
    if profile[best] < _DIP:
        return None
    t_cut = best + 0.5 - length / 2
    along = (xs - cx) * ux + (ys - cy) * uy
    near = np.abs(along - t_cut) <= 1.5
    line = np.zeros(piece.shape, np.bool_)
    line[ys[near], xs[near]] = True
    return line


def _markers(filled: U8, mask: BoolArray) -> U16:
    """One marker per object (see the module docstring), labelled 1…n."""
    count, pieces = cv2.connectedComponents(filled, connectivity=4)
    dist = cast(F32, cv2.distanceTransform(filled, cv2.DIST_L2, 3))
    deep = _deep(cast(I32, pieces), count, dist)
    # Foreground parts with no marker get one from their own shape.
    parts, found = cv2.connectedComponents(mask.view(np.uint8), connectivity=8)
    part_labels = np.asarray(found, np.int32)
    if parts > 1:
        marked = np.bincount(part_labels[deep], minlength=parts) > 0
        marked[0] = True
        orphan = ~marked[part_labels]
        if orphan.any():
            lonely = (mask & orphan).view(np.uint8)
            own_dist = cast(F32, cv2.distanceTransform(lonely, cv2.DIST_L2, 3))
            deep |= _deep(part_labels * orphan, parts, own_dist)
    _, markers = cv2.connectedComponents(deep.view(np.uint8), connectivity=8, ltype=cv2.CV_16U)
    return cast(U16, markers)


def _deep(pieces: I32, count: int, dist: F32) -> BoolArray:
    """Pixels deeper than MARKER_FRACTION of their own piece's peak depth."""
    if count <= 1:
        return np.zeros(pieces.shape, np.bool_)
    peaks = np.zeros(count, np.float32)
    np.maximum.at(peaks, pieces.ravel(), dist.ravel())
    deep = dist > np.float32(MARKER_FRACTION) * peaks[pieces]
    deep &= (pieces > 0) & (dist >= _MIN_MARKER_RADIUS)
    return cast(BoolArray, deep)


def _grow(markers: U16, filled: U8, mask: BoolArray) -> U16:
    """Every foreground pixel labelled after the marker it belongs to.

    Markers grow one pixel per step, first over the flat tops (a top is bounded by its
    valleys), then over the rest of the foreground (sides, cut lines), so a side is reached
    first by the top it is attached to, not by a nearer top across an occluding edge;
    whatever that leaves (far corners of the mask) goes to the nearest labelled pixel.
    """
    labels = _dilate_into(markers, filled.view(np.bool_), _GROWTH_STEPS)
    return _nearest(_dilate_into(labels, mask, _SIDE_STEPS), mask)


def _dilate_into(labels: U16, allowed: BoolArray, steps: int) -> U16:
    """Grow labelled regions into unlabelled ``allowed`` pixels, one pixel per step."""
    grown: U16 = labels.copy()
    for _ in range(steps):
        reach = cast(U16, cv2.dilate(grown, _SQUARE3))
        take = (grown == 0) & allowed & (reach > 0)
        if not take.any():
            break
        grown[take] = reach[take]
    return grown


def _nearest(labels: U16, allowed: BoolArray) -> U16:
    """Unlabelled ``allowed`` pixels take the label of the nearest labelled pixel."""
    seeds = labels > 0
    if not seeds.any():
        return labels
    src = (~seeds).view(np.uint8)
    _, nearest_found = cv2.distanceTransformWithLabels(
        src, cv2.DIST_L2, 3, labelType=cv2.DIST_LABEL_PIXEL
    )
    nearest = np.asarray(nearest_found, np.int32)
    # Each labelled pixel has its own index in ``nearest``; map indices back to labels.
    lut = np.zeros(int(nearest.max()) + 1, np.uint16)
    lut[nearest[seeds]] = labels[seeds]
    grown: U16 = np.where(allowed & ~seeds, lut[nearest], labels).astype(np.uint16)
    grown[~allowed & ~seeds] = 0
    return grown
