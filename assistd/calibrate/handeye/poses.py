"""The TCP poses a calibration visits: generated inside the workspace, or read from a file.

Generated poses are spread in position and in orientation: candidates are drawn in the
workspace envelope (within the arm's reach, ``height_mm`` above the table), the fingers tilted
up to ``tilt_deg`` from straight down and turned up to ``yaw_deg`` about the vertical; only
candidates the arm can reach (closed-form IK of the flange within the joint limits) and from
which the prior calibration predicts a well-seen marker (every corner in the image, facing the
camera, large enough) are kept. Farthest-point sampling then picks ``n`` of them, with 10° of
turn counting as much as 50 mm of travel, so both the positions and the rotation axes spread;
they are visited in nearest-neighbour order from where the arm starts.

A poses file is JSON, ``{"poses": [[x, y, z, rx, ry, rz], …]}`` (TCP, millimetres and degrees,
the arm's convention); it is checked here (six finite numbers each, no duplicates, inside the
envelope above the minimum height) before anything moves.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from assistd.arms.base import Angles, Pose
from assistd.calibrate.handeye.marker import MarkerSpec
from assistd.errors import ArmError, CalibrationError, ConfigError
from assistd.execution.safety_limits import SafetyLimits
from assistd.geometry.calibration import Calibration
from assistd.geometry.calibration_schema import BoxEnvelope
from assistd.geometry.kinematics import inverse_kinematics
from assistd.types import Intrinsics

Matrix = npt.NDArray[np.float64]

DUPLICATE_MM = 1.0
DUPLICATE_DEG = 0.5
"""Two poses closer than this in position and in orientation are the same pose."""
_ROTATION_WEIGHT_MM_PER_DEG = 5.0
"""In pose spreading, 10° of turn counts as 50 mm of travel."""
_MIN_RADIUS_MM = 90.0
"""Candidates keep this far from the base's axis (the arm folds onto itself closer in)."""


@dataclass(frozen=True)
class PosePlan:
    """How to generate poses (the ``[handeye]`` numbers, with the arm's geometry)."""

    count: int
    height_mm: tuple[float, float]
    tilt_deg: float
    yaw_deg: float
    yaw_centre_deg: float = 0.0
    tool_offset_mm: tuple[float, float, float] = (0.0, 0.0, 100.0)
    seed_angles: Angles = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    """IK seed (the arm's start: the observation pose)."""
    seed: int = 0
    margin_px: float = 40.0
    """Every marker corner at least this far inside the image: the white margin around it
    must be seen too, and the prior calibration may be some way off."""
    max_view_deg: float = 60.0
    """Largest angle between the marker's face normal and its line of sight."""
    min_side_px: float = 24.0
    """Smallest predicted marker edge in the image."""


def marker_view(
    tcp: Pose, marker: MarkerSpec, prior: Calibration, intrinsics: Intrinsics
) -> tuple[Matrix, float]:
    """The marker's predicted corners (4×2 px) and viewing angle (degrees) at a TCP pose."""
    t = tcp.matrix()
    t[:3, 3] /= 1000.0
    base_marker = t @ marker.T_tcp_marker
    corners = marker.object_points() @ base_marker[:3, :3].T + base_marker[:3, 3]
    uv, depth = prior.base_to_pixel(corners, intrinsics)
    if (depth <= 0).any():
        return uv, 180.0
    to_camera = prior.camera_position - base_marker[:3, 3]
    cos = float(base_marker[:3, 2] @ to_camera) / float(np.linalg.norm(to_camera))
    return uv, math.degrees(math.acos(max(-1.0, min(1.0, cos))))


def reachable(tcp: Pose, plan: PosePlan) -> bool:
    tool = np.eye(4)
    tool[:3, 3] = plan.tool_offset_mm
    flange = tcp.matrix() @ np.linalg.inv(tool)
    return inverse_kinematics(flange, plan.seed_angles) is not None


def _sees(tcp: Pose, marker: MarkerSpec, prior: Calibration, k: Intrinsics, p: PosePlan) -> bool:
    uv, angle = marker_view(tcp, marker, prior, k)
    if angle > p.max_view_deg or not np.isfinite(uv).all():
        return False
    m = p.margin_px
    inside = (uv[:, 0] >= m) & (uv[:, 0] <= k.width - 1 - m)
    inside &= (uv[:, 1] >= m) & (uv[:, 1] <= k.height - 1 - m)
    sides = np.linalg.norm(uv - np.roll(uv, -1, axis=0), axis=1)
    return bool(inside.all() and sides.min() >= p.min_side_px)


def _tilted(yaw_deg: float, tilt_axis_deg: float, tilt_deg: float) -> Matrix:
    """Fingers down, turned ``yaw_deg`` about base z, then tilted about a horizontal axis."""
    down = Pose.down(0.0, 0.0, 0.0, yaw_deg).matrix()[:3, :3]
    a = math.radians(tilt_axis_deg)
    axis = np.array([math.cos(a), math.sin(a), 0.0])
    angle = math.radians(tilt_deg)
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    tilt = np.eye(3) + math.sin(angle) * k + (1 - math.cos(angle)) * (k @ k)
    result: Matrix = tilt @ down
    return result


