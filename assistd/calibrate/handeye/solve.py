"""Camera-to-base from (robot pose, marker pose) pairs: checks, OpenCV's solver, residuals.

The eye-to-hand chain: the camera stands still in the base frame and the marker rides on the
gripper, so at every pose ``i``::

    T_cam_marker[i] · T_marker_tcp = T_cam_base · T_base_tcp[i]          (both are T_cam_tcp)

which is OpenCV's robot-world/hand-eye equation ``cTw · wTb = cTg · gTb`` with its "world"
the marker, its "gripper" the robot base and its "base" the TCP. The default solver is
therefore ``cv2.calibrateRobotWorldHandEye`` (``shah``; ``li`` also offered), fed the
measured poses as they are, with no inversion: it uses every pose once (no choice of motion
pairs) and estimates the marker's mount on the gripper together with the camera, so the mount
needs to be known only roughly (for planning where the marker will be seen). The classic
``cv2.calibrateHandEye`` (``tsai``, ``park``, ``horaud``, ``andreff``, ``daniilidis``) solves
the eye-in-hand ``AX = XB``; in eye-to-hand form it is given the *inverted* robot poses
(``T_tcp_base``) and returns ``T_base_cam``; the mount is then the mean of the per-pose
``T_tcp_base · T_base_cam · T_cam_marker``.

The closed-form result is optionally refined by Levenberg–Marquardt on the marker corners'
reprojection error over all poses (both transforms, 12 parameters): the maximum-likelihood
estimate when the corners carry the noise. Residuals are per pose: the predicted marker pose
``T_cam_base · T_base_tcp · T_tcp_marker`` against the observed one, in millimetres and
degrees, plus the corners' reprojection error in pixels.

Rejected with :class:`~assistd.errors.CalibrationError` before solving: too few poses,
non-finite or non-rigid matrices, duplicate robot poses, and orientations that do not spread
about two independent axes (the rotation part of the problem is then degenerate).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

import cv2
import numpy as np
import numpy.typing as npt

from assistd.calibrate.handeye.marker import project
from assistd.calibrate.handeye.poses import DUPLICATE_DEG, DUPLICATE_MM
from assistd.errors import CalibrationError
from assistd.geometry.kinematics import rigid_inverse as invert
from assistd.geometry.kinematics import rotation_between_deg
from assistd.types import Intrinsics

Matrix = npt.NDArray[np.float64]
Method = Literal["shah", "li", "tsai", "park", "horaud", "andreff", "daniilidis"]

ROBOT_WORLD_METHODS: dict[str, int] = {
    "shah": cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH,
    "li": cv2.CALIB_ROBOT_WORLD_HAND_EYE_LI,
}
HAND_EYE_METHODS: dict[str, int] = {
    "tsai": cv2.CALIB_HAND_EYE_TSAI,
    "park": cv2.CALIB_HAND_EYE_PARK,
    "horaud": cv2.CALIB_HAND_EYE_HORAUD,
    "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS,
}
_RIGID_TOLERANCE = 1e-3
"""Max |RᵀR − I| and |det R − 1| of an input rotation (as the calibration files allow)."""


@dataclass(frozen=True, eq=False)
class Sample:
    """One valid pose: where the robot says the TCP is, and where the camera saw the marker."""

    index: int
    """The pose's position in the visited list (for reports)."""
    T_base_tcp: Matrix
    """4×4, metres."""
    T_cam_marker: Matrix
    """4×4, metres."""
    corners: Matrix | None = None
    """4×2 observed corners (undistorted pixels), for the reprojection refinement."""
    intrinsics: Intrinsics | None = None


@dataclass(frozen=True)
class Residual:
    index: int
    translation_mm: float
    rotation_deg: float
    reprojection_px: float | None


