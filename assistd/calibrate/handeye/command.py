"""``assistd calibrate``: everything between the config file and the written calibration.

With ``arm.kind = "sim"`` and ``camera.kind = "sim"`` it runs in the simulator
(:mod:`assistd.calibrate.handeye.sim`): the emulated arm at ``camera.speed`` times real time, the
scene rendered at the calibrated camera pose, which is then the truth the result is compared
with. With ``mycobot`` and a ``realsense`` (or recording) camera it runs on the robot: the
arm goes to the observation pose first and returns there at the end; every pose is checked
against the workspace envelope and the minimum height before anything moves.
"""

from __future__ import annotations

import asyncio
import contextlib
from dataclasses import dataclass, field, replace
from pathlib import Path

from assistd.arms.base import Arm, Pose
from assistd.arms.mycobot import MyCobotSettings
from assistd.calibrate.handeye.camera import Camera, SourceCamera
from assistd.calibrate.handeye.marker import MarkerDetector, MarkerSpec
from assistd.calibrate.handeye.poses import PosePlan, check_poses, generate_poses, load_poses
from assistd.calibrate.handeye.result import write_camera_to_base
from assistd.calibrate.handeye.routine import CalibrationReport, calibrate
from assistd.calibrate.handeye.verify import VerifyReport, verify
from assistd.config import Config, SimCamera
from assistd.errors import ConfigError
from assistd.execution.safety_limits import SafetyLimits
from assistd.geometry.calibration import Calibration, load_calibration
from assistd.logs import get_logger

log = get_logger("assistd.calibrate.handeye")


@dataclass
class CalibrateOutcome:
    report: CalibrationReport
    path: Path
    poses: list[Pose]
    verification: VerifyReport | None = None
    notes: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.verification is None or self.verification.ok

    def __str__(self) -> str:
        lines = [*self.notes, str(self.report), f"wrote {self.path}"]
        if self.verification is not None:
            lines.append(str(self.verification))
        return "\n".join(lines)


def _prior(config: Config) -> Calibration:
    c = config.calibration
    override = c.intrinsics_override
    if isinstance(config.camera, SimCamera):
        override = override or "intrinsics.json"  # as the simulated source renders
    return load_calibration(c.dir, c.camera_to_base, c.workspace, override)


def _check_kinds(config: Config) -> bool:
    """True for the simulator; ConfigError for combinations that cannot calibrate."""
    arm, camera = config.arm.kind, config.camera.kind
    if arm == "none":
        raise ConfigError(
            "arm.kind = 'none': a hand-eye calibration needs an arm that moves "
            "('mycobot', or 'sim' with camera.kind = 'sim')"
        )
    if (arm == "sim") != (camera == "sim"):
        raise ConfigError(
            f"arm.kind = {arm!r} with camera.kind = {camera!r}: the simulator calibrates only "
            "with both 'sim' (its camera sees its arm), the robot with neither"
        )
    return arm == "sim"


async def run_calibration(
    config: Config, *, poses: int | None = None, out: Path | None = None, verify_after: bool = False
) -> CalibrateOutcome:
    """Calibrate as the config says; AssistdError (ConfigError, CalibrationError, ArmError)
    with a clear message otherwise."""
    simulated = _check_kinds(config)
    h = config.handeye
    if h.speed > config.safety.max_speed:
        raise ConfigError(
            f"handeye.speed {h.speed} exceeds safety.max_speed {config.safety.max_speed}"
        )
    if poses is not None:
        h = h.model_copy(update={"poses": poses})
        config = config.model_copy(update={"handeye": h})
    if h.poses_file is None and h.poses < h.min_poses:
        raise ConfigError(
            f"--poses {h.poses} is fewer than handeye.min_poses ({h.min_poses}): the solve "
            "would be refused after the arm had moved"
        )
    prior = _prior(config)
    limits = SafetyLimits.from_workspace(prior.workspace, config.safety)
    marker = MarkerSpec.from_config(h.marker)
    settings = MyCobotSettings()
    path = out or config.calibration.dir / config.calibration.camera_to_base
    notes: list[str] = []
    async with contextlib.AsyncExitStack() as stack:
        arm: Arm
        camera: Camera
        truth = None
        truth_points = None
        settle_s = h.settle_s
        if simulated:
            from assistd.calibrate.handeye.sim import open_sim_rig

            assert isinstance(config.camera, SimCamera)
            speed = config.camera.speed
            rig = open_sim_rig(
                prior,
                marker,
                arm_config=config.arm,
                settings=settings,
                scenario=config.camera.scenario,
                seed=config.camera.seed,
                speed=speed,
            )
            stack.push_async_callback(rig.close)
            await rig.arm.connect()
            arm, camera, truth = rig.arm, rig.camera, prior.T_base_camera
            truth_points = rig.true_points_mm
            settle_s = h.settle_s / speed
            true_file = prior.directory / config.calibration.camera_to_base
            notes.append(
                f"simulator: arm emulator at {speed:g}× real time, scenario "
                f"{config.camera.scenario!r}; the true camera is {true_file}"
            )
        else:
            from assistd.arms.factory import connected_arm
            from assistd.sources.factory import open_source

            arm = await stack.enter_async_context(connected_arm(config))
            source = open_source(config)
            await source.start()
            stack.push_async_callback(source.stop)
            camera = SourceCamera(source)
            await arm.home(h.speed)
        start = (await arm.status()).pose
        intrinsics = (await camera.frames(1))[0].intrinsics
        if h.poses_file is not None:
            visit = load_poses(h.poses_file, limits)
            notes.append(f"{len(visit)} poses from {h.poses_file}")
        else:
            plan = PosePlan(
                h.poses,
                h.height_mm,
                h.tilt_deg,
                h.yaw_deg,
                yaw_centre_deg=config.arm.gripper_yaw_deg,
                tool_offset_mm=settings.tool_offset_mm,
                seed_angles=settings.home_angles,
                seed=h.seed,
            )
            reach = prior.workspace.arm_reach_m
            visit = await asyncio.to_thread(
                generate_poses,
                plan,
                limits,
                marker,
                prior,
                intrinsics,
                None if reach is None else reach * 1000.0,
                start,
            )
            notes.append(f"{len(visit)} poses generated (seed {h.seed})")
        check_poses(visit, limits, "calibration poses")
        try:
            report = await calibrate(
                arm, camera, visit, marker, h, prior=prior, truth=truth, settle_s=settle_s
            )
        except BaseException:
            with contextlib.suppress(Exception):
                await arm.home(h.speed)  # best effort: the failure is what gets reported
            raise
        await arm.home(h.speed)
        write_camera_to_base(path, report)
        if (path.parent / config.calibration.workspace).is_file():
            # Read it back as the daemon will (with the workspace beside it).
            load_calibration(path.parent, path.name, config.calibration.workspace)
        log.info("calibration written", path=str(path), summary=report.summary())
        verification = None
        if verify_after:
            estimate = replace(prior, T_base_camera=report.solution.T_base_camera)
            verification = await verify(
                arm,
                camera,
                estimate,
                report.solution.T_tcp_marker,
                MarkerDetector(marker),
                config,
                limits,
                truth_points=truth_points,
                settle_s=settle_s,
            )
    return CalibrateOutcome(report, path, list(visit), verification, notes)
