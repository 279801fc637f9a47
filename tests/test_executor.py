"""The executor through the real ``pymycobot.MyCobot280`` against the firmware emulator on a pty.

One connected sim arm on an accelerated clock is shared by the module (pymycobot's constructor
sleeps 1.5 s); the vanished-port test gets its own, since it kills its emulator.
"""

from __future__ import annotations

import asyncio
import math
import struct
import time
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import pytest

from assistd.arms.base import OBSERVATION_ANGLES, Angles, Arm, ArmStatus, Grip, Pose
from assistd.arms.sim import WorldHooks, open_sim_arm
from assistd.bench.execution import FAST_SETTINGS, SimRig, sim_config
from assistd.config import SafetyConfig
from assistd.execution.clearance_guard import IsClear
from assistd.execution.executor import Executor
from assistd.execution.grounded_plan import GroundedPlan
from assistd.execution.grounding import Grounder
from assistd.execution.motion_plan import MotionConfig
from assistd.execution.primitives import Primitives
from assistd.execution.safety_limits import SafetyLimits
from assistd.geometry.calibration import load_default
from assistd.sim.firmware import Cmd, FirmwareFaults, ReceivedFrame, Silence
from assistd.sim.true_object_map import observe_world
from assistd.sim.world import Physics, Pose2D, World
from assistd.types import PickAction, PlaceAction, Plan

COMMANDS = {Cmd.SEND_COORDS, Cmd.SEND_ANGLES, Cmd.SET_GRIPPER_STATE, Cmd.SET_GRIPPER_VALUE}
MOTION = MotionConfig(clear_poll_s=0.01)
TOOL_Z = FAST_SETTINGS.tool_offset_mm[2]
CAL = load_default()


@pytest.fixture
async def rig(shared_rig: SimRig) -> SimRig:
    shared_rig.arm.motion_timeout_s = 5.0
    await shared_rig.reset(World.from_calibration(shared_rig.calibration), rate=50.0)
    return shared_rig


def table(hooks: WorldHooks, **physics: float) -> World:
    """'5' in the tray, '=' in the work area, and a neighbour '7' in the tray; bound to the arm."""
    world = World.from_calibration(CAL, Physics(**physics))  # type: ignore[arg-type]
    for symbol, (x, y) in (("5", (0.21, 0.04)), ("=", (0.155, -0.02)), ("7", (0.21, -0.02))):
        world.add_block(symbol, Pose2D(x, y, -math.pi / 2))
    hooks.world = world
    return world


def five_right_of_equals(world: World) -> tuple[GroundedPlan, dict[str, int]]:
    observed = observe_world(world, CAL)
    ids = {world.block(b).symbol: m for m, b in observed.block_of.items()}
    plan = Plan(
        reasoning="",
        goal="",
        actions=[
            PickAction(type="pick", target_id=ids["5"]),
            PlaceAction(
                type="place", reference_id=ids["="], relative_pos="right", offset_scale=1.0
            ),
        ],
    )
    grounder = Grounder.from_config(sim_config(), calibration=CAL)
    return grounder.ground(plan, observed.map), ids


@dataclass
class Watched:
    """An Arm that records the pose every motion reached (a proxy over the real one)."""

    arm: Arm
    reached: list[tuple[Pose, Pose]] = field(default_factory=list)

    def __str__(self) -> str:
        return str(self.arm)

    async def connect(self) -> None:
        await self.arm.connect()

    async def status(self) -> ArmStatus:
        return await self.arm.status()

    async def move_to(self, pose: Pose, speed: int, *, linear: bool = False) -> Pose:
        reached = await self.arm.move_to(pose, speed, linear=linear)
        self.reached.append((pose, reached))
        return reached

    async def move_joints(self, angles: Sequence[float], speed: int) -> Angles:
        return await self.arm.move_joints(angles, speed)

    async def open_gripper(self, speed: int, width_mm: float | None = None) -> Grip:
        return await self.arm.open_gripper(speed, width_mm)

    async def close_gripper(self, speed: int) -> Grip:
        return await self.arm.close_gripper(speed)

    async def home(self, speed: int) -> Angles:
        return await self.arm.home(speed)

    async def stop(self) -> None:
        await self.arm.stop()

    async def close(self) -> None:
        await self.arm.close()