@dataclass(frozen=True, eq=False)
class Solution:
    T_base_camera: Matrix
    """4×4, metres: camera colour optical frame → base."""
    T_tcp_marker: Matrix
    """4×4, metres: the estimated marker mount."""
    method: str
    refined: bool
    residuals: list[Residual] = field(default_factory=list)

    @property
    def T_camera_base(self) -> Matrix:
        return invert(self.T_base_camera)

    def rms(self) -> tuple[float, float]:
        """RMS translation (mm) and rotation (deg) residuals."""
        t = [r.translation_mm for r in self.residuals]
        a = [r.rotation_deg for r in self.residuals]
        return float(np.sqrt(np.mean(np.square(t)))), float(np.sqrt(np.mean(np.square(a))))

    def max(self) -> tuple[float, float]:
        return (
            max(r.translation_mm for r in self.residuals),
            max(r.rotation_deg for r in self.residuals),
        )

    def rms_px(self) -> float | None:
        px = [r.reprojection_px for r in self.residuals if r.reprojection_px is not None]
        return float(np.sqrt(np.mean(np.square(px)))) if px else None


# --- small geometry ------------------------------------------------------------------------


def nearest_rotation(m: Matrix) -> Matrix:
    u, _, vt = np.linalg.svd(m)
    r: Matrix = u @ vt
    if np.linalg.det(r) < 0:
        u[:, -1] *= -1
        r = u @ vt
    return r


def mean_transform(ts: Sequence[Matrix]) -> Matrix:
    """Chordal mean rotation and mean translation."""
    out = np.eye(4)
    out[:3, :3] = nearest_rotation(np.sum([t[:3, :3] for t in ts], axis=0))
    out[:3, 3] = np.mean([t[:3, 3] for t in ts], axis=0)
    return out


def _rotvec(r: Matrix) -> Matrix:
    vec, _ = cv2.Rodrigues(np.ascontiguousarray(r))
    return np.asarray(vec, dtype=np.float64).ravel()


def _exp(vec: Matrix) -> Matrix:
    r, _ = cv2.Rodrigues(np.asarray(vec, np.float64).reshape(3, 1))
    return np.asarray(r, dtype=np.float64)


def compare(a: Matrix, b: Matrix) -> tuple[float, float]:
    """Translation (mm) and rotation (deg) between two 4×4 transforms in metres."""
    return (
        float(np.linalg.norm(a[:3, 3] - b[:3, 3])) * 1000.0,
        rotation_between_deg(a, b),
    )


# --- checks --------------------------------------------------------------------------------


def _rigid_problem(t: Matrix) -> str | None:
    m = np.asarray(t, dtype=np.float64)
    if m.shape != (4, 4):
        return f"shape {m.shape}, not 4×4"
    if not np.isfinite(m).all():
        return "not finite (NaN or inf)"
    if not np.allclose(m[3], (0.0, 0.0, 0.0, 1.0), atol=1e-9):
        return f"last row {m[3].tolist()} is not [0, 0, 0, 1]"
    r = m[:3, :3]
    err = float(np.abs(r.T @ r - np.eye(3)).max())
    if err > _RIGID_TOLERANCE:
        return f"not a rotation (max |RᵀR − I| = {err:.3g})"
    det = float(np.linalg.det(r))
    if abs(det - 1.0) > _RIGID_TOLERANCE:
        return f"not a rotation (determinant {det:.4f}: a reflection)"
    return None


def rotation_spread_deg(rotations: Sequence[Matrix]) -> tuple[float, float, float]:
    """How far the orientations spread about their three principal axes (degrees, largest
    first): the range of their rotation vectors relative to the mean orientation."""
    mean = nearest_rotation(np.sum(rotations, axis=0))
    vecs = np.degrees(np.array([_rotvec(r @ mean.T) for r in rotations]))
    centred = vecs - vecs.mean(axis=0)
    _, _, vt = np.linalg.svd(centred, full_matrices=True)
    proj = centred @ vt.T
    spans = proj.max(axis=0) - proj.min(axis=0)
    return float(spans[0]), float(spans[1]), float(spans[2])


