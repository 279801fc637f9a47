"""Kinematics of the myCobot 280: its DH table, forward and inverse kinematics, pose matrices.

The robot's own geometry, shared by the controller (reachability checks while grounding a
plan) and the firmware emulator (:mod:`assistd.sim.firmware`, which re-exports these names).
The standard DH table of the myCobot 280 (Elephant Robotics)::

    joint   d (mm)   a (mm)   alpha    theta offset
    1       131.22   0        +pi/2    0
    2       0        -110.4   0        -pi/2
    3       0        -96.0    0        0
    4       63.4     0        +pi/2    -pi/2
    5       75.05    0        -pi/2    +pi/2
    6       45.6     0        0        0

Poses are ``[x, y, z, rx, ry, rz]`` (millimetres, fixed-axis XYZ Euler degrees,
``R = Rz(rz)·Ry(ry)·Rx(rx)``) of the flange in the base frame. IK is the closed form of this
UR-like geometry (up to 8 solutions), each verified by FK and filtered by the joint limits.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Iterable, Sequence
from typing import Final, TypeAlias

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation, Slerp  # type: ignore[import-untyped]

JOINT_MIN_DEG: tuple[float, float, float, float, float, float] = (
    -168.0,
    -140.0,
    -150.0,
    -150.0,
    -155.0,
    -180.0,
)
JOINT_MAX_DEG: tuple[float, float, float, float, float, float] = (
    168.0,
    140.0,
    150.0,
    150.0,
    160.0,
    180.0,
)
"""The myCobot 280's joint limits (pymycobot's ``robot_info``; the firmware enforces them).

