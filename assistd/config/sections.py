"""The daemon's config sections, in the order a config file lists them, and :class:`Config`.

Every section rejects unknown keys, wrong types, NaN/inf and out-of-range limits; each field's
default and its meaning stand beside the others of its section.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Annotated, Literal

from pydantic import Field, field_validator, model_validator

from assistd.config.api_key import DEFAULT_API_KEY_ENV, DEFAULT_UI_TOKEN_ENV
from assistd.config.handeye import HandEyeConfig
from assistd.config.paths import (
    ConfigPath,
    KeyFilePath,
    PositiveSeconds,
    Section,
)
from assistd.errors import ConfigError
from assistd.fonts import typeface
from assistd.package_data import CALIBRATION_DIR
from assistd.state import default_state_file


class Backoff(Section):
    """Exponential backoff between reconnect / restart attempts."""

    initial_s: PositiveSeconds = 0.5
    max_s: PositiveSeconds = 10.0
    factor: float = Field(default=2.0, ge=1.0)

    def delay(self, attempt: int) -> float:
        return float(min(self.max_s, self.initial_s * self.factor ** max(0, attempt)))


class RealSenseCamera(Section):
    """A live D435i through pyrealsense2; depth is aligned to colour."""

    kind: Literal["realsense"] = "realsense"
    serial: str | None = None
    """Serial number of the device to open; None takes the first one found."""
    width: int = Field(default=640, gt=0)
    height: int = Field(default=480, gt=0)
    fps: int = Field(default=30, gt=0, le=90)
    frame_timeout_s: PositiveSeconds = 2.0
    reconnect: Backoff = Backoff()


class RecordingCamera(Section):
    """A RealSense recording (.bag or .db3) played through the same pipeline."""

    kind: Literal["recording"] = "recording"
    path: ConfigPath
    real_time: bool = True
    """True paces frames at the recorded rate; False reads as fast as the consumer does."""
    frame_timeout_s: PositiveSeconds = 2.0


class SimCamera(Section):
    """The simulated workspace (issue: the simulator); rendered frames, no hardware."""

    kind: Literal["sim"] = "sim"
    scenario: str = "demo"
    seed: int = 0
    fps: int = Field(default=30, gt=0, le=90)
    speed: float = Field(default=1.0, gt=0)
    """Simulated seconds per wall-clock second; large values run accelerated."""
    person_wait_s: float | None = Field(default=None, ge=0)
    """How long the scripted person stays idle after finishing an expression before the
    next one (default: the person's own 2.5 s). In the closed loop it must cover the
    robot's turn: the person waits for the robot, as the paper's protocol has it (and, with
    the emulated arm bound to the scene, also until the arm has been still for 2 s)."""
    render_process: bool = True
    """Render in a child process (a camera is a device of its own: the renderer must not
    compete with the daemon for its interpreter); false renders in a worker thread."""
    block_font: str | None = None
    """Print every scenario's blocks in this face (e.g. ``"DkgHandwriting Regular"``, a name
    from ``assistd/data/fonts/faces.json``) instead of each scenario's seeded choice."""

    @field_validator("block_font")
    @classmethod
    def _known_font(cls, name: str | None) -> str | None:
        if name is not None:
            typeface(name)  # ValueError naming the known faces
        return name


CameraConfig = Annotated[RealSenseCamera | RecordingCamera | SimCamera, Field(discriminator="kind")]


# --- monitor, perception, planner -------------------------------------------------------------


