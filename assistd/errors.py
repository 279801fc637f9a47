"""One exception family for assistd.

Third-party errors (pyrealsense2 ``RuntimeError``, pymycobot's ``-1`` returns, httpx errors,
pydantic ``ValidationError``) are translated at the boundary with ``raise ... from exc`` so
callers only ever handle this tree::

    AssistdError
    ├── ConfigError            a config file or calibration file is invalid
    ├── SourceError            a frame source cannot deliver frames
    │   ├── RecordingError     a recording file is missing, truncated or not a RealSense file
    │   ├── CameraError        a live camera cannot be found or opened
    │   └── FrameTimeout       no frame arrived within the configured timeout
    ├── EndOfStream            a finite source (recording, scenario) has no more frames
    ├── ChannelClosed          a channel was closed and has been drained
    ├── SessionError           a session directory cannot be written or read
    ├── StorageError           the session can no longer be recorded (disk full, I/O error)
    ├── ArmError               the arm did not do what it was told (serial, firmware, motion)
    ├── CalibrationError       a hand-eye calibration cannot be computed from its poses
    └── PlannerError           the planner could not produce a decision
"""

from __future__ import annotations


class AssistdError(Exception):
    """Base of every error assistd raises on purpose."""


class Interrupted(AssistdError):
    """A stop signal (SIGINT, SIGTERM) ended a batch command before it finished."""

    def __init__(self, message: str, signal_name: str) -> None:
        super().__init__(message)
        self.signal_name = signal_name


class ConfigError(AssistdError):
    """A configuration file is invalid; the message names the file and the key path."""


class SourceError(AssistdError):
    """A frame source cannot deliver frames."""


class RecordingError(SourceError):
    """A recording is missing, truncated or not a RealSense recording."""


class CameraError(SourceError):
    """A live camera cannot be found or opened."""


class FrameTimeout(SourceError):
    """No frame arrived within the timeout."""


class EndOfStream(AssistdError):
    """A finite source has delivered its last frame."""


class ChannelClosed(AssistdError):
    """The channel is closed and empty."""


class SessionError(AssistdError):
    """A session directory cannot be written or read."""


class StorageError(AssistdError):
    """The running session can no longer be written (full, read-only, failing disk): fatal,
    since no arm motion may happen without its decision on disk. The message names the file."""


class ArmError(AssistdError):
    """The arm did not do what it was told."""


class CalibrationError(AssistdError):
    """Too few valid poses, degenerate motion, corrupted samples, or a poor fit."""


class PlannerError(AssistdError):
    """The planner could not produce a decision."""