def check_samples(samples: Sequence[Sample], min_poses: int, min_rotation_deg: float) -> None:
    """Reject a pose set the solver cannot use, saying why (CalibrationError)."""
    if len(samples) < min_poses:
        raise CalibrationError(
            f"only {len(samples)} valid poses, at least {min_poses} are needed "
            "(handeye.min_poses): see the dropped poses above, or visit more (--poses)"
        )
    for s in samples:
        for name, t in (("robot pose T_base_tcp", s.T_base_tcp), ("marker pose", s.T_cam_marker)):
            problem = _rigid_problem(t)
            if problem is not None:
                raise CalibrationError(f"corrupted pose set: pose {s.index}: {name} is {problem}")
    for i, a in enumerate(samples):
        for b in samples[:i]:
            mm, deg = compare(a.T_base_tcp, b.T_base_tcp)
            if mm < DUPLICATE_MM and deg < DUPLICATE_DEG:
                raise CalibrationError(
                    f"corrupted pose set: poses {b.index} and {a.index} are duplicates "
                    f"({mm:.2f} mm, {deg:.2f}° apart): a duplicate adds no information and "
                    "usually means the arm did not move"
                )
    spans = rotation_spread_deg([s.T_base_tcp[:3, :3] for s in samples])
    if spans[1] < min_rotation_deg:
        raise CalibrationError(
            f"degenerate motion: the gripper's orientations span {spans[0]:.1f}° and "
            f"{spans[1]:.1f}° about their two main axes; both must reach {min_rotation_deg:g}° "
            "(handeye.min_rotation_deg): tilt the poses about more than one axis "
            "(handeye.tilt_deg, handeye.yaw_deg)"
        )


# --- solving -------------------------------------------------------------------------------


def _split(ts: Sequence[Matrix]) -> tuple[list[Matrix], list[Matrix]]:
    return [np.ascontiguousarray(t[:3, :3]) for t in ts], [
        np.ascontiguousarray(t[:3, 3].reshape(3, 1)) for t in ts
    ]


def _closed_form(samples: Sequence[Sample], method: str) -> tuple[Matrix, Matrix]:
    """(T_base_camera, T_tcp_marker) from OpenCV."""
    markers = [s.T_cam_marker for s in samples]
    robots = [s.T_base_tcp for s in samples]
    if method in ROBOT_WORLD_METHODS:
        r_w2c, t_w2c = _split(markers)
        r_b2g, t_b2g = _split(robots)  # OpenCV's gTb: the TCP → robot base, as measured
        r_b2w, t_b2w, r_g2c, t_g2c = cv2.calibrateRobotWorldHandEye(
            r_w2c, t_w2c, r_b2g, t_b2g, method=ROBOT_WORLD_METHODS[method]
        )
        cam_base = np.eye(4)
        cam_base[:3, :3], cam_base[:3, 3] = r_g2c, np.ravel(t_g2c)
        marker_tcp = np.eye(4)
        marker_tcp[:3, :3], marker_tcp[:3, 3] = r_b2w, np.ravel(t_b2w)
        return invert(cam_base), invert(marker_tcp)
    if method in HAND_EYE_METHODS:
        r_g2b, t_g2b = _split([invert(t) for t in robots])  # eye-to-hand: inverted poses
        r_t2c, t_t2c = _split(markers)
        r_c2g, t_c2g = cv2.calibrateHandEye(
            r_g2b, t_g2b, r_t2c, t_t2c, method=HAND_EYE_METHODS[method]
        )
        base_cam = np.eye(4)
        base_cam[:3, :3], base_cam[:3, 3] = r_c2g, np.ravel(t_c2g)
        mounts = [invert(s.T_base_tcp) @ base_cam @ s.T_cam_marker for s in samples]
        return base_cam, mean_transform(mounts)
    raise CalibrationError(f"unknown hand-eye method {method!r}")


def residuals(
    T_base_camera: Matrix, T_tcp_marker: Matrix, samples: Sequence[Sample], marker_points: Matrix
) -> list[Residual]:
    """Per pose: predicted against observed marker pose, and corner reprojection error."""
    cam_base = invert(T_base_camera)
    out = []
    for s in samples:
        predicted = cam_base @ s.T_base_tcp @ T_tcp_marker
        mm, deg = compare(predicted, s.T_cam_marker)
        px = None
        if s.corners is not None and s.intrinsics is not None:
            uv = project(predicted, marker_points, s.intrinsics)
            px = float(np.sqrt(np.mean(np.sum((uv - s.corners) ** 2, axis=1))))
        out.append(Residual(s.index, mm, deg, px))
    return out


def _perturb(t: Matrix, delta: Matrix) -> Matrix:
    out = np.eye(4)
    out[:3, :3] = _exp(delta[:3]) @ t[:3, :3]
    out[:3, 3] = t[:3, 3] + delta[3:]
    return out


