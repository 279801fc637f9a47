"""One segmented instance → its top surface, footprint and grasp, in metres.

The top surface is where the instance is flat at its highest: its measured pixels within a
few millimetres of the instance's top height, less the steep band of its sides, with the
glyph and any depth holes filled back in. Every pixel of that region is then placed on the
plane ``top height`` above the table by intersecting its ray with it — no depth needed, so
a region whose depth dropped out is placed as well as one fully measured — and weighted by
z² so that each square millimetre of the top counts once however near the camera it is.

* **centroid** (the grasp point): the weighted mean of those points; for a box, the centre
  of its top face.
* **footprint**: ``cv2.minAreaRect`` of the same points in plane coordinates: the
  rectangle's sides give the size and the gripper's yaw (it closes across the short side).

Where an instance has too little depth for its own height (a block inside a dropout), the
median top height of the measured instances of the same frame stands in, and its top is the
part of it lit like a top (:func:`~assistd.perception.top_faces.shaded`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import cast

import cv2
import numpy as np

from assistd.perception.arrays import F64, U8, BoolArray
from assistd.perception.segmenter import Instance
from assistd.perception.surfaces import steep_surfaces
from assistd.perception.table_plane import SceneGeometry, TablePlane, intersect_plane
from assistd.perception.top_faces import shaded
from assistd.types import Frame, Grasp, Intrinsics, Mask

_TOP_BAND_M = 0.005
"""Measured pixels within 5 mm of the top height belong to the top (noise σ ≤ 2.7 mm)."""
_MIN_MEASURED = 0.2
"""An instance needs depth on a fifth of its mask to measure its own top height."""
_PAD = 2
_CLOSE3 = np.ones((3, 3), np.uint8)


@dataclass(frozen=True, slots=True, eq=False)
class MeasuredObject:
    """An instance with its top surface and grasp; becomes an ObjectInstance once it has an
    ID, an anchor and (maybe) a symbol."""

    mask: Mask
    score: float
    box: tuple[int, int, int, int]
    top: Mask
    """Full-frame mask of the visible top surface."""
    top_height_m: float
    height_measured: bool
    """False: the top height was borrowed from the frame's other objects."""
    centroid_cam: tuple[float, float, float]
    centre_px: tuple[float, float]
    """The centroid projected into the image."""
    top_corners_px: F64
    """4×2: the footprint rectangle at top height, projected; in order around it, starting
    with the corner whose two sides run closest to image-right and image-down."""
    size_m: tuple[float, float, float]
    grasp: Grasp
    top_fill: float
    """Share of the projected footprint rectangle the visible top covers (≤ 1; lower when
    something hides part of the top)."""


@dataclass(frozen=True, slots=True, eq=False)
class SurfaceMaps:
    """Per-pixel cues shared by all objects of a frame, computed once over their union."""

    steep: BoolArray
    """H×W: side faces by the slope of the height map."""
    dim: BoolArray
    """H×W: pixels lit much less than the brightest surface near them (sides, ink)."""

    @classmethod
    def compute(cls, frame: Frame, geo: SceneGeometry, instances: list[Instance]) -> SurfaceMaps:
        shape = frame.depth.shape
        steep = np.zeros(shape, np.bool_)
        dim = np.zeros(shape, np.bool_)
        if instances:
            boxes = np.array([i.box for i in instances])
            x0, y0 = max(int(boxes[:, 0].min()) - 16, 0), max(int(boxes[:, 1].min()) - 16, 0)
            x1 = min(int(boxes[:, 2].max()) + 16, shape[1])
            y1 = min(int(boxes[:, 3].max()) + 16, shape[0])
            window = (slice(y0, y1), slice(x0, x1))
            steep[window] = steep_surfaces(geo.height_m[window])
            dim[window] = shaded(cast(U8, cv2.cvtColor(frame.color[window], cv2.COLOR_BGR2GRAY)))
        return cls(steep, dim)


def measure_height(geo: SceneGeometry, instance: Instance) -> float | None:
    """The instance's top height above the table, or None without enough depth."""
    x0, y0, x1, y1 = instance.box
    window = (slice(y0, y1), slice(x0, x1))
    m = instance.mask[window]
    values = geo.height_m[window][m & geo.valid[window]]
    if values.size < max(20, _MIN_MEASURED * np.count_nonzero(m)):
        return None
    rough = float(np.percentile(values, 90))
    near = values[np.abs(values - rough) < 2 * _TOP_BAND_M]
    return float(np.median(near)) if near.size else rough


def _top_fill(corners_px: F64, face: BoolArray, rect_area: float) -> float:
    """Share of the footprint rectangle (pixels, in ``face``'s window) that ``face`` covers."""
    inside = np.zeros(face.shape, np.uint8)
    cv2.fillConvexPoly(inside, np.rint(corners_px * 16).astype(np.int32), 1, cv2.LINE_8, 4)
    return min(1.0, float(np.count_nonzero(face & inside.view(np.bool_))) / rect_area)


