"""Images sent to the model are cut to the workspace: the room beyond the table stays here."""

from __future__ import annotations

import cv2
import numpy as np

from assistd.config import PerceptionConfig
from assistd.events.roi import workspace_roi
from assistd.geometry.calibration import load_default
from assistd.planning.base import POST_MARKED, PRE
from assistd.planning.payload import build_payload
from assistd.types import Frame, Intrinsics, ObjectMap
from tests.fake_vlm import instance


def _frame(k: Intrinsics, number: int) -> Frame:
    rng = np.random.default_rng(number)
    color = rng.integers(0, 255, (k.height, k.width, 3), dtype=np.uint8)
    depth = np.full((k.height, k.width), 600, np.uint16)
    return Frame(color, depth, 0.001, k, number / 30.0, number)


def test_every_image_is_cut_to_the_workspace_and_the_anchors_follow() -> None:
    calibration = load_default()
    k = calibration.resolve_intrinsics()
    roi = workspace_roi(calibration, k)
    x0, y0, x1, y1 = roi
    assert (x1 - x0, y1 - y0) != (k.width, k.height)  # the workspace is part of the view
    objects = ObjectMap({1: instance(1, (x0 + 50.0, y0 + 40.0), "5")})
    pre, post = _frame(k, 1), _frame(k, 2)
    config = PerceptionConfig()
    payload = build_payload(post, objects, config, pre=pre, crop=roi)
    for label in (PRE, POST_MARKED):
        data = payload.image(label)
        assert data is not None
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        assert image.shape[:2] == (y1 - y0, x1 - x0)
    assert payload.objects[0].anchor == (50.0, 40.0)
    whole = build_payload(post, objects, config, pre=pre)
    assert whole.objects[0].anchor == (x0 + 50.0, y0 + 40.0)
    assert sum(len(d) for _, d in payload.images) < sum(len(d) for _, d in whole.images)