class MonitorConfig(Section):
    """Event monitor thresholds and times (defaults for a D435i at 30 FPS; see the README)."""

    mode: Literal["event", "always_on"] = "event"
    roi: tuple[int, int, int, int] | None = None
    """x0, y0, x1, y1 colour pixels where ρ(t) is measured; default: the projection of the
    calibrated workspace envelope."""
    flow: Literal["dis", "farneback"] = "dis"
    """Optical flow: DIS ultrafast; Farneback is the benchmark's baseline, ~60× slower."""
    flow_width: int = Field(default=160, ge=32, le=1280)
    """Width of the downscaled grayscale image optical flow runs on."""
    flow_min_px: float = Field(default=0.5, gt=0)
    """Flow (pixels per frame at flow_width) above which a pixel counts as moving."""
    onset_threshold: float = Field(default=1.0, gt=0, le=100)
    """ρ in percent of the ROI moving, above which a frame is busy."""
    offset_threshold: float = Field(default=0.3, gt=0, le=100)
    """ρ below which a frame is quiet (hysteresis: must not exceed onset_threshold)."""
    intrusion_mm: float = Field(default=40.0, gt=0)
    """Height above the last stable scene at which something is a hand, not a block."""
    intrusion_threshold: float = Field(default=0.02, gt=0, le=100)
    """Percent of valid depth pixels above intrusion_mm that make a frame busy."""
    change_mm: float = Field(default=12.0, gt=0)
    min_change_px: int = Field(default=12, ge=1)
    """Changed pixels (at flow_width) for I⁻ and I⁺ to differ; fewer: the event is discarded."""
    onset_persistence_s: PositiveSeconds = 0.15
    stability_s: PositiveSeconds = 0.6
    snapshot_guard_s: float = Field(default=0.1, ge=0)
    """I⁻ and I⁺ keep this far from the first and last busy frame (a hand's thin sliver)."""
    max_event_s: PositiveSeconds = 30.0
    pre_buffer_frames: int = Field(default=30, ge=1)
    """At most this many quiet frames wait to become I⁻ (only those that still can are kept:
    the newest one at least snapshot_guard_s old, and the ones after it)."""
    post_buffer_frames: int = Field(default=30, ge=1)
    """Frames of a stable period considered for I⁺ and for the next I⁻, at most."""
    always_on_period_s: PositiveSeconds = 3.0
    always_on_clip_frames: int = Field(default=5, ge=1)
    always_on_clip_stride: int = Field(default=5, ge=1)

    @model_validator(mode="after")
    def _consistent(self) -> MonitorConfig:
        if self.snapshot_guard_s >= self.stability_s:
            raise ValueError(
                f"snapshot_guard_s ({self.snapshot_guard_s}) must be below stability_s "
                f"({self.stability_s})"
            )
        if self.offset_threshold > self.onset_threshold:
            raise ValueError(
                f"offset_threshold ({self.offset_threshold}) must not exceed "
                f"onset_threshold ({self.onset_threshold})"
            )
        return self


