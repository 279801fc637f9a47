"""The controller's FK and IK against an arm model it did not write: the vendor's URDF.

The model is Elephant Robotics' URDF of the myCobot 280 JN (``mycobot_ros``,
``mycobot_description/urdf/mycobot_280_jn/mycobot_280_jn.urdf``, shipped as
``assistd/data/urdf/mycobot_280_jn.urdf`` with its meshes stripped), loaded and evaluated by
ikpy, not by :mod:`assistd.geometry.kinematics`.

Mapping between the firmware's angles and the URDF's joints (derived from the URDF's joint
origins and axes, and asserted by :func:`test_joint_zeros_and_signs_match`):

* joints: the URDF value of joint *i* (``joint2_to_joint1`` … ``joint6output_to_joint6``, in
  that order) is ``radians(angle_i)`` of the firmware's ``get_angles``: same sign, same zero
  for all six. At all angles 0 both models stand the arm straight up with the flange at
  rx, ry, rz = −90, 0, −90, and each joint alone turns the flange the same way in both.
* base: the URDF's root link ``joint1`` (the frame of the JN base's mesh) lies 25.34 mm below
  the firmware's base frame (the shoulder axis is 156.56 mm above the URDF root and DH d1 =
  131.22 mm above the firmware's), with no rotation: ``p_firmware = p_urdf − (0, 0, 25.34)``.
* flange: the URDF's last link ``joint6_flange`` is the frame ``get_coords`` reports (same
  orientation, same d6 = 45.6 mm); no tool is added on either side (the TCP targets of the IK
  test are turned into flange targets with the driver's tool offset first, as grounding does).

Where they disagree: the URDF puts the wrist offsets at 64.62 mm (``joint5_to_joint4``, DH d4
is 63.4) and 73.18 mm (``joint6_to_joint5``, DH d5 is 75.05); every other length, axis and zero
agrees. The firmware's side is the DH table: Elephant publishes it as the 280's kinematics, and
pymycobot's own ``robot_info`` limits for the MyCobot280 are derived from it (coords_max z
412.67 = 131.22 + 110.4 + 96 + 75.05, x and y ±281.45 = 110.4 + 96 + 75.05; with the URDF's
lengths they would be 410.80 and ±279.58). The firmware computes ``get_coords`` and resolves
``send_coords`` with that table, so the controller's kinematics, which must predict both, is
right as it is; the URDF (made for display in ROS) is off by a constant 2.233 mm in position
(orientation agrees). The tests therefore check the vendor's URDF twice: as published
(orientation within 0.5°, position off by exactly the gap the two offsets explain) and with
just those two offsets set to the firmware's values (within 1 mm and 0.5°, the target). The
second is the model the firmware emulator places its arm with (``urdf_flange`` in
:mod:`assistd.sim.firmware`); this file loads the URDF on its own so that it checks that too.

The emulator also solves its IK on that model (``urdf_inverse_kinematics``, numerical, not the
controller's closed form): it must reach what the controller's IK reaches over the work area
and tray, measured with this file's URDF FK, and the two solutions must put the flange in the
same place (they may be different branches: poses are compared, not angles).
"""

from __future__ import annotations

import math
import struct
import sys
import time
import warnings
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import serial
from ikpy.chain import Chain
from numpy.typing import NDArray

from assistd.arms.base import OBSERVATION_ANGLES
from assistd.arms.mycobot import MyCobotSettings
from assistd.execution.motion_plan import MotionConfig
from assistd.geometry.calibration import load_default
from assistd.geometry.kinematics import (
    JOINT_MAX_DEG,
    JOINT_MIN_DEG,
    forward_kinematics,
    inverse_kinematics,
    matrix_to_pose,
    pose_to_matrix,
)
from assistd.package_data import data_dir
from assistd.sim import firmware

Mat = NDArray[np.float64]

