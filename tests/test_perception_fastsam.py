"""The fastsam backend: the weights check, the table-plane filter, and FastSAM-s on CPU.

The model tests need the ``fastsam`` extra (ultralytics, torch) and skip cleanly without
it. They build a randomly initialised checkpoint of FastSAM-s's shape (the YOLOv8s-seg
network, one class) in a temporary folder: nothing is downloaded. Random weights find no
block, so what the parse must find comes from the simulator's truth: the blocks' masks,
given to the post-processing as an ultralytics ``Results`` like FastSAM's, alone or
appended to the random network's own output.
"""

from __future__ import annotations

import hashlib
import os
import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from assistd.bench.parse_scenes import Scene, block_labels, match_masks, scene_set
from assistd.config import Config, PerceptionConfig
from assistd.errors import ConfigError
from assistd.geometry.calibration import Calibration
from assistd.perception.fastsam import FastSAMSegmenter, FastSAMSettings, filter_masks
from assistd.perception.foreground import foreground
from assistd.perception.parser import Parser
from assistd.perception.table_plane import SceneGeometry, TablePlane, fit_table_plane

FASTSAM_S_PARAMETERS = 11_790_483
"""FastSAM-s is YOLOv8s-seg with one class: this many parameters."""


@pytest.fixture(scope="module")
def scene(cal: Calibration) -> Scene:
    return next(s for s in scene_set(cal, seed=1, expressions=2) if s.kind == "clutter")


@pytest.fixture(scope="module")
def geometry(scene: Scene, cal: Calibration) -> SceneGeometry:
    prior = TablePlane.from_calibration(cal)
    return SceneGeometry.measure(scene.frame, fit_table_plane(scene.frame, prior))


# --- no ultralytics needed ---------------------------------------------------------------


def test_missing_weights_fail_before_any_model_is_built(cal: Calibration, tmp_path: Path) -> None:
    missing = tmp_path / "FastSAM-s.pt"
    config = Config(perception=PerceptionConfig(backend="fastsam", weights=missing))
    loaded_before = "ultralytics" in sys.modules
    with pytest.raises(ConfigError, match=r"perception.weights: .*FastSAM-s.pt does not exist"):
        Parser.from_config(config, cal)
    assert not missing.exists()  # nothing was downloaded in its place
    assert list(tmp_path.iterdir()) == []
    if not loaded_before:  # the check comes before ultralytics is even imported
        assert "ultralytics" not in sys.modules


def test_weights_must_be_configured_and_a_checkpoint(cal: Calibration, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="needs a FastSAM weights file"):
        Parser.from_config(Config(perception=PerceptionConfig(backend="fastsam")), cal)
    with pytest.raises(ConfigError, match="is not a file"):
        Parser.from_config(
            Config(perception=PerceptionConfig(backend="fastsam", weights=tmp_path)), cal
        )
    text = tmp_path / "weights.onnx"
    text.write_text("x")
    with pytest.raises(ConfigError, match=r"not a \.pt checkpoint"):
        Parser.from_config(
            Config(perception=PerceptionConfig(backend="fastsam", weights=text)), cal
        )
    weights = tmp_path / "w.pt"
    weights.write_text("x")
    config = PerceptionConfig(backend="fastsam", weights=weights, device="gpu")
    with pytest.raises(ConfigError, match=r"perception\.device"):
        Parser.from_config(Config(perception=config), cal)


def test_the_table_plane_filter_keeps_objects_only(
    scene: Scene, geometry: SceneGeometry, cal: Calibration
) -> None:
    """Everything-mode output, imitated: blocks, table, tray mat, shadows and a group."""
    frame = scene.frame
    labels = block_labels(cal, frame.intrinsics, scene.world)
    fg = foreground(frame, geometry, 0.008)
    blocks = [labels == b.id + 1 for b in scene.world]
    shape = labels.shape
    table = np.ones(shape, np.bool_)
    tray = np.zeros(shape, np.uint8)
    (uv, _) = cal.base_to_pixel(
        np.array([[*c, cal.table_z] for c in cal.workspace.regions.candidate_tray.corners()]),
        frame.intrinsics,
    )
    cv2.fillConvexPoly(tray, np.rint(uv).astype(np.int32), 1)
    shadow = np.zeros(shape, np.bool_)
    x, y, w, h = cv2.boundingRect(blocks[0].view(np.uint8))
    shadow[y + h + 2 : y + h + 14, x : x + w] = True  # a patch of table just below a block
    with_shadow = blocks[1] | np.roll(blocks[1], 10, axis=1)  # a block and its shadow
    group = blocks[2] | blocks[3] | blocks[4]
    masks = np.stack([table, tray.view(np.bool_), shadow, group, with_shadow, *blocks])
    scores = np.linspace(0.9, 0.5, len(masks)).astype(np.float32)
    kept = filter_masks(masks, scores, fg, min_pixels=60)

    found = match_masks([k.mask for k in kept], labels)
    assert len(kept) == len(scene.world) == len(found)
    assert sorted(b for b, _ in found.values()) == sorted(b.id for b in scene.world)
    for instance in kept:
        above = np.count_nonzero(instance.mask & cv2.dilate(fg.view(np.uint8), np.ones((3, 3))))
        assert above == np.count_nonzero(instance.mask)  # trimmed to what stands up
        ys, xs = np.nonzero(instance.mask)
        assert instance.box == (xs.min(), ys.min(), xs.max() + 1, ys.max() + 1)
    # The block with its shadow lost the shadow part.
    shadowed = next(k for k in kept if np.count_nonzero(k.mask & blocks[1]) > 0)
    assert np.count_nonzero(shadowed.mask & ~blocks[1]) < 0.1 * np.count_nonzero(blocks[1])


