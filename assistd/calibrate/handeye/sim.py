"""The calibration in the simulator: the emulated arm carrying a rendered marker.

:func:`open_sim_rig` starts the firmware emulator (driven, as on the robot, by the real
``pymycobot.MyCobot280`` through :class:`~assistd.arms.sim.SimArm`) and a
:class:`~assistd.sim.scene.SimScene` of the configured scenario with the person kept away
(no gestures). A primitive source reads the emulator's current TCP every frame and draws the
marker there as a :class:`~assistd.sim.primitives.TexturedQuad`, at the rig's *true* mount, which
may differ from the configured one (the solver estimates it). The camera renders at the true
camera pose: the calibration the scene was built with, the one a calibration must recover.

The emulator's clock runs ``speed`` times real time (the config's ``camera.speed``), so a
calibration of fifteen poses takes seconds; frames carry the renderer's full noise.
"""

from __future__ import annotations

import asyncio
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from assistd.arms.mycobot import MyCobotSettings
from assistd.arms.sim import SimArm, open_sim_arm
from assistd.calibrate.handeye.marker import MarkerSpec
from assistd.config import ArmConfig
from assistd.geometry.calibration import Calibration
from assistd.sim.primitives import Primitive, TexturedQuad
from assistd.sim.scenarios import get_scenario
from assistd.sim.scene import SimScene
from assistd.sim.sensor_noise import NoiseModel
from assistd.types import Frame

Matrix = npt.NDArray[np.float64]


class RateClock:
    """A monotonic clock running ``rate`` times as fast as real time (the emulator's)."""

    def __init__(self, rate: float = 1.0) -> None:
        self._lock = threading.Lock()
        self._real = time.monotonic()
        self._at = self._real
        self.rate = rate

    def __call__(self) -> float:
        with self._lock:
            return self._at + self.rate * (time.monotonic() - self._real)


class MarkerSource:
    """A scene primitive source: the marker at the emulator's current TCP."""

    def __init__(self, arm: SimArm, marker: MarkerSpec, mount: Matrix, px_per_cell: int = 32):
        self.arm = arm
        self.mount = mount
        """4×4 metres: the true marker frame in the TCP frame."""
        self.enabled = True
        """False hides the marker (a covered marker, for tests of dropped detections)."""
        self._texture = marker.image(px_per_cell)
        h = marker.plate_m / 2
        self._plate = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])

    def __call__(self, _t: float) -> Sequence[Primitive]:
        if not self.enabled:
            return []
        tcp = self.arm.emulator.snapshot().tcp.matrix()
        tcp[:3, 3] /= 1000.0
        pose = tcp @ self.mount
        c = self._plate @ pose[:3, :3].T + pose[:3, 3]
        corners = tuple((float(p[0]), float(p[1]), float(p[2])) for p in c)
        return [TexturedQuad((corners[0], corners[1], corners[2], corners[3]), self._texture)]


class SceneCamera:
    """A :class:`~assistd.calibrate.handeye.camera.Camera` rendering the scene's next frames (in a
    worker thread, so the loop keeps polling the arm)."""

    def __init__(self, scene: SimScene) -> None:
        self.scene = scene
        self._next = 0

    def __str__(self) -> str:
        return f"SimCamera({self.scene.scenario.id})"

    async def frames(self, count: int) -> list[Frame]:
        out = []
        for _ in range(count):
            k = self._next
            self._next += 1
            out.append(await asyncio.to_thread(self.scene.render, k))
        return out


@dataclass
class SimRig:
    arm: SimArm
    scene: SimScene
    camera: SceneCamera
    marker: MarkerSource
    truth: Calibration
    """The calibration the camera renders with: what a calibration must recover."""

    def true_points_mm(self) -> list[tuple[float, float, float]]:
        """The blocks' top centres (base, mm): ground truth for verification."""
        with self.scene.lock:
            blocks = list(self.scene.world.blocks.values())
        return [(b.x * 1000.0, b.y * 1000.0, b.top_z * 1000.0) for b in blocks]

    async def close(self) -> None:
        await self.arm.close()


def open_sim_rig(
    truth: Calibration,
    marker: MarkerSpec,
    *,
    arm_config: ArmConfig | None = None,
    settings: MyCobotSettings | None = None,
    scenario: str = "demo",
    seed: int = 0,
    speed: float = 1.0,
    true_mount: Matrix | None = None,
    noise: NoiseModel | None = None,
) -> SimRig:
    """The emulated arm (not yet connected) and the scene with the marker on the gripper."""
    settings = settings or MyCobotSettings()
    if speed > 1.0:
        # An accelerated arm covers more ground between two polls: poll (and settle) faster.
        settings = settings.model_copy(
            update={
                "poll_interval_s": min(settings.poll_interval_s, 0.02),
                "stall_s": min(settings.stall_s, 0.2),
                "gripper_settle_s": min(settings.gripper_settle_s, 0.05),
            }
        )
    arm = open_sim_arm(
        arm_config or ArmConfig(kind="sim"), settings=settings, clock=RateClock(speed)
    )
    scene = SimScene(
        get_scenario(scenario, truth), steps=(), seed=seed, calibration=truth, noise=noise
    )
    source = MarkerSource(arm, marker, marker.T_tcp_marker if true_mount is None else true_mount)
    scene.add_primitive_source(source)
    return SimRig(arm, scene, SceneCamera(scene), source, truth)
