"""The parser: I⁺ in, the ID-indexed object map T⁺ out — the pipeline's one entry point.

``Parser.from_config(config, calibration).parse(frame, previous)`` segments the frame with
the configured backend, measures each instance's top, footprint and grasp, reads its symbol
and numbers the objects (keeping the IDs of objects that stayed put since ``previous``). It
is synchronous and CPU-bound: the pipeline calls it through ``asyncio.to_thread``. One parser
serves one pipeline; ``parse`` is not meant to run concurrently with itself.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from assistd.config import Config, PerceptionConfig
from assistd.geometry.calibration import Calibration
from assistd.logs import get_logger
from assistd.perception.arrays import BoolArray
from assistd.perception.glyph_features import rectify_top
from assistd.perception.non_blocks import (
    block_sized,
    is_low,
    join_low_pieces,
    tall_patches,
)
from assistd.perception.object_map import assign_ids, build_object_map
from assistd.perception.object_measure import (
    MeasuredObject,
    SurfaceMaps,
    measure_height,
    measure_object,
)
from assistd.perception.segmenter import Instance, Segmenter, make_segmenter
from assistd.perception.side_faces import absorb_slivers
from assistd.perception.symbols import NOT_READ, TAUGHT_DIR, Reading, SymbolReader
from assistd.perception.table_plane import SceneGeometry, TablePlane, measure_scene
from assistd.types import Frame, ObjectMap

_log = get_logger("assistd.perception.parser")


FALLBACK_HEIGHT_M = 0.030
"""Top height assumed for an object without depth when no object of the frame has any
(the task's blocks are 30 mm cubes); otherwise the frame's median top height is used."""


@dataclass
class ParseResult:
    """A parse with what led to it (for the benchmark, the payload and the logs)."""

    object_map: ObjectMap
    geometry: SceneGeometry
    objects: list[MeasuredObject]
    readings: list[Reading]
    timings_ms: dict[str, float] = field(default_factory=dict)


@dataclass(eq=False)
class Parser:
    """Segmentation, measurement, symbol reading and numbering of one frame."""

    config: PerceptionConfig
    segmenter: Segmenter
    prior: TablePlane
    reader: SymbolReader
    workspace: Calibration | None = None
    """When set, only objects standing inside its envelope are objects (the arm at its
    observation pose, the person's sleeve at the table's edge are not)."""

    def _is_object(self, obj: MeasuredObject, tall_area: BoolArray | None) -> bool:
        """Whether a measured piece is an object of the map (see PerceptionConfig)."""
        height_mm = obj.size_m[2] * 1000.0
        if height_mm > self.config.max_object_height_mm:
            return False  # taller than anything the gripper can take: the arm, a forearm
        if tall_area is not None and not block_sized(obj) and _mostly(tall_area, obj.mask):
            return False  # part of something too tall: a mug's side
        if self.workspace is None:
            return True
        x, y, _ = self.workspace.camera_to_base(np.asarray(obj.centroid_cam, np.float64))
        margin = self.config.workspace_margin_mm / 1000.0
        envelope = self.workspace.workspace.envelope
        return any(
            envelope.contains_xy(float(x) + dx, float(y) + dy)
            for dx, dy in ((0, 0), (margin, 0), (-margin, 0), (0, margin), (0, -margin))
        )

    @classmethod
    def from_config(cls, config: Config, calibration: Calibration) -> Parser:
        """The configured backend and symbol templates; FastSAM weights are checked here."""
        perception = config.perception
        prior = TablePlane.from_calibration(calibration)
        templates = symbol_templates_dir(config)
        if templates is not None:
            reader = SymbolReader.from_folder(
                templates, perception.symbol_min_confidence, perception.symbol_prefer_upright
            )
        else:
            reader = SymbolReader(
                None, None, perception.symbol_min_confidence, perception.symbol_prefer_upright
            )
        segmenter = make_segmenter(perception, prior)
        _log.info(
            "parser ready",
            backend=segmenter.name,
            taught=str(templates) if templates else "none",
        )
        workspace = calibration if perception.workspace_only else None
        return cls(perception, segmenter, prior, reader, workspace)

    def measure(self, frame: Frame) -> SceneGeometry:
        """The frame's table plane and height map (shared by segmentation and grasps)."""
        c = self.config
        return measure_scene(frame, self.prior, c.plane_inlier_mm / 1000.0, c.max_plane_tilt_deg)

    def parse(self, frame: Frame, previous: ObjectMap | None = None) -> ObjectMap:
        """T⁺ of ``frame``; objects that stayed put since ``previous`` keep their IDs."""
        return self.parse_detailed(frame, previous).object_map

    def parse_detailed(self, frame: Frame, previous: ObjectMap | None = None) -> ParseResult:
        timings: dict[str, float] = {}
        start = time.perf_counter()
        geo = self.measure(frame)
        instances = self.segmenter.segment(frame, geo)
        timings["segment_ms"] = _ms(start)

        mark = time.perf_counter()
        measured = self._measure(frame, geo, instances)
        merged = absorb_slivers(instances, measured, geo, self.config.max_object_height_mm / 1000.0)
        if merged is not None:  # a block's side cut off it: measure the block whole
            instances, measured = merged, self._measure(frame, geo, merged)
        c = self.config
        low_m = c.low_object_height_mm / 1000.0
        joined = join_low_pieces(instances, measured, low_m)
        if joined is not None:  # a pen in pieces: measure it whole
            instances, measured = joined, self._measure(frame, geo, joined)
        tall_area = tall_patches(geo, c.min_height_mm / 1000.0, c.max_object_height_mm / 1000.0)
        objects = [obj for obj in measured if obj is not None and self._is_object(obj, tall_area)]
        timings["measure_ms"] = _ms(mark)

        mark = time.perf_counter()
        readings = [
            NOT_READ if is_low(obj, low_m) else self.read_symbol(frame, obj) for obj in objects
        ]
        timings["symbols_ms"] = _ms(mark)

        symbols = [r.symbol for r in readings]
        ids = assign_ids(objects, symbols, previous, self.config.id_match_mm / 1000.0)
        size = (frame.intrinsics.width, frame.intrinsics.height)
        object_map = build_object_map(objects, ids, readings, size)
        timings["total_ms"] = _ms(start)
        _log.debug(
            "parsed",
            frame=frame.frame_number,
            backend=self.segmenter.name,
            objects=len(object_map),
            plane=geo.plane.source,
            kept_ids=sum(1 for i in ids if previous is not None and i in previous),
            symbols="".join(r.symbol or "?" for r in readings),
            **{k: round(v, 1) for k, v in timings.items()},
        )
        return ParseResult(object_map, geo, objects, readings, timings)

    def _measure(
        self, frame: Frame, geo: SceneGeometry, instances: list[Instance]
    ) -> list[MeasuredObject | None]:
        """Each instance's top, footprint and grasp (None: nothing measurable)."""
        heights = [measure_height(geo, inst) for inst in instances]
        known = [h for h in heights if h is not None]
        fallback = float(np.median(known)) if known else FALLBACK_HEIGHT_M
        clearance = self.config.grasp_clearance_mm / 1000.0
        low = self.config.low_object_height_mm / 1000.0
        surfaces = SurfaceMaps.compute(frame, geo, instances)
        return [
            measure_object(geo, surfaces, inst, h, fallback, clearance, low)
            for inst, h in zip(instances, heights, strict=True)
        ]

    def read_symbol(self, frame: Frame, obj: MeasuredObject) -> Reading:
        crop = rectify_top(frame.color, obj.top_corners_px)
        return self.reader.read(crop, visible=obj.top_fill)


def _mostly(where: BoolArray, mask: BoolArray) -> bool:
    return bool(np.count_nonzero(where[mask]) * 2 > np.count_nonzero(mask))


def symbol_templates_dir(config: Config) -> Path | None:
    """Where the user's taught block faces are: ``perception.symbol_templates``, else
    ``symbols/`` in the calibration folder if ``assistd calibrate symbols`` wrote it."""
    if config.perception.symbol_templates is not None:
        return config.perception.symbol_templates
    taught = config.calibration.dir / TAUGHT_DIR
    return taught if taught.is_dir() else None


def _ms(since: float) -> float:
    return (time.perf_counter() - since) * 1000.0
