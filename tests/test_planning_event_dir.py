"""The event directory format, and ``assistd plan EVENT_DIR`` on it with each planner."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from assistd.cli import app
from assistd.errors import SessionError
from assistd.geometry.calibration import load_default
from assistd.planning.base import PlanRequest
from assistd.session.event_dir import read_event_dir, write_event_dir
from assistd.sim.scenarios import suite
from assistd.types import ObjectMap
from tests.fake_vlm import API_KEY, FakeVLM, completion, make_request, pick_place, plan_json

runner = CliRunner()
REPO = Path(__file__).resolve().parents[1]


def demo_request() -> PlanRequest:
    """The paper's 2+3= scene as the parser would report it (simulator ground truth)."""
    from tests.test_planning_rules import object_map_of

    cal = load_default()
    world = suite("demo", cal)[0].final_world()
    object_map = object_map_of(world, cal)
    masked = {
        i: dataclasses.replace(o, mask=np.eye(6, dtype=bool) if i % 2 else np.zeros((6, 6), bool))
        for i, o in object_map.objects.items()
    }
    return make_request("proposed", ObjectMap(masked))


def test_round_trip(tmp_path: Path) -> None:
    objects = dict(demo_request().event.object_map.objects)
    objects[1] = dataclasses.replace(objects[1], symbol=None, symbol_could_be=("5", "6"))
    request = make_request("proposed", ObjectMap(objects))
    path = write_event_dir(tmp_path / "e0001", request.event, request.payload)
    names = {p.name for p in path.iterdir()}
    assert {"event.json", "objects.json", "masks.npz", "pre.jpg", "post_marked.jpg"} <= names
    assert {"post.jpg", "post_depth.png", "clip_00.jpg"} <= names
    back = read_event_dir(path)
    assert back.payload == request.payload  # the JPEGs byte for byte, the ID list
    assert back.event.event_id == request.event_id
    original, read = request.event.object_map, back.event.object_map
    assert read.ids() == original.ids()
    for i in original.ids():
        a, b = original[i], read[i]
        assert (a.anchor, a.box, a.centroid_cam, a.size_m, a.grasp) == (
            b.anchor,
            b.box,
            b.centroid_cam,
            b.size_m,
            b.grasp,
        )
        assert (a.symbol, a.symbol_confidence, a.score) == (b.symbol, b.symbol_confidence, b.score)
        assert a.symbol_could_be == b.symbol_could_be
        assert np.array_equal(a.mask, b.mask)
    assert read[1].symbol_could_be == ("5", "6")
    snap = back.event.snapshot
    assert snap.pre is not None and snap.pre.color.shape == request.event.snapshot.post.color.shape
    assert np.array_equal(snap.post.depth, request.event.snapshot.post.depth)
    assert snap.post.intrinsics == request.event.snapshot.post.intrinsics
    assert len(snap.clip) == 4
    assert (snap.onset_frame, snap.offset_frame, snap.trigger) == (
        12,
        38,
        request.event.snapshot.trigger,
    )


def test_without_optional_files(tmp_path: Path) -> None:
    request = make_request("post_only", with_pre=False, clip=0)
    path = write_event_dir(
        tmp_path / "e", request.event, request.payload, save_depth=False, save_masks=False
    )
    (path / "post.jpg").unlink()
    back = read_event_dir(path)
    assert back.event.snapshot.pre is None
    assert back.event.snapshot.post.depth.max() == 0  # not stored: zeros
    assert all(back.event.object_map[i].mask.shape == (0, 0) for i in back.event.object_map.ids())


def test_broken_directories_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(SessionError, match="not an event directory"):
        read_event_dir(tmp_path / "missing")
    request = make_request()
    path = write_event_dir(tmp_path / "e", request.event, request.payload)
    objects = json.loads((path / "objects.json").read_text())
    objects["objects"][0]["id"] = "three"
    (path / "objects.json").write_text(json.dumps(objects))
    with pytest.raises(SessionError, match=r"objects\.json: objects\[0\]\.id"):
        read_event_dir(path)
    objects["objects"][0]["id"] = 0
    objects["objects"][0]["symbol_could_be"] = "5"
    (path / "objects.json").write_text(json.dumps(objects))
    with pytest.raises(SessionError, match=r"objects\[0\]\.symbol_could_be: expected a list"):
        read_event_dir(path)
    (path / "objects.json").write_text("{")
    with pytest.raises(SessionError, match=r"objects\.json: unreadable"):
        read_event_dir(path)
    (path / "pre.jpg").unlink()
    with pytest.raises(SessionError, match=r"pre\.jpg: listed in event\.json but missing"):
        read_event_dir(path)


