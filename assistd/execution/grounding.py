"""Grounding: a validated, ID-only plan → metric targets in the robot base frame, each checked.

The planner never gives coordinates: every ID is resolved in the post-event object map T⁺ and
turned into base-frame targets through the calibrated ``T_base_camera``
(:mod:`assistd.execution.table_frame`). A pick is grounded together with its place, the grasp
axis chosen for the fingers' clearance at both; every target is checked before anything moves
(:mod:`~assistd.execution.motion_check`, :mod:`~assistd.execution.object_clearance`), and a
failure is a :class:`~assistd.execution.grounded_plan.GroundingError` with the reason. The
rules (offsets, snapping, the checks): ``docs/grounding.md``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from assistd.arms.base import OBSERVATION_ANGLES, Angles
from assistd.config import Config
from assistd.execution.grounded_plan import (
    GroundedPlan,
    GroundingError,
    PickTarget,
    PlaceTarget,
    Target,
)
from assistd.execution.motion_check import MotionCheck
from assistd.execution.motion_plan import MotionConfig, Spot, plan_pick, plan_place
from assistd.execution.object_clearance import ObjectClearance
from assistd.execution.safety_limits import SafetyLimits
from assistd.execution.table_frame import (
    FloatArray,
    TableGeometry,
    TableObject,
    wrap_period,
    wrap_rad,
)
from assistd.geometry.calibration import Calibration, load_from_config
from assistd.types import Intrinsics, ObjectMap, PickAction, PlaceAction, Plan, WaitAction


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
    """Grounds plans against one calibration and camera (see ``docs/grounding.md``)."""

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
        self._motion = MotionCheck(limits, reach_mm, self.settings.tool_offset_mm)
        self._clearance = ObjectClearance(
            self.settings.finger_size_mm, self.settings.object_clearance_mm
        )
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
        s, m, clear = self.settings, self.settings.motion, self._clearance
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
        clear.check_free(placing, footprint, rest)

        opening = obj.grasp_width_mm + 2 * s.finger_clearance_mm
        others = list(rest.values())
        gx, gy = obj.grasp_xy

        def at_pick(axis: float) -> tuple[float, int]:
            return clear.nearest(gx, gy, axis, opening, others, m.grasp_height_mm)

        def at_place(axis: float) -> tuple[float, int]:
            return clear.nearest(tx, ty, axis + turn, opening, others, m.place_height_mm)

        best: tuple[float, float, float] | None = None
        for axis in self._grasp_axes(obj, turn):
            score = (min(at_pick(axis)[0], at_place(axis)[0]), -self._wrist_turn(axis, turn), axis)
            best = score if best is None or score > best else best
        assert best is not None
        gap, _, axis = best
        if gap < s.object_clearance_mm:
            nearest = at_pick(axis)
            if nearest[0] < s.object_clearance_mm:
                raise GroundingError(
                    f"{picking}: no grasp axis leaves room for the open fingers around object "
                    f"{obj.id}: {clear.describe(nearest)}"
                )
            raise GroundingError(
                f"{placing}: at ({tx:.1f}, {ty:.1f}) mm the opening fingers would reach a "
                "neighbour: " + clear.describe(at_place(axis))
            )
        pick_yaw, place_yaw = math.degrees(wrap_rad(axis)), math.degrees(wrap_rad(axis + turn))
        pick_steps = plan_pick(Spot(gx, gy, self.limits.table_z_mm, pick_yaw), m, opening)
        seed = self._motion.check(picking, pick_steps, self.settings.ik_seed)
        place_steps = plan_place(Spot(tx, ty, self.limits.table_z_mm, place_yaw), m, opening)
        self._motion.check(placing, place_steps, seed)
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