class PerceptionConfig(Section):
    """Local parsing of I⁺: segmentation, the object map, marks, payload and symbol reading."""

    backend: Literal["depth", "fastsam"] = "depth"
    opencv_threads: int = Field(default=1, ge=0, le=256)
    """OpenCV's worker threads, for the whole daemon (the monitor's per-frame calls too); 1
    runs each call on its caller's thread, which costs less CPU here than a pool
    (assistd/opencv_threads.py); 0 keeps OpenCV's default, one per core."""
    weights: ConfigPath | None = None
    """FastSAM weights file (``fastsam`` backend); checked before any model is built."""
    workspace_only: bool = True
    """Keep only objects whose top centre lies inside the calibrated workspace envelope grown
    by ``workspace_margin_mm`` (a block just out of reach can still be a reference)."""
    workspace_margin_mm: float = Field(default=50.0, ge=0)
    max_object_height_mm: float = Field(default=80.0, gt=0)
    """Taller things (the arm, a forearm, a mug) are not objects, nor is anything touching
    them (a mug's side, cut off its rim)."""
    low_object_height_mm: float = Field(default=20.0, gt=0)
    """Lower than any block (the task's stand 30 mm): a pen, a cable. Touching pieces of such
    a thing are one object, never read as a block (perception/non_blocks.py)."""
    device: str = "cpu"
    """Where FastSAM runs: ``cpu``, ``cuda`` or ``cuda:N``."""
    min_height_mm: float = Field(default=8.0, gt=0)
    """What stands lower than this above the table plane is table (tape, mat, shadows)."""
    plane_inlier_mm: float = Field(default=5.0, gt=0)
    """RANSAC inlier distance for the table plane (D435i noise at 0.7 m is ~2.5 mm)."""
    max_plane_tilt_deg: float = Field(default=12.0, gt=0, le=45)
    """A fitted table plane tilted more than this from the calibrated one is refused."""
    min_object_mm: float = Field(default=12.0, gt=0)
    """Side of the smallest object: a piece with less than half that square's area (at the far
    end of the table) is noise. (A side face cut off its block is told by where it stands, not
    by its size: perception/side_faces.py.)"""
    fastsam_conf: float = Field(default=0.4, gt=0, lt=1)
    fastsam_iou: float = Field(default=0.9, gt=0, le=1)
    fastsam_imgsz: int = Field(default=640, ge=32, le=2048)
    grasp_clearance_mm: float = Field(default=8.0, ge=0)
    """Gripper opening beyond the object's width across the closing axis (both sides)."""
    id_match_mm: float = Field(default=8.0, gt=0)
    """An object whose top centre moved less than this since the previous map keeps its ID."""
    symbol_templates: ConfigPath | None = None
    """Folder of a user's own block faces named by symbol (``0.png``…, ``plus.png``,
    ``minus.png``, ``times.png``, ``divide.png``, ``equals.png``), matched before the default
    reader; None: ``symbols/`` in the calibration folder when ``assistd calibrate symbols``
    has written it there, else the default reader alone."""
    symbol_min_confidence: float = Field(default=0.8, ge=0, le=1)
    """Below this the symbol reader abstains (``symbol = None``)."""
    symbol_prefer_upright: bool = True
    """Blocks are put down to read upright in the image: a face whose turns read as two
    symbols (an un-underlined 6 is a 9 upside down) is read as it lies, not abstained on."""
    payload_crop: Literal["workspace", "none"] = "workspace"
    """Cut the images sent to the planner to the calibrated workspace (the person and the
    room beyond the table stay on the robot), or send whole frames."""
    jpeg_quality: int = Field(default=85, ge=10, le=100)
    payload_width: int | None = Field(default=None, ge=64, le=4096)
    """Width of the images sent to the planner (aspect kept); None sends the camera's."""
    pre_marks: Literal["none", "matched"] = "none"
    """I⁻ in the payload: unmarked, or with the marks of I⁺ objects matched in it (README)."""


