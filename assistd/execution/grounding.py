"""Grounding: a validated, ID-only plan → metric targets in the robot base frame, each checked.

The planner never gives coordinates (the paper's "Local Post-Processing"): every ID is resolved
here in the post-event object map T⁺, whose entries carry camera-frame geometry from RGB-D
back-projection, and turned into base-frame targets through the calibrated ``T_base_camera``
(:mod:`assistd.execution.table_frame`).

``pick(id)``
    The object's grasp proposal: its point → base frame (x, y); the heights are the configured
    approach, grasp and lift heights above the table (``[arm]``). The jaws close along the
    grasp axis; for a square footprint either pair of faces will do, so of the two axes 90°
    apart the one whose open fingers keep furthest from the neighbours — at the pick *and*
    at the place that follows, which is why a pick is grounded together with its place — is
    taken (ties: the smaller wrist turn from ``arm.gripper_yaw_deg``; the jaws are symmetric,
    so yaws are taken modulo 180°). The jaws open only to the object's width plus
    ``arm.finger_clearance_mm`` on each side.
``place(ref, relation, offset_scale)``
    The reference's anchor (its top-surface centroid, base frame) moved along the relation's
    direction ``u`` — image-right, image-left, image-up or image-down at the reference,
    projected onto the table plane, or the reference's own footprint axis nearest it when
    that is within ``arm.place_snap_deg`` (people lay rows along the table's edges, not
    along the camera's view; the nominal camera looks 4.5° askew) — by::

        d = offset_scale · (h_ref(u) + h_obj(u) + gap)

    where ``h(u)`` is how far an object's footprint reaches from its centre along ``u``
    (for a rectangle of sides L × W at angle θ to ``u``: ½(L·|cos θ| + W·|sin θ|); 15 mm for a
    30 mm block facing ``u``) and ``gap`` is ``arm.place_gap_mm``. So 1.0 puts the object
    adjacent to the reference with that gap between them (two 30 mm blocks at 5 mm: centres
    35 mm apart), 2.0 one object-width further (leaving a slot free), and below 1.0 the two
    would overlap, which the clearance check refuses. The held object is turned by the
    smallest rotation that aligns it with the reference (modulo its symmetry), and keeps that
    yaw on the table.

Checks, for every target, before anything moves (a failure raises :class:`GroundingError`
with the reason; :meth:`Grounder.ground_check` returns it instead):

* the sequence: one object held at a time, a place follows a pick, the reference is on the
  table (not the held object), nothing is held at the end, a ``wait`` stands alone;
* the object fits the gripper (width ≤ stroke − 2 × clearance) and is tall enough for the
  jaws to close below its top at the grasp height;
* every commanded pose inside the workspace envelope and above the minimum height, at speeds
  within the limit (:class:`~assistd.execution.primitives.SafetyLimits`);
* reachable: within ``arm_reach_m`` of the base axis (``workspace.json``), and every pose of
  the primitive has an inverse-kinematics solution within the joint limits, the straight
  descents and lifts without a jump between adjacent solutions (the 280 refuses those);
* clear: the placed footprint keeps ``safety.object_clearance_mm`` from every other object on
  the table, and the open fingers at the grasp and at the release keep it from every object
  taller than the jaws' height. Earlier actions of the plan count: a placed object is an
  obstacle where it was put, a picked one no longer where it was.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from assistd.arms.base import OBSERVATION_ANGLES, Angles, Pose
from assistd.config import Config
from assistd.errors import ArmError, AssistdError
from assistd.execution.primitives import (
    MotionConfig,
    SafetyLimits,
    Step,
    plan_pick,
    plan_place,
)
from assistd.execution.table_frame import (
    FloatArray,
    Footprint,
    TableGeometry,
    TableObject,
    clearance_mm,
    wrap_period,
    wrap_rad,
)
from assistd.geometry.calibration import Calibration, load_from_config
from assistd.geometry.kinematics import inverse_kinematics
from assistd.types import (
    Intrinsics,
    ObjectMap,
    PickAction,
    PlaceAction,
    Plan,
    Relation,
    WaitAction,
)

_LINE_STEP_MM = 10.0
"""Straight moves are checked for reachability every this many millimetres."""
_MAX_JOINT_STEP_DEG = 20.0
"""An IK solution further than this from the last one along a line: the line left its branch
(the emulator's threshold, and the 280's error 33)."""


class GroundingError(AssistdError):
    """A plan cannot be turned into safe targets; ``reason`` says which action and why."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