URDF = data_dir("urdf") / "mycobot_280_jn.urdf"
JOINTS = (
    "joint2_to_joint1",
    "joint3_to_joint2",
    "joint4_to_joint3",
    "joint5_to_joint4",
    "joint6_to_joint5",
    "joint6output_to_joint6",
)
BASE_OFFSET_MM = 25.34
"""The URDF root lies this far below the firmware's base frame, along z."""
FIRMWARE_WRIST = {"joint5_to_joint4": (2, 0.0634), "joint6_to_joint5": (1, -0.07505)}
"""The two joint origins where the URDF disagrees with the firmware's DH table: the origin
component (index into xyz) and the firmware's value in metres (d4 = 63.4, d5 = 75.05 mm)."""
URDF_WRIST_GAP_MM = math.hypot(64.62 - 63.4, 75.05 - 73.18)
"""How far the published URDF's flange is from the firmware's, in every configuration: the two
offsets lie along joint 5's and joint 6's axes, which are always perpendicular (2.233 mm)."""

N_CONFIGURATIONS = 2000
N_TARGETS = 1200
GRASP_MM, APPROACH_MM = MotionConfig().grasp_height_mm, MotionConfig().approach_height_mm
"""The TCP heights above the table between which a pick and a place move."""
TARGET_MM, TARGET_DEG = 1.0, 0.5
N_EMULATOR_TARGETS = 400
EMULATOR_IK_MM, EMULATOR_IK_DEG = 0.5, 0.1
"""What the emulator's IK promises: its solution's URDF flange this close to the target."""


def _chain(urdf: Path) -> Any:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # ikpy warns about the fixed root link it adds
        return Chain.from_urdf_file(
            str(urdf), base_elements=["joint1"], active_links_mask=[False] + [True] * 6
        )


@pytest.fixture(scope="module")
def published() -> Any:
    return _chain(URDF)


@pytest.fixture(scope="module")
def corrected(tmp_path_factory: pytest.TempPathFactory) -> Any:
    """The vendor's URDF with only the two wrist offsets set to the firmware's values."""
    tree = ET.parse(URDF)
    for joint in tree.getroot().iter("joint"):
        fix = FIRMWARE_WRIST.get(joint.get("name", ""))
        if fix is not None:
            origin = joint.find("origin")
            assert origin is not None
            xyz = [float(v) for v in origin.get("xyz", "").split()]
            xyz[fix[0]] = fix[1]
            origin.set("xyz", " ".join(repr(v) for v in xyz))
    path = tmp_path_factory.mktemp("urdf") / "mycobot_280_jn_firmware_wrist.urdf"
    tree.write(path)
    return _chain(path)


def urdf_flange(chain: Any, angles_deg: NDArray[np.float64] | tuple[float, ...]) -> Mat:
    """The flange in the firmware's base frame (mm) by the URDF model, from firmware angles."""
    q = [0.0] + [math.radians(a) for a in angles_deg]  # the mapping: same zero, same sign
    t: Mat = np.array(chain.forward_kinematics(q), dtype=np.float64)
    t[:3, 3] *= 1000.0
    t[2, 3] -= BASE_OFFSET_MM
    return t


def _errors(a: Mat, b: Mat) -> tuple[float, float]:
    """Position (mm) and orientation (deg, the angle of the relative rotation) between two."""
    position = float(np.linalg.norm(a[:3, 3] - b[:3, 3]))
    cos = (float(np.trace(a[:3, :3].T @ b[:3, :3])) - 1.0) / 2.0
    return position, math.degrees(math.acos(max(-1.0, min(1.0, cos))))


def _random_angles(rng: np.random.Generator, n: int) -> NDArray[np.float64]:
    return rng.uniform(JOINT_MIN_DEG, JOINT_MAX_DEG, size=(n, 6))


def test_urdf_is_the_vendor_chain(published: Any) -> None:
    names = [link.name for link in published.links]
    assert names[1:] == list(JOINTS)
    assert all(link.rotation is not None for link in published.links[1:])


def test_joint_zeros_and_signs_match(published: Any) -> None:
    """All zeros: the same upright arm and flange orientation; each joint turns the same way."""
    for angles in [(0.0,) * 6] + [tuple(30.0 * (i == j) for i in range(6)) for j in range(6)]:
        _, deg = _errors(forward_kinematics(angles), urdf_flange(published, angles))
        assert deg < 1e-3, (angles, deg)
    home = urdf_flange(published, (0.0,) * 6)
    dh = forward_kinematics((0.0,) * 6)
    # The upright pose differs only by the two wrist offsets: y by d4, z by d5.
    np.testing.assert_allclose(
        home[:3, 3] - dh[:3, 3], [0.0, 63.4 - 64.62, 73.18 - 75.05], atol=0.01
    )