class PlannerConfig(Section):
    """The planner (assistd.planning): ``openai`` is any OpenAI-compatible VLM endpoint, with
    ``provider`` choosing how structured output is requested; ``rules`` the deterministic
    number-block planner; ``replay`` answers from a recorded session."""

    kind: Literal["none", "rules", "replay", "openai"] = "none"
    mode: Literal["proposed", "post_only", "always_on", "request_driven"] = "proposed"
    base_url: str = "http://127.0.0.1:8000/v1"
    model: str = "gpt-4o"
    provider: Literal["openai", "vllm", "ollama", "gemini", "none"] = "openai"
    temperature: float = Field(default=0.0, ge=0, le=2)
    max_tokens: int = Field(default=1024, gt=0)
    connect_timeout_s: PositiveSeconds = 5.0
    read_timeout_s: PositiveSeconds = 60.0
    deadline_s: PositiveSeconds = 90.0
    """Everything one decision may take: every call, retry, backoff and re-ask."""
    max_retries: int = Field(default=3, ge=0, le=10)
    """Retries of one call after a timeout, a connection error, HTTP 429 or 5xx."""
    retry_backoff_s: PositiveSeconds = 0.5
    """First backoff delay; it doubles per retry up to ``retry_backoff_max_s``, with jitter."""
    retry_backoff_max_s: PositiveSeconds = 8.0
    max_retry_after_s: PositiveSeconds = 30.0
    """Longest ``Retry-After`` honoured; a longer one gives the decision up (the robot waits)."""
    max_reasks: int = Field(default=1, ge=0, le=1)
    """Re-asks after an unusable answer (truncated, refused, empty, not JSON, off-contract)."""
    max_actions: int = Field(default=8, ge=1, le=8)
    """Longest plan accepted by local validation."""
    max_response_bytes: int = Field(default=4_000_000, gt=0)
    """Largest HTTP body read from the model; reading stops past it and the answer is
    unusable (a server streaming without end must not fill the memory)."""
    image_detail: Literal["auto", "low", "high"] = "auto"
    """OpenAI's image ``detail`` (sent with provider ``openai`` only)."""
    prompts_dir: ConfigPath | None = None
    """Folder with the system prompt and the mode blocks; default: the repository's prompts/."""
    min_symbol_confidence: float = Field(default=0.0, ge=0, le=1)
    """The rules planner ignores symbols read with less confidence (as unreadable)."""
    fallback: Literal["none", "rules"] = "none"
    """What decides while the model endpoint cannot be reached (``openai`` only): the rules
    planner, or nothing (the decision is rejected and the robot waits)."""
    api_key_env: str = DEFAULT_API_KEY_ENV
    """The environment variable holding the key; when set, it wins over ``api_key_file``."""
    api_key_file: KeyFilePath | None = None
    """A file holding only the key, read when ``api_key_env`` is not set: e.g. the systemd
    credential ``${CREDENTIALS_DIRECTORY}/vlm_api_key`` (``LoadCredential=``)."""
    replan_on_failure: int = Field(default=1, ge=0, le=3)
    """Planner queries after an executed plan fails verification past the arm's own retries:
    the planner is told what was tried and what verification saw, on a fresh I⁺."""
    replay_session: ConfigPath | None = None
    confirm: Literal["never", "ui"] = "never"
    """``ui``: a validated plan waits for OK on the operator page (``[ui]``) before the arm
    moves; without one within ``confirm_timeout_s`` it becomes a wait (``not_confirmed``)."""
    confirm_timeout_s: PositiveSeconds = 30.0

    @model_validator(mode="after")
    def _no_credentials_in_base_url(self) -> PlannerConfig:
        """Refuse ``user:password@`` in ``base_url``: it is printed (check-config, doctor,
        errors, session files) where the key is masked. A ConfigError, not a ValueError, so
        that pydantic's error (which quotes the input) never shows the URL."""
        rest = self.base_url.split("//", 1)[1] if "//" in self.base_url else self.base_url
        if "@" in re.split(r"[/?#]", rest, maxsplit=1)[0]:
            raise ConfigError(
                "planner.base_url: holds a user name or password (user:password@host); put "
                f"credentials in the key ({self.api_key_env} or planner.api_key_file), not the "
                "URL"
            )
        return self


# --- arm, calibration, safety -------------------------------------------------------------


class MotionSettings(Section):
    """The motion primitives' heights (mm above the table), speeds (pymycobot 1–100) and the
    gripper's yaw: read from ``[arm]``, planned with by :mod:`assistd.execution.motion_plan`.

    Defaults suit the paper's 30 mm number blocks and the 280's adaptive gripper: the tool
    point closes 15 mm above the table (half-way up a block) and releases 2 mm higher, so a
    carried block is let go just above the table instead of being pressed into it."""

    approach_height_mm: float = Field(default=80.0, gt=0)
    """Travel height above a target: clears 30 mm blocks with a carried block below the jaws."""
    grasp_height_mm: float = Field(default=15.0, gt=0)
    lift_height_mm: float = Field(default=80.0, gt=0)
    place_height_mm: float = Field(default=17.0, gt=0)
    descend_speed: int = Field(default=20, ge=1, le=100)
    """Straight-line moves down to and up from the table (also with a block held)."""
    gripper_speed: int = Field(default=50, ge=1, le=100)
    gripper_yaw_deg: float = 0.0
    """rz of the downward gripper, near which grounding chooses a grasp axis. 0 closes the jaws
    along base x, across the expression row (which reads along base −y in the nominal
    calibration), so fingers never reach into the gaps between neighbouring blocks. Assumes
    the jaws close along the flange x axis."""

    @model_validator(mode="after")
    def _heights(self) -> MotionSettings:
        low = max(self.grasp_height_mm, self.place_height_mm)
        if min(self.approach_height_mm, self.lift_height_mm) < low:
            raise ValueError(
                "approach_height_mm and lift_height_mm must be at least grasp_height_mm and "
                f"place_height_mm ({low} mm)"
            )
        return self


