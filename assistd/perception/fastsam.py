"""The ``fastsam`` segmenter: FastSAM through ultralytics, filtered by the table plane.

The paper's parser. FastSAM segments *everything*: the table, the tray mat, shadows, tape
and groups of blocks come back as masks next to the blocks. The table plane decides what
is an object: a mask is kept when most of it stands above the plane (the depth backend's
foreground, colour-filled where depth is missing), and is trimmed to that foreground so a
block's shadow does not stay attached to it. Masks that mostly repeat smaller kept ones (a
group of blocks as one mask) are dropped, smallest first.

Weights come from ``perception.weights`` and are checked before anything is built: given a
missing file, ultralytics would try to download one. ultralytics (and torch) are imported
only when this backend is chosen, with its network features off (``YOLO_OFFLINE``).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

import cv2
import numpy as np
import numpy.typing as npt

from assistd.config import PerceptionConfig
from assistd.errors import ConfigError
from assistd.logs import get_logger
from assistd.perception.arrays import BoolArray
from assistd.perception.foreground import foreground
from assistd.perception.segmenter import Instance, mask_box, min_area_px
from assistd.perception.table_plane import SceneGeometry, TablePlane, measure_scene
from assistd.types import Frame

_log = get_logger("assistd.perception.fastsam")

MIN_ABOVE = 0.5
"""A mask is an object when at least half of it stands above the table."""
MAX_REPEAT = 0.6
"""A mask whose area is already 60 % covered by smaller kept masks is a group of them."""
_DEVICE = re.compile(r"^(cpu|cuda(:\d+)?)$")
_GROW3 = np.ones((3, 3), np.uint8)


@dataclass(frozen=True, slots=True)
class FastSAMSettings:
    weights: Path
    device: str
    imgsz: int
    conf: float
    iou: float
    min_height_m: float
    plane_inlier_m: float
    max_plane_tilt_deg: float
    min_object_m: float

    @classmethod
    def from_config(cls, config: PerceptionConfig) -> FastSAMSettings:
        if config.weights is None:
            raise ConfigError(
                "perception.weights: the fastsam backend needs a FastSAM weights file "
                "(FastSAM-s.pt or FastSAM-x.pt from the FastSAM releases); set its path"
            )
        if not _DEVICE.match(config.device):
            raise ConfigError(
                f"perception.device: {config.device!r} is not 'cpu', 'cuda' or 'cuda:N'"
            )
        return cls(
            weights=config.weights,
            device=config.device,
            imgsz=config.fastsam_imgsz,
            conf=config.fastsam_conf,
            iou=config.fastsam_iou,
            min_height_m=config.min_height_mm / 1000.0,
            plane_inlier_m=config.plane_inlier_mm / 1000.0,
            max_plane_tilt_deg=config.max_plane_tilt_deg,
            min_object_m=config.min_object_mm / 1000.0,
        )


def check_weights(path: Path) -> Path:
    """The weights file, or a ConfigError saying what is wrong (never a download)."""
    if not path.exists():
        raise ConfigError(
            f"perception.weights: {path} does not exist. Download FastSAM-s.pt (or "
            "FastSAM-x.pt) once and point perception.weights at it; assistd never downloads "
            "weights (ultralytics would try to)"
        )
    if not path.is_file():
        raise ConfigError(f"perception.weights: {path} is not a file")
    if path.suffix != ".pt":
        raise ConfigError(f"perception.weights: {path} is not a .pt checkpoint")
    return path


def load_model(weights: Path, device: str) -> Any:
    """An ultralytics FastSAM model on ``device``, loaded offline from ``weights``."""
    check_weights(weights)
    os.environ.setdefault("YOLO_OFFLINE", "1")  # read when ultralytics is first imported
    try:
        import torch
        from ultralytics.models.fastsam import FastSAM
    except ImportError as exc:
        raise ConfigError(
            "perception.backend = 'fastsam' needs ultralytics and torch: install the "
            f"'fastsam' extra (pip install 'assistd[fastsam]'): {exc}"
        ) from exc
    if device.startswith("cuda") and not torch.cuda.is_available():
        raise ConfigError(f"perception.device: {device!r} but torch sees no CUDA device")
    try:
        model = FastSAM(str(weights))
        model.to(device)
    except Exception as exc:  # ultralytics raises anything from a bad file
        raise ConfigError(f"perception.weights: {weights}: not a FastSAM model: {exc}") from exc
    return model


class FastSAMSegmenter:
    """FastSAM everything-mode masks, kept where they stand above the table plane."""

    name = "fastsam"

    def __init__(self, model: Any, settings: FastSAMSettings, prior: TablePlane) -> None:
        self.model = model
        self.settings = settings
        self.prior = prior

    @classmethod
    def from_config(cls, config: PerceptionConfig, prior: TablePlane) -> FastSAMSegmenter:
        settings = FastSAMSettings.from_config(config)
        model = load_model(settings.weights, settings.device)
        _log.info("fastsam loaded", weights=str(settings.weights), device=settings.device)
        return cls(model, settings, prior)

    def __str__(self) -> str:
        return f"FastSAMSegmenter({self.settings.weights.name}, {self.settings.device})"

    def measure(self, frame: Frame) -> SceneGeometry:
        """The frame's table plane and height map."""
        s = self.settings
        return measure_scene(frame, self.prior, s.plane_inlier_m, s.max_plane_tilt_deg)

    def segment(self, frame: Frame, geometry: SceneGeometry | None = None) -> list[Instance]:
        geo = geometry or self.measure(frame)
        masks, scores = self.raw_masks(frame)
        fg = foreground(frame, geo, self.settings.min_height_m)
        return filter_masks(masks, scores, fg, min_area_px(frame, self.settings.min_object_m))

    def raw_masks(self, frame: Frame) -> tuple[BoolArray, npt.NDArray[np.float32]]:
        """FastSAM's masks (N×H×W, at the frame's resolution) and confidences."""
        s = self.settings
        results = self.model(
            frame.color,  # BGR, as ultralytics expects from OpenCV
            device=s.device,
            retina_masks=True,
            imgsz=s.imgsz,
            conf=s.conf,
            iou=s.iou,
            verbose=False,
        )
        result = results[0]
        h, w = frame.color.shape[:2]
        if result.masks is None or len(result.masks) == 0:
            return np.zeros((0, h, w), np.bool_), np.zeros(0, np.float32)
        data = result.masks.data.cpu().numpy()
        if data.shape[1:] != (h, w):  # retina masks are frame-sized; guard against others
            data = np.stack([cv2.resize(m, (w, h), interpolation=cv2.INTER_LINEAR) for m in data])
        scores = result.boxes.conf.cpu().numpy().astype(np.float32)
        return cast(BoolArray, data > 0.5), scores


