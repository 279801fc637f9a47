"""The values that travel between stages.

Stages never share objects other than these: a frame source produces :class:`Frame`, the event
monitor produces :class:`EventSnapshot`, the parser adds an :class:`ObjectMap`, the planner
returns a :class:`Plan`, and the controller records a :class:`Decision`.

Image arrays follow OpenCV conventions (BGR colour, row-major ``H×W``); metric values are in
metres and radians unless a field name says otherwise (``_mm``, ``_deg``).

One module of over 400 lines on purpose: it is the contract between the stages, so every value
that crosses one (with the camera model a frame carries) is defined, and read, in one place.
"""

from __future__ import annotations

import enum
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Annotated, Literal, get_args

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field, model_validator

ColorImage = npt.NDArray[np.uint8]
"""H×W×3 uint8, BGR."""
DepthImage = npt.NDArray[np.uint16]
"""H×W uint16 in device units; multiply by ``Frame.depth_scale`` for metres."""
Mask = npt.NDArray[np.bool_]


DistortionModel = Literal[
    "none",
    "modified_brown_conrady",
    "inverse_brown_conrady",
    "ftheta",
    "brown_conrady",
    "kannala_brandt4",
]
"""librealsense's ``rs2_distortion`` models, named as pyrealsense2's ``rs.distortion`` members."""

DISTORTION_MODELS: tuple[DistortionModel, ...] = get_args(DistortionModel)

_F64 = npt.NDArray[np.float64]
_BROWN_CONRADY = ("brown_conrady", "modified_brown_conrady", "inverse_brown_conrady")
_FLT_EPSILON = float(np.finfo(np.float32).eps)
"""C's FLT_EPSILON, librealsense's threshold for zero coefficients and radii."""
_UNDISTORT_ITERATIONS = 10
"""librealsense's fixed-point iterations for inverting Brown-Conrady ("determined empirically")."""
_KB4_NEWTON_ITERATIONS = 4
"""librealsense's Newton steps for inverting Kannala-Brandt."""


def implied_model(coeffs: Sequence[float]) -> DistortionModel:
    """The model of intrinsics saved before the model was: their coefficients were documented
    as Brown-Conrady (which is OpenCV's plumb-bob model), so non-zero ones are that."""
    return "brown_conrady" if any(c != 0.0 for c in coeffs) else "none"