class ArmConfig(MotionSettings):
    kind: Literal["none", "sim", "mycobot"] = "none"
    port: str = "/dev/ttyTHS1"
    baud: int = Field(default=1_000_000, gt=0)
    speed: int = Field(default=40, ge=1, le=100)
    """Travel speed: joint moves between targets and to the observation pose."""
    reply_timeout_s: PositiveSeconds = 0.5
    motion_timeout_s: PositiveSeconds = 15.0
    gripper_max_width_mm: float = Field(default=60.0, gt=0)
    """Jaw opening at gripper value 100 (value is taken as proportional to the opening)."""
    # Grounding (assistd.execution.grounding).
    place_gap_mm: float = Field(default=5.0, ge=0)
    """Gap between a placed object and its reference at offset_scale 1.0 (adjacent)."""
    place_snap_deg: float = Field(default=15.0, ge=0, le=45)
    """A place goes along the reference's own footprint axis when that is within this angle
    of the image direction (rows follow the table, not the camera); 0: always the image's."""
    finger_clearance_mm: float = Field(default=2.5, ge=0)
    """The jaws open to the object's width plus this on each side, not fully: open fingers
    must fit between neighbouring blocks."""
    finger_thickness_mm: float = Field(default=8.0, gt=0)
    """A finger's footprint along the closing axis (for the clearance check)."""
    finger_width_mm: float = Field(default=16.0, gt=0)
    """A finger's footprint across the closing axis."""
    # Verification and retries (assistd.execution.verify, controller_step).
    verify_angle_tolerance_deg: float = Field(default=25.0, gt=0, le=90)
    """Largest angle between the stated direction and reference → placed object."""
    verify_distance_tolerance_mm: float = Field(default=10.0, gt=0)
    """Largest error of the reference → placed object distance against the grounded one."""
    verify_moved_tolerance_mm: float = Field(default=6.0, gt=0)
    """An object the plan did not move that moved further than this was knocked (Pick)."""
    max_retries: int = Field(default=2, ge=0, le=5)
    """Re-grounded attempts after a failed verification, before recovery."""
    observe_settle_s: float = Field(default=0.3, ge=0, le=10)
    """Wait after the arm is back at the observation pose before the verifying frame."""


class CalibrationConfig(Section):
    dir: ConfigPath = CALIBRATION_DIR
    """Folder of the calibration files; default the nominal one shipped with assistd (right
    for the simulator only: a real robot's comes from ``assistd calibrate``)."""
    camera_to_base: str = "camera_to_base.json"
    workspace: str = "workspace.json"
    intrinsics_override: str | None = None


class SafetyConfig(Section):
    min_height_above_table_mm: float = Field(default=15.0, ge=0)
    max_speed: int = Field(default=60, ge=1, le=100)
    pause_on_human_motion: bool = True
    human_clear_timeout_s: PositiveSeconds = 20.0
    object_clearance_mm: float = Field(default=0.5, ge=0)
    """A placed object's footprint, and the open fingers, keep at least this far from every
    other object's footprint; a target closer than that is refused."""


class SessionConfig(Section):
    data_dir: ConfigPath | None = None
    """Where session folders go; default ``$STATE_DIRECTORY`` (systemd) or ~/.local/share."""
    save_snapshots: bool = True
    min_free_mb: float = Field(default=100.0, ge=0)
    """Free space the session's filesystem must have at start and before each event (a
    warning below twice this); below it the daemon stops rather than act unrecorded."""

    def resolved_data_dir(self) -> Path:
        if self.data_dir is not None:
            return self.data_dir
        state = os.environ.get("STATE_DIRECTORY")
        if state:
            return Path(state.split(":")[0])
        return Path.home() / ".local" / "share" / "assistd"


