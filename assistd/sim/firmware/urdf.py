"""The emulated arm's kinematics: Elephant Robotics' URDF of the 280 JN, evaluated by ikpy.

Forward kinematics (:func:`urdf_flange`) and a numerical inverse (:func:`urdf_inverse_kinematics`)
of the vendor's model, deliberately not the controller's (:mod:`assistd.geometry.kinematics`),
so that a mistake there shows as a plan that misses this arm. See docs/firmware-emulator.md,
*Kinematics*.
"""

from __future__ import annotations

import functools
import io
import math
import warnings
import xml.etree.ElementTree as ET
from typing import Any, Final

import numpy as np
from numpy.typing import NDArray

from assistd.errors import ConfigError
from assistd.geometry.kinematics import JOINT_MAX_DEG, JOINT_MIN_DEG
from assistd.package_data import data_dir
from assistd.sim.firmware.protocol import Six

Vec = NDArray[np.float64]
Mat = NDArray[np.float64]

# The vendor's URDF (see *Kinematics* in docs/firmware-emulator.md): where its root lies below
# the firmware's base frame, and the two joint origins set to the firmware's DH lengths (xyz
# index, metres).
URDF_BASE_OFFSET_MM: Final = 25.34
_FIRMWARE_WRIST_M: Final = {"joint5_to_joint4": (2, 0.0634), "joint6_to_joint5": (1, -0.07505)}