@dataclass(frozen=True, slots=True)
class Intrinsics:
    """Intrinsics of the colour stream (depth is aligned to it): pinhole plus a distortion model.

    ``model`` and ``coeffs`` are the SDK's (``rs2_intrinsics``): projection and deprojection
    follow librealsense's ``rs2_project_point_to_pixel`` and ``rs2_deproject_pixel_to_point``,
    so pixels are those of the images the stream delivers. A D435i colour stream reports a
    (plain or inverse) Brown-Conrady model with zero coefficients: exactly the pinhole, as is
    ``none``. ``matrix()`` is K alone; :meth:`undistorted` is the ideal camera with that K.

    Two deliberate departures, where the SDK's deprojection is not the inverse of its own
    projection: ``modified_brown_conrady`` (the SDK leaves the pixel undistorted and asserts in
    debug builds) is inverted like ``inverse_brown_conrady``, whose projection it shares; and
    ``ftheta`` is inverted exactly (the SDK divides by ``atan(2·tan(ω/2))`` for ``2·tan(ω/2)``).
    """

    width: int
    height: int
    fx: float
    fy: float
    ppx: float
    ppy: float
    coeffs: tuple[float, float, float, float, float] = (0.0, 0.0, 0.0, 0.0, 0.0)
    model: DistortionModel = "none"

    def __post_init__(self) -> None:
        if self.model not in DISTORTION_MODELS:
            raise ValueError(f"distortion model {self.model!r} is not one of {DISTORTION_MODELS}")
        if len(self.coeffs) != 5:
            raise ValueError(f"{len(self.coeffs)} distortion coefficients (5 expected)")

    @property
    def distorted(self) -> bool:
        """False where projection is exactly the pinhole: model ``none``, a Brown-Conrady model
        with all-zero coefficients, or an F-theta one with ω = 0 (its limit)."""
        if self.model == "none":
            return False
        if self.model in _BROWN_CONRADY:
            return any(c != 0.0 for c in self.coeffs)
        return not (self.model == "ftheta" and self.coeffs[0] == 0.0)

    def undistorted(self) -> Intrinsics:
        """The ideal pinhole camera with the same K: the one an undistorted image is taken with."""
        return replace(self, coeffs=(0.0, 0.0, 0.0, 0.0, 0.0), model="none")

    def project_points(self, points: npt.ArrayLike) -> _F64:
        """Camera-frame points (…×3, metres, z > 0) → pixels (…×2), through the distortion.

        Not finite where z = 0; meaningless (but computed) where z < 0.
        """
        p = np.asarray(points, dtype=np.float64)
        with np.errstate(divide="ignore", invalid="ignore"):
            if not self.distorted:  # the same operations in one pass (the renderer's hot path)
                pinhole: _F64 = p[..., :2] / p[..., 2:3] * (self.fx, self.fy) + (self.ppx, self.ppy)
                return pinhole
            x, y = p[..., 0] / p[..., 2], p[..., 1] / p[..., 2]
            if self.distorted:
                x, y = _distort(self, x, y)
            uv: _F64 = np.stack((x * self.fx + self.ppx, y * self.fy + self.ppy), axis=-1)
        return uv

    def rays(self, u: npt.ArrayLike, v: npt.ArrayLike) -> _F64:
        """Pixels (u, v) → their viewing rays (…×3) in the camera frame, scaled to z = 1."""
        uu = (np.asarray(u, dtype=np.float64) - self.ppx) / self.fx
        vv = (np.asarray(v, dtype=np.float64) - self.ppy) / self.fy
        x, y = np.broadcast_arrays(uu, vv)
        if self.distorted:
            x, y = _undistort(self, x, y)
        rays: _F64 = np.stack((x, y, np.ones_like(x)), axis=-1)
        return rays

    def deproject_pixels(self, u: npt.ArrayLike, v: npt.ArrayLike, depth_m: npt.ArrayLike) -> _F64:
        """Pixels (u, v) with z-depth in metres → camera-frame points (…×3, broadcast)."""
        r = self.rays(u, v)
        z = np.asarray(depth_m, dtype=np.float64)
        x, y, zz = np.broadcast_arrays(r[..., 0] * z, r[..., 1] * z, z)
        points: _F64 = np.stack((x, y, zz), axis=-1)
        return points

    def deproject(self, u: float, v: float, depth_m: float) -> tuple[float, float, float]:
        """Pixel (u, v) at ``depth_m`` metres → point in the camera frame (metres)."""
        p = self.deproject_pixels(u, v, depth_m)
        return (float(p[0]), float(p[1]), float(p[2]))

    def project(self, x: float, y: float, z: float) -> tuple[float, float]:
        """Point in the camera frame (metres, z > 0) → pixel (u, v)."""
        uv = self.project_points((x, y, z))
        return (float(uv[0]), float(uv[1]))

    def matrix(self) -> npt.NDArray[np.float64]:
        """The 3×3 camera matrix K (of the pinhole part; see :meth:`undistorted`)."""
        return np.array(
            [[self.fx, 0.0, self.ppx], [0.0, self.fy, self.ppy], [0.0, 0.0, 1.0]],
            dtype=np.float64,
        )


def _distort(k: Intrinsics, x: _F64, y: _F64) -> tuple[_F64, _F64]:
    """Ideal normalised image coordinates → distorted ones, as ``rs2_project_point_to_pixel``."""
    c0, c1, c2, c3, c4 = k.coeffs
    if k.model == "brown_conrady":  # OpenCV's plumb-bob: tangential terms on the ideal point
        r2 = x * x + y * y
        f = 1 + c0 * r2 + c1 * r2 * r2 + c4 * r2 * r2 * r2
        return (
            x * f + 2 * c2 * x * y + c3 * (r2 + 2 * x * x),
            y * f + 2 * c3 * x * y + c2 * (r2 + 2 * y * y),
        )
    if k.model in _BROWN_CONRADY:  # modified / inverse: tangential terms on the radial result
        r2 = x * x + y * y
        f = 1 + c0 * r2 + c1 * r2 * r2 + c4 * r2 * r2 * r2
        x, y = x * f, y * f
        return (
            x + 2 * c2 * x * y + c3 * (r2 + 2 * x * x),
            y + 2 * c3 * x * y + c2 * (r2 + 2 * y * y),
        )
    r = np.maximum(np.hypot(x, y), _FLT_EPSILON)
    if k.model == "ftheta":
        scale = np.arctan(2 * r * math.tan(c0 / 2)) / c0 / r
    elif k.model == "kannala_brandt4":
        theta = np.arctan(r)
        t2 = theta * theta
        scale = theta * (1 + t2 * (c0 + t2 * (c1 + t2 * (c2 + t2 * c3)))) / r
    else:
        return x, y
    return x * scale, y * scale