def _reprojection(
    cam_base: Matrix, tcp_marker: Matrix, samples: Sequence[Sample], points: Matrix
) -> Matrix:
    res = []
    for s in samples:
        assert s.corners is not None and s.intrinsics is not None
        uv = project(cam_base @ s.T_base_tcp @ tcp_marker, points, s.intrinsics)
        res.append((uv - s.corners).ravel())
    return np.concatenate(res)


def refine(
    T_base_camera: Matrix,
    T_tcp_marker: Matrix,
    samples: Sequence[Sample],
    marker_points: Matrix,
    iterations: int = 30,
) -> tuple[Matrix, Matrix]:
    """Levenberg–Marquardt on the corners' reprojection error (both transforms)."""
    if any(s.corners is None or s.intrinsics is None for s in samples):
        return T_base_camera, T_tcp_marker
    cam_base, mount = invert(T_base_camera), T_tcp_marker.copy()

    def cost_of(cb: Matrix, mt: Matrix) -> Matrix:
        return _reprojection(cb, mt, samples, marker_points)

    def apply(cb: Matrix, mt: Matrix, step: Matrix) -> tuple[Matrix, Matrix]:
        return _perturb(cb, step[:6]), _perturb(mt, step[6:])

    r = cost_of(cam_base, mount)
    cost = float(r @ r)
    damping = 1e-3
    eps = np.array([1e-6] * 3 + [1e-6] * 3)
    for _ in range(iterations):
        jac = np.empty((r.size, 12))
        for j in range(12):
            step = np.zeros(12)
            step[j] = eps[j % 6]
            plus = cost_of(*apply(cam_base, mount, step))
            minus = cost_of(*apply(cam_base, mount, -step))
            jac[:, j] = (plus - minus) / (2 * eps[j % 6])
        h = jac.T @ jac
        g = jac.T @ r
        improved = False
        while damping < 1e8:
            delta = -np.linalg.solve(h + damping * np.diag(np.diag(h) + 1e-12), g)
            cb, mt = apply(cam_base, mount, delta)
            r_new = cost_of(cb, mt)
            new_cost = float(r_new @ r_new)
            if new_cost < cost:
                cam_base, mount, r = cb, mt, r_new
                improved = cost - new_cost > 1e-12 * max(cost, 1e-12)
                cost = new_cost
                damping = max(damping / 10, 1e-9)
                break
            damping *= 10
        if not improved:
            break
    return invert(cam_base), mount


def solve(
    samples: Sequence[Sample],
    method: Method,
    marker_points: Matrix,
    *,
    refine_reprojection: bool = True,
) -> Solution:
    """Solve for camera-to-base (samples must have passed :func:`check_samples`)."""
    try:
        base_cam, mount = _closed_form(samples, method)
    except cv2.error as exc:
        raise CalibrationError(f"OpenCV's hand-eye solver ({method}) failed: {exc}") from exc
    if _rigid_problem(base_cam) is not None or _rigid_problem(mount) is not None:
        raise CalibrationError(
            f"OpenCV's hand-eye solver ({method}) returned no usable transform: the pose set "
            "is degenerate"
        )
    refined = False
    if refine_reprojection:
        base_cam, mount = refine(base_cam, mount, samples, marker_points)
        refined = all(s.corners is not None for s in samples)
    base_cam[:3, :3] = nearest_rotation(base_cam[:3, :3])
    mount[:3, :3] = nearest_rotation(mount[:3, :3])
    return Solution(
        base_cam, mount, method, refined, residuals(base_cam, mount, samples, marker_points)
    )


def outliers(solution: Solution, max_mm: float, max_deg: float) -> list[int]:
    """Pose indices whose residual exceeds both the limit and 4× the median residual."""
    t = np.array([r.translation_mm for r in solution.residuals])
    a = np.array([r.rotation_deg for r in solution.residuals])
    t_lim = max(max_mm, 4.0 * float(np.median(t)))
    a_lim = max(max_deg, 4.0 * float(np.median(a)))
    return [
        r.index for r in solution.residuals if r.translation_mm > t_lim or r.rotation_deg > a_lim
    ]