# --- FastSAM's output shape, from the simulator's ground truth ---------------------------


def everything_masks(scene: Scene, cal: Calibration) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """Everything-mode output as FastSAM gives it, from the scene's truth: the table, the tray
    mat, a group of blocks as one mask, and one mask per visible block (its top and sides as
    the simulator renders them). Returns the masks, their scores and each block mask's id."""
    frame = scene.frame
    labels = block_labels(cal, frame.intrinsics, scene.world)
    visible = sorted(set((np.unique(labels[labels > 0]) - 1).tolist()))
    blocks = [labels == block_id + 1 for block_id in visible]
    table = np.ones(labels.shape, np.bool_)
    tray = np.zeros(labels.shape, np.uint8)
    (uv, _) = cal.base_to_pixel(
        np.array([[*c, cal.table_z] for c in cal.workspace.regions.candidate_tray.corners()]),
        frame.intrinsics,
    )
    cv2.fillConvexPoly(tray, np.rint(uv).astype(np.int32), 1)
    group = blocks[0] | blocks[1] | blocks[2]
    masks = np.stack([table, tray.view(np.bool_), group, *blocks])
    scores = np.linspace(0.95, 0.55, len(masks)).astype(np.float32)
    return masks, scores, visible


def fastsam_results(image: np.ndarray, masks: np.ndarray, scores: np.ndarray) -> Any:
    """An ultralytics ``Results`` shaped like FastSAM's: ``masks.data`` N×H×W float tensor,
    ``boxes.data`` N×6 (``xyxy``, ``conf``, class 0)."""
    torch = pytest.importorskip("torch")
    os.environ.setdefault("YOLO_OFFLINE", "1")
    pytest.importorskip("ultralytics")
    from ultralytics.engine.results import Results

    rows = []
    for mask, score in zip(masks, scores, strict=True):
        ys, xs = np.nonzero(mask)
        rows.append([xs.min(), ys.min(), xs.max() + 1, ys.max() + 1, float(score), 0.0])
    boxes = torch.tensor(rows, dtype=torch.float32).reshape(-1, 6)
    data = torch.from_numpy(masks.astype(np.float32))
    return Results(image, path="", names={0: "object"}, boxes=boxes, masks=data)


class ReplayModel:
    """Stands in for the FastSAM model: returns one prepared ``Results`` per call."""

    def __init__(self, results: Any) -> None:
        self.results = results
        self.calls: list[dict[str, Any]] = []

    def __call__(self, source: np.ndarray, **kwargs: Any) -> list[Any]:
        self.calls.append(kwargs)
        return [self.results]


def settings_for(weights: Path) -> FastSAMSettings:
    return FastSAMSettings.from_config(
        PerceptionConfig(backend="fastsam", weights=weights, device="cpu")
    )


def parser_with(segmenter: FastSAMSegmenter, cal: Calibration) -> Parser:
    parser = Parser.from_config(Config(), cal)
    parser.segmenter = segmenter
    return parser