def filter_masks(
    masks: BoolArray, scores: npt.NDArray[np.float32], fg: BoolArray, min_pixels: int
) -> list[Instance]:
    """Keep the masks that are objects on the table (see the module docstring)."""
    near_fg = cv2.dilate(fg.view(np.uint8), _GROW3).view(np.bool_)
    if len(masks) == 0:
        return []
    # Areas and the share above the table, of every mask at once.
    flat = masks.reshape(len(masks), -1)
    areas = np.count_nonzero(flat, axis=1)
    above = np.count_nonzero(flat & fg.reshape(1, -1), axis=1)
    objects = (areas >= min_pixels) & (above >= MIN_ABOVE * areas)  # not table, mat, shadow
    candidates: list[tuple[int, BoolArray, float]] = []
    for index in np.flatnonzero(objects).tolist():
        trimmed = masks[index] & near_fg  # a shadow or a sliver of table stuck to the object
        candidates.append((int(np.count_nonzero(trimmed)), trimmed, float(scores[index])))
    kept: list[Instance] = []
    union = np.zeros(fg.shape, np.bool_)
    for area, mask, score in sorted(candidates, key=lambda c: c[0]):
        if area < min_pixels:
            continue
        repeated = int(np.count_nonzero(mask & union))
        if repeated > MAX_REPEAT * area:
            continue  # mostly objects already kept: a group mask
        own = mask & ~union  # overlaps go to the smaller mask, already kept
        if int(np.count_nonzero(own)) < min_pixels:
            continue
        union |= own
        kept.append(Instance(own, round(score, 3), mask_box(own)))
    return kept