@functools.cache
def _urdf_chain() -> Any:
    """The 280 JN's URDF as an ikpy chain, with the firmware's wrist offsets (loaded once)."""
    try:
        from ikpy.chain import Chain  # type: ignore[import-untyped]
    except ImportError:
        raise ConfigError(
            "the firmware emulator (arm.kind = \"sim\") needs ikpy: pip install 'assistd[sim]'"
        ) from None

    tree = ET.parse(data_dir("urdf") / "mycobot_280_jn.urdf")
    for joint in tree.getroot().iter("joint"):
        fix = _FIRMWARE_WRIST_M.get(joint.get("name", ""))
        origin = joint.find("origin")
        if fix is not None and origin is not None:
            xyz = [float(v) for v in origin.get("xyz", "").split()]
            xyz[fix[0]] = fix[1]
            origin.set("xyz", " ".join(repr(v) for v in xyz))
    urdf = io.BytesIO()
    tree.write(urdf)
    urdf.seek(0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # ikpy warns about the fixed root link it adds
        return Chain.from_urdf_file(
            urdf, base_elements=["joint1"], active_links_mask=[False] + [True] * 6
        )


def urdf_flange(angles_deg: Six) -> Mat:
    """The flange in the firmware's base frame (4×4, mm) by the vendor's URDF."""
    q = [0.0, *(math.radians(float(a)) for a in angles_deg)]
    t: Mat = np.array(_urdf_chain().forward_kinematics(q), dtype=np.float64)
    t[:3, 3] *= 1000.0
    t[2, 3] -= URDF_BASE_OFFSET_MM
    return t


def _urdf_frames(angles_deg: Six) -> NDArray[np.float64]:
    """The root, then each joint's child link (its z axis the joint's axis), then the flange:
    ``(7, 4, 4)`` in the firmware's base frame (mm) by the vendor's URDF; the last is
    :func:`urdf_flange`."""
    q = [0.0, *(math.radians(float(a)) for a in angles_deg)]
    frames = np.array(_urdf_chain().forward_kinematics(q, full_kinematics=True), np.float64)
    frames[:, :3, 3] *= 1000.0
    frames[:, 2, 3] -= URDF_BASE_OFFSET_MM
    return frames


# IK of the URDF chain (see *Kinematics* in docs/firmware-emulator.md). A solution must put
# urdf_flange within these of the target.
_IK_TOLERANCE_MM: Final = 0.5
_IK_TOLERANCE_DEG: Final = 0.1
# The orientation residual is this many mm times R − R_target (whose norm is about √2 times the
# angle between them): 0.1° then weighs about as much as 0.5 mm.
_IK_ROTATION_MM: Final = 200.0
# A solution from the seed this close to it (largest joint change) is taken as it is.
_IK_LOCAL_DEG: Final = 30.0
# Evaluations per solve: from the seed (the nearby solutions of a straight line or a short move
# converge in about 5), and from a table start.
_IK_SEED_NFEV: Final = 12
_IK_TABLE_NFEV: Final = 20
# A solve that ran out of evaluations this close (residual norm, mm) goes on with this many.
_IK_FINISH_MM: Final = 5.0
_IK_FINISH_NFEV: Final = 50
# Unbounded solutions at most this far outside a joint's limits are solved again bounded.
_IK_CLIP_DEG: Final = 3.0
_IK_TABLE_SIZE: Final = 4096


class _PoseError:
    """The flange's pose error at joint angles (deg) as least-squares residuals (mm: position,
    then the weighted rotation-matrix difference) with their Jacobian; one URDF FK per point."""

    def __init__(self, target: Mat) -> None:
        self.p = np.array(target[:3, 3], dtype=np.float64)
        self.r = np.array(target[:3, :3], dtype=np.float64)
        self._key = b""
        self._frames = np.empty((7, 4, 4))

    def _at(self, q: Vec) -> NDArray[np.float64]:
        key = q.tobytes()
        if key != self._key:
            self._frames, self._key = _urdf_frames(q), key
        return self._frames

    def residual(self, q: Vec) -> Vec:
        flange = self._at(q)[-1]
        turn = _IK_ROTATION_MM * (flange[:3, :3] - self.r)
        return np.concatenate([flange[:3, 3] - self.p, turn.ravel()])

    def jacobian(self, q: Vec) -> Mat:
        frames = self._at(q)
        flange = frames[-1]
        axes, origins = frames[1:7, :3, 2], frames[1:7, :3, 3]
        skew = np.zeros((6, 3, 3))
        skew[:, 0, 1], skew[:, 0, 2], skew[:, 1, 2] = -axes[:, 2], axes[:, 1], -axes[:, 0]
        skew[:, 1, 0], skew[:, 2, 0], skew[:, 2, 1] = axes[:, 2], -axes[:, 1], axes[:, 0]
        # Joint i turning by dθ about its axis ω_i through o_i moves the flange by
        # ω_i × (p − o_i) dθ and turns it by [ω_i]× R dθ.
        jac = np.empty((12, 6))
        jac[:3] = np.einsum("ijk,ik->ji", skew, flange[:3, 3] - origins)
        jac[3:] = _IK_ROTATION_MM * (skew @ flange[:3, :3]).reshape(6, 9).T
        return jac * (math.pi / 180.0)

    def solve(self, start: Vec, low: Vec, high: Vec, max_nfev: int) -> Vec | None:
        """Least squares from ``start``: angles within the limits that reach the target, or None.

        Levenberg–Marquardt first (unbounded: several times cheaper per iteration than scipy's
        bounded solver, and most solutions lie well inside the limits). Its solution is turned
        by whole turns into the limits where it can be; one just outside them is solved again
        with the limits as bounds from where they clip it; one far outside is another branch.
        """
        from scipy.optimize import least_squares  # type: ignore[import-untyped]

        tol = {"xtol": 1e-12, "ftol": 1e-12, "gtol": 1e-12}
        x0 = np.clip(start, low, high)
        fit = least_squares(
            self.residual, x0, jac=self.jacobian, method="lm", max_nfev=max_nfev, **tol
        )
        if fit.status == 0 and float(np.linalg.norm(fit.fun)) < _IK_FINISH_MM:
            # Out of evaluations close to a solution (slow near a singularity): finish it.
            fit = least_squares(
                self.residual,
                fit.x,
                jac=self.jacobian,
                method="lm",
                max_nfev=_IK_FINISH_NFEV,
                **tol,
            )
        q = np.asarray(fit.x, dtype=np.float64)
        q = q - 360.0 * np.round((q - 0.5 * (low + high)) / 360.0)
        outside = float(np.max(np.maximum(low - q, q - high)))
        if outside > 0.0:
            if not fit.success or outside > _IK_CLIP_DEG:
                return None
            fit = least_squares(
                self.residual,
                np.clip(q, low, high),
                jac=self.jacobian,
                bounds=(low, high),
                method="trf",
                max_nfev=max_nfev,
                **tol,
            )
            q = np.clip(np.asarray(fit.x, dtype=np.float64), low, high)
        return q if self.reached_by(q) else None

    def reached_by(self, q: Vec) -> bool:
        from scipy.spatial.transform import Rotation  # type: ignore[import-untyped]

        flange = urdf_flange(q)
        if float(np.linalg.norm(flange[:3, 3] - self.p)) > _IK_TOLERANCE_MM:
            return False
        turn = float(Rotation.from_matrix(self.r.T @ flange[:3, :3]).magnitude())
        return math.degrees(turn) <= _IK_TOLERANCE_DEG


@functools.cache
def _ik_table() -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.int_]]:
    """Starting points for targets far from the seed: random configurations within the default
    limits, their flanges, and which of the eight branches each is in: the wrist's (joint 5's
    origin's) side of the plane through joint 1's and joint 2's axes, the elbow's side of
    straight (joint 3 at 0), and the wrist's side of its singularity (joint 5 at −90, where
    joints 4 and 6 align). Built once (about 0.2 s)."""
    angles = np.random.default_rng(280).uniform(
        JOINT_MIN_DEG, JOINT_MAX_DEG, size=(_IK_TABLE_SIZE, 6)
    )
    frames = np.stack([_urdf_frames(q) for q in angles])
    normal = np.cross(frames[:, 1, :3, 2], frames[:, 2, :3, 2])
    wrist = frames[:, 5, :3, 3] - frames[:, 1, :3, 3]
    shoulder = np.einsum("ij,ij->i", normal, wrist) >= 0.0
    branch = 4 * shoulder + 2 * (angles[:, 2] >= 0.0) + (angles[:, 4] >= -90.0)
    return angles, frames[:, -1], branch.astype(np.int_)


