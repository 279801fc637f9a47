"""What the emulator is given: the arm's physical and firmware parameters, and faults to inject."""

from __future__ import annotations

import enum
from dataclasses import dataclass


class Silence(enum.Enum):
    """Which commands a silent firmware leaves unanswered."""

    NONE = "none"
    SETS = "sets"  # set commands run but are never acknowledged; getters still answer
    ALL = "all"  # hung: nothing is executed, nothing is answered


@dataclass(frozen=True, slots=True)
class FirmwareFaults:
    """Injected misbehaviour; swap the whole object at run time through ``emulator.faults``."""

    silence: Silence = Silence.NONE
    reply_delay_s: float = 0.0  # every reply is written this late (real seconds)
    # Readings no 280 gives (a garbled frame, a confused firmware), sent instead of the truth:
    angles_reading: tuple[float, ...] | None = None  # get_angles, degrees (int16 on the wire)
    coords_reading: tuple[float, ...] | None = None  # get_coords, flange mm and degrees
    gripper_reading: int | None = None  # get_gripper_value (one byte on the wire: 0–255)
    bad_readings: int | None = None  # how many such replies before the truth again; None: all


@dataclass(frozen=True, slots=True)
class EmulatorConfig:
    """Physical and firmware parameters; the defaults are those of a myCobot 280 M5/JN."""

    initial_angles: tuple[float, float, float, float, float, float] = (0.0,) * 6
    powered: bool = True
    fresh_mode: int = 0  # 0: motion commands queue; 1: the latest replaces the running one
    max_joint_speed_dps: float = 160.0  # joint speed at speed 100
    max_linear_speed_mm_s: float = 200.0  # linear (mode 1) speed at speed 100
    in_position_tolerance_deg: float = 1.0  # is_in_position, angles (per joint)
    in_position_tolerance_mm: float = 2.0  # is_in_position, coords (position)
    gripper_initial_value: float = 100.0
    gripper_max_width_mm: float = 60.0  # jaw opening at value 100
    gripper_full_stroke_s: float = 0.6  # 0 → 100 at speed 100
    # Fingertip centre in the flange frame (mm): an approximation of the adaptive gripper.
    gripper_tcp_offset_mm: tuple[float, float, float] = (0.0, 0.0, 100.0)
    system_version: float = 7.2
    basic_version: float = 1.1
    modify_version: int = 1
    tick_s: float = 0.01  # real seconds between motion updates
    max_queue: int = 100
