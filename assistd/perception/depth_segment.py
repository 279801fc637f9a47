"""The default segmenter: table plane, height above it, colour to split what touches.

No weights; ~13 ms per 640×480 frame on one core (``assistd bench segment``). The steps,
each in its own module:

1. :mod:`~assistd.perception.table_plane` fits the table plane (RANSAC on back-projected depth,
   refined by least squares) and measures every pixel's height above it.
2. :mod:`~assistd.perception.foreground`: what stands ``min_height_mm`` above the plane, and
   colour where depth is missing.
3. :mod:`~assistd.perception.surfaces` and :mod:`~assistd.perception.top_faces`: the flat top
   faces, cut at occluding edges, steep sides and colour valleys (rims, slots), with the
   printed glyphs kept as part of their face.
4. :mod:`~assistd.perception.instances`: one marker per top (distance transform, rows of
   touching blocks cut at their faint seam), grown back over the whole foreground.

The last two steps run on a window around each group of foreground pixels only.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from assistd.config import PerceptionConfig
from assistd.perception.arrays import BoolArray
from assistd.perception.foreground import foreground
from assistd.perception.instances import split_instances
from assistd.perception.segmenter import Instance, mask_box, min_area_px
from assistd.perception.surfaces import depth_jumps, steep_surfaces
from assistd.perception.table_plane import SceneGeometry, TablePlane, measure_scene
from assistd.types import Frame

_WINDOW_PAD = 14
"""Margin around each group of foreground: the widest neighbourhood used on it (the 25×25
brightness window of the shading cue) plus a pixel."""


@dataclass(frozen=True, slots=True)
class DepthSettings:
    min_height_m: float
    plane_inlier_m: float
    max_plane_tilt_deg: float
    min_object_m: float

    @classmethod
    def from_config(cls, config: PerceptionConfig) -> DepthSettings:
        return cls(
            min_height_m=config.min_height_mm / 1000.0,
            plane_inlier_m=config.plane_inlier_mm / 1000.0,
            max_plane_tilt_deg=config.max_plane_tilt_deg,
            min_object_m=config.min_object_mm / 1000.0,
        )


class DepthSegmenter:
    """Segments what stands on the table from depth, with colour where depth cannot tell."""

    name = "depth"

    def __init__(self, settings: DepthSettings, prior: TablePlane) -> None:
        self.settings = settings
        self.prior = prior
        # A depth step larger than block-free surfaces ever show between pixels two apart
        # (an oblique table ~2 mm, a side face ~4 mm) is an occluding edge.
        self._jump_m = max(2.0 * settings.plane_inlier_m, 0.008)

    @classmethod
    def from_config(cls, config: PerceptionConfig, prior: TablePlane) -> DepthSegmenter:
        return cls(DepthSettings.from_config(config), prior)

    def __str__(self) -> str:
        return "DepthSegmenter"

    def measure(self, frame: Frame) -> SceneGeometry:
        """The frame's table plane and height map."""
        s = self.settings
        return measure_scene(frame, self.prior, s.plane_inlier_m, s.max_plane_tilt_deg)

    def segment(self, frame: Frame, geometry: SceneGeometry | None = None) -> list[Instance]:
        geo = geometry or self.measure(frame)
        fg = foreground(frame, geo, self.settings.min_height_m)
        min_px = min_area_px(frame, self.settings.min_object_m)
        instances: list[Instance] = []
        for x0, y0, x1, y1 in cluster_windows(fg, _WINDOW_PAD):
            window = (slice(y0, y1), slice(x0, x1))
            valid = geo.valid[window]
            labels = split_instances(
                frame.color[window],
                fg[window],
                cuts=depth_jumps(frame.depth[window], frame.depth_scale, self._jump_m),
                steep=steep_surfaces(geo.height_m[window]),
                unmeasured=~valid,
            )
            n = int(labels.max()) + 1
            areas = np.bincount(labels.ravel(), minlength=n)
            measured = np.bincount(labels[valid], minlength=n)
            for label in range(1, n):
                if areas[label] < min_px:
                    continue
                piece = labels == label
                bx0, by0, bx1, by1 = mask_box(piece)
                full = np.zeros(fg.shape, np.bool_)
                full[window] = piece
                # Confidence: the share of the mask with measured depth (colour is weaker).
                score = 0.5 + 0.5 * float(measured[label]) / float(areas[label])
                box = (bx0 + x0, by0 + y0, bx1 + x0, by1 + y0)
                instances.append(Instance(full, round(score, 3), box))
        return instances


def cluster_windows(mask: BoolArray, pad: int) -> list[tuple[int, int, int, int]]:
    """Boxes (x0, y0, x1, y1) around groups of foreground, ``pad`` wide, none overlapping.

    Blocks spread over the table leave most of their joint bounding box empty; each group
    is processed in its own window, and windows that overlap are merged (so every window
    holds whole groups and the neighbourhood operations see what they would on the frame).
    """
    # Groups are found on a 4× smaller image (a cell is foreground if any of its 4×4
    # pixels is): a sixteenth of the work, and the boxes only need to be generous.
    h, w = mask.shape
    bright = mask.view(np.uint8) * np.uint8(255)  # one pixel in a cell averages to ≥ 15
    cells = cv2.resize(bright, (-(-w // 4), -(-h // 4)), interpolation=cv2.INTER_AREA)
    occupied = (cells > 0).view(np.uint8)
    count, _, stats, _ = cv2.connectedComponentsWithStats(occupied, connectivity=8)
    boxes = []
    for x, y, bw, bh, _ in (stats[i].tolist() for i in range(1, count)):
        x0, y0, x1, y1 = 4 * x - pad, 4 * y - pad, 4 * (x + bw) + pad, 4 * (y + bh) + pad
        boxes.append([max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)])
    merged = True
    while merged:
        merged = False
        for i in range(len(boxes)):
            for j in range(i + 1, len(boxes)):
                a, b = boxes[i], boxes[j]
                if a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]:
                    boxes[i] = [min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3])]
                    del boxes[j]
                    merged = True
                    break
            if merged:
                break
    return [(b[0], b[1], b[2], b[3]) for b in boxes]
