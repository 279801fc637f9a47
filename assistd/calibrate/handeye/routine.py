"""The calibration routine: visit the poses, look at the marker, solve, report.

At each pose the arm moves (``move_to`` returns once the arm is confirmed at rest at the
target), waits ``settle_s``, reads where it says the TCP is, and the camera takes
``frames_per_pose`` fresh frames whose marker corners are averaged. A pose whose move fails
(the firmware refused it, a timeout) or whose marker is not found is dropped and reported,
and the routine goes on; a pose set left too small, degenerate or corrupted is rejected by
:func:`~assistd.calibrate.handeye.solve.check_samples`. After the solve, poses whose residual is far
above the others' (see :func:`~assistd.calibrate.handeye.solve.outliers`) are dropped once and the
solve repeated; an RMS residual still above the configured limit fails the calibration.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from assistd.arms.base import Arm, Pose
from assistd.calibrate.handeye.camera import Camera
from assistd.calibrate.handeye.marker import MarkerDetector, MarkerNotFound, MarkerSpec
from assistd.calibrate.handeye.solve import (
    Sample,
    Solution,
    check_samples,
    compare,
    outliers,
    solve,
)
from assistd.config import HandEyeConfig
from assistd.errors import ArmError, CalibrationError
from assistd.execution.safety_limits import SafetyViolation
from assistd.geometry.calibration import Calibration
from assistd.logs import get_logger

Matrix = npt.NDArray[np.float64]
log = get_logger("assistd.calibrate.handeye")


@dataclass(frozen=True)
class Dropped:
    index: int
    pose: Pose
    reason: str

    def __str__(self) -> str:
        return f"pose {self.index:2d} {self.pose}: {self.reason}"


@dataclass
class Collection:
    poses: list[Pose]
    samples: list[Sample] = field(default_factory=list)
    dropped: list[Dropped] = field(default_factory=list)


def pose_matrix_m(pose: Pose) -> Matrix:
    """A TCP pose as a 4×4 transform in metres."""
    t = pose.matrix()
    t[:3, 3] /= 1000.0
    return t


async def collect(
    arm: Arm,
    camera: Camera,
    poses: Sequence[Pose],
    detector: MarkerDetector,
    *,
    speed: int,
    settle_s: float,
    frames_per_pose: int,
    sleep: Callable[[float], Awaitable[None]] = asyncio.sleep,
) -> Collection:
    """Visit ``poses`` and pair each robot pose with the marker's observed pose."""
    result = Collection(list(poses))
    for i, pose in enumerate(poses):
        try:
            await arm.move_to(pose, speed)
        except SafetyViolation:
            raise
        except ArmError as exc:
            await arm.status()  # an arm that no longer answers ends the calibration
            result.dropped.append(Dropped(i, pose, f"move failed: {exc}"))
            log.warning("calibration pose unreachable", index=i, pose=str(pose), error=str(exc))
            continue
        await sleep(settle_s)
        reported = (await arm.status()).pose
        frames = await camera.frames(frames_per_pose)
        try:
            observation = await asyncio.to_thread(detector.observe, frames)
        except MarkerNotFound as exc:
            result.dropped.append(Dropped(i, pose, f"detection failed: {exc}"))
            log.warning("marker not found", index=i, pose=str(pose), reason=str(exc))
            continue
        result.samples.append(
            Sample(
                i,
                pose_matrix_m(reported),
                observation.T_cam_marker,
                observation.corners,
                observation.intrinsics,
            )
        )
        log.info(
            "calibration pose",
            index=i,
            of=len(poses),
            tcp=str(reported),
            marker_m=[round(float(v), 4) for v in observation.T_cam_marker[:3, 3]],
            reprojection_px=round(observation.reprojection_px, 3),
        )
    return result


