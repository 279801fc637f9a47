"""``[handeye]``: the settings of ``assistd calibrate handeye`` and its marker."""

from __future__ import annotations

from typing import Literal

from pydantic import Field, model_validator

from assistd.config.paths import ConfigPath, Section

_TAG_FAMILIES = ("APRILTAG_16h5", "APRILTAG_25h9", "APRILTAG_36h10", "APRILTAG_36h11")
ARUCO_DICTIONARIES = frozenset(
    [f"DICT_{n}X{n}_{k}" for n in (4, 5, 6, 7) for k in (50, 100, 250, 1000)]
    + ["DICT_ARUCO_ORIGINAL"]
    + [f"DICT_{name}" for name in (*_TAG_FAMILIES, "ARUCO_MIP_36h12")]
    + [f"DICT_{name.upper()}" for name in (*_TAG_FAMILIES, "ARUCO_MIP_36h12")]
)
"""OpenCV's ArUco dictionary names (``cv2.aruco.DICT_*``; a test checks them against it):
named here so that reading a config does not import OpenCV."""


class MarkerConfig(Section):
    """The ArUco marker fixed to the gripper for ``assistd calibrate``."""

    dictionary: str = "DICT_4X4_50"
    """An OpenCV ArUco dictionary (``cv2.aruco.DICT_*`` name)."""
    id: int = Field(default=7, ge=0)
    size_mm: float = Field(default=40.0, gt=0)
    """Edge of the marker's black square as printed (measure it: the scale of every pose)."""
    offset_mm: tuple[float, float, float] = (-40.0, 0.0, -45.0)
    """The marker's centre in the TCP frame (x, y as the jaws, z along the fingers towards
    the fingertips): by default 40 mm behind the jaws and 45 mm above the fingertips."""
    rotation_deg: tuple[float, float, float] = (-150.0, 0.0, 90.0)
    """The marker's axes in the TCP frame, fixed-axis XYZ Euler degrees as poses are
    (``R = Rz·Ry·Rx``); the marker's z leaves its printed face. The default faces back and up,
    30° from the fingers' axis: towards the camera behind the base when the gripper points
    down. The solver estimates the mount; this is the prior that poses are planned with."""

    @model_validator(mode="after")
    def _known_dictionary(self) -> MarkerConfig:
        if self.dictionary not in ARUCO_DICTIONARIES:
            raise ValueError(
                f"dictionary {self.dictionary!r} is not an OpenCV ArUco dictionary "
                "(e.g. DICT_4X4_50, DICT_5X5_100, DICT_APRILTAG_36h11)"
            )
        return self


class HandEyeConfig(Section):
    """``assistd calibrate handeye``: the eye-to-hand camera-to-base calibration."""

    marker: MarkerConfig = MarkerConfig()
    poses: int = Field(default=15, ge=3, le=200)
    """Poses to generate (``--poses``); ignored when ``poses_file`` is given."""
    poses_file: ConfigPath | None = None
    """JSON ``{"poses": [[x, y, z, rx, ry, rz], …]}`` of TCP poses (mm, degrees) to visit."""
    seed: int = 0
    """Seed of the pose generator (the same seed gives the same poses)."""
    height_mm: tuple[float, float] = (90.0, 200.0)
    """Range of TCP heights above the table for generated poses."""
    tilt_deg: float = Field(default=20.0, ge=0, le=45)
    """Largest tilt of a generated pose's fingers away from straight down."""
    yaw_deg: float = Field(default=35.0, ge=0, le=90)
    """Largest turn of a generated pose about the vertical, from ``arm.gripper_yaw_deg``."""
    speed: int = Field(default=30, ge=1, le=100)
    settle_s: float = Field(default=0.5, ge=0)
    """Wait after each motion before the camera looks (the arm rings after stopping)."""
    frames_per_pose: int = Field(default=3, ge=1, le=30)
    """Frames whose marker corners are averaged per pose."""
    min_poses: int = Field(default=8, ge=3)
    """Fewer valid poses than this (after dropping failed detections) is an error."""
    min_rotation_deg: float = Field(default=10.0, gt=0)
    """The orientations must spread at least this far about two independent axes."""
    method: Literal["shah", "li", "tsai", "park", "horaud", "andreff", "daniilidis"] = "shah"
    """OpenCV solver: shah/li are cv2.calibrateRobotWorldHandEye, the others
    cv2.calibrateHandEye on inverted robot poses (see assistd.calibrate.handeye.solve)."""
    refine: bool = True
    """Refine the closed-form solution by minimising the marker corners' reprojection error."""
    max_residual_mm: float = Field(default=5.0, gt=0)
    max_residual_deg: float = Field(default=2.0, gt=0)
    """A pose whose residual exceeds both this and 4× the median is dropped as an outlier;
    an RMS residual above it fails the calibration."""
    verify_points: int = Field(default=3, ge=0, le=20)
    """Table points (detected block tops) the gripper visits in ``--verify``."""
    verify_hover_mm: float = Field(default=30.0, gt=0)
    """Height of the fingertips above a verification point."""
    verify_max_error_mm: float = Field(default=5.0, gt=0)
    """A verification error above this fails ``--verify`` (the calibration stays written)."""

    @model_validator(mode="after")
    def _consistent(self) -> HandEyeConfig:
        lo, hi = self.height_mm
        if not 0 < lo < hi:
            raise ValueError(f"height_mm {self.height_mm}: need 0 < low < high")
        if self.poses_file is None and self.min_poses > self.poses:
            raise ValueError(f"min_poses ({self.min_poses}) exceeds poses ({self.poses})")
        return self
