"""What the myCobot 280 answers: the readings it can give (anything else is a :class:`BadReply`,
worth asking again) and the firmware's error codes, named."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from assistd.arms.base import FLANGE_MAX, FLANGE_MIN, GRIPPER_MAX, GRIPPER_MIN, Angles
from assistd.errors import ArmError
from assistd.geometry.kinematics import JOINT_MAX_DEG, JOINT_MIN_DEG

Six = tuple[float, float, float, float, float, float]

_COORD_NAMES = ("x", "y", "z", "rx", "ry", "rz")


class BadReply(ArmError):
    """A reply no myCobot 280 can give (garbled, out of range): worth asking again."""


# get_error_information codes of the 280 firmware (Elephant's MyCobot280 docs).
FIRMWARE_ERRORS = {
    32: "no inverse-kinematics solution for the target",
    33: "a linear move has no adjacent solution (the line leaves the reachable space)",
    34: "velocity fusion error",
    35: "no adjacent solution for the joint-space move",
    36: "no adjacent solution for the linear move",
}


def _six(value: Any) -> Six:
    """A reading of six numbers, or BadReply (pymycobot returns [] or junk on a bad frame)."""
    if not (isinstance(value, list | tuple) and len(value) == 6):
        raise BadReply(f"{value!r} is not six values")
    try:
        floats = [float(v) for v in value]
    except (TypeError, ValueError):
        raise BadReply(f"{value!r} is not six numbers") from None
    return (floats[0], floats[1], floats[2], floats[3], floats[4], floats[5])


def _check_range(
    values: Six, low: Six, high: Six, margin: float, names: Sequence[str], units: Sequence[str]
) -> None:
    """BadReply naming the first value more than ``margin`` outside ``low``…``high``."""
    for v, lo, hi, name, unit in zip(values, low, high, names, units, strict=True):
        if not lo - margin <= v <= hi + margin:  # NaN too
            raise BadReply(
                f"{name} reads {v:g}{unit}, outside the myCobot 280's {lo:g}…{hi:g}{unit} "
                f"(the reply: {[round(x, 2) for x in values]})"
            )


_JOINT_NAMES = tuple(f"joint {i}" for i in range(1, 7))


def joint_reading(value: Any, margin: float) -> Angles:
    """get_angles' reply, checked against the 280's joint limits."""
    angles = _six(value)
    _check_range(angles, JOINT_MIN_DEG, JOINT_MAX_DEG, margin, _JOINT_NAMES, ("°",) * 6)
    return angles


def flange_reading(value: Any, margin: float) -> Six:
    """get_coords' reply, checked against the flange coordinates a 280 can have."""
    flange = _six(value)
    units = (" mm",) * 3 + ("°",) * 3
    _check_range(flange, FLANGE_MIN, FLANGE_MAX, margin, _COORD_NAMES, units)
    return flange


def gripper_reading(value: Any) -> int:
    """get_gripper_value's reply: an int 0–100."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise BadReply(f"{value!r} is not a number")
    if not GRIPPER_MIN <= value <= GRIPPER_MAX:
        raise BadReply(
            f"the gripper reads {value}, outside its {GRIPPER_MIN}…{GRIPPER_MAX} "
            "(0 closed, 100 open)"
        )
    return value