@dataclass
class CalibrationReport:
    solution: Solution
    collection: Collection
    marker: MarkerSpec
    prior: Calibration | None = None
    truth: Matrix | None = None
    """The simulator's true T_base_camera, when known."""

    @property
    def used(self) -> int:
        return len(self.solution.residuals)

    def mount_change(self) -> tuple[float, float]:
        """Estimated against configured marker mount (mm, deg)."""
        return compare(self.solution.T_tcp_marker, self.marker.T_tcp_marker)

    def prior_change(self) -> tuple[float, float] | None:
        if self.prior is None:
            return None
        return compare(self.solution.T_base_camera, self.prior.T_base_camera)

    def truth_error(self) -> tuple[float, float] | None:
        if self.truth is None:
            return None
        return compare(self.solution.T_base_camera, self.truth)

    def summary(self) -> str:
        """One line for the provenance notes."""
        rms_mm, rms_deg = self.solution.rms()
        max_mm, max_deg = self.solution.max()
        px = self.solution.rms_px()
        dropped = len(self.collection.dropped)
        return (
            f"{self.used} poses used of {len(self.collection.poses)} visited ({dropped} dropped); "
            f"residual RMS {rms_mm:.2f} mm / {rms_deg:.3f} deg, max {max_mm:.2f} mm / "
            f"{max_deg:.3f} deg" + (f", reprojection RMS {px:.3f} px" if px is not None else "")
        )

    def __str__(self) -> str:
        s = self.solution
        lines = ["pose  translation  rotation  reprojection"]
        for r in s.residuals:
            px = f"{r.reprojection_px:8.3f} px" if r.reprojection_px is not None else "       -"
            lines.append(f"{r.index:4d}  {r.translation_mm:8.2f} mm {r.rotation_deg:7.3f}°  {px}")
        for d in self.collection.dropped:
            lines.append(f"dropped {d}")
        lines.append(self.summary())
        refine = " + reprojection refinement" if s.refined else ""
        lines.append(f"solver: {s.method}{refine}")
        t = s.T_base_camera
        lines.append(
            "camera in base: ("
            + ", ".join(f"{v * 1000:.1f}" for v in t[:3, 3])
            + ") mm; T_base_camera rows: "
            + "; ".join(" ".join(f"{v:.5f}" for v in row) for row in t[:3])
        )
        mm, deg = self.mount_change()
        lines.append(f"marker mount: {mm:.1f} mm / {deg:.2f}° from the configured one")
        change = self.prior_change()
        if change is not None:
            lines.append(
                f"change from the previous calibration: {change[0]:.1f} mm / {change[1]:.2f}°"
            )
        err = self.truth_error()
        if err is not None:
            lines.append(
                f"error against the simulator's true camera: {err[0]:.2f} mm / {err[1]:.3f}°"
            )
        return "\n".join(lines)


async def calibrate(
    arm: Arm,
    camera: Camera,
    poses: Sequence[Pose],
    marker: MarkerSpec,
    config: HandEyeConfig,
    *,
    prior: Calibration | None = None,
    truth: Matrix | None = None,
    settle_s: float | None = None,
    sleep: Callable[[float], Awaitable[None]] = asyncio.sleep,
) -> CalibrationReport:
    """Collect, check, solve, drop outliers once, and judge the fit (CalibrationError)."""
    detector = MarkerDetector(marker)
    collection = await collect(
        arm,
        camera,
        poses,
        detector,
        speed=config.speed,
        settle_s=config.settle_s if settle_s is None else settle_s,
        frames_per_pose=config.frames_per_pose,
        sleep=sleep,
    )
    samples = collection.samples
    check_samples(samples, config.min_poses, config.min_rotation_deg)
    points = marker.object_points()
    solution = solve(samples, config.method, points, refine_reprojection=config.refine)
    bad = outliers(solution, config.max_residual_mm, config.max_residual_deg)
    if bad:
        by_index = {r.index: r for r in solution.residuals}
        for i in bad:
            r = by_index[i]
            collection.dropped.append(
                Dropped(
                    i,
                    collection.poses[i],
                    f"outlier: residual {r.translation_mm:.2f} mm / {r.rotation_deg:.2f}°",
                )
            )
        samples = [s for s in samples if s.index not in bad]
        check_samples(samples, config.min_poses, config.min_rotation_deg)
        solution = solve(samples, config.method, points, refine_reprojection=config.refine)
    collection.samples = samples
    report = CalibrationReport(solution, collection, marker, prior, truth)
    rms_mm, rms_deg = solution.rms()
    log.info(
        "hand-eye solved",
        poses=report.used,
        dropped=len(collection.dropped),
        rms_mm=round(rms_mm, 3),
        rms_deg=round(rms_deg, 4),
        method=solution.method,
    )
    if rms_mm > config.max_residual_mm or rms_deg > config.max_residual_deg:
        raise CalibrationError(
            f"poor fit: residual RMS {rms_mm:.2f} mm / {rms_deg:.2f}° exceeds "
            f"handeye.max_residual_mm {config.max_residual_mm} / max_residual_deg "
            f"{config.max_residual_deg}: is the marker size right, the marker rigidly "
            "mounted, and the arm at rest when the frames are taken (handeye.settle_s)?\n"
            + str(report)
        )
    return report
