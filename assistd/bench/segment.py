"""``assistd bench segment``: parsing speed and accuracy on the seeded simulator scenes.

The scenes are :func:`~assistd.bench.parse_scenes.scene_set` (66 frames at 640×480: the
``sim40`` final states, touching rows, rotated blocks, clutter of 12–15 blocks, depth
dropouts, occluded glyphs). Rendering is not timed. Each frame is segmented ``repeat``
times and its fastest run counts — the machine's other load only ever adds time — then
parsed in full once for the accuracy figures. OpenCV (and torch, for FastSAM) run on one
thread, so the figures mean one core.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from assistd.bench.parse_scenes import (
    block_labels,
    match_masks,
    scene_set,
    score_map,
    summarise,
)
from assistd.config import Config, PerceptionConfig
from assistd.geometry.calibration import load_default
from assistd.perception.parser import Parser


def bench_segment(
    backend: str = "depth",
    *,
    weights: Path | None = None,
    device: str = "cpu",
    frames: int | None = None,
    repeat: int = 3,
    seed: int = 0,
) -> dict[str, Any]:
    """Milliseconds per frame (segmentation alone and the whole parse) and the accuracy."""
    calibration = load_default()
    perception = PerceptionConfig.model_validate(
        {"backend": backend, "weights": weights, "device": device}
    )
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    torch_threads = _torch_threads(backend, 1)
    try:
        parser = Parser.from_config(Config(perception=perception), calibration)
        scenes = scene_set(calibration, seed=seed)
        if frames is not None:
            scenes = scenes[:frames]
        segment_ms: list[float] = []
        parse_ms: list[float] = []
        scores = []
        legible = correct = misread = occluded = abstained = wrong_occluded = 0
        for scene in scenes:
            best = math.inf
            for _ in range(max(repeat, 1)):
                start = time.perf_counter()
                parser.segmenter.segment(scene.frame, parser.measure(scene.frame))
                best = min(best, time.perf_counter() - start)
            segment_ms.append(best * 1000)
            start = time.perf_counter()
            result = parser.parse_detailed(scene.frame)
            parse_ms.append((time.perf_counter() - start) * 1000)
            object_map = result.object_map
            if scene.kind != "occluded":
                scores.append(score_map(scene, object_map, calibration))
            labels = block_labels(calibration, scene.frame.intrinsics, scene.world)
            ids = object_map.ids()
            for index, (block_id, _) in match_masks(
                [object_map[i].mask for i in ids], labels
            ).items():
                symbol = object_map[ids[index]].symbol
                truth = scene.world.block(block_id).symbol
                if block_id in scene.partly_hidden:
                    continue  # a little of the glyph hidden: reading or abstaining is right
                if block_id in scene.occluded:
                    occluded += 1
                    abstained += symbol is None
                    wrong_occluded += symbol is not None and symbol != truth
                else:
                    legible += 1
                    correct += symbol == truth
                    misread += symbol is not None and symbol != truth
    finally:
        cv2.setNumThreads(threads)
        _torch_threads(backend, torch_threads)
    summary = summarise(scores)
    first = scenes[0].frame.intrinsics if scenes else None
    return {
        "backend": backend,
        "frames": len(scenes),
        "resolution": f"{first.width}x{first.height}" if first else "",
        "segment_ms_mean": _round(np.mean(segment_ms)),
        "segment_ms_p95": _round(np.percentile(segment_ms, 95)),
        "segment_ms_max": _round(np.max(segment_ms)),
        "parse_ms_mean": _round(np.mean(parse_ms)),
        "parse_ms_p95": _round(np.percentile(parse_ms, 95)),
        "blocks": summary.blocks,
        "detections": summary.detections,
        "recall": round(summary.recall, 4),
        "precision": round(summary.precision, 4),
        "mean_iou": round(summary.mean_iou, 3),
        "grasp_error_mm_mean": _round(summary.grasp_error_mm_mean),
        "grasp_error_mm_p95": _round(summary.grasp_error_mm_p95),
        "grasp_error_mm_max": _round(summary.grasp_error_mm_max),
        "symbols_legible": legible,
        "symbol_accuracy": round(correct / legible, 4) if legible else None,
        "symbols_misread": misread,
        "symbols_occluded": occluded,
        "occluded_abstained": abstained,
        "occluded_misread": wrong_occluded,
    }


def _round(value: float | np.floating[Any]) -> float | None:
    v = float(value)
    return None if math.isnan(v) else round(v, 2)


def _torch_threads(backend: str, threads: int) -> int:
    """Set torch's intra-op threads for the FastSAM run; returns the previous setting."""
    if backend != "fastsam":
        return threads
    try:
        import torch
    except ImportError:
        return threads
    previous = int(torch.get_num_threads())
    torch.set_num_threads(threads)
    return previous


def compare_pre_marks(seed: int = 0, events: int | None = None) -> dict[str, Any]:
    """What marking I⁻ with matched I⁺ IDs would cost and give, over the ``sim40`` events.

    Each scenario's initial world is I⁻ and its final world I⁺. Reported: the time to parse
    I⁻ (needed only for matched marks), the JPEG bytes of I⁻ unmarked and marked, how many
    I⁻ objects get a mark, and how many of the blocks the person moved (what the event is
    about) would get one — none can, as they are no longer where they were.
    """
    from assistd.perception.marks import draw_marks
    from assistd.planning.payload import encode_jpeg, matched_marks
    from assistd.sim.render import Renderer
    from assistd.sim.scenarios import suite

    calibration = load_default()
    config = Config()
    parser = Parser.from_config(config, calibration)
    renderer = Renderer(calibration, seed=seed)
    scenarios = suite("sim40", calibration)[:events]
    pre_ms: list[float] = []
    plain_bytes: list[int] = []
    marked_bytes: list[int] = []
    pre_objects = marked = moved_total = moved_marked = 0
    match_m = config.perception.id_match_mm / 1000.0
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        for number, scenario in enumerate(scenarios):
            pre = renderer.render(scenario.initial_world(), frame_number=2 * number)
            post = renderer.render(scenario.final_world(), frame_number=2 * number + 1)
            post_map = parser.parse(post)
            start = time.perf_counter()
            pre_map = parser.parse(pre)
            pre_ms.append((time.perf_counter() - start) * 1000)
            marks = matched_marks(pre_map, post_map, match_m)
            plain_bytes.append(len(encode_jpeg(pre.color, config.perception)[0]))
            marked_bytes.append(
                len(encode_jpeg(draw_marks(pre.color, marks), config.perception)[0])
            )
            pre_objects += len(pre_map)
            marked += len(marks)
            # The moved blocks' I⁻ objects: where the initial world had them.
            pre_labels = block_labels(calibration, pre.intrinsics, scenario.initial_world())
            ids = pre_map.ids()
            found = match_masks([pre_map[i].mask for i in ids], pre_labels)
            moved = {a.block_id for a in scenario.actions}
            marked_anchors = set(marks.values())
            for index, (block_id, _) in found.items():
                if block_id in moved:
                    moved_total += 1
                    moved_marked += pre_map[ids[index]].anchor in marked_anchors
    finally:
        cv2.setNumThreads(threads)
    return {
        "events": len(scenarios),
        "pre_parse_ms_mean": _round(np.mean(pre_ms)),
        "pre_jpeg_bytes_unmarked": int(np.mean(plain_bytes)),
        "pre_jpeg_bytes_marked": int(np.mean(marked_bytes)),
        "pre_objects": pre_objects,
        "pre_objects_marked": marked,
        "moved_blocks": moved_total,
        "moved_blocks_marked": moved_marked,
    }
