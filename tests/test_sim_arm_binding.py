"""The emulated arm in a running simulation: drawn in the frames, on the scene's clock, bound
to the scene's world (also across scenario cuts), and moving blocks when the real pymycobot
picks and places through it."""

from __future__ import annotations

import asyncio
import math
import threading
import time
from dataclasses import dataclass, field, replace

import numpy as np
import pytest

from assistd.arms.base import OBSERVATION_ANGLES
from assistd.bench.execution import FAST_SETTINGS
from assistd.config import ArmConfig, SafetyConfig
from assistd.execution.motion_plan import MotionConfig
from assistd.execution.primitives import Primitives
from assistd.execution.safety_limits import SafetyLimits
from assistd.geometry.calibration import load_default
from assistd.geometry.kinematics import joint_origins
from assistd.sim import arm_binding
from assistd.sim.arm_binding import arm_primitives, bind_arm, open_scene_arm
from assistd.sim.clock import RateClock, SceneClock
from assistd.sim.firmware import EmulatorConfig, MyCobot280Emulator
from assistd.sim.human import Pause
from assistd.sim.scenarios import get_scenario
from assistd.sim.scene import SimScene
from assistd.sim.sensor_noise import NoiseModel
from assistd.types import Frame

CAL = load_default()
# The tool point at (150, 0, 70) mm over the work area, pointing straight down (IK of the 280).
OVER_WORK_AREA = (25.0, 17.27, -119.93, 12.66, 0.0, -65.0)


def still_scene(*, fps: int = 30, scale: float = 1.0) -> SimScene:
    """The demo scenario with a person who stays away, a perfect camera."""
    return SimScene(
        get_scenario("demo", CAL),
        steps=[Pause(600.0)],
        noise=NoiseModel.none(),
        fps=fps,
        scale=scale,
        calibration=CAL,
    )


def two_scenarios() -> SimScene:
    """The demo scenario, then a cut to "demo-wait" when its person's idle tail ends."""
    then = get_scenario("demo-wait", CAL)
    return SimScene(
        get_scenario("demo", CAL), fps=5, scale=0.25, calibration=CAL, then=iter([then])
    )


def pose_of(angles: tuple[float, ...]) -> list[tuple[float, float, float]]:
    return [(x / 1000, y / 1000, z / 1000) for x, y, z in joint_origins(angles)]


def test_the_arm_is_drawn_where_its_links_are_with_depth() -> None:
    emulator = MyCobot280Emulator(EmulatorConfig(initial_angles=OVER_WORK_AREA))
    try:
        plain = still_scene().render(0)
        scene = still_scene()
        bind_arm(scene, emulator)
        frame = scene.render(0)
    finally:
        emulator.close()
    points = pose_of(OVER_WORK_AREA)
    # Midpoints of the upper arm and the forearm, and the flange: each one visible changed,
    # and nearer than the table / blocks were.
    upper_arm, forearm = points[1:3], points[2:4]
    probes = [tuple((np.array(a) + np.array(b)) / 2) for a, b in (upper_arm, forearm)]
    probes.append(points[-1])
    seen = 0
    for p in probes:
        (u, v), _ = CAL.base_to_pixel(np.array(p))
        ui, vi = round(float(u)), round(float(v))
        if not (0 <= ui < frame.intrinsics.width and 0 <= vi < frame.intrinsics.height):
            continue
        seen += 1
        assert np.abs(frame.color[vi, ui].astype(int) - plain.color[vi, ui].astype(int)).sum() > 30
        assert 0 < frame.depth[vi, ui] < plain.depth[vi, ui] - 20  # millimetres nearer
    assert seen >= 2
    changed = np.any(frame.color != plain.color, axis=2)
    assert 0.02 < changed.mean() < 0.5


def test_the_drawn_arm_follows_the_joint_angles_and_the_gripper() -> None:
    emulator = MyCobot280Emulator(EmulatorConfig(initial_angles=OVER_WORK_AREA))
    try:
        snap = emulator.snapshot()
    finally:
        emulator.close()
    prims = arm_primitives(snap, tool_offset_mm=(0.0, 0.0, 100.0), max_width_mm=60.0)
    fingers = [p for p in prims if getattr(p, "size", None) == (0.008, 0.016, 0.035)]
    assert len(fingers) == 2
    tcp = np.array([snap.tcp.x, snap.tcp.y, snap.tcp.z]) / 1000
    centres = [np.array(f.centre) for f in fingers]  # type: ignore[union-attr]
    gap = float(np.linalg.norm(centres[0] - centres[1]))
    assert gap == pytest.approx(0.060 + 0.008, abs=1e-6)  # fully open: 60 mm + a finger
    for c in centres:  # they reach down to the tool point
        assert float(np.linalg.norm((c - tcp)[:2])) == pytest.approx(0.034, abs=1e-6)
        assert c[2] == pytest.approx(tcp[2] + 0.0175, abs=1e-6)