def _undistort(k: Intrinsics, x: _F64, y: _F64) -> tuple[_F64, _F64]:
    """Distorted normalised image coordinates → ideal ones, as ``rs2_deproject_pixel_to_point``
    (with the two departures the class names): the inverse of :func:`_distort`."""
    c0, c1, c2, c3, c4 = k.coeffs
    if k.model in _BROWN_CONRADY:
        if all(abs(c) < _FLT_EPSILON for c in k.coeffs):
            return x, y  # the SDK treats such coefficients as zero here
        on_radial = k.model != "brown_conrady"
        x0, y0 = x, y
        for _ in range(_UNDISTORT_ITERATIONS):
            r2 = x * x + y * y
            icdist = 1 / (1 + ((c4 * r2 + c1) * r2 + c0) * r2)
            xq, yq = (x / icdist, y / icdist) if on_radial else (x, y)
            dx = 2 * c2 * xq * yq + c3 * (r2 + 2 * xq * xq)
            dy = 2 * c3 * xq * yq + c2 * (r2 + 2 * yq * yq)
            x, y = (x0 - dx) * icdist, (y0 - dy) * icdist
        return x, y
    rd = np.maximum(np.hypot(x, y), _FLT_EPSILON)
    if k.model == "ftheta":
        scale = np.tan(c0 * rd) / (2 * math.tan(c0 / 2)) / rd
    elif k.model == "kannala_brandt4":
        theta, t2 = rd, rd * rd
        active = np.ones(rd.shape, np.bool_)
        for _ in range(_KB4_NEWTON_ITERATIONS):
            f = theta * (1 + t2 * (c0 + t2 * (c1 + t2 * (c2 + t2 * c3)))) - rd
            active &= np.abs(f) >= _FLT_EPSILON  # the SDK stops once |f| < FLT_EPSILON
            if not active.any():
                break
            df = 1 + t2 * (3 * c0 + t2 * (5 * c1 + t2 * (7 * c2 + 9 * t2 * c3)))
            theta = np.where(active, theta - f / df, theta)
            t2 = theta * theta
        scale = np.tan(theta) / rd
    else:
        return x, y
    return x * scale, y * scale


@dataclass(frozen=True, slots=True, eq=False)
class Frame:
    """One aligned RGB-D frame, owned by assistd (copied out of any SDK pool)."""

    color: ColorImage
    depth: DepthImage
    depth_scale: float
    """Metres per depth unit (the D435i default is 0.001)."""
    intrinsics: Intrinsics
    timestamp: float
    """Seconds on a monotonic clock: the process's for a live camera, the recording's own for
    playback (so a replay times the same at any speed), the simulated one for the simulator."""
    frame_number: int
    """The source's own frame counter (RealSense frame number, sim tick)."""
    device_time_ms: float = math.nan
    """The device's timestamp in milliseconds, when the source has one."""

    def depth_m(self) -> npt.NDArray[np.float32]:
        """Depth in metres as float32; missing depth stays 0."""
        return np.multiply(self.depth, self.depth_scale, dtype=np.float32)


class Trigger(str, enum.Enum):
    """What made the pipeline hand a snapshot to planning."""

    EVENT = "event"  # a completed human interaction (the proposed method)
    PERIODIC = "periodic"  # the always-on baseline's fixed schedule
    REQUEST = "request"  # an explicit user request
    REPLAN = "replan"  # the workspace after a plan that failed verification, asked again