From pymycobot 4.0.7, ``pymycobot/robot_info.py``: ``RobotLimit.robot_limit["MyCobot280"]``
``angles_min`` / ``angles_max`` (the table its own ``send_angles`` checks against)."""

__all__ = [
    "DH_ALPHA_RAD",
    "DH_A_MM",
    "DH_D_MM",
    "DH_THETA_OFFSET_RAD",
    "JOINT_MAX_DEG",
    "JOINT_MIN_DEG",
    "dh_frames",
    "dh_frames_many",
    "forward_kinematics",
    "inverse_kinematics",
    "joint_origins",
    "matrix_to_pose",
    "pose_to_matrix",
    "rigid_inverse",
]

Vec = NDArray[np.float64]
Mat = NDArray[np.float64]
# Six joint angles or six coordinates, as a list or an array.
Six: TypeAlias = "Sequence[float] | NDArray[np.float64]"


DH_D_MM: Final = (131.22, 0.0, 0.0, 63.4, 75.05, 45.6)
DH_A_MM: Final = (0.0, -110.4, -96.0, 0.0, 0.0, 0.0)
DH_ALPHA_RAD: Final = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)
DH_THETA_OFFSET_RAD: Final = (0.0, -math.pi / 2, 0.0, -math.pi / 2, math.pi / 2, 0.0)

_IK_VERIFY_MM = 1e-3


def _dh(theta: float, d: float, a: float, alpha: float) -> Mat:
    ct, st, ca, sa = math.cos(theta), math.sin(theta), math.cos(alpha), math.sin(alpha)
    return np.array(
        [
            [ct, -st * ca, st * sa, a * ct],
            [st, ct * ca, -ct * sa, a * st],
            [0.0, sa, ca, d],
            [0.0, 0.0, 0.0, 1.0],
        ]
    )


def rigid_inverse(t: Mat) -> Mat:
    """Inverse of a rotation-and-translation transform: Rᵀ and −Rᵀp, a few times cheaper
    than a general inverse (IK takes a dozen per call)."""
    out = np.eye(4)
    rt = t[:3, :3].T
    out[:3, :3] = rt
    out[:3, 3] = -rt @ t[:3, 3]
    return out


def _link(i: int, theta_dh: float) -> Mat:
    return _dh(theta_dh, DH_D_MM[i], DH_A_MM[i], DH_ALPHA_RAD[i])


def dh_frames(angles_deg: Six) -> list[Mat]:
    """Base, then each DH frame after joints 1…6 (the last is the flange), 4×4 mm."""
    out = [np.eye(4)]
    for i in range(6):
        out.append(out[-1] @ _link(i, math.radians(angles_deg[i]) + DH_THETA_OFFSET_RAD[i]))
    return out


def dh_frames_many(angles_deg: NDArray[np.float64]) -> NDArray[np.float64]:
    """:func:`dh_frames` for N configurations at once (``(N, 6)`` degrees → ``(N, 7, 4, 4)``):
    the same arithmetic as arrays, for the hundred poses along a plan that the human watch's
    corridor draws."""
    q = np.radians(np.asarray(angles_deg, np.float64).reshape(-1, 6)) + DH_THETA_OFFSET_RAD
    ct, st = np.cos(q), np.sin(q)
    ca, sa = np.cos(DH_ALPHA_RAD), np.sin(DH_ALPHA_RAD)
    links = np.zeros((q.shape[0], 6, 4, 4))
    links[..., 0, 0], links[..., 0, 1], links[..., 0, 2] = ct, -st * ca, st * sa
    links[..., 1, 0], links[..., 1, 1], links[..., 1, 2] = st, ct * ca, -ct * sa
    links[..., 2, 1], links[..., 2, 2], links[..., 2, 3] = sa, ca, DH_D_MM
    links[..., 0, 3], links[..., 1, 3] = np.multiply(DH_A_MM, ct), np.multiply(DH_A_MM, st)
    links[..., 3, 3] = 1.0
    frames = np.empty((q.shape[0], 7, 4, 4))
    frames[:, 0] = np.eye(4)
    for i in range(6):
        frames[:, i + 1] = frames[:, i] @ links[:, i]
    return frames


def forward_kinematics(angles_deg: Six) -> Mat:
    """Base-to-flange transform (4×4, millimetres) for six joint angles in degrees."""
    return dh_frames(angles_deg)[-1]


def joint_origins(angles_deg: Six) -> list[tuple[float, float, float]]:
    """Origins of the base and the six DH frames in the base frame (mm): a stick figure."""
    return [(float(t[0, 3]), float(t[1, 3]), float(t[2, 3])) for t in dh_frames(angles_deg)]


def euler_xyz_matrix(rx_deg: float, ry_deg: float, rz_deg: float) -> Mat:
    """R = Rz(rz)·Ry(ry)·Rx(rx), degrees: the myCobot's fixed-axis XYZ convention (scipy's
    extrinsic ``"xyz"``)."""
    matrix: Mat = Rotation.from_euler("xyz", [rx_deg, ry_deg, rz_deg], degrees=True).as_matrix()
    return matrix


def rotation_between_deg(r_a: Mat, r_b: Mat) -> float:
    """The angle (degrees, 0–180) of the rotation taking orientation ``r_a`` to ``r_b``."""
    return float(np.degrees(Rotation.from_matrix(r_a[:3, :3].T @ r_b[:3, :3]).magnitude()))


def slerp_transform(a: Mat, b: Mat, s: float) -> Mat:
    """The 4×4 transform a fraction ``s`` of the way from ``a`` to ``b``: straight-line
    position, shortest-arc rotation (scipy's Slerp)."""
    rotations = Rotation.from_matrix(np.stack((a[:3, :3], b[:3, :3])))
    out = np.eye(4)
    out[:3, :3] = Slerp([0.0, 1.0], rotations)([s]).as_matrix()[0]
    out[:3, 3] = a[:3, 3] + s * (b[:3, 3] - a[:3, 3])
    return out


def pose_to_matrix(coords: Six) -> Mat:
    """``[x, y, z, rx, ry, rz]`` (mm, degrees) → 4×4 homogeneous transform."""
    t = np.eye(4)
    t[:3, :3] = euler_xyz_matrix(*coords[3:6])
    t[:3, 3] = coords[:3]
    return t


def matrix_to_pose(t: Mat) -> list[float]:
    """4×4 transform → ``[x, y, z, rx, ry, rz]`` (mm, degrees); inverts :func:`pose_to_matrix`.
    At gimbal lock (ry = ±90°) only rx ∓ rz is defined: rz is 0, as the firmware reports."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # scipy's "Gimbal lock detected"
        rx, ry, rz = Rotation.from_matrix(t[:3, :3]).as_euler("xyz", degrees=True)
    x, y, z = (float(v) for v in t[:3, 3])
    return [x, y, z, float(rx), float(ry), float(rz)]


def _wrap_deg(a: float) -> float:
    return (a + 180.0) % 360.0 - 180.0


def _ik_candidates(t: Mat, seed_theta6: float) -> Iterable[list[float]]:
    """Closed-form IK of the UR-like 280 geometry, in DH theta (radians); unverified."""
    # d1 and d5 enter only through the DH links (_link) used below.
    d4, d6 = DH_D_MM[3], DH_D_MM[5]
    a2, a3 = DH_A_MM[1], DH_A_MM[2]
    p05 = t @ np.array([0.0, 0.0, -d6, 1.0])
    r = math.hypot(p05[0], p05[1])
    if r < abs(d4):
        return
    t_inv = rigid_inverse(t)
    phi1, phi2 = math.atan2(p05[1], p05[0]), math.acos(d4 / r)
    for s1 in (1.0, -1.0):
        t1 = phi1 + s1 * phi2 + math.pi / 2
        c5 = (t[0, 3] * math.sin(t1) - t[1, 3] * math.cos(t1) - d4) / d6
        if abs(c5) > 1.0 + 1e-9:
            continue
        for s5 in (1.0, -1.0):
            t5 = s5 * math.acos(max(-1.0, min(1.0, c5)))
            s5v = math.sin(t5)
            if abs(s5v) < 1e-9:
                t6 = seed_theta6  # wrist singular: joint 6 is free, keep it where it is
            else:
                t6 = math.atan2(
                    (-t_inv[1, 0] * math.sin(t1) + t_inv[1, 1] * math.cos(t1)) / s5v,
                    (t_inv[0, 0] * math.sin(t1) - t_inv[0, 1] * math.cos(t1)) / s5v,
                )
            t14 = rigid_inverse(_link(0, t1)) @ t @ rigid_inverse(_link(4, t5) @ _link(5, t6))
            p13 = (t14 @ np.array([0.0, -d4, 0.0, 1.0]))[:3]
            n = float(np.linalg.norm(p13))
            c3 = (n * n - a2 * a2 - a3 * a3) / (2 * a2 * a3)
            if abs(c3) > 1.0 + 1e-9 or n < 1e-9:
                continue
            for s3 in (1.0, -1.0):
                t3 = s3 * math.acos(max(-1.0, min(1.0, c3)))
                t2 = -math.atan2(p13[1], -p13[0]) + math.asin(
                    max(-1.0, min(1.0, a3 * math.sin(t3) / n))
                )
                t34 = rigid_inverse(_link(1, t2) @ _link(2, t3)) @ t14
                t4 = math.atan2(t34[1, 0], t34[0, 0])
                yield [t1, t2, t3, t4, t5, t6]


def inverse_kinematics(
    target: Mat,
    seed_deg: Six,
    joint_min: Six = JOINT_MIN_DEG,
    joint_max: Six = JOINT_MAX_DEG,
) -> Vec | None:
    """Joint angles (deg) reaching the flange transform ``target``, nearest to ``seed_deg``.

    Every closed-form candidate is checked by forward kinematics and against the joint limits;
    None when no candidate survives (unreachable, or reachable only outside the limits).
    """
    seed = np.asarray(seed_deg, dtype=np.float64)
    seed_t6 = math.radians(seed[5]) + DH_THETA_OFFSET_RAD[5]
    low, high = np.asarray(joint_min) - 1e-9, np.asarray(joint_max) + 1e-9
    candidates: list[tuple[float, Vec]] = []
    for theta in _ik_candidates(target, seed_t6):
        q = np.array([_wrap_deg(math.degrees(theta[i] - DH_THETA_OFFSET_RAD[i])) for i in range(6)])
        # A joint may sit at +/-180; pick the representation closest to the seed.
        q = seed + np.array([_wrap_deg(v) for v in (q - seed)])
        if np.any(q < low) or np.any(q > high):
            continue
        candidates.append((float(np.sum((q - seed) ** 2)), q))
    # Verify the nearest first: the first that forward kinematics confirms is the answer, and
    # most calls need one FK instead of one per candidate (grounding calls this hundreds of
    # times per plan).
    candidates.sort(key=lambda c: c[0])
    for _, q in candidates:
        err = forward_kinematics(q) - target
        if (
            float(np.max(np.abs(err[:3, 3]))) <= _IK_VERIFY_MM
            and float(np.max(np.abs(err[:3, :3]))) <= 1e-6
        ):
            return q
    return None