@dataclass(frozen=True, slots=True)
class GroundingSettings:
    """Everything grounding needs besides the calibration (defaults: ``[arm]``/``[safety]``)."""

    motion: MotionConfig = field(default_factory=MotionConfig)
    place_gap_mm: float = 5.0
    place_snap_deg: float = 15.0
    finger_clearance_mm: float = 2.5
    object_clearance_mm: float = 0.5
    gripper_max_width_mm: float = 60.0
    finger_size_mm: tuple[float, float] = (8.0, 16.0)
    """A finger's footprint: thickness along the closing axis, width across it."""
    min_grip_depth_mm: float = 3.0
    """The jaws must close at least this far below the object's top."""
    tool_offset_mm: tuple[float, float, float] = (0.0, 0.0, 100.0)
    """The TCP in the flange frame (the driver's ``MyCobotSettings.tool_offset_mm``)."""
    ik_seed: Angles = OBSERVATION_ANGLES
    """Where reachability checks start from: where the arm waits between plans."""

    @classmethod
    def from_config(cls, config: Config, **overrides: object) -> GroundingSettings:
        arm = config.arm
        values: dict[str, object] = {
            "motion": MotionConfig.from_config(arm),
            "place_gap_mm": arm.place_gap_mm,
            "place_snap_deg": arm.place_snap_deg,
            "finger_clearance_mm": arm.finger_clearance_mm,
            "object_clearance_mm": config.safety.object_clearance_mm,
            "gripper_max_width_mm": arm.gripper_max_width_mm,
            "finger_size_mm": (arm.finger_thickness_mm, arm.finger_width_mm),
        }
        return cls(**(values | overrides))  # type: ignore[arg-type]


@dataclass(frozen=True, slots=True)
class PickTarget:
    action_index: int
    object_id: int
    x_mm: float
    y_mm: float
    yaw_deg: float
    """The gripper's yaw (rz of the downward TCP): its jaws close along this direction."""
    opening_mm: float
    steps: tuple[Step, ...]

    def __str__(self) -> str:
        return (
            f"pick {self.object_id} at ({self.x_mm:.1f}, {self.y_mm:.1f}) mm, yaw "
            f"{self.yaw_deg:.1f}°, opening {self.opening_mm:.1f} mm"
        )


@dataclass(frozen=True, slots=True)
class PlaceTarget:
    action_index: int
    object_id: int
    """The held object."""
    reference_id: int
    relation: Relation
    offset_scale: float
    x_mm: float
    y_mm: float
    yaw_deg: float
    opening_mm: float
    direction: tuple[float, float]
    """Unit table direction of the relation at the reference (base xy)."""
    distance_mm: float
    """Reference centre → target centre."""
    steps: tuple[Step, ...]

    def __str__(self) -> str:
        return (
            f"place {self.object_id} {self.relation} of {self.reference_id} "
            f"(×{self.offset_scale:g}, {self.distance_mm:.1f} mm) at "
            f"({self.x_mm:.1f}, {self.y_mm:.1f}) mm, yaw {self.yaw_deg:.1f}°"
        )


Target = PickTarget | PlaceTarget


@dataclass(frozen=True)
class GroundedPlan:
    """A plan with every action bound to checked base-frame targets."""

    plan: Plan
    targets: tuple[Target, ...]
    objects: dict[int, TableObject]
    """The object map located on the table, before the plan (by ID)."""
    final: dict[int, TableObject]
    """Where every object should be once the plan ran (moved ones at their targets)."""

    @property
    def acts(self) -> bool:
        return bool(self.targets)

    @property
    def moved(self) -> set[int]:
        return {t.object_id for t in self.targets}

    def pairs(self) -> list[tuple[PickTarget, PlaceTarget]]:
        picks = [t for t in self.targets if isinstance(t, PickTarget)]
        places = [t for t in self.targets if isinstance(t, PlaceTarget)]
        return list(zip(picks, places, strict=True))

    def __str__(self) -> str:
        return "; ".join(str(t) for t in self.targets) or "wait"