@dataclass(frozen=True, slots=True, eq=False)
class EventSnapshot:
    """Stable observations around one human interaction.

    ``pre`` is I⁻, the last stable frame before onset; ``post`` is I⁺, the first frame of the
    stable period after offset. ``clip`` holds the always-on baseline's sampled frames.
    """

    event_id: str
    trigger: Trigger
    pre: Frame | None
    post: Frame
    onset_frame: int
    offset_frame: int
    onset_t: float
    offset_t: float
    clip: tuple[Frame, ...] = ()


@dataclass(frozen=True, slots=True)
class Grasp:
    """A top-down grasp proposal in the camera frame."""

    point_cam: tuple[float, float, float]
    yaw: float
    """Rotation of the gripper about the table normal, radians, in the image plane."""
    opening_m: float


@dataclass(frozen=True, slots=True, eq=False)
class ObjectInstance:
    """One entry T⁺[id] of the post-event object map."""

    id: int
    box: tuple[int, int, int, int]
    """x0, y0, x1, y1 in pixels, exclusive of x1/y1."""
    mask: Mask
    score: float
    anchor: tuple[float, float]
    """2D reference point (u, v) where the ID mark is drawn."""
    centroid_cam: tuple[float, float, float]
    """Top-surface centroid in the camera frame, metres."""
    size_m: tuple[float, float, float]
    """Footprint length, width and height above the table, metres."""
    grasp: Grasp
    symbol: str | None = None
    symbol_confidence: float = 0.0
    symbol_could_be: tuple[str, ...] | None = None
    """Unread (``symbol`` None): the symbols the reader does not rule out; None: any."""


@dataclass(frozen=True, slots=True, eq=False)
class ObjectMap:
    """T⁺: the ID-indexed objects of one observation."""

    objects: dict[int, ObjectInstance] = field(default_factory=dict)

    def ids(self) -> list[int]:
        return sorted(self.objects)

    def __contains__(self, object_id: object) -> bool:
        return object_id in self.objects

    def __getitem__(self, object_id: int) -> ObjectInstance:
        return self.objects[object_id]

    def __len__(self) -> int:
        return len(self.objects)


@dataclass(frozen=True, slots=True, eq=False)
class Event:
    """A snapshot together with the parse of its post frame: what the planner sees."""

    snapshot: EventSnapshot
    object_map: ObjectMap

    @property
    def event_id(self) -> str:
        return self.snapshot.event_id


# --- The planner contract ---------------------------------------------------------------
# Strict pydantic models: unknown fields are rejected, numbers must be finite, and a string is
# never coerced into an ID. Free text (reasoning, wait reasons) is logged and never executed.

_STRICT = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False, frozen=True)

Relation = Literal["left", "right", "above", "below"]
"""Image-relative directions, as the model sees the marked image."""


MAX_PLAN_ACTIONS = 8
"""Upper bound on a plan's actions (four pick-and-place pairs); local validation may be tighter."""

# The descriptions travel in the exported JSON Schema (assistd.planning.contract): they are the
# model's field-level documentation of the contract.


class PickAction(BaseModel):
    """Grasp one object; the arm then holds it until the next place."""

    model_config = _STRICT
    type: Literal["pick"]
    target_id: int = Field(ge=0, description="ID of the object to grasp, as marked in the image.")


class PlaceAction(BaseModel):
    """Put the held object down next to a reference object."""

    model_config = _STRICT
    type: Literal["place"]
    reference_id: int = Field(
        ge=0, description="ID of the object the held one is placed next to (not the held one)."
    )
    relative_pos: Relation = Field(
        description="Side of the reference object, as seen in the image: left, right, above "
        "or below."
    )
    offset_scale: float = Field(
        ge=0.5,
        le=3.0,
        description="Distance from the reference in object widths, 0.5 to 3.0 (1.0: adjacent).",
    )


WaitCode = Literal[
    "no_valid_completion", "not_finished", "unreadable", "ambiguous", "unsafe", "undone", "other"
]
"""Why a plan waits, for machines: the scorer reads this, never the free text."""
WAIT_CODES: tuple[str, ...] = get_args(WaitCode)


class WaitAction(BaseModel):
    """Do nothing until the next observed change."""

    model_config = _STRICT
    type: Literal["wait"]
    code: WaitCode = Field(
        description="Why, as a code: no_valid_completion (the task is set up and no object "
        "present completes it), not_finished (the person is still working), unreadable (an "
        "object that matters cannot be read), ambiguous (what would help is unclear), unsafe "
        "(acting now would be unsafe), undone (the person undid this very assist for this "
        "expression: it is not proposed again until the expression changes), other."
    )
    reason: str = Field(max_length=500, description="Why no action is taken, in words.")