def test_the_scene_clock_follows_frames_and_never_runs_ahead() -> None:
    wall = [100.0]
    clock = SceneClock(fps=10, rate=2.0, wall=lambda: wall[0])
    assert clock() == 0.0
    wall[0] += 0.02
    assert clock() == pytest.approx(0.04)  # 2× real time between frames …
    wall[0] += 5.0
    assert clock() == pytest.approx(0.1)  # … but at most one frame ahead
    clock.on_frame(0.1)
    assert clock() == pytest.approx(0.1)
    clock.on_frame(0.05)  # a late or repeated frame: time never goes back
    wall[0] += 0.01
    assert clock() == pytest.approx(0.12)
    rate = RateClock(3.0, wall=lambda: wall[0])
    start = rate()
    wall[0] += 1.0
    rate.set_rate(0.0)
    wall[0] += 1.0
    assert rate() - start == pytest.approx(3.0)


def test_arm_motion_runs_on_the_scenes_simulated_time() -> None:
    scene = still_scene(fps=10, scale=0.25)
    emulator = MyCobot280Emulator(EmulatorConfig(initial_angles=OBSERVATION_ANGLES))
    try:
        bind_arm(scene, emulator, rate=1.0)
        # 90° of joint 1 at speed 50 (80°/s): 1.125 s of motion, on the scene's clock.
        model = emulator._model
        model._move_joints((150.0, 90.0, 20.0, -70.0, 0.0, 0.0), 50)
        time.sleep(0.3)  # nothing renders: the arm may lead by one frame at most
        assert emulator.snapshot().angles[0] <= 60.0 + 80.0 * 0.1 + 0.5
        for k in range(1, 6):  # 0.5 s of simulated time, rendered as fast as possible
            scene.render(k)
        time.sleep(0.05)
        angle = emulator.snapshot().angles[0]
        assert 60.0 + 80.0 * 0.5 - 1.0 <= angle <= 60.0 + 80.0 * 0.6 + 1.0
        assert emulator.snapshot().time == pytest.approx(0.5, abs=0.11)
    finally:
        emulator.close()


def test_the_arm_is_rebound_to_each_new_world() -> None:
    scene = two_scenarios()
    emulator = MyCobot280Emulator(EmulatorConfig(initial_angles=OBSERVATION_ANGLES))
    try:
        binding = bind_arm(scene, emulator)
        assert binding.hooks.world is scene.world
        old = scene.world
        cut = scene._episodes[0].end_frame
        scene.render(cut)
        assert scene.world is not old and binding.hooks.world is scene.world
    finally:
        emulator.close()


def test_the_next_scenario_waits_while_a_hold_holds() -> None:
    scene = two_scenarios()
    robot_turn = [True]
    scene.add_hold(lambda: robot_turn[0])
    cut = scene._episodes[0].end_frame
    old = scene.world
    for k in range(cut - 1, cut + 5):  # the person's tail is over, the robot's turn is not
        scene.render(k)
        assert scene.world is old, k
    robot_turn[0] = False
    scene.render(cut + 5)
    assert scene.world is not old
    assert scene._episodes[1].start_frame == cut + 5  # the next scenario starts from there


