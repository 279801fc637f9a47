"""``assistd arm`` never pretends: --port drives the myCobot on that port, and a dry run says
DRY RUN and reports no motion or timing it did not make.

The arm on the port is the real ``pymycobot`` driver talking to the firmware emulator on a pty
(the hardware is what cannot exist here); the emulator records every frame it received.
"""

from __future__ import annotations

import re

import pytest
from typer.testing import CliRunner

from assistd.arms.sim import WorldHooks
from assistd.cli import app
from assistd.cli.run import _print_decision
from assistd.geometry.calibration import load_default
from assistd.sim.firmware import Cmd, MyCobot280Emulator
from assistd.sim.world import Pose2D, World
from assistd.types import DecisionStatus, Outcome
from tests.decision_helpers import rules_decision

runner = CliRunner()
PICK, PLACE = (200.0, -40.0), (200.0, 40.0)
ARGS = ["pick-place", "--from", "200,-40", "--to", "200,40"]


def test_port_without_config_drives_the_arm_on_that_port() -> None:
    world = World.from_calibration(load_default())
    world.add_block("5", Pose2D(PICK[0] / 1000, PICK[1] / 1000))
    with MyCobot280Emulator(hooks=WorldHooks(world)) as emu:
        result = runner.invoke(app, ["arm", "--port", emu.port, *ARGS])
        received = emu.received()
    assert result.exit_code == 0, result.output
    assert "DRY RUN" not in result.output
    coords = [f for f in received if f.cmd == Cmd.SEND_COORDS]
    assert coords, "no motion reached the port"
    assert any(f.cmd == Cmd.SET_GRIPPER_STATE for f in received)
    # The block is where the report says it was put: the emulated world moved it.
    (block,) = world.blocks.values()
    assert abs(block.pose.x * 1000 - PLACE[0]) < 5 and abs(block.pose.y * 1000 - PLACE[1]) < 5
    total = re.search(r"total (\d+\.\d\d) s", result.stdout)
    assert total is not None and float(total.group(1)) > 0.5


def test_without_port_sim_or_robot_config_it_is_a_dry_run_that_says_so() -> None:
    result = runner.invoke(app, ["arm", *ARGS])
    assert result.exit_code == 0, result.output
    lines = result.stdout.splitlines()
    assert lines[0].startswith("DRY RUN: arm.kind is none, so nothing is sent")
    assert "DRY RUN: nothing moved and nothing was measured" in result.stdout
    assert "move_to pose=[200.0, -40.0" in result.stdout
    # No report of motion that never happened: no timings, no "total".
    assert not re.search(r"\d+\.\d\d s", result.stdout) and "total" not in result.stdout


def test_a_dry_run_decision_line_says_dry_run(capsys: pytest.CaptureFixture[str]) -> None:
    decision = rules_decision(
        "ev0002",
        DecisionStatus.DRY_RUN,
        goal="complete 2+3=5",
        verification=Outcome(verified=False, attempts=0, detail="dry run: pick 4 at (1, 2)"),
    )
    _print_decision(decision)
    out = capsys.readouterr().out
    assert out.startswith("decision ev0002 [proposed/rules]: DRY RUN complete 2+3=5")
    assert "nothing moved (dry run: pick 4" in out and "NOT verified" not in out