_LEGACY_NO_COMPLETION = re.compile(
    r"no (valid |possible |correct )?(completion|solution|result|answer)"
    r"|cannot be (completed|solved)|can't be (completed|solved)|not (solvable|completable)"
    r"|unsolvable|no block (for|with) the result|result (block )?is (missing|not available)",
    re.IGNORECASE,
)
"""What counted as "no valid completion exists" in a wait's text before waits had a code."""


def infer_wait_code(reason: str) -> WaitCode:
    """The code of a wait recorded before waits had one, from its text as it was then scored."""
    return "no_valid_completion" if _LEGACY_NO_COMPLETION.search(reason) else "other"


def with_wait_codes(data: object) -> tuple[object, bool]:
    """``data`` (a plan or decision as JSON data) with a code inferred for every wait that has
    none, as a copy, and whether any was: records stay readable across the contract change."""
    if not isinstance(data, dict) or not isinstance(data.get("actions"), list):
        return data, False
    actions: list[object] = []
    for action in data["actions"]:
        if isinstance(action, dict) and action.get("type") == "wait" and "code" not in action:
            action = {**action, "code": infer_wait_code(str(action.get("reason", "")))}
        actions.append(action)
    if actions == data["actions"]:
        return data, False
    return {**data, "actions": actions}, True


Action = Annotated[PickAction | PlaceAction | WaitAction, Field(discriminator="type")]


class Plan(BaseModel):
    """What the planner returns: reasoning (logged only), an inferred goal, and actions."""

    model_config = _STRICT
    reasoning: str = Field(
        max_length=4000, description="Short explanation of the decision; logged, never executed."
    )
    goal: str = Field(max_length=500, description="The task-level goal inferred from the scene.")
    actions: list[Action] = Field(
        min_length=1,
        max_length=MAX_PLAN_ACTIONS,
        description="pick/place pairs in execution order, or a single wait.",
    )


# --- Decisions and outcomes --------------------------------------------------------------


def marking_inferred_wait_codes(data: object) -> object:
    """A record's before-validator: ``data`` with its waits' codes inferred and
    ``wait_code_inferred: true`` when any had none (:func:`with_wait_codes`), else ``data``."""
    upgraded, inferred = with_wait_codes(data)
    if inferred and isinstance(upgraded, dict):
        return {**upgraded, "wait_code_inferred": True}
    return data


class DecisionStatus(str, enum.Enum):
    EXECUTED = "executed"
    WAITED = "waited"
    REJECTED = "rejected"
    FAILED = "failed"
    STALE = "stale"  # superseded by a newer human event before the arm moved
    DRY_RUN = "dry_run"  # a plan that acts, grounded and logged; arm.kind = "none" moved nothing
    EXECUTING = "executing"  # recorded before the arm moves; the event's next line is the outcome
    VETOED = "vetoed"  # the operator said no on the operator page (a veto, or assistance paused)


class Outcome(BaseModel):
    """The verification of one executed plan."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    verified: bool
    attempts: int = Field(ge=0)
    failure: str | None = None
    """A label of the paper's taxonomy (Pick, Place) or an execution error, when not verified."""
    detail: str = ""


class Decision(BaseModel):
    """One line of ``decisions.jsonl``: everything needed to score and replay a decision."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    event_id: str
    mode: str
    planner: str
    planner_calls: int = Field(ge=0)
    status: DecisionStatus
    rejection_reason: str | None = None
    goal: str | None = None
    actions: list[Action] = Field(default_factory=list)
    verification: Outcome | None = None
    latency_s: float | None = None
    prompt_version: str | None = None
    """Hash of the prompts and schema the planner used (assistd.planning.prompts)."""
    wait_code_inferred: bool = False
    """The record predates wait codes: its wait's code was inferred from the text on reading."""
    replan_of: str | None = None
    """The event whose executed plan failed verification and that this decision plans again."""

    @model_validator(mode="before")
    @classmethod
    def _legacy_waits(cls, data: object) -> object:
        return marking_inferred_wait_codes(data)
