"""``--rerun``: a .rrd file is written and holds the expected entities (read back with the SDK)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from assistd.geometry.calibration import load_default
from assistd.sim.scenarios import get_scenario
from assistd.sim.scene import SimScene
from assistd.types import (
    DecisionStatus,
    EventSnapshot,
    Grasp,
    ObjectInstance,
    ObjectMap,
    PickAction,
    Trigger,
)
from tests.decision_helpers import rules_decision

rr = pytest.importorskip("rerun")
from rerun.chunk import RrdReader  # noqa: E402  (needs the optional SDK)

from assistd.viz.rerun_log import RerunLog  # noqa: E402


def test_snapshots_objects_targets_and_decisions_are_in_the_file(tmp_path: Path) -> None:
    calibration = load_default()
    scene = SimScene(get_scenario("demo"), seed=1, scale=0.5)
    pre, post = scene.render(0), scene.render(5)
    snapshot = EventSnapshot(
        "ev-0001", Trigger.EVENT, pre, post, 1, 4, pre.timestamp, post.timestamp
    )
    mask = np.zeros(post.depth.shape, dtype=bool)
    mask[10:20, 10:20] = True
    block = ObjectInstance(
        id=0,
        box=(10, 10, 20, 20),
        mask=mask,
        score=1.0,
        anchor=(15.0, 15.0),
        centroid_cam=(0.0, 0.0, 0.6),
        size_m=(0.03, 0.03, 0.03),
        grasp=Grasp((0.0, 0.0, 0.6), 0.0, 0.04),
        symbol="5",
    )
    path = tmp_path / "run.rrd"
    log = RerunLog(path, T_base_camera=calibration.T_base_camera)
    for i in range(10):
        log.activity(i / 30, rho=0.1 * i, intrusion=0.0)
    log.event(snapshot)
    log.object_map(post.timestamp, ObjectMap({0: block}), post.color, calibration.T_base_camera)
    log.targets(
        post.timestamp, [("grasp 0", (0.2, 0.0, 0.03)), ("place right of 3", (0.2, -0.05, 0.03))]
    )
    log.arm_pose(post.timestamp, (0.1, 0.0, 0.2), np.eye(3))
    decision = rules_decision(
        "ev-0001", DecisionStatus.EXECUTED, actions=[PickAction(type="pick", target_id=0)]
    )
    log.decision(post.timestamp, decision)
    log.close()

    chunks = RrdReader(path).stream().to_chunks()
    entities = {str(c.entity_path) for c in chunks}
    for expected in (
        "/world/camera",
        "/world/camera/image",
        "/world/camera/image/color",
        "/world/camera/image/depth",
        "/world/camera/image/marked",
        "/world/camera/image/objects",
        "/world/objects",
        "/world/targets",
        "/world/arm",
        "/activity/rho",
        "/events",
    ):
        assert expected in entities, sorted(entities)
    rows = {str(c.entity_path): 0 for c in chunks}
    for c in chunks:
        rows[str(c.entity_path)] += c.num_rows
    assert rows["/activity/rho"] == 10
    # Snapshots only: two colour images (I- and I+), not one per frame.
    assert rows["/world/camera/image/color"] == 2


async def test_the_pipeline_logs_activity_and_events_with_rerun(tmp_path: Path) -> None:
    from assistd.config import Config, SimCamera
    from assistd.loop.pipeline import build_pipeline

    path = tmp_path / "live.rrd"
    config = Config(camera=SimCamera(scenario="demo", speed=1000.0, seed=4))

    def stop(record: dict[str, object]) -> None:
        pipeline.supervisor.request_stop("one event")

    pipeline = build_pipeline(config, None, on_event=stop, rerun_path=path)
    assert await pipeline.run() == 0
    chunks = RrdReader(path).stream().to_chunks()
    rows: dict[str, int] = {}
    for c in chunks:
        rows[str(c.entity_path)] = rows.get(str(c.entity_path), 0) + c.num_rows
    assert rows["/activity/rho"] > 30  # one per monitored frame
    assert rows["/world/camera/image/color"] == 2  # I- and I+ of the one event