def generate_poses(
    plan: PosePlan,
    limits: SafetyLimits,
    marker: MarkerSpec,
    prior: Calibration,
    intrinsics: Intrinsics,
    reach_mm: float | None = None,
    start: Pose | None = None,
) -> list[Pose]:
    """``plan.count`` reachable, well-seen, spread TCP poses (see module doc); the same plan
    gives the same poses. CalibrationError when the workspace holds too few candidates."""
    rng = np.random.default_rng([plan.seed, 91])
    env = limits.envelope
    z_lo_env, z_hi_env = (v * 1000.0 for v in env.z_range)
    z_lo = max(limits.table_z_mm + plan.height_mm[0], limits.table_z_mm + limits.min_height_mm)
    z_hi = min(limits.table_z_mm + plan.height_mm[1], z_hi_env)
    z_lo = max(z_lo, z_lo_env)
    if z_lo >= z_hi:
        raise CalibrationError(
            f"handeye.height_mm {plan.height_mm} leaves no room inside the envelope's z range "
            f"{z_lo_env:.0f}…{z_hi_env:.0f} mm"
        )
    if isinstance(env, BoxEnvelope):
        box = np.array(env.min[:2]) * 1000.0, np.array(env.max[:2]) * 1000.0
    else:  # a polygon envelope: its bounding box, then contains_xy
        pts = np.asarray(env.polygon, dtype=np.float64) * 1000.0
        box = pts.min(axis=0), pts.max(axis=0)
    candidates: list[Pose] = []
    tries = 0
    wanted = max(12 * plan.count, 120)
    while len(candidates) < wanted and tries < 60 * wanted:
        tries += 1
        x, y = rng.uniform(box[0], box[1])
        radius = math.hypot(x, y)
        if radius < _MIN_RADIUS_MM or (reach_mm is not None and radius > reach_mm):
            continue
        if not env.contains_xy(x / 1000.0, y / 1000.0):
            continue
        z = float(rng.uniform(z_lo, z_hi))
        yaw = plan.yaw_centre_deg + float(rng.uniform(-plan.yaw_deg, plan.yaw_deg))
        tilt = plan.tilt_deg * math.sqrt(float(rng.uniform(0.05, 1.0)))
        rotation = _tilted(yaw, float(rng.uniform(0.0, 360.0)), tilt)
        t = np.eye(4)
        t[:3, :3] = rotation
        t[:3, 3] = (x, y, z)
        pose = Pose.from_matrix(t)
        try:
            limits.check_pose(pose, "calibration pose")
        except ArmError:
            continue
        if _sees(pose, marker, prior, intrinsics, plan) and reachable(pose, plan):
            candidates.append(pose)
    if len(candidates) < plan.count:
        raise CalibrationError(
            f"only {len(candidates)} of {tries} candidate poses are reachable with the marker "
            f"in view (wanted {plan.count}): check handeye.marker.offset_mm/rotation_deg "
            "against the camera placement, or widen handeye.height_mm / tilt_deg"
        )
    chosen = _spread(candidates, plan.count)
    return _tour(chosen, start)


def _distance(a: Pose, b: Pose) -> float:
    return a.distance_mm(b) + _ROTATION_WEIGHT_MM_PER_DEG * a.turn_deg(b)


def _spread(candidates: Sequence[Pose], count: int) -> list[Pose]:
    """Farthest-point sampling, from the candidate nearest the candidates' mean position."""
    xyz = np.array([(p.x, p.y, p.z) for p in candidates])
    first = int(np.argmin(np.linalg.norm(xyz - xyz.mean(axis=0), axis=1)))
    chosen = [first]
    nearest = np.array([_distance(candidates[first], p) for p in candidates])
    while len(chosen) < count:
        i = int(np.argmax(nearest))
        chosen.append(i)
        nearest = np.minimum(nearest, [_distance(candidates[i], p) for p in candidates])
    return [candidates[i] for i in chosen]


def _tour(poses: Sequence[Pose], start: Pose | None) -> list[Pose]:
    """Nearest-neighbour order from ``start`` (or the first pose)."""
    left = list(poses)
    order: list[Pose] = []
    here = start or left[0]
    while left:
        i = min(range(len(left)), key=lambda j: _distance(here, left[j]))
        here = left.pop(i)
        order.append(here)
    return order


# --- files ---------------------------------------------------------------------------------


def check_poses(poses: Sequence[Pose], limits: SafetyLimits, source: str) -> None:
    """Reject duplicates and poses outside the safety limits, naming the pose."""
    for i, pose in enumerate(poses):
        try:
            limits.check_pose(pose, f"{source}: pose {i}")
        except ArmError as exc:
            raise ConfigError(str(exc)) from None
        for j in range(i):
            other = poses[j]
            if pose.distance_mm(other) < DUPLICATE_MM and pose.turn_deg(other) < DUPLICATE_DEG:
                raise ConfigError(f"{source}: pose {i} duplicates pose {j} ({pose})")


def load_poses(path: Path, limits: SafetyLimits) -> list[Pose]:
    """Read and check a poses file (see module doc); ConfigError names the file and pose."""
    try:
        data: Any = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ConfigError(f"{path}: poses file not found") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read poses file: {exc}") from exc
    rows = data.get("poses") if isinstance(data, dict) else data
    if not isinstance(rows, list) or not rows:
        raise ConfigError(f'{path}: expected {{"poses": [[x, y, z, rx, ry, rz], …]}}')
    poses: list[Pose] = []
    for i, row in enumerate(rows):
        if not (
            isinstance(row, list)
            and len(row) == 6
            and all(isinstance(v, int | float) and not isinstance(v, bool) for v in row)
        ):
            raise ConfigError(f"{path}: pose {i}: expected 6 numbers [x, y, z, rx, ry, rz]")
        if not all(math.isfinite(float(v)) for v in row):
            raise ConfigError(f"{path}: pose {i}: {row} is not finite")
        poses.append(Pose(*(float(v) for v in row)))
    check_poses(poses, limits, str(path))
    return poses


def save_poses(path: Path, poses: Sequence[Pose]) -> None:
    path.write_text(
        json.dumps({"poses": [[round(v, 3) for v in p.as_list()] for p in poses]}, indent=1) + "\n",
        encoding="utf-8",
    )