def test_the_arm_holds_the_scene_while_it_moves_and_a_while_after(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The emulator's reported state is replaced by a moving one (its motion is tested
    above): what is tested is the binding's hold on the scene's cut."""
    monkeypatch.setattr(arm_binding, "STILL_BEFORE_NEXT_S", 0.3)
    scene = still_scene(fps=5, scale=0.25)
    emulator = MyCobot280Emulator(EmulatorConfig(initial_angles=OBSERVATION_ANGLES))
    try:
        binding = bind_arm(scene, emulator)
        scene.render(0)
        assert not binding.busy()
        still = emulator.snapshot()
        monkeypatch.setattr(emulator, "snapshot", lambda: replace(still, moving=True))
        scene.render(1)
        assert binding.busy()
        monkeypatch.setattr(emulator, "snapshot", lambda: still)
        scene.render(2)
        assert binding.busy()  # still, but not for long enough
        time.sleep(0.35)
        assert not binding.busy()
    finally:
        emulator.close()


def test_without_an_arm_the_scene_cuts_when_the_tail_ends() -> None:
    scene = two_scenarios()
    cut = scene._episodes[0].end_frame
    scene.render(cut - 1)
    old = scene.world
    scene.render(cut)
    assert scene.world is not old


# --- a pick and place by the real pymycobot, seen in the frames ----------------------------


@dataclass
class Recorder:
    """Renders the scene as fast as it can in a thread, keeping frames and block poses."""

    scene: SimScene
    block_id: int
    frames: list[Frame] = field(default_factory=list)
    block_at: list[tuple[float, float, float]] = field(default_factory=list)
    _stop: threading.Event = field(default_factory=threading.Event)

    def run(self) -> None:
        k = 0
        while not self._stop.is_set():
            self.frames.append(self.scene.render(k))
            k += 1

    def _pose(self, _t: float) -> None:
        # A before-frame hook: under the scene's lock, so this is the pose the frame shows.
        b = self.scene.world.block(self.block_id)
        self.block_at.append((b.x, b.y, b.z))

    def start(self) -> threading.Thread:
        self.scene.add_before_frame(self._pose)
        thread = threading.Thread(target=self.run, daemon=True)
        thread.start()
        return thread

    def stop(self) -> None:
        self._stop.set()


async def test_a_pick_and_place_moves_the_block_in_the_world_and_in_the_frames() -> None:
    scene = still_scene(fps=10, scale=0.5)
    block = replace(next(b for b in scene.world if b.symbol == "5"))  # waiting in the tray
    target = (0.15, -0.06)  # free table in the work area, reachable
    arm, binding = open_scene_arm(scene, ArmConfig(kind="sim"), settings=FAST_SETTINGS, rate=50)
    recorder = Recorder(scene, block.id)
    limits = SafetyLimits.from_workspace(CAL.workspace, SafetyConfig())
    motion = MotionConfig(travel_speed=60, descend_speed=40, gripper_speed=100, clear_poll_s=0.01)
    thread = recorder.start()
    try:
        await arm.connect()
        primitives = Primitives(arm, limits, motion)
        start = time.monotonic()
        await primitives.pick(block.x * 1000, block.y * 1000, yaw_deg=math.degrees(block.yaw))
        held_frames = len(recorder.frames)
        await primitives.place(target[0] * 1000, target[1] * 1000, yaw_deg=math.degrees(block.yaw))
        took = time.monotonic() - start
        await asyncio.sleep(0.2)  # a few frames of the arm back at rest
    finally:
        recorder.stop()
        await asyncio.to_thread(thread.join, 5.0)
        await arm.close()
    world = scene.world
    moved = world.block(block.id)
    assert math.dist((moved.x, moved.y), target) < 0.006  # the world's placement noise
    assert world.held_block is None and moved.z == world.table_z
    k = scene.intrinsics
    # It was carried: lifted in the frames rendered while the arm held it, and drawn there:
    # towards its lifted top the camera sees something well above the table.
    lifted = [i for i, (_, _, z) in enumerate(recorder.block_at) if z > world.table_z + 0.04]
    assert lifted and lifted[0] <= held_frames
    x, y, z = recorder.block_at[lifted[len(lifted) // 2]]
    (u, v), depth_top = CAL.base_to_pixel(np.array([x, y, z + block.height]), k)
    seen = recorder.frames[lifted[len(lifted) // 2]].depth[round(float(v)), round(float(u))]
    # The emulator moves the arm on its own thread, so the pose sampled before a frame can be
    # a few millimetres off what that frame shows on a busy machine; the table along this ray
    # lies more than 60 mm beyond the lifted top, so 15 mm still tells block from table.
    assert seen / 1000.0 < float(depth_top) + 0.015
    first, last = recorder.frames[0], recorder.frames[-1]

    def shows(frame: Frame, x: float, y: float, z: float) -> bool:
        """The surface seen towards base point (x, y, z) is at that point (within 4 mm)."""
        (u, v), depth = CAL.base_to_pixel(np.array([x, y, z]), k)
        seen = float(frame.depth[round(float(v)), round(float(u))]) / 1000.0
        return abs(seen - float(depth)) < 0.004

    top, table = block.height, 0.0
    assert shows(first, block.x, block.y, top) and shows(first, *target, table)
    assert shows(last, block.x, block.y, table) and shows(last, *target, top)
    # Simulated time ran ~50× faster than the wall clock, the same for arm and frames.
    sim_s = recorder.frames[-1].timestamp - recorder.frames[0].timestamp
    assert sim_s > 3.0 * took
    assert binding.emulator.snapshot().angles == pytest.approx(OBSERVATION_ANGLES, abs=1.5)