def write_demo(tmp_path: Path) -> Path:
    request = demo_request()
    return write_event_dir(tmp_path / "events" / "e0001", request.event, request.payload)


def openai_plan_args(event_dir: Path, config: Path) -> list[str]:
    """``assistd plan`` of ``event_dir`` with the openai planner of ``config``."""
    return ["plan", str(event_dir), "--planner", "openai", "-c", str(config)]


def demo_answer(event_dir: Path) -> str:
    """The model's right answer to the demo event: pick the "5", place it right of "="."""
    objects = json.loads((event_dir / "objects.json").read_text())["objects"]
    five = next(o["id"] for o in objects if o["symbol"] == "5")
    equals = next(o["id"] for o in objects if o["symbol"] == "=")
    return plan_json(pick_place(five, equals))


def test_plan_command_with_the_rules_planner(tmp_path: Path) -> None:
    event_dir = write_demo(tmp_path)
    result = runner.invoke(app, ["plan", str(event_dir), "--planner", "rules"])
    assert result.exit_code == 0, result.output
    out = result.stdout
    assert "request: event e0001" in out and "planner rules" in out
    assert "images: pre (" in out and "post_marked (" in out
    assert "symbol '='" in out
    assert "raw answer:" in out and "plan (act):" in out
    assert '"type": "pick"' in out and '"relative_pos": "right"' in out


def test_plan_command_with_a_vlm_then_replayed(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    event_dir = write_demo(tmp_path)
    answer = demo_answer(event_dir)
    monkeypatch.setenv("ASSISTD_VLM_API_KEY", API_KEY)
    with FakeVLM([completion(answer)]) as vlm:
        config = vlm.config(tmp_path, "deadline_s = 5.0\n")
        result = runner.invoke(app, [*openai_plan_args(event_dir, config), "--out", str(event_dir)])
    assert result.exit_code == 0, result.output
    assert vlm.received[0].headers["Authorization"] == f"Bearer {API_KEY}"
    assert answer in result.stdout and "plan (act):" in result.stdout
    assert "turn 0 try 0: HTTP 200" in result.stdout
    assert {"request.json", "response.json", "plan.json"} <= {p.name for p in event_dir.iterdir()}
    # The server is gone: replay answers from the records just written, identically.
    replayed = runner.invoke(app, ["plan", str(event_dir), "--planner", "replay"])
    assert replayed.exit_code == 0, replayed.output
    assert answer in replayed.stdout and "planner replay" in replayed.stdout
    plan_part = result.stdout.split("plan (act):", 1)[1]
    assert plan_part == replayed.stdout.split("plan (act):", 1)[1]


def test_plan_command_exit_codes(tmp_path: Path) -> None:
    event_dir = write_demo(tmp_path)
    # The recorded answer is gone: replay rejects (exit 1) and says why.
    result = runner.invoke(app, ["plan", str(event_dir), "--planner", "replay"])
    assert result.exit_code == 1
    assert "rejected: replay: no recorded planner answer" in result.stdout
    result = runner.invoke(app, ["plan", str(tmp_path / "nowhere")])
    assert result.exit_code == 2 and "not an event directory" in result.output


def test_plan_command_mode_option_changes_what_is_sent(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    request = make_request("post_only", with_pre=False, clip=0)
    event_dir = write_event_dir(tmp_path / "e", request.event, request.payload)
    monkeypatch.setenv("ASSISTD_VLM_API_KEY", API_KEY)
    wait = plan_json(
        [{"type": "wait", "code": "no_valid_completion", "reason": "no valid completion"}]
    )
    with FakeVLM([completion(wait)]) as vlm:
        config = tmp_path / "vlm.toml"
        config.write_text(f"[planner]\nkind = 'openai'\nbase_url = '{vlm.base_url}'\n")
        base = openai_plan_args(event_dir, config)
        proposed = runner.invoke(app, [*base, "--mode", "proposed"])
        post_only = runner.invoke(app, [*base, "--mode", "post_only"])
    assert proposed.exit_code == 1, proposed.output
    assert "rejected: payload: mode 'proposed' needs the pre-event image" in proposed.stdout
    assert post_only.exit_code == 0, post_only.output
    assert "plan (wait):" in post_only.stdout
    (received,) = vlm.received  # the proposed run never called the model
    images = [
        part
        for message in received.body["messages"]
        if isinstance(message["content"], list)
        for part in message["content"]
        if part["type"] == "image_url"
    ]
    assert len(images) == 1