def measure_object(
    geo: SceneGeometry,
    surfaces: SurfaceMaps,
    instance: Instance,
    top_height_m: float | None,
    fallback_height_m: float,
    clearance_m: float,
    low_m: float = 0.0,
) -> MeasuredObject | None:
    """Top, centroid, footprint and grasp of one instance (None if it has no top at all).

    An object whose top stands lower than ``low_m`` (a pen: its rounded top has no flat
    region to speak of) is measured over its whole mask."""
    shape = instance.mask.shape
    x0, y0, x1, y1 = instance.box
    x0, y0 = max(x0 - _PAD, 0), max(y0 - _PAD, 0)
    x1, y1 = min(x1 + _PAD, shape[1]), min(y1 + _PAD, shape[0])
    window = (slice(y0, y1), slice(x0, x1))
    mask = instance.mask[window]
    measured = top_height_m is not None
    h_top = top_height_m if top_height_m is not None else fallback_height_m
    # Lit like a top: the first rows of a side face are within the height band of the top
    # and not yet steep, but are much darker than it.
    candidate = mask & ~surfaces.dim[window]
    if measured:
        with np.errstate(invalid="ignore"):
            level = np.abs(geo.height_m[window] - np.float32(h_top)) < np.float32(_TOP_BAND_M)
        # Measured pixels must be at the top's height; unmeasured ones go by their light.
        candidate &= (level & ~surfaces.steep[window]) | ~geo.valid[window]
    top = _main_region(candidate)
    # What the top's fill counts: the print on it too (dark, so not in ``top``, but at the
    # top's height); only what is hidden or is not at that height is missing.
    face = mask & ((level & ~surfaces.steep[window]) | ~geo.valid[window]) if measured else top
    if np.count_nonzero(top) < 10 or (measured and h_top < low_m):
        top = face = mask
    ys, xs = np.nonzero(top)
    if ys.size < 3:
        return None
    points = intersect_plane(geo.intrinsics, geo.plane, xs + x0, ys + y0, h_top)
    ok = np.isfinite(points[:, 2])
    points = points[ok]
    if len(points) < 3:
        return None
    weights = points[:, 2] ** 2
    centroid = (points * weights[:, None]).sum(axis=0) / weights.sum()

    plane = geo.plane
    flat_mm = (plane.to_plane(points) * 1000.0).astype(np.float32)
    (cx, cy), (w, h), angle = cv2.minAreaRect(flat_mm)
    corners = plane.from_plane(cv2.boxPoints(((cx, cy), (w, h), angle)) / 1000.0, h_top)
    corners_px = geo.intrinsics.project_points(corners)
    corners_px = _canonical_order(corners_px)
    rect_area = abs(float(cv2.contourArea(corners_px.astype(np.float32))))
    fill = _top_fill(corners_px - (x0, y0), face, rect_area) if rect_area > 0 else 0.0

    long_m, short_m = max(w, h) / 1000.0, min(w, h) / 1000.0
    # The gripper closes across the short side: along the side of length min(w, h).
    theta = math.radians(angle if w <= h else angle + 90.0)
    axis_plane = np.array([math.cos(theta), math.sin(theta)])
    grasp = Grasp(
        point_cam=_tuple3(centroid),
        yaw=_image_yaw(geo.intrinsics, plane, centroid, axis_plane),
        opening_m=short_m + clearance_m,
    )
    full_top = np.zeros(shape, np.bool_)
    full_top[window] = top
    u, v = geo.intrinsics.project(*_tuple3(centroid))
    return MeasuredObject(
        mask=instance.mask,
        score=instance.score,
        box=instance.box,
        top=full_top,
        top_height_m=h_top,
        height_measured=measured,
        centroid_cam=_tuple3(centroid),
        centre_px=(u, v),
        top_corners_px=corners_px,
        size_m=(long_m, short_m, h_top),
        grasp=grasp,
        top_fill=fill,
    )


def _main_region(candidate: BoolArray) -> BoolArray:
    """The largest connected part of ``candidate``, closed and with its holes filled."""
    closed = cv2.morphologyEx(candidate.view(np.uint8), cv2.MORPH_CLOSE, _CLOSE3)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(closed, connectivity=8)
    if count <= 1:
        return np.zeros(candidate.shape, np.bool_)
    biggest = 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))
    part = (labels == biggest).view(np.uint8)
    contours, _ = cv2.findContours(part, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    filled = np.zeros_like(part)
    cv2.drawContours(filled, contours, -1, 1, thickness=cv2.FILLED)
    return cast(BoolArray, filled.view(np.bool_))


def _canonical_order(corners: F64) -> F64:
    """Corners clockwise in the image (y down), starting so that the first side runs closest
    to image-right: then a rectified top reads upright when the block is upright."""
    centre = corners.mean(axis=0)
    angles = np.arctan2(corners[:, 1] - centre[1], corners[:, 0] - centre[0])
    ordered = corners[np.argsort(angles)]  # clockwise on screen (y down)
    sides = np.roll(ordered, -1, axis=0) - ordered
    rightness = sides[:, 0] / np.maximum(np.linalg.norm(sides, axis=1), 1e-9)
    start = int(np.argmax(rightness))
    result: F64 = np.roll(ordered, -start, axis=0)
    return result


def _image_yaw(k: Intrinsics, plane: TablePlane, centre: F64, axis_plane: F64) -> float:
    """The closing axis's direction in the image, radians in (-π/2, π/2]."""
    _, e1, e2 = plane.basis()
    tip = centre + 0.01 * (axis_plane[0] * e1 + axis_plane[1] * e2)
    (u0, v0), (u1, v1) = k.project(*_tuple3(centre)), k.project(*_tuple3(tip))
    yaw = math.atan2(v1 - v0, u1 - u0)
    if yaw <= -math.pi / 2:
        yaw += math.pi
    elif yaw > math.pi / 2:
        yaw -= math.pi
    return yaw


def _tuple3(p: F64) -> tuple[float, float, float]:
    return (float(p[0]), float(p[1]), float(p[2]))
