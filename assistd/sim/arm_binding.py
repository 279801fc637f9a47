"""The emulated arm in a running simulation: bound to the world, on its clock, in its frames.

:func:`bind_arm` wires a :class:`~assistd.sim.firmware.MyCobot280Emulator` (usually a
:class:`~assistd.arms.sim.SimArm`'s) to a :class:`~assistd.sim.scene.SimScene`:

* **world** — :class:`~assistd.arms.sim.WorldHooks` on the scene's world, under the
  scene's lock: closing the gripper over a block grasps it, the block travels with the tool,
  opening drops it (with the world's placement noise), fingers and a carried block push
  neighbours. When the scene cuts to its next scenario the hooks move to the new world.
* **clock** — the emulator's motion runs on a :class:`~assistd.sim.clock.SceneClock`: the
  scene's simulated time, so an accelerated source (``camera.speed``) runs the arm as much
  faster as it runs the person, and a frame at simulated time t shows the arm where it is at
  t (to within one frame). Nothing rendering means the arm stands still.
* **turns** — the scripted person waits for the robot's turn: the scene does not cut to its
  next scenario while the arm moves, nor until it has been still for
  :data:`STILL_BEFORE_NEXT_S` of wall time. Wall time, because what the arm waits on between
  its motions (parsing, grounding, the verifying frame) takes wall time, however fast the
  simulated clock runs.
* **frames** — the arm is drawn into every frame, in the same z-buffer as the blocks and the
  person: links as cylinders between the joint origins of the 280's DH chain (forward
  kinematics of the emulator's joint angles), joints as spheres, the gripper as a box on the
  flange and two fingers opened to the jaws' current width along the closing (flange x) axis,
  reaching down to the tool point.
"""

from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from assistd.arms.mycobot import MyCobotSettings
from assistd.arms.sim import SimArm, WorldHooks, open_sim_arm
from assistd.config import ArmConfig
from assistd.sim.clock import SceneClock
from assistd.sim.firmware import ArmSnapshot, MyCobot280Emulator
from assistd.sim.primitives import BGR, Box, Cylinder, Primitive, Sphere
from assistd.sim.scene import SimScene
from assistd.sim.world import World

STILL_BEFORE_NEXT_S = 2.0
"""Wall seconds the arm must have been still before the person starts the next scenario."""


@dataclass(frozen=True, slots=True)
class ArmLook:
    """Sizes (metres) and colours (BGR) of the drawn arm: roughly the 280's."""

    base_radius: float = 0.045
    base_height: float = 0.09
    link_radii: tuple[float, ...] = (0.028, 0.022, 0.02, 0.019, 0.019, 0.017)
    """Segment i joins DH origin i to origin i + 1 (base → shoulder … wrist → flange)."""
    joint_radius: float = 0.024
    gripper_size: tuple[float, float, float] = (0.046, 0.034, 0.06)
    """The gripper body in the flange frame: along the closing axis, across, along the tool."""
    finger_size: tuple[float, float] = (0.008, 0.016)
    """A finger's thickness along the closing axis and width across (the world's fingers)."""
    finger_length: float = 0.035
    body: BGR = (222, 222, 216)
    joint: BGR = (96, 96, 100)
    gripper: BGR = (52, 52, 56)
    finger: BGR = (70, 70, 74)