class MemoryConfig(Section):
    """The assist memory (:mod:`assistd.session.assist_memory`): what the robot did and what
    the person undid, kept in the session's ``memory.jsonl`` and told to the planner."""

    enabled: bool = True
    """Keep the memory (and restore it from the session directory); false: every event is
    planned as if nothing had happened before."""
    max_entries: int = Field(default=200, ge=1, le=100_000)
    """Records kept (in memory, and on disk once the file is compacted)."""
    history_in_request: bool = True
    """Tell the model the recent history (a short text in the request); the policy below
    holds either way."""
    history_items: int = Field(default=6, ge=1, le=50)
    """Most lines of history in a request."""
    history_max_chars: int = Field(default=800, ge=200, le=8000)
    """Most characters of history text in a request."""
    after_undo: Literal["do_not_repeat", "allow"] = "do_not_repeat"
    """After the person undid an assist, ``do_not_repeat`` waits (code ``undone``) instead of
    proposing the same symbol for the same expression again, until the expression changes;
    ``allow`` only tells the planner."""
    undo_distance_mm: float = Field(default=20.0, gt=0, le=200)
    """A placed block found further than this from where the robot put it has been moved."""


class LoggingConfig(Section):
    level: Literal["debug", "info", "warning", "error"] = "info"
    format: Literal["console", "json"] = "console"


class UiConfig(Section):
    """The operator page (:mod:`assistd.ui`), served from the daemon's own event loop."""

    listen: str | None = None
    """``HOST:PORT`` to serve the page on, or a bare ``PORT`` for localhost (``assistd run
    --ui`` sets it); None: no page."""
    token_env: str = DEFAULT_UI_TOKEN_ENV
    """The environment variable holding the page's token; when set, it wins over
    ``token_file``. Needed to serve on any address but localhost."""
    token_file: KeyFilePath | None = None
    """A file holding only the token, e.g. the systemd credential
    ``${CREDENTIALS_DIRECTORY}/ui_token``."""
    image_fps: float = Field(default=5.0, gt=0, le=30)
    """Most live images per second the page is sent."""
    activity_s: PositiveSeconds = 20.0
    """How much of ρ(t) the page plots."""

    @field_validator("listen")
    @classmethod
    def _host_port(cls, value: str | None) -> str | None:
        if value is not None:
            parse_listen(value)
        return value


def parse_listen(value: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[::1]:8080`` for IPv6) as (host, port), a bare ``PORT`` on localhost;
    ValueError naming the form."""
    if value.isdigit():
        value = f"127.0.0.1:{value}"
    host, sep, port = value.rpartition(":")
    host = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    if not sep or not host or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"{value!r} is not HOST:PORT (e.g. 127.0.0.1:8080)")
    return host, int(port)


class SupervisorConfig(Section):
    shutdown_timeout_s: float = Field(default=4.0, gt=0, le=30)
    """Upper bound on a clean stop; systemd's TimeoutStopSec should exceed it."""
    restart: Backoff = Backoff()
    max_restarts: int = Field(default=10, ge=0)
    """Restarts of one stage within ``restart_window_s`` before the daemon gives up."""
    restart_window_s: PositiveSeconds = 60.0
    state_file: ConfigPath | None = None
    """Where the daemon publishes its state for ``assistd status``; default
    ``$RUNTIME_DIRECTORY/state.json`` (systemd), else under ``$XDG_RUNTIME_DIR`` or /tmp."""
    state_interval_s: PositiveSeconds = 1.0

    def resolved_state_file(self) -> Path:
        if self.state_file is not None:
            return self.state_file
        return default_state_file()


class Config(Section):
    camera: CameraConfig = SimCamera()
    monitor: MonitorConfig = MonitorConfig()
    perception: PerceptionConfig = PerceptionConfig()
    planner: PlannerConfig = PlannerConfig()
    arm: ArmConfig = ArmConfig()
    calibration: CalibrationConfig = CalibrationConfig()
    safety: SafetyConfig = SafetyConfig()
    session: SessionConfig = SessionConfig()
    memory: MemoryConfig = MemoryConfig()
    logging: LoggingConfig = LoggingConfig()
    supervisor: SupervisorConfig = SupervisorConfig()
    handeye: HandEyeConfig = HandEyeConfig()
    ui: UiConfig = UiConfig()

    @model_validator(mode="after")
    def _confirm_needs_the_page(self) -> Config:
        if self.planner.confirm == "ui" and self.ui.listen is None:
            raise ConfigError(
                'planner.confirm = "ui" needs the operator page: set ui.listen '
                "(or pass --ui HOST:PORT to assistd run)"
            )
        return self
