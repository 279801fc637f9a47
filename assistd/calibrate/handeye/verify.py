"""Checking a calibration by sending the gripper to points found in the image.

From the observation pose the camera looks at the table; the configured segmenter
(:mod:`assistd.perception`) finds what stands on it, and each object's top centre is taken
to the base frame with the *new* calibration (the median of its top-face pixels' 3-D points:
pixel, z-depth, intrinsics, camera-to-base). The gripper then hovers ``verify_hover_mm`` above
each, pointing down, and two errors are measured there:

* ``camera``: where the camera now sees the TCP (the marker's observed pose composed with the
  estimated mount) against the target. It needs no ground truth, so it runs on the robot: a
  held-out check, at poses the solver never saw, of the arm and the camera agreeing.
* ``truth``: where the TCP actually is against the object's true top centre (plus the hover),
  when ground truth is known (the simulator's world). This is the error a grasp would see.
"""

from __future__ import annotations

import asyncio
from collections.abc import Awaitable, Callable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from assistd.arms.base import Arm, Pose
from assistd.calibrate.handeye.camera import Camera
from assistd.calibrate.handeye.marker import MarkerDetector, MarkerNotFound
from assistd.config import Config
from assistd.errors import ArmError, CalibrationError
from assistd.execution.safety_limits import SafetyLimits
from assistd.geometry.calibration import Calibration
from assistd.geometry.kinematics import rigid_inverse as invert
from assistd.logs import get_logger
from assistd.perception.segmenter import make_segmenter
from assistd.perception.table_plane import TablePlane
from assistd.types import Frame

Matrix = npt.NDArray[np.float64]
Point = tuple[float, float, float]
log = get_logger("assistd.calibrate.handeye.verify")

_MAX_OBJECT_MM = 80.0
"""Taller than this above the table is not a table object (the arm, the marker plate)."""
_TOP_BAND_M = 0.004
"""Pixels within this of an object's top height belong to its top face."""


def table_points(
    frame: Frame, calibration: Calibration, config: Config, limits: SafetyLimits
) -> list[Point]:
    """Top centres (base, mm) of the objects the segmenter finds, inside the envelope,
    nearest the work area's centre first."""
    segmenter = make_segmenter(config.perception, TablePlane.from_calibration(calibration))
    depth = frame.depth_m()
    table_z = calibration.table_z
    points: list[Point] = []
    for instance in segmenter.segment(frame):
        mask = cv2.erode(instance.mask.astype(np.uint8), np.ones((3, 3), np.uint8))
        vv, uu = np.nonzero(mask.astype(bool) & (depth > 0))
        if vv.size < 10:
            continue
        z_cam = depth[vv, uu].astype(np.float64)
        pts = calibration.pixel_to_base(uu, vv, z_cam, frame.intrinsics)
        heights = pts[:, 2] - table_z
        top = heights >= float(np.percentile(heights, 90)) - _TOP_BAND_M
        x, y, z = (v * 1000.0 for v in _top_centre(pts[top]))
        if not 0 < z - table_z * 1000.0 < _MAX_OBJECT_MM:
            continue
        if not limits.envelope.contains_xy(x / 1000.0, y / 1000.0):
            continue
        points.append((x, y, z))
    cx, cy = calibration.workspace.regions.work_area.centre
    points.sort(key=lambda p: (p[0] - cx * 1000) ** 2 + (p[1] - cy * 1000) ** 2)
    return points


def _top_centre(points: Matrix) -> Point:
    """The middle of a top face's x and y extents (1st to 99th percentile), at its median
    height.

    Not the mean or median of its points: nearer parts of the face cover more pixels, so they
    lean towards the camera (by ~1.7 mm on the simulator's blocks at 0.5 m; the extents, by
    ~1 mm, from the side face's top edge that falls in the top height band)."""
    lo = np.percentile(points[:, :2], 1, axis=0)
    hi = np.percentile(points[:, :2], 99, axis=0)
    return (
        float(lo[0] + hi[0]) / 2,
        float(lo[1] + hi[1]) / 2,
        float(np.median(points[:, 2])),
    )