def arm_primitives(
    snapshot: ArmSnapshot,
    *,
    tool_offset_mm: tuple[float, float, float],
    max_width_mm: float,
    look: ArmLook | None = None,
) -> list[Primitive]:
    """The arm at ``snapshot`` as render primitives in the base frame (metres)."""
    lk = look or ArmLook()
    points = [np.asarray(p, dtype=np.float64) / 1000.0 for p in snapshot.joint_points]
    prims: list[Primitive] = [
        Cylinder((0.0, 0.0, 0.0), (0.0, 0.0, lk.base_height), lk.base_radius, lk.body, sides=18)
    ]
    for i, (a, b) in enumerate(itertools.pairwise(points)):
        if float(np.linalg.norm(b - a)) > 1e-6:
            radius = lk.link_radii[min(i, len(lk.link_radii) - 1)]
            prims.append(Cylinder(_v(a), _v(b), radius, lk.body, sides=12))
    prims.extend(Sphere(_v(p), lk.joint_radius, lk.joint) for p in points[1:-1])
    flange = snapshot.flange.matrix()
    rotation = flange[:3, :3]
    origin = flange[:3, 3] / 1000.0
    # Box.rotation is the 3×3 matrix whose columns are the box's axes, given row by row.
    axes = (_v(rotation[0]), _v(rotation[1]), _v(rotation[2]))
    length = lk.gripper_size[2]
    body = origin + rotation[:, 2] * length / 2
    prims.append(Box(_v(body), lk.gripper_size, lk.gripper, 0.0, axes))
    tool_z = tool_offset_mm[2] / 1000.0
    opening = snapshot.gripper_value / 100.0 * max_width_mm / 1000.0
    thick, wide = lk.finger_size
    for sign in (-1.0, 1.0):
        centre = origin + rotation @ np.array(
            [sign * (opening / 2 + thick / 2), 0.0, tool_z - lk.finger_length / 2]
        )
        prims.append(Box(_v(centre), (thick, wide, lk.finger_length), lk.finger, 0.0, axes))
    return prims


def _v(a: npt.NDArray[np.float64]) -> tuple[float, float, float]:
    return (float(a[0]), float(a[1]), float(a[2]))


@dataclass(eq=False)
class ArmBinding:
    """What :func:`bind_arm` set up: the hooks, the clock, and the primitive source."""

    scene: SimScene
    emulator: MyCobot280Emulator
    hooks: WorldHooks
    clock: SceneClock
    look: ArmLook
    _moved_at: float = field(default=-float("inf"), init=False)
    """Wall time (monotonic) at which a frame last saw the arm moving."""

    def watch(self, _t: float) -> None:
        """A before-frame hook: note when the arm moves."""
        if self.emulator.snapshot().moving:
            self._moved_at = time.monotonic()

    def busy(self) -> bool:
        """The scene's hold: the robot's turn is not over (see the module docstring)."""
        return time.monotonic() - self._moved_at < STILL_BEFORE_NEXT_S

    def primitives(self, t: float) -> list[Primitive]:
        """The scene's primitive source: the arm as it is now (``t``: the frame's time)."""
        config = self.emulator.config
        return arm_primitives(
            self.emulator.snapshot(),
            tool_offset_mm=config.gripper_tcp_offset_mm,
            max_width_mm=config.gripper_max_width_mm,
            look=self.look,
        )

    def rebind(self, world: World) -> None:
        """The scene cut to a new world (its on-new-world hook, run under its lock)."""
        self.hooks.world = world


def bind_arm(
    scene: SimScene,
    emulator: MyCobot280Emulator,
    *,
    rate: float = 1.0,
    look: ArmLook | None = None,
) -> ArmBinding:
    """Bind ``emulator`` to ``scene`` (see the module docstring); ``rate`` is the frame
    source's pacing (``camera.speed``: simulated seconds per wall second)."""
    hooks = WorldHooks(
        scene.world, max_width_mm=emulator.config.gripper_max_width_mm, lock=scene.lock
    )
    clock = SceneClock(scene.fps, rate)
    binding = ArmBinding(scene, emulator, hooks, clock, look or ArmLook())
    with scene.lock:
        clock.on_frame(scene.time(max(scene.last_frame, 0)))
        scene.add_before_frame(clock.on_frame)
        scene.add_before_frame(binding.watch)
        scene.add_hold(binding.busy)
        scene.add_on_new_world(binding.rebind)
        scene.add_primitive_source(binding.primitives)
        emulator.set_hooks(hooks)
    emulator.set_clock(clock)
    return binding


def open_scene_arm(
    scene: SimScene,
    config: ArmConfig | None = None,
    *,
    settings: MyCobotSettings | None = None,
    rate: float = 1.0,
    look: ArmLook | None = None,
) -> tuple[SimArm, ArmBinding]:
    """A (not yet connected) sim arm whose emulator is bound to ``scene``."""
    arm = open_sim_arm(config, settings=settings)
    try:
        binding = bind_arm(scene, arm.emulator, rate=rate, look=look)
    except BaseException:
        arm.emulator.close()
        raise
    return arm, binding