def test_fk_agrees_over_random_configurations(published: Any, corrected: Any) -> None:
    rng = np.random.default_rng(20261218)
    worst = {"published": [0.0, 0.0], "corrected": [0.0, 0.0]}
    least_mm = math.inf
    for angles in _random_angles(rng, N_CONFIGURATIONS):
        dh = forward_kinematics(angles)
        for name, chain in (("published", published), ("corrected", corrected)):
            mm, deg = _errors(dh, urdf_flange(chain, angles))
            worst[name] = [max(worst[name][0], mm), max(worst[name][1], deg)]
            if name == "published":
                least_mm = min(least_mm, mm)
    print(
        f"FK over {N_CONFIGURATIONS} configurations: published URDF "
        f"{least_mm:.3f}-{worst['published'][0]:.3f} mm, {worst['published'][1]:.5f} deg; "
        f"URDF with the firmware's wrist offsets "
        f"{worst['corrected'][0]:.5f} mm, {worst['corrected'][1]:.5f} deg"
    )
    assert worst["corrected"][0] <= TARGET_MM and worst["corrected"][1] <= TARGET_DEG, worst
    assert worst["corrected"][0] < 0.01, worst  # in fact the same chain, to rounding of π/2
    assert worst["published"][1] <= TARGET_DEG, worst
    # The published URDF's whole disagreement is the two wrist offsets: a constant gap.
    assert URDF_WRIST_GAP_MM - 0.01 <= least_mm <= worst["published"][0] <= URDF_WRIST_GAP_MM + 0.01


def _targets(rng: np.random.Generator) -> list[Mat]:
    """Flange targets for the gripper pointing down over the work area and the tray."""
    calibration = load_default()
    table_mm = calibration.table_z * 1000.0
    tool = np.eye(4)
    tool[:3, 3] = MyCobotSettings().tool_offset_mm
    tool_inv = np.linalg.inv(tool)
    out: list[Mat] = []
    for i in range(N_TARGETS):
        rect = calibration.workspace.region(("work_area", "candidate_tray")[i % 2])
        x, y = (rng.uniform(rect.min[k], rect.max[k]) * 1000.0 for k in (0, 1))
        z = table_mm + rng.uniform(GRASP_MM, APPROACH_MM)
        tcp = pose_to_matrix([x, y, z, 180.0, 0.0, rng.uniform(-90.0, 90.0)])
        out.append(tcp @ tool_inv)
    return out


def test_ik_reaches_the_work_area_and_tray(published: Any, corrected: Any) -> None:
    rng = np.random.default_rng(15)
    worst = {"published": [0.0, 0.0], "corrected": [0.0, 0.0]}
    unreached = 0
    for target in _targets(rng):
        solution = inverse_kinematics(target, OBSERVATION_ANGLES)
        if solution is None:
            unreached += 1
            continue
        assert np.all(solution >= np.array(JOINT_MIN_DEG) - 1e-9)
        assert np.all(solution <= np.array(JOINT_MAX_DEG) + 1e-9)
        for name, chain in (("published", published), ("corrected", corrected)):
            mm, deg = _errors(target, urdf_flange(chain, solution))
            worst[name] = [max(worst[name][0], mm), max(worst[name][1], deg)]
    print(
        f"IK over {N_TARGETS} targets above the work area and tray ({unreached} unreached): "
        f"published URDF {worst['published'][0]:.3f} mm, {worst['published'][1]:.5f} deg; "
        f"with the firmware's wrist offsets {worst['corrected'][0]:.5f} mm, "
        f"{worst['corrected'][1]:.5f} deg"
    )
    assert unreached == 0
    assert worst["corrected"][0] <= TARGET_MM and worst["corrected"][1] <= TARGET_DEG, worst
    assert worst["published"][1] <= TARGET_DEG, worst
    assert worst["published"][0] <= URDF_WRIST_GAP_MM + 0.01, worst