def executor(
    arm: Arm, *, is_clear: IsClear | None = None, clear_timeout_s: float = 20.0
) -> Executor:
    limits = SafetyLimits.from_workspace(CAL.workspace, SafetyConfig())
    return Executor(
        arm, Primitives(arm, limits, MOTION, clear_timeout_s=clear_timeout_s), is_clear=is_clear
    )


def commands(frames: list[ReceivedFrame]) -> list[ReceivedFrame]:
    return [f for f in frames if f.cmd in COMMANDS]


def flange_target(frame: ReceivedFrame) -> list[float]:
    raw = struct.unpack_from(">6h", frame.payload)
    return [v / 10 for v in raw[:3]] + [v / 100 for v in raw[3:]]


async def until(condition: object, timeout: float = 5.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():  # type: ignore[operator]
        if time.monotonic() > deadline:
            raise AssertionError("condition not reached")
        await asyncio.sleep(0.005)


async def test_a_grounded_pick_and_place_is_sent_step_by_step_and_reached(rig: SimRig) -> None:
    world = table(rig.hooks, placement_noise_m=0.0, placement_yaw_noise_rad=0.0)
    grounded, _ = five_right_of_equals(world)
    ((pick, place),) = grounded.pairs()
    arm = Watched(rig.arm)
    mark = len(rig.arm.emulator.received())
    report = await executor(arm).execute(grounded)
    assert report.ok and report.kind is None and len(report.records) == 2, str(report)
    sent = commands(rig.arm.emulator.received()[mark:])
    assert [f.cmd for f in sent] == [
        Cmd.SET_GRIPPER_VALUE,  # open only as wide as the block and the clearance
        Cmd.SEND_COORDS,  # above
        Cmd.SEND_COORDS,  # descend
        Cmd.SET_GRIPPER_STATE,  # close
        Cmd.SEND_COORDS,  # lift
        Cmd.SEND_COORDS,  # above the target
        Cmd.SEND_COORDS,  # descend
        Cmd.SET_GRIPPER_VALUE,  # release, again not fully open
        Cmd.SEND_COORDS,  # lift
        Cmd.SEND_ANGLES,  # retreat to the observation pose
    ]
    opening_value = math.ceil(100 * pick.opening_mm / 60.0)
    assert sent[0].payload[0] == opening_value and sent[7].payload[0] == opening_value
    assert sent[3].payload[0] == 1  # close
    planned = [s for target in (pick, place) for s in target.steps if s.pose is not None]
    coords = [f for f in sent if f.cmd == Cmd.SEND_COORDS]
    for frame, step in zip(coords, planned, strict=True):
        assert step.pose is not None
        x, y, z, *_ = flange_target(frame)
        assert (x, y, z) == pytest.approx(
            (step.pose.x, step.pose.y, step.pose.z + TOOL_Z), abs=0.11
        )
        assert frame.payload[13] == (1 if step.linear else 0)
    # Every commanded pose was reached within the driver's tolerance before the next step.
    assert len(arm.reached) == len(planned)
    for target, reached in arm.reached:
        assert reached.distance_mm(target) <= FAST_SETTINGS.position_tolerance_mm
        assert reached.turn_deg(target) <= FAST_SETTINGS.orientation_tolerance_deg
    home = [v / 100 for v in struct.unpack_from(">6h", sent[-1].payload)]
    assert home == pytest.approx(OBSERVATION_ANGLES)
    five = next(b for b in world if b.symbol == "5")
    assert math.dist((five.x * 1000, five.y * 1000), (place.x_mm, place.y_mm)) < 0.5
    assert world.held_block is None
    assert report.to_json()["actions"][0]["steps"][0]["step"] == "open"


async def test_silent_firmware_ends_in_a_clear_failure_with_the_arm_stopped(rig: SimRig) -> None:
    world = table(rig.hooks)
    grounded, _ = five_right_of_equals(world)
    rig.clock.set_rate(3.0)  # slow enough to catch the arm mid-way
    emu = rig.arm.emulator
    task = asyncio.ensure_future(executor(rig.arm).execute(grounded))
    await until(lambda: emu.snapshot().moving and emu.snapshot().tcp.z > 100.0)
    mark = len(emu.received())
    emu.faults = FirmwareFaults(silence=Silence.SETS)  # runs commands, never acknowledges
    start = time.monotonic()
    report = await task
    took = time.monotonic() - start
    assert not report.ok and report.kind == "arm" and report.failed_action == 0
    assert "no answer from the firmware" in (report.error or "")
    assert took < 8.0  # three 0.5 s tries for the command, then for the stops
    assert Cmd.STOP in [f.cmd for f in emu.received()[mark:]]
    await asyncio.sleep(0.2)
    assert not emu.snapshot().moving  # the stop was carried out, if not acknowledged
    assert report.stop is not None and "not confirmed" in report.stop
    assert report.records[0].result is None and "no answer" in (report.records[0].error or "")


async def test_cancelling_execution_stops_the_arm(rig: SimRig) -> None:
    world = table(rig.hooks)
    grounded, _ = five_right_of_equals(world)
    rig.clock.set_rate(3.0)
    emu = rig.arm.emulator
    task = asyncio.ensure_future(executor(rig.arm).execute(grounded))
    home = emu.snapshot().angles
    # On the way above the block (the jaws are set first).
    await until(lambda: float(np.max(np.abs(np.subtract(emu.snapshot().angles, home)))) > 3.0)
    mark = len(emu.received())
    task.cancel()
    with pytest.raises(asyncio.CancelledError):
        await task
    assert Cmd.STOP in [f.cmd for f in emu.received()[mark:]]
    stopped = emu.snapshot().angles
    await asyncio.sleep(0.2)
    assert emu.snapshot().angles == pytest.approx(stopped, abs=0.01)  # at 3× real time


async def test_a_person_pauses_the_plan_and_one_who_stays_aborts_it(rig: SimRig) -> None:
    world = table(rig.hooks)
    grounded, _ = five_right_of_equals(world)
    emu = rig.arm.emulator
    present: dict[str, float] = {}

    async def person_on_the_way_down(stay_s: float) -> bool:
        snap = emu.snapshot()
        if "since" not in present and snap.moving and snap.tcp.z < 60.0:
            present["since"] = time.monotonic()
        since = present.get("since")
        return since is None or time.monotonic() - since > stay_s

    report = await executor(rig.arm, is_clear=lambda: person_on_the_way_down(0.3)).execute(grounded)
    assert report.ok and report.pauses >= 1
    await rig.reset(world := table(rig.hooks), rate=50.0)
    grounded, _ = five_right_of_equals(world)
    present.clear()
    slow = executor(rig.arm, is_clear=lambda: person_on_the_way_down(math.inf), clear_timeout_s=0.3)
    report = await slow.execute(grounded)
    assert report.kind == "occupied" and "person stayed" in (report.error or "")
    assert report.stop == "stopped" and not emu.snapshot().moving


async def test_a_vanished_port_ends_in_a_clear_failure_within_a_bounded_time() -> None:
    hooks = WorldHooks(World.from_calibration(CAL))
    arm = open_sim_arm(settings=FAST_SETTINGS, hooks=hooks)
    await arm.connect()
    try:
        grounded, _ = five_right_of_equals(table(hooks))
        task = asyncio.ensure_future(executor(arm).execute(grounded))
        await until(lambda: arm.emulator.snapshot().moving)
        pulled = time.monotonic()
        await asyncio.to_thread(arm.emulator.disconnect)
        report = await task
        assert time.monotonic() - pulled < 3.0
        assert report.kind == "arm" and "serial error" in (report.error or "")
        assert "is the cable still connected" in (report.error or "")
        assert report.stop is not None and report.stop.startswith("stop not confirmed")
        assert not report.ok and report.records[-1].result is None
    finally:
        start = time.monotonic()
        await arm.close()
        assert time.monotonic() - start < 2.5