def _describe(index: int, action: PickAction | PlaceAction) -> str:
    if isinstance(action, PickAction):
        return f"action {index + 1} pick({action.target_id})"
    return (
        f"action {index + 1} place({action.reference_id}, {action.relative_pos}, "
        f"{action.offset_scale:g})"
    )


@dataclass(frozen=True)
class _Memo:
    """One grounding: the map and plan (as JSON), the result or the refusal's reason, and
    the table after each of its pairs."""

    object_map: ObjectMap
    key: str
    result: GroundedPlan | str
    tables: tuple[dict[int, TableObject], ...]

    def prefix(self, plan: Plan) -> GroundedPlan | None:
        """``plan`` grounded, when its actions are this plan's first pairs (each pair is
        grounded on the table the pairs before it left, so the answer is the same)."""
        if isinstance(self.result, str) or not plan.actions or len(plan.actions) % 2:
            return None
        pairs = len(plan.actions) // 2
        if pairs > len(self.tables) or plan.actions != self.result.plan.actions[: 2 * pairs]:
            return None
        targets = self.result.targets[: 2 * pairs]
        return GroundedPlan(plan, targets, self.result.objects, self.tables[pairs - 1])


class Grounder:
    """Grounds plans against one calibration and camera (see the module docstring)."""

    def __init__(
        self,
        geometry: TableGeometry,
        limits: SafetyLimits,
        settings: GroundingSettings | None = None,
        *,
        reach_mm: float | None = None,
    ) -> None:
        self.geometry = geometry
        self.limits = limits
        self.settings = settings or GroundingSettings()
        self.reach_mm = reach_mm
        tool = np.eye(4)
        tool[:3, 3] = self.settings.tool_offset_mm
        self._tool_inv = np.linalg.inv(tool)
        self._last: _Memo | None = None
        """The last plan grounded, on which map, and its result or refusal (see ground)."""

    @classmethod
    def from_config(
        cls,
        config: Config,
        *,
        calibration: Calibration | None = None,
        intrinsics: Intrinsics | None = None,
        settings: GroundingSettings | None = None,
    ) -> Grounder:
        """From a config's calibration files, ``[arm]`` and ``[safety]``; ``intrinsics`` are
        the frame source's (else the calibration's override)."""
        cal = calibration or load_from_config(config.calibration)
        reach = cal.workspace.arm_reach_m
        return cls(
            TableGeometry(cal, intrinsics),
            SafetyLimits.from_workspace(cal.workspace, config.safety),
            settings or GroundingSettings.from_config(config),
            reach_mm=None if reach is None else reach * 1000.0,
        )

    # --- entry points -------------------------------------------------------------------

    def ground_check(self, plan: Plan, object_map: ObjectMap) -> str | None:
        """None when the plan grounds, else the reason (planning validation's GroundCheck)."""
        try:
            self.ground(plan, object_map)
        except GroundingError as exc:
            return exc.reason
        return None

    def ground(self, plan: Plan, object_map: ObjectMap) -> GroundedPlan:
        """Bind every action to checked targets; :class:`GroundingError` otherwise.

        The last answer is remembered: one decision grounds the same plan on the same map in
        the planner's validation, for the human watch's corridor and in the robot phase, and
        only the first of them pays (10-20 ms of inverse kinematics). The robot phase's first
        step — the plan's first pick and place, before anything moved — is a prefix of it,
        and is answered from it too."""
        key = plan.model_dump_json()
        last = self._last
        if last is not None and last.object_map is object_map:
            if last.key == key:
                if isinstance(last.result, str):
                    raise GroundingError(last.result)
                return last.result
            prefix = last.prefix(plan)
            if prefix is not None:
                return prefix
        tables: list[dict[int, TableObject]] = []
        try:
            grounded = self._ground(plan, object_map, tables)
        except GroundingError as exc:
            self._last = _Memo(object_map, key, exc.reason, ())
            raise
        self._last = _Memo(object_map, key, grounded, tuple(tables))
        return grounded

    def _ground(
        self, plan: Plan, object_map: ObjectMap, tables: list[dict[int, TableObject]]
    ) -> GroundedPlan:
        """Ground ``plan``, appending to ``tables`` the table after each of its pairs."""
        located = {i: self.geometry.locate(obj) for i, obj in object_map.objects.items()}
        actions = plan.actions
        if any(a.type == "wait" for a in actions) and any(a.type != "wait" for a in actions):
            raise GroundingError("a wait must stand alone: the plan both waits and acts")
        table = dict(located)
        targets: list[Target] = []
        index = 0
        while index < len(actions):
            action = actions[index]
            if isinstance(action, WaitAction):
                index += 1
                continue
            if isinstance(action, PlaceAction):
                raise GroundingError(f"{_describe(index, action)}: nothing is held")
            after = actions[index + 1] if index + 1 < len(actions) else None
            if not isinstance(after, PlaceAction):
                problem = (
                    "the plan ends with it in the gripper"
                    if after is None
                    else f"action {index + 2} is a {after.type}; one object is held at a time"
                )
                raise GroundingError(
                    f"{_describe(index, action)} must be followed by its place: {problem}"
                )
            pick, place, placed = self._pair(index, action, after, table, located)
            del table[action.target_id]
            table[placed.id] = placed
            tables.append(dict(table))
            targets += [pick, place]
            index += 2
        return GroundedPlan(plan, tuple(targets), located, table)

    # --- one pick and its place ---------------------------------------------------------

    def _pair(
        self,
        index: int,
        pick: PickAction,
        place: PlaceAction,
        table: dict[int, TableObject],
        located: dict[int, TableObject],
    ) -> tuple[PickTarget, PlaceTarget, TableObject]:
        """Ground a pick and the place after it together: the grasp axis decides where the
        fingers go at both ends, so it is chosen for the clearance at both."""
        s, m = self.settings, self.settings.motion
        picking, placing = _describe(index, pick), _describe(index + 1, place)
        obj = self._graspable(picking, pick.target_id, table, located)
        rest = {i: o for i, o in table.items() if i != obj.id}
        ref = rest.get(place.reference_id)
        if ref is None:
            if place.reference_id == obj.id:
                problem = "is the held object"
            elif place.reference_id in located:
                problem = "is not on the table"
            else:
                problem = "is unknown"
            raise GroundingError(f"{placing}: reference {place.reference_id} {problem}")
        # Turn the held object by the smallest rotation that aligns it with the reference
        # (within its symmetry, so a printed symbol stays the way up it was).
        period = math.pi / 2 if obj.footprint.square else math.pi
        turn = wrap_period(ref.footprint.yaw - obj.footprint.yaw, period)
        placed_yaw = obj.footprint.yaw + turn
        u = self._snap(self.geometry.relation_direction(place.relative_pos, ref.xy), ref)
        shape = obj.footprint.moved(0.0, 0.0, placed_yaw)
        distance = place.offset_scale * (
            ref.footprint.half_extent(u) + shape.half_extent(u) + s.place_gap_mm
        )
        tx, ty = float(ref.xy[0] + distance * u[0]), float(ref.xy[1] + distance * u[1])
        footprint = obj.footprint.moved(tx, ty, placed_yaw)
        self._check_free(placing, footprint, rest)

        opening = obj.grasp_width_mm + 2 * s.finger_clearance_mm
        others = list(rest.values())
        gx, gy = obj.grasp_xy
        best: tuple[float, float, float] | None = None
        for axis in self._grasp_axes(obj, turn):
            at_pick = self._finger_gap(gx, gy, axis, opening, others, m.grasp_height_mm)
            at_place = self._finger_gap(tx, ty, axis + turn, opening, others, m.place_height_mm)
            score = (min(at_pick, at_place), -self._wrist_turn(axis, turn), axis)
            best = score if best is None or score > best else best
        assert best is not None
        gap, _, axis = best
        if gap < s.object_clearance_mm:
            pick_gap = self._finger_gap(gx, gy, axis, opening, others, m.grasp_height_mm)
            if pick_gap < s.object_clearance_mm:
                raise GroundingError(
                    f"{picking}: no grasp axis leaves room for the open fingers around object "
                    f"{obj.id}: {self._closest(gx, gy, axis, opening, others, m.grasp_height_mm)}"
                )
            raise GroundingError(
                f"{placing}: at ({tx:.1f}, {ty:.1f}) mm the opening fingers would reach a "
                "neighbour: "
                + self._closest(tx, ty, axis + turn, opening, others, m.place_height_mm)
            )
        pick_yaw, place_yaw = math.degrees(wrap_rad(axis)), math.degrees(wrap_rad(axis + turn))
        pick_steps = plan_pick(gx, gy, m, self.limits.table_z_mm, pick_yaw, opening)
        seed = self._check_motion(picking, pick_steps, self.settings.ik_seed)
        place_steps = plan_place(tx, ty, m, self.limits.table_z_mm, place_yaw, opening)
        self._check_motion(placing, place_steps, seed)
        pick_target = PickTarget(index, obj.id, gx, gy, pick_yaw, opening, tuple(pick_steps))
        place_target = PlaceTarget(
            index + 1,
            obj.id,
            ref.id,
            place.relative_pos,
            place.offset_scale,
            tx,
            ty,
            place_yaw,
            opening,
            (float(u[0]), float(u[1])),
            distance,
            tuple(place_steps),
        )
        placed = TableObject(
            obj.id, footprint, obj.height_mm, (tx, ty), obj.grasp_width_mm, obj.symbol
        )
        return pick_target, place_target, placed

    def _graspable(
        self,
        what: str,
        object_id: int,
        table: dict[int, TableObject],
        located: dict[int, TableObject],
    ) -> TableObject:
        obj = table.get(object_id)
        if obj is None:
            where = "is not on the table" if object_id in located else "is unknown"
            raise GroundingError(f"{what}: object {object_id} {where}")
        s, m = self.settings, self.settings.motion
        opening = obj.grasp_width_mm + 2 * s.finger_clearance_mm
        if opening > s.gripper_max_width_mm:
            raise GroundingError(
                f"{what}: object {obj.id} is {obj.grasp_width_mm:.1f} mm wide; with "
                f"{s.finger_clearance_mm:g} mm clearance each side the jaws would need "
                f"{opening:.1f} mm, more than their {s.gripper_max_width_mm:g} mm"
            )
        depth = obj.height_mm - m.grasp_height_mm
        if depth < s.min_grip_depth_mm:
            raise GroundingError(
                f"{what}: object {obj.id} is {obj.height_mm:.1f} mm tall; the jaws close at "
                f"{m.grasp_height_mm:g} mm (arm.grasp_height_mm), less than "
                f"{s.min_grip_depth_mm:g} mm below its top"
            )
        return obj

    def _snap(self, direction: FloatArray, ref: TableObject) -> FloatArray:
        """The reference's own axis nearest ``direction``, if within ``place_snap_deg``."""
        a, b = ref.footprint.axes()
        axes = [a, -a, b, -b]
        best = max(axes, key=lambda axis: float(axis @ direction))
        angle = math.degrees(math.acos(max(-1.0, min(1.0, float(best @ direction)))))
        return best if angle <= self.settings.place_snap_deg else direction

    @property
    def _preferred_yaw(self) -> float:
        return math.radians(self.settings.motion.gripper_yaw_deg)

    def _wrist_turn(self, pick_yaw: float, turn: float) -> float:
        """How far from the preferred yaw the wrist turns, at the pick or the place."""
        preferred = self._preferred_yaw
        return max(abs(wrap_rad(pick_yaw - preferred)), abs(wrap_rad(pick_yaw + turn - preferred)))

    def _grasp_axes(self, obj: TableObject, turn: float) -> list[float]:
        """The gripper yaws that close across ``obj`` (its grasp axis, modulo 90° for a square
        footprint), each taken modulo 180° — the jaws are symmetric — so that the wrist turns
        least from the preferred yaw at the pick and, after ``turn``, at the place."""
        axes = [obj.footprint.yaw]
        if obj.footprint.square:
            axes.append(obj.footprint.yaw + math.pi / 2)
        return [
            min(
                (wrap_rad(axis), wrap_rad(axis + math.pi)),
                key=lambda yaw: self._wrist_turn(yaw, turn),
            )
            for axis in axes
        ]

    def _fingers(self, x: float, y: float, yaw: float, opening: float) -> list[Footprint]:
        thick, wide = self.settings.finger_size_mm
        c, s = math.cos(yaw), math.sin(yaw)
        half = opening / 2 + thick / 2
        return [
            Footprint(x + sign * half * c, y + sign * half * s, yaw, thick, wide)
            for sign in (-1.0, 1.0)
        ]

    def _finger_gap(
        self,
        x: float,
        y: float,
        yaw: float,
        opening: float,
        others: Sequence[TableObject],
        jaw_mm: float,
    ) -> float:
        """The smallest clearance between the open fingers and any object they reach down
        to (taller than the jaws' height ``jaw_mm``); inf when there is none."""
        return self._nearest(x, y, yaw, opening, others, jaw_mm)[0]

    def _nearest(
        self,
        x: float,
        y: float,
        yaw: float,
        opening: float,
        others: Sequence[TableObject],
        jaw_mm: float,
    ) -> tuple[float, int]:
        return min(
            (
                (clearance_mm(finger.corners(), other.footprint.corners()), other.id)
                for finger in self._fingers(x, y, yaw, opening)
                for other in others
                if other.height_mm > jaw_mm  # lower objects pass under the fingers
            ),
            default=(math.inf, -1),
        )

    def _closest(
        self,
        x: float,
        y: float,
        yaw: float,
        opening: float,
        others: Sequence[TableObject],
        jaw_mm: float,
    ) -> str:
        gap, other = self._nearest(x, y, yaw, opening, others, jaw_mm)
        if gap < 0:
            return f"a finger would overlap object {other} by {-gap:.1f} mm"
        return (
            f"a finger would pass {gap:.1f} mm from object {other} (at least "
            f"{self.settings.object_clearance_mm:g} mm needed, safety.object_clearance_mm)"
        )

    def _check_free(self, what: str, footprint: Footprint, table: dict[int, TableObject]) -> None:
        need = self.settings.object_clearance_mm
        for other in table.values():
            gap = clearance_mm(footprint.corners(), other.footprint.corners())
            if gap < need:
                how = f"overlaps it by {-gap:.1f} mm" if gap < 0 else f"is {gap:.1f} mm from it"
                raise GroundingError(
                    f"{what}: the target ({footprint.x:.1f}, {footprint.y:.1f}) mm is not clear "
                    f"of object {other.id}: the placed footprint {how} (at least {need:g} mm "
                    "needed, safety.object_clearance_mm)"
                )

    # --- motion -------------------------------------------------------------------------

    def _check_motion(
        self, what: str, steps: Sequence[Step], seed_angles: Sequence[float] | FloatArray
    ) -> FloatArray:
        """Safety limits, reach and joint solutions for every pose of a primitive, starting
        from ``seed_angles`` (where the arm is); returns the joint solution it ends at."""
        for step in steps:
            try:
                self.limits.check(step)
            except ArmError as exc:
                raise GroundingError(f"{what}: {exc}") from None
        poses = [(s.pose, s.linear, s.label) for s in steps if s.pose is not None]
        if self.reach_mm is not None:
            for pose, _, label in poses:
                radius = math.hypot(pose.x, pose.y)
                if radius > self.reach_mm:
                    raise GroundingError(
                        f"{what}: {label} at ({pose.x:.1f}, {pose.y:.1f}) mm is {radius:.0f} mm "
                        f"from the base axis, beyond the arm's reach of {self.reach_mm:.0f} mm "
                        "(workspace.json arm_reach_m)"
                    )
        seed: FloatArray = np.asarray(seed_angles, dtype=np.float64)
        last: Pose | None = None
        for pose, linear, label in poses:
            points = [pose]
            if linear and last is not None:
                n = max(1, math.ceil(last.distance_mm(pose) / _LINE_STEP_MM))
                points = [_lerp(last, pose, k / n) for k in range(1, n + 1)]
            for point in points:
                solution = inverse_kinematics(self._flange(point), seed)
                jump = math.inf if solution is None else float(np.max(np.abs(solution - seed)))
                if solution is None or (linear and last is not None and jump > _MAX_JOINT_STEP_DEG):
                    raise GroundingError(
                        f"{what}: {label} to {point} is out of the arm's reach (no joint "
                        "solution within the joint limits"
                        + (" along the straight line)" if linear else ")")
                    )
                seed = solution
            last = pose
        return seed

    def _flange(self, tcp: Pose) -> FloatArray:
        result: FloatArray = tcp.matrix() @ self._tool_inv
        return result


def _lerp(a: Pose, b: Pose, t: float) -> Pose:
    """A point of the straight line a → b (same orientation: grounding moves straight down)."""
    return Pose(
        a.x + (b.x - a.x) * t, a.y + (b.y - a.y) * t, a.z + (b.z - a.z) * t, b.rx, b.ry, b.rz
    )