@dataclass(frozen=True)
class VerifyPoint:
    target: Point
    """Where the TCP was sent (the detected top centre plus the hover), base mm."""
    reached: Pose
    camera_mm: float | None
    truth_mm: float | None
    truth_xy_mm: float | None

    def __str__(self) -> str:
        x, y, z = self.target
        parts = [f"target ({x:.1f}, {y:.1f}, {z:.1f}) mm"]
        parts.append(
            f"camera sees the TCP {self.camera_mm:.2f} mm off"
            if self.camera_mm is not None
            else "marker not seen"
        )
        if self.truth_mm is not None and self.truth_xy_mm is not None:
            parts.append(
                f"true error {self.truth_mm:.2f} mm ({self.truth_xy_mm:.2f} mm on the table)"
            )
        return ", ".join(parts)


@dataclass
class VerifyReport:
    points: list[VerifyPoint]
    limit_mm: float

    def worst(self) -> float | None:
        """The largest error: true where known, else as the camera sees it."""
        errors = [p.truth_mm if p.truth_mm is not None else p.camera_mm for p in self.points]
        known = [e for e in errors if e is not None]
        return max(known) if known else None

    @property
    def ok(self) -> bool:
        worst = self.worst()
        return worst is not None and worst <= self.limit_mm

    def __str__(self) -> str:
        lines = [f"verify {i}: {p}" for i, p in enumerate(self.points)]
        worst = self.worst()
        verdict = "ok" if self.ok else "FAILED"
        lines.append(
            f"verification {verdict}: {len(self.points)} points, worst error "
            + (f"{worst:.2f} mm" if worst is not None else "unknown")
            + f" (limit {self.limit_mm:g} mm)"
        )
        return "\n".join(lines)


async def verify(
    arm: Arm,
    camera: Camera,
    calibration: Calibration,
    T_tcp_marker: Matrix,
    detector: MarkerDetector,
    config: Config,
    limits: SafetyLimits,
    *,
    truth_points: Callable[[], Sequence[Point]] | None = None,
    settle_s: float | None = None,
    sleep: Callable[[float], Awaitable[None]] = asyncio.sleep,
) -> VerifyReport:
    """Hover over up to ``handeye.verify_points`` detected objects and measure the errors."""
    h = config.handeye
    settle = h.settle_s if settle_s is None else settle_s
    await arm.home(h.speed)
    await sleep(settle)
    frame = (await camera.frames(1))[0]
    found = await asyncio.to_thread(table_points, frame, calibration, config, limits)
    if not found:
        raise CalibrationError(
            "verification: no objects found on the table to move to: put a few blocks in "
            "the work area"
        )
    marker_tcp = invert(T_tcp_marker)
    results: list[VerifyPoint] = []
    for x, y, z in found[: h.verify_points]:
        target = Pose.down(x, y, z + h.verify_hover_mm, config.arm.gripper_yaw_deg)
        try:
            limits.check_pose(target, "verification point")
            await arm.move_to(target, h.speed)
        except ArmError as exc:
            log.warning("verification point skipped", target=str(target), error=str(exc))
            continue
        await sleep(settle)
        reached = (await arm.status()).pose
        camera_mm = None
        try:
            seen = await asyncio.to_thread(detector.observe, await camera.frames(h.frames_per_pose))
            tcp = calibration.T_base_camera @ seen.T_cam_marker @ marker_tcp
            camera_mm = float(np.linalg.norm(tcp[:3, 3] * 1000.0 - target.as_list()[:3]))
        except MarkerNotFound as exc:
            log.warning("verification: marker not seen", target=str(target), reason=str(exc))
        truth_mm = truth_xy = None
        if truth_points is not None:
            true = np.array(truth_points(), dtype=np.float64)
            if true.size:
                nearest = true[int(np.argmin(np.linalg.norm(true[:, :2] - (x, y), axis=1)))]
                goal = nearest + np.array([0.0, 0.0, h.verify_hover_mm])
                at = np.array(reached.as_list()[:3])
                truth_mm = float(np.linalg.norm(at - goal))
                truth_xy = float(np.linalg.norm(at[:2] - goal[:2]))
        point = VerifyPoint((target.x, target.y, target.z), reached, camera_mm, truth_mm, truth_xy)
        log.info("verification point", result=str(point))
        results.append(point)
    await arm.home(h.speed)
    if not results:
        raise CalibrationError("verification: none of the detected points could be reached")
    return VerifyReport(results, h.verify_max_error_mm)
