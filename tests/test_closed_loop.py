"""The closed loop end to end on the simulator: the real monitor, parser, planner, the real
pymycobot driver on the firmware emulator (bound to the simulated world), and the session.

Nothing is mocked: the model in the stale-plan test is a real HTTP server on 127.0.0.1
(:mod:`tests.fake_vlm`) whose first answer is slow.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import pytest
from typer.testing import CliRunner

from assistd.cli import app
from assistd.config import load_config
from assistd.loop.pipeline import build_pipeline
from assistd.session.reader import SessionReader
from assistd.session.recorder import SessionRecorder
from assistd.types import DecisionStatus
from tests.fake_vlm import API_KEY, FakeVLM, completion, plan_json
from tests.loop_helpers import daemon_argv

REPO = Path(__file__).resolve().parents[1]


def write_config(tmp_path: Path, planner: str = 'kind = "rules"', speed: float = 4.0) -> Path:
    path = tmp_path / "loop.toml"
    path.write_text(
        f"""
[camera]
kind = "sim"
scenario = "demo"
seed = 0
speed = {speed}
person_wait_s = 30.0

[planner]
{planner}

[arm]
kind = "sim"

[calibration]
dir = "{REPO / "calibration"}"
intrinsics_override = "intrinsics.json"

[session]
data_dir = "{tmp_path / "data"}"
"""
    )
    return path


def test_assistd_run_assists_on_the_simulator_and_records_everything(tmp_path: Path) -> None:
    config = write_config(tmp_path)
    session = tmp_path / "session"
    run = subprocess.run(
        daemon_argv(config, session, "--max-events", "2"),
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    # The person first moves the "3" (2+3: nothing to complete yet), then the "=".
    assert "decision ev0001 [proposed/rules]: WAITED" in run.stdout, run.stdout
    assert "decision ev0002 [proposed/rules]: EXECUTED" in run.stdout, run.stdout
    decisions = SessionReader(session).decisions()
    assert [d.status for d in decisions] == [DecisionStatus.WAITED, DecisionStatus.EXECUTED]
    done = decisions[1]
    assert done.verification is not None and done.verification.verified
    assert [a.type for a in done.actions] == ["pick", "place"]
    # The plan picked the "5" and put it right of "=": the object map says which IDs those are.
    objects = json.loads((session / "events" / "ev0002" / "objects.json").read_text())
    symbols = {o["id"]: o["symbol"] for o in objects["objects"]}
    pick, place = done.actions
    assert symbols[pick.target_id] == "5"  # type: ignore[union-attr]
    assert symbols[place.reference_id] == "="  # type: ignore[union-attr]
    event = session / "events" / "ev0002"
    for name in ("event.json", "pre.jpg", "post_marked.jpg", "objects.json", "plan.json"):
        assert (event / name).is_file(), name
    assert (event / "execution.json").is_file() and (event / "verify.png").is_file()
    manifest = json.loads((session / "session.json").read_text())
    assert manifest["status"] == "completed"

    # The session re-plans offline: with the rules planner again, and from its own records.
    for planner in ("rules", "replay"):
        replayed = CliRunner().invoke(
            app, ["replay", str(session), "--planner", planner, "--config", str(config)]
        )
        assert replayed.exit_code == 0, replayed.output
        assert "event ev0001 [" in replayed.output and ": WAIT" in replayed.output
        assert "event ev0002 [" in replayed.output and ": ACT pick" in replayed.output


async def test_a_plan_made_stale_by_the_person_is_never_executed(tmp_path: Path) -> None:
    # The model takes 12 s over the first event; meanwhile the person moves the "=" (a new
    # event). The first plan would move a block: it must be dropped, not executed.
    first = completion(
        plan_json(
            [
                {"type": "pick", "target_id": 4},
                {"type": "place", "reference_id": 8, "relative_pos": "right", "offset_scale": 1.0},
            ]
        )
    )
    slow = type(first)(first.status, first.body, first.headers, delay_s=12.0)
    wait = completion(
        plan_json([{"type": "wait", "code": "not_finished", "reason": "no valid completion yet"}])
    )
    with FakeVLM([slow, wait]) as vlm:
        planner = (
            f'kind = "openai"\nbase_url = "{vlm.base_url}"\nmodel = "test-vlm"\n'
            'provider = "openai"\nread_timeout_s = 30.0'
        )
        config = load_config(write_config(tmp_path, planner))
        session = SessionRecorder(tmp_path / "s", config, "test")
        with pytest.MonkeyPatch.context() as mp:
            mp.setenv("ASSISTD_VLM_API_KEY", API_KEY)
            pipeline = build_pipeline(config, session, max_events=2)
            code = await pipeline.run()
    assert code == 0
    statuses = [d.status for d in pipeline.decisions]
    assert statuses == [DecisionStatus.STALE, DecisionStatus.WAITED], pipeline.decisions
    # Superseded while the model thought, or — when the answer and the new event arrive
    # close together on a busy machine — caught by the re-check before the arm moved.
    reason = pipeline.decisions[0].rejection_reason or ""
    assert "superseded by ev0002" in reason or "a new event arrived" in reason, reason
    # Never executed: no robot phase was recorded and the arm never left its observation pose.
    assert not (tmp_path / "s" / "events" / "ev0001" / "execution.json").exists()
    assert vlm.calls == 2
    # What `assistd status` shows: the model answered, the arm came up and stayed ready.
    assert pipeline.state.planner_status == "ok"
    assert pipeline.state.arm_status == "ready"
    assert pipeline.state.counters["decisions_stale"] == 1
