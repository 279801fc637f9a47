"""``assistd bench symbols``: the default reader on blocks printed in fonts it never saw.

Every face of the simulator's rotation (``assistd/data/fonts``: families the reader was not
trained on, see ``tools/train_symbol_reader.py``) prints blocks that the simulator renders
with its camera noise from 0.5, 0.6 and 0.7 m: the ``sim40`` final states (blocks upright, as
a person lays them out) and blocks turned to any yaw. Each frame is parsed in full (depth
segmentation, measurement, rectification) and every block matched to a detection is scored:
read right, misread, or abstained. A block's read is timed alone (rectified crop to
answer, one OpenCV thread): the per-block figure.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import cv2
import numpy as np

from assistd.bench.parse_scenes import rotated_blocks
from assistd.config import Config
from assistd.fonts import rotation
from assistd.geometry.calibration import Calibration, load_default
from assistd.perception.glyph_features import rectify_top
from assistd.perception.parser import Parser
from assistd.sim.render import Renderer
from assistd.sim.scenarios import suite
from assistd.sim.typefaces import choose_print
from assistd.sim.world import Block, World

_MATCH_M = 0.012
DISTANCES_M = (0.5, 0.6, 0.7)
"""Camera to the work area's centre, along the optical axis."""


def at_distance(calibration: Calibration, distance_m: float) -> Calibration:
    """The calibration with the camera slid along its optical axis to ``distance_m`` from
    the work area's centre (the table point it looks at stays in the middle)."""
    centre = calibration.workspace.regions.work_area.centre
    target = np.array([centre[0], centre[1], calibration.table_z])
    t = calibration.T_base_camera.copy()
    axis = t[:3, 2] / np.linalg.norm(t[:3, 2])
    now = float(np.linalg.norm(target - t[:3, 3]))
    t[:3, 3] = t[:3, 3] - axis * (distance_m - now)
    return replace(calibration, T_base_camera=t)


def bench_symbols(
    *, faces: Sequence[str] | None = None, scenes: int = 4, seed: int = 0
) -> dict[str, Any]:
    """Per face and in all: blocks read right / misread / abstained, and ms per block."""
    base = load_default()
    names = list(faces) if faces is not None else [f.name for f in rotation()]
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    rng = np.random.default_rng([seed, 11])
    upright = suite("sim40", base)
    per_face: dict[str, dict[str, int]] = {}
    misreads: dict[str, int] = {}
    abstentions: dict[str, int] = {}
    read_ms: list[float] = []
    try:
        for distance in DISTANCES_M:
            calibration = at_distance(base, distance)
            parser = Parser.from_config(Config(), calibration)
            renderer = Renderer(calibration, seed=seed)
            for f, name in enumerate(names):
                counts = per_face.setdefault(name, {"blocks": 0, "right": 0, "misread": 0})
                for s in range(scenes):
                    print_seed = int(rng.integers(1 << 30))
                    worlds = [
                        ("upright", upright[(f * scenes + s) % len(upright)].final_world()),
                        ("turned", rotated_blocks(calibration, rng)),
                    ]
                    for kind, world in worlds:
                        world.block_print = choose_print(print_seed, typeface=name)
                        frame = renderer.render(world, frame_number=s)
                        result = parser.parse_detailed(frame)
                        for obj, reading in zip(result.objects, result.readings, strict=True):
                            block = _block_at(world, calibration, obj.centroid_cam)
                            if block is None:
                                continue
                            truth = block.symbol
                            crop = rectify_top(frame.color, obj.top_corners_px)
                            t0 = time.perf_counter()
                            parser.reader.read(crop, visible=obj.top_fill)
                            read_ms.append((time.perf_counter() - t0) * 1000.0)
                            read = reading.symbol
                            counts["blocks"] += 1
                            if read == truth:
                                counts["right"] += 1
                            elif read is not None:
                                counts["misread"] += 1
                                key = f"{truth}->{read} ({name}, {kind}, {distance} m)"
                                misreads[key] = misreads.get(key, 0) + 1
                            else:
                                key = f"{truth} (best {reading.best or '-'}), {kind}"
                                abstentions[key] = abstentions.get(key, 0) + 1
    finally:
        cv2.setNumThreads(threads)
    total = {k: sum(c[k] for c in per_face.values()) for k in ("blocks", "right", "misread")}
    return {
        "faces": {name: _shares(c) for name, c in per_face.items()},
        "all": _shares(total),
        "misreads": misreads,
        "abstentions": abstentions,
        "ms_per_block_median": round(float(np.median(read_ms)), 3) if read_ms else None,
        "ms_per_block_p95": round(float(np.percentile(read_ms, 95)), 3) if read_ms else None,
        "distances_m": list(DISTANCES_M),
        "scenes_per_face_and_distance": scenes,
    }


def _block_at(world: World, calibration: Calibration, centroid_cam: Any) -> Block | None:
    """The block whose top centre is within 12 mm of a detection's centroid."""
    x, y, _ = calibration.camera_to_base(np.asarray(centroid_cam, np.float64))
    near = [b for b in world if math.hypot(b.x - x, b.y - y) < _MATCH_M]
    return near[0] if len(near) == 1 else None


def _shares(counts: dict[str, int]) -> dict[str, Any]:
    n = counts["blocks"]
    abstained = n - counts["right"] - counts["misread"]
    return {
        **counts,
        "abstained": abstained,
        "read_share": round(counts["right"] / n, 4) if n else math.nan,
        "misread_share": round(counts["misread"] / n, 4) if n else math.nan,
    }