def test_the_emulator_places_its_arm_with_this_model(corrected: Any) -> None:
    rng = np.random.default_rng(7)
    for angles in _random_angles(rng, 200):
        np.testing.assert_allclose(
            firmware.urdf_flange(angles), urdf_flange(corrected, angles), atol=1e-9
        )


def test_without_ikpy_the_emulator_is_one_line_naming_the_extra(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # A None entry in sys.modules makes the import fail as on an install without the sim
    # extra (ikpy is installed here).
    from assistd.errors import ConfigError

    monkeypatch.setitem(sys.modules, "ikpy", None)
    monkeypatch.setitem(sys.modules, "ikpy.chain", None)
    firmware._urdf_chain.cache_clear()
    try:
        with pytest.raises(ConfigError, match=r"pip install 'assistd\[sim\]'"):
            firmware.MyCobot280Emulator()
    finally:
        firmware._urdf_chain.cache_clear()


def test_emulator_ik_reaches_what_the_controller_reaches(corrected: Any) -> None:
    """The emulator's own IK over the work area and tray: from the observation pose, and from
    the previous target's solution (the arm going from one target to the next)."""
    targets = _targets(np.random.default_rng(15))[:N_EMULATOR_TARGETS]
    firmware._ik_table()  # built once, when the emulator starts: not part of a solve's time
    reached = missed = 0
    worst_target = [0.0, 0.0]
    worst_agreement = [0.0, 0.0]
    other_branch = 0
    times: list[float] = []
    seed = np.array(OBSERVATION_ANGLES)
    for i, target in enumerate(targets):
        if i % 2 == 0:
            seed = np.array(OBSERVATION_ANGLES)
        controller = inverse_kinematics(target, seed)
        start = time.perf_counter()
        emulator = firmware.urdf_inverse_kinematics(target, seed)
        times.append(time.perf_counter() - start)
        if controller is None:
            continue
        if emulator is None:
            missed += 1
            continue
        reached += 1
        assert np.all(emulator >= np.array(JOINT_MIN_DEG))
        assert np.all(emulator <= np.array(JOINT_MAX_DEG))
        placed = urdf_flange(corrected, emulator)
        mm, deg = _errors(target, placed)
        worst_target = [max(worst_target[0], mm), max(worst_target[1], deg)]
        mm, deg = _errors(urdf_flange(corrected, controller), placed)
        worst_agreement = [max(worst_agreement[0], mm), max(worst_agreement[1], deg)]
        other_branch += bool(np.max(np.abs(emulator - controller)) > 1.0)
        seed = controller
    ms = np.array(times) * 1000.0
    print(
        f"emulator IK over {len(targets)} targets: reached {reached} of the "
        f"{reached + missed} the controller reaches; worst {worst_target[0]:.4f} mm "
        f"{worst_target[1]:.5f} deg from the target, {worst_agreement[0]:.4f} mm "
        f"{worst_agreement[1]:.5f} deg from the controller's solution ({other_branch} in "
        f"another branch); {np.median(ms):.1f} ms median, {ms.max():.1f} ms max per solve"
    )
    assert reached + missed >= 300
    assert reached >= 0.99 * (reached + missed), (reached, missed)
    assert worst_target[0] <= EMULATOR_IK_MM and worst_target[1] <= EMULATOR_IK_DEG
    assert worst_agreement[0] <= TARGET_MM and worst_agreement[1] <= TARGET_DEG


def test_emulator_ik_follows_the_seed_and_refuses_the_unreachable(corrected: Any) -> None:
    rng = np.random.default_rng(11)
    farther = 0
    for angles in _random_angles(rng, 200):
        target = urdf_flange(corrected, angles)
        seed = angles + rng.normal(0.0, 3.0, 6)
        solution = firmware.urdf_inverse_kinematics(target, seed)
        assert solution is not None
        mm, deg = _errors(target, urdf_flange(corrected, solution))
        assert mm <= EMULATOR_IK_MM and deg <= EMULATOR_IK_DEG
        # A seed a few degrees off: the solution nearest it, no farther than angles (one).
        # Near a singularity (elbow straight, joints 4 and 6 aligned, …) solutions lie close
        # together and the solver may settle on a neighbour instead: a few percent.
        farther += bool(np.sum((solution - seed) ** 2) > np.sum((angles - seed) ** 2) + 1.0)
    print(f"emulator IK from seeds 3 deg off: {farther} of 200 not the nearest solution")
    assert farther <= 6, farther
    seed = np.zeros(6)
    # Out of reach, and inside the reach sphere but outside joint 2's and 3's limits.
    assert firmware.urdf_inverse_kinematics(pose_to_matrix([281, 281, 400, 0, 0, 0]), seed) is None
    assert firmware.urdf_inverse_kinematics(pose_to_matrix([0, 0, -60, 0, 0, 0]), seed) is None
    # Reachable, but not within joint 1's limits once they are narrowed to exclude it.
    target = urdf_flange(corrected, (90.0, -30.0, -60.0, 0.0, 0.0, 0.0))
    narrow = np.array(JOINT_MAX_DEG)
    narrow[0] = 30.0
    assert firmware.urdf_inverse_kinematics(target, seed, JOINT_MIN_DEG, narrow) is None
    assert firmware.urdf_inverse_kinematics(target, seed) is not None


def _ask(port: serial.Serial, cmd: firmware.Cmd, payload: bytes = b"") -> bytes:
    """Send one frame and return the reply's payload."""
    port.write(firmware.encode_frame(cmd, payload))
    parser = firmware.FrameParser()
    deadline = time.monotonic() + 2.0
    while time.monotonic() < deadline:
        for got, data in parser.feed(port.read(port.in_waiting or 1)):
            if got == cmd:
                return data
    raise AssertionError(f"no reply to {cmd!r}")


def _i16s(values: list[float], scales: list[float]) -> bytes:
    return b"".join(struct.pack(">h", round(v * k)) for v, k in zip(values, scales, strict=True))


def test_emulator_ignores_an_unreachable_target_with_error_32() -> None:
    """The firmware's behaviour for a target its IK cannot reach, on the wire: send_coords is
    acknowledged and ignored, solve_inv_kinematics answers the seed; both set error 32."""
    coords_scale = [10.0] * 3 + [100.0] * 3
    unreachable = [281.0, 281.0, 400.0, 0.0, 0.0, 0.0]
    seed = [10.0, 20.0, 30.0, 40.0, 50.0, 60.0]
    with (
        firmware.MyCobot280Emulator() as emu,
        serial.Serial(emu.port, 1000000, timeout=0.05) as port,
    ):
        start = _ask(port, firmware.Cmd.GET_ANGLES)
        assert _ask(port, firmware.Cmd.SEND_COORDS, _i16s(unreachable, coords_scale) + b"\x32\x00")
        assert _ask(port, firmware.Cmd.IS_MOVING) == b"\x00"
        time.sleep(0.1)
        assert _ask(port, firmware.Cmd.GET_ANGLES) == start
        assert _ask(port, firmware.Cmd.GET_ERROR_INFO) == b"\x20"

        _ask(port, firmware.Cmd.CLEAR_ERROR_INFO)
        payload = _i16s(unreachable, coords_scale) + _i16s(seed, [100.0] * 6)
        reply = _ask(port, firmware.Cmd.SOLVE_INV_KINEMATICS, payload)
        assert reply == _i16s(seed, [100.0] * 6)
        assert _ask(port, firmware.Cmd.GET_ERROR_INFO) == b"\x20"

        # A reachable target for contrast: solved, and no error.
        _ask(port, firmware.Cmd.CLEAR_ERROR_INFO)
        angles = [30.0, -20.0, -60.0, -10.0, 5.0, 15.0]
        target = matrix_to_pose(firmware.urdf_flange(angles))
        payload = _i16s(target, coords_scale) + _i16s(seed, [100.0] * 6)
        raw = struct.unpack(">6h", _ask(port, firmware.Cmd.SOLVE_INV_KINEMATICS, payload))
        solved = [v / 100.0 for v in raw]
        assert _ask(port, firmware.Cmd.GET_ERROR_INFO) == b"\x00"
        mm, deg = _errors(pose_to_matrix(target), firmware.urdf_flange(solved))
        assert mm <= 0.5 and deg <= 0.1  # the wire rounds to 0.1 mm and 0.01°