def urdf_inverse_kinematics(
    target: Mat,
    seed_deg: Six,
    joint_min: Six = JOINT_MIN_DEG,
    joint_max: Six = JOINT_MAX_DEG,
) -> Vec | None:
    """Joint angles (deg) within the limits that put the URDF's flange (:func:`urdf_flange`)
    at ``target`` (4×4, mm) to within 0.5 mm and 0.1°, the nearest found to ``seed_deg``;
    None where none is found (unreachable, or reachable only outside the limits).

    Least squares from the seed first: a solution near it (each step of a straight line, a
    short move) is the answer. Otherwise also from the configuration of each of the eight
    branches whose flange is nearest the target in a table (:func:`_ik_table`); of all the
    solutions, the one nearest the seed (sum of squared joint changes) wins. About 1 ms near
    the seed, 10–20 ms from far away.
    """
    low = np.asarray(joint_min, dtype=np.float64)
    high = np.asarray(joint_max, dtype=np.float64)
    if np.any(low > high):
        return None
    high = np.maximum(high, low + 1e-9)  # least_squares wants each lower bound below its upper
    seed = np.asarray(seed_deg, dtype=np.float64)
    error = _PoseError(target)
    first = error.solve(seed, low, high, _IK_SEED_NFEV)
    if first is not None and float(np.max(np.abs(first - seed))) <= _IK_LOCAL_DEG:
        return first
    found = [] if first is None else [first]
    angles, flanges, branch = _ik_table()
    gap = np.linalg.norm(flanges[:, :3, 3] - error.p, axis=1) + _IK_ROTATION_MM * np.linalg.norm(
        flanges[:, :3, :3] - error.r, axis=(1, 2)
    )
    order = np.argsort(gap)
    _, nearest = np.unique(branch[order], return_index=True)  # first in order of each branch
    for i in order[nearest]:
        q = error.solve(angles[i], low, high, _IK_TABLE_NFEV)
        if q is not None:
            found.append(q)
    if not found:
        return None
    return min(found, key=lambda q: float(np.sum((q - seed) ** 2)))


def load() -> None:
    """Load the arm model and the IK's table of starts (about a second, once per process)."""
    _urdf_chain()
    _ik_table()