def assert_objects_are_the_blocks(parser: Parser, scene: Scene, cal: Calibration) -> None:
    """The parse finds every visible block once, nothing else, each centred within 3 mm."""
    object_map = parser.parse(scene.frame)
    labels = block_labels(cal, scene.frame.intrinsics, scene.world)
    visible = set((np.unique(labels[labels > 0]) - 1).tolist())
    ids = object_map.ids()
    matched = match_masks([object_map[i].mask for i in ids], labels)
    assert len(ids) == len(visible) > 0
    assert sorted(block for block, _ in matched.values()) == sorted(visible)
    for index, (block_id, iou) in matched.items():
        obj = object_map[ids[index]]
        centre = cal.camera_to_base(np.asarray(obj.centroid_cam))
        truth = np.asarray(scene.world.block(block_id).top_centre())
        error_mm = 1000 * np.linalg.norm(centre[:2] - truth[:2])
        assert error_mm < 3.0, (block_id, error_mm)
        assert abs(1000 * (centre[2] - truth[2])) < 3.0, block_id
        assert iou > 0.8, (block_id, iou)


@pytest.mark.parametrize("retina", [True, False], ids=["frame-sized", "half-size"])
def test_fastsam_output_is_parsed_into_the_blocks(
    scene: Scene, cal: Calibration, retina: bool
) -> None:
    """The post-processing on a ``Results`` shaped like FastSAM's real output.

    The masks are the simulator's ground truth (plus the table, the tray mat and a group of
    blocks, which everything mode also returns); the parse must find exactly the blocks.
    Without ``retina_masks`` FastSAM returns masks at the network's resolution: the
    half-size case is resized back to the frame.
    """
    masks, scores, visible = everything_masks(scene, cal)
    data = masks
    if not retina:
        k = scene.frame.intrinsics
        data = np.stack(
            [
                cv2.resize(
                    m.astype(np.float32),
                    (k.width // 2, k.height // 2),
                    interpolation=cv2.INTER_AREA,
                )
                for m in masks
            ]
        )
    model = ReplayModel(fastsam_results(scene.frame.color, data, scores))
    segmenter = FastSAMSegmenter(
        model, settings_for(Path("FastSAM-s.pt")), TablePlane.from_calibration(cal)
    )
    raw, raw_scores = segmenter.raw_masks(scene.frame)
    assert raw.dtype == np.bool_ and raw.shape == masks.shape
    np.testing.assert_allclose(raw_scores, scores)  # boxes.conf, in the masks' order
    if retina:
        assert (raw == masks).all()
    else:
        assert (raw != masks).mean() < 0.01
    assert model.calls[-1]["retina_masks"] is True and model.calls[-1]["device"] == "cpu"
    instances = segmenter.segment(scene.frame)
    assert len(instances) == len(visible)
    assert {i.score for i in instances} == {round(float(s), 3) for s in scores[3:]}
    assert_objects_are_the_blocks(parser_with(segmenter, cal), scene, cal)


def image_key(image: np.ndarray) -> str:
    return hashlib.sha1(np.ascontiguousarray(image).tobytes()).hexdigest()


class WithBlocks:
    """The real network's output with the blocks' true masks appended, as one ``Results``.

    Randomly initialised, the network's own masks lie on the table and the plane filter
    drops them all; the appended masks are what the parse must find. ``fed`` records the
    masks each call returned, to check that the objects come from them.
    """

    def __init__(self, model: Any, truth: dict[str, tuple[np.ndarray, np.ndarray]]) -> None:
        self.model = model
        self.truth = truth
        self.fed: list[np.ndarray] = []
        self.network_masks: list[int] = []

    def __call__(self, source: np.ndarray, **kwargs: Any) -> list[Any]:
        torch = pytest.importorskip("torch")
        from ultralytics.engine.results import Results

        result = self.model(source, **kwargs)[0]
        masks, scores = self.truth[image_key(source)]
        extra = fastsam_results(source, masks, scores)
        if result.masks is None:
            data, boxes = extra.masks.data, extra.boxes.data
            self.network_masks.append(0)
        else:
            data = torch.cat([result.masks.data.float(), extra.masks.data])
            boxes = torch.cat([result.boxes.data.float(), extra.boxes.data])
            self.network_masks.append(len(result.masks))
        self.fed.append(data.numpy() > 0.5)
        return [Results(result.orig_img, result.path, result.names, boxes=boxes, masks=data)]


# --- FastSAM-s, randomly initialised, on CPU ---------------------------------------------


@pytest.fixture(scope="module")
def fastsam_weights(tmp_path_factory: pytest.TempPathFactory) -> Path:
    pytest.importorskip("ultralytics")
    torch = pytest.importorskip("torch")
    os.environ.setdefault("YOLO_OFFLINE", "1")
    from ultralytics.nn.tasks import SegmentationModel

    torch.manual_seed(0)
    model: Any = SegmentationModel("yolov8s-seg.yaml", nc=1, verbose=False)
    assert sum(p.numel() for p in model.parameters()) == FASTSAM_S_PARAMETERS
    # Random weights score every anchor near zero; raise the class logits so that NMS keeps
    # masks and the whole path (masks, boxes, scores, the plane filter) is exercised.
    for branch in model.model[-1].cv3:
        branch[-1].bias.data.fill_(4.0)
    path = tmp_path_factory.mktemp("fastsam") / "FastSAM-s-random.pt"
    torch.save({"model": model, "train_args": {"task": "segment", "imgsz": 640}}, path)
    return path


@pytest.fixture(scope="module")
def fastsam_parser(fastsam_weights: Path, cal: Calibration) -> Parser:
    config = PerceptionConfig(backend="fastsam", weights=fastsam_weights, device="cpu")
    return Parser.from_config(Config(perception=config), cal)


def test_fastsam_masks_follow_the_contract(
    fastsam_parser: Parser, scene: Scene, geometry: SceneGeometry, cal: Calibration
) -> None:
    from assistd.perception.fastsam import FastSAMSegmenter

    segmenter = fastsam_parser.segmenter
    assert isinstance(segmenter, FastSAMSegmenter) and segmenter.name == "fastsam"
    masks, scores = segmenter.raw_masks(scene.frame)
    k = scene.frame.intrinsics
    assert masks.dtype == np.bool_ and masks.shape[1:] == (k.height, k.width)
    assert len(masks) == len(scores) > 0
    assert ((scores >= 0) & (scores <= 1)).all()
    # Random masks lie on the table: the plane filter drops them; the blocks' own masks
    # added to them come through, one each.
    fg = foreground(scene.frame, geometry, 0.008)
    labels = block_labels(cal, k, scene.world)
    blocks = np.stack([labels == b.id + 1 for b in scene.world])
    kept = filter_masks(
        np.concatenate([masks, blocks]),
        np.concatenate([scores, np.full(len(blocks), 0.5, np.float32)]),
        fg,
        min_pixels=60,
    )
    for instance in kept:
        assert np.count_nonzero(instance.mask & fg) >= 0.5 * np.count_nonzero(instance.mask)
    found = match_masks([i.mask for i in kept], labels)
    assert len(found) == len(scene.world)


def test_fastsam_parses_end_to_end(fastsam_parser: Parser, scene: Scene, cal: Calibration) -> None:
    """The whole parse on the network's real output, with the blocks' masks appended.

    With random weights the network finds no block by itself (its masks lie on the table);
    the test checks the pipeline's contract instead: the network's masks go in, none of
    them comes out as an object, the blocks' do, and every object is cut from a mask that
    the model returned.
    """
    network = fastsam_parser.segmenter
    assert isinstance(network, FastSAMSegmenter)
    masks, scores, _ = everything_masks(scene, cal)
    model = WithBlocks(network.model, {image_key(scene.frame.color): (masks, scores)})
    parser = parser_with(FastSAMSegmenter(model, network.settings, network.prior), cal)
    result = parser.parse_detailed(scene.frame)
    assert result.timings_ms["segment_ms"] > 0
    assert model.network_masks[-1] > 0  # the network's own masks were fed too
    fed = model.fed[-1]
    assert len(result.object_map) > 0
    for object_id in result.object_map.ids():
        obj = result.object_map[object_id]
        assert obj.mask.shape == scene.frame.depth.shape and 0 <= obj.score <= 1
        assert any(not (obj.mask & ~m).any() for m in fed), object_id
    assert_objects_are_the_blocks(parser, scene, cal)


def test_bench_segment_times_fastsam(
    fastsam_weights: Path, cal: Calibration, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The bench's fastsam path: timed, and scored against the truth of each frame."""
    from assistd.bench.segment import bench_segment
    from assistd.perception import fastsam

    scenes = scene_set(cal, seed=0)[:2]
    truth = {image_key(s.frame.color): everything_masks(s, cal)[:2] for s in scenes}
    load = fastsam.load_model
    monkeypatch.setattr(fastsam, "load_model", lambda w, d: WithBlocks(load(w, d), truth))
    figures = bench_segment("fastsam", weights=fastsam_weights, frames=2, repeat=1)
    assert figures["backend"] == "fastsam" and figures["frames"] == 2
    assert 0 < figures["segment_ms_mean"] <= figures["segment_ms_max"]
    assert figures["parse_ms_mean"] > 0
    assert figures["detections"] == figures["blocks"] > 0
    assert figures["recall"] == 1.0 and figures["precision"] == 1.0
    assert figures["grasp_error_mm_max"] < 3.0
