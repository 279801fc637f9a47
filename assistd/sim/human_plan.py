"""Planning a script: steps and a style become a seeded :class:`HumanTimeline`.

Each gesture is laid out as keyframes (reach, descend, grasp, lift, carry, lower, release,
retreat; or hover and leave) with jittered minimum-jerk durations and placement noise, against
the planner's own copy of the world; then the instants the arm is in view are found.
See docs/simulator.md.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from typing import Literal

import numpy as np
import numpy.typing as npt

from assistd.sim.human import Hover, HumanStyle, Move, Pause, Step
from assistd.sim.human_geometry import PINCH_BELOW_TOP_M, HandPose, arm_primitives, vec3
from assistd.sim.human_timeline import ActionTruth, Gesture, HumanTimeline, Keyframe, Phase
from assistd.sim.visibility import ViewTest
from assistd.sim.world import Pose2D, World

FloatArray = npt.NDArray[np.float64]


class _Planner:
    def __init__(
        self,
        world: World,
        style: HumanStyle,
        rng: np.random.Generator,
        view: ViewTest,
        first_index: int,
    ) -> None:
        self.world = world.copy()  # the planner's own idea of where blocks end up
        self.style = style
        self.rng = rng
        self.view = view
        self.index = first_index
        self.rest = style.rest_point()
        self.table_z = world.table_z
        self.hand: tuple[FloatArray, float] | None = None
        """Where the last move left the hand, and its yaw, when the next one is chained."""

    def duration(self, a: FloatArray, b: FloatArray, speed: float) -> float:
        d = float(np.linalg.norm(b - a))
        j = self.style.timing_jitter
        return (self.style.move_base_s + d / speed) * (1.0 + float(self.rng.uniform(-j, j)))

    def jitter(self, seconds: float) -> float:
        j = self.style.timing_jitter
        return seconds * (1.0 + float(self.rng.uniform(-j, j)))

    def move(self, step: Move, t: float, *, stay: bool = False) -> Gesture:
        """The gesture of ``step`` from ``t``: from rest, or, when ``step`` is chained, from
        where the move before left the hand; back to rest unless ``stay`` (the next move is
        chained to this one)."""
        st = self.style
        start = self.hand if step.chained else None
        block = self.world.block(step.block_id)
        pick = block.pose
        grip_z = self.table_z + block.height - PINCH_BELOW_TOP_M
        pick_g = np.array([pick.x, pick.y, grip_z])
        noise = self.rng.normal(0.0, 1.0, 3)
        placed = Pose2D(
            step.target.x + st.placement_sigma_m * float(noise[0]),
            step.target.y + st.placement_sigma_m * float(noise[1]),
            step.target.yaw + st.placement_yaw_sigma_rad * float(noise[2]),
        )
        place_g = np.array([placed.x, placed.y, grip_z])
        lift = np.array([0.0, 0.0, st.approach_m])
        carry_z = self.table_z + st.carry_lift_m + block.height - PINCH_BELOW_TOP_M
        keys: list[Keyframe] = []
        hold: tuple[float, float] | None = None

        def key(t: float, g: FloatArray, ap: float, yaw: float, phase: Phase) -> None:
            keys.append(Keyframe(t, vec3(g), ap, yaw, phase))

        def go(g: FloatArray, ap: float, yaw: float, phase: Phase, speed: float) -> float:
            t1 = keys[-1].t + self.duration(np.asarray(keys[-1].grip), g, speed)
            key(t1, g, ap, yaw, phase)
            return t1

        def wait(seconds: float, ap: float, yaw: float, phase: Phase) -> float:
            t1 = keys[-1].t + seconds
            key(t1, np.asarray(keys[-1].grip), ap, yaw, phase)
            return t1

        yaw0 = pick.yaw
        if start is None:
            key(t, self.rest, 0.3, yaw0, "absent")
        else:
            key(t, start[0], 1.0, start[1], "retreat")
        above_pick = pick_g + lift
        if step.hesitate_s > 0 and step.hesitate_at == "reach":
            # Stop over the table short of the block: a person making up their mind.
            stop = above_pick + (self.rest - above_pick) * 0.35
            stop[2] = max(stop[2], above_pick[2] + 0.03)
            h0 = go(stop, 0.8, yaw0, "reach", st.reach_speed_m_s)
            hold = (h0, wait(step.hesitate_s, 0.8, yaw0, "hold"))
        go(above_pick, 1.0, yaw0, "reach", st.reach_speed_m_s)
        go(pick_g, 1.0, yaw0, "reach", st.fine_speed_m_s)
        grasp_t = wait(self.jitter(st.grasp_s), 0.0, yaw0, "grasp")
        lifted = np.array([pick.x, pick.y, carry_z])
        go(lifted, 0.0, yaw0, "carry", st.fine_speed_m_s)
        above_place = np.array([placed.x, placed.y, carry_z])
        if step.hesitate_s > 0 and step.hesitate_at == "carry":
            mid = (lifted + above_place) / 2
            mid[2] += 0.02
            yaw_mid = (yaw0 + placed.yaw) / 2
            h0 = go(mid, 0.0, yaw_mid, "carry", st.reach_speed_m_s)
            hold = (h0, wait(step.hesitate_s, 0.0, yaw_mid, "hold"))
        go(above_place, 0.0, placed.yaw, "carry", st.reach_speed_m_s)
        release_t = go(place_g, 0.0, placed.yaw, "place", st.fine_speed_m_s)
        wait(self.jitter(st.release_s), 1.0, placed.yaw, "release")
        end_t = go(place_g + lift, 1.0, placed.yaw, "retreat", st.fine_speed_m_s)
        self.hand = (place_g + lift, placed.yaw) if stay else None
        if not stay:
            end_t = go(self.rest, 0.3, placed.yaw, "retreat", st.reach_speed_m_s)

        self.world.move_block(step.block_id, placed)
        truth = ActionTruth(
            index=self._next_index(),
            kind="move",
            start_t=t,
            end_t=end_t,
            block_id=step.block_id,
            symbol=block.symbol,
            grasp_t=grasp_t,
            release_t=release_t,
            hold=hold,
            pick=pick,
            target=step.target,
            placed=placed,
            world_changed=True,
        )
        return Gesture(truth, keys, width=block.size)

    def hover(self, step: Hover, t: float) -> Gesture:
        st = self.style
        p1 = np.array([step.at[0], step.at[1], self.table_z + step.height_m])
        angle = float(self.rng.uniform(0, 2 * math.pi))
        p2 = p1 + step.drift_m * np.array([math.cos(angle), math.sin(angle), 0.0])
        keys = [Keyframe(t, vec3(self.rest), 0.3, 0.0, "absent")]
        t1 = t + self.duration(self.rest, p1, st.reach_speed_m_s)
        keys.append(Keyframe(t1, vec3(p1), 0.6, 0.0, "hover"))
        t2 = t1 + step.hold_s
        keys.append(Keyframe(t2, vec3(p1), 0.6, 0.0, "hold"))
        t3 = t2 + self.duration(p1, p2, st.fine_speed_m_s)
        keys.append(Keyframe(t3, vec3(p2), 0.6, 0.0, "hover"))
        t4 = t3 + self.duration(p2, self.rest, st.reach_speed_m_s)
        keys.append(Keyframe(t4, vec3(self.rest), 0.3, 0.0, "retreat"))
        truth = ActionTruth(
            index=self._next_index(), kind="hover", start_t=t, end_t=t4, hold=(t1, t2)
        )
        return Gesture(truth, keys)

    def _next_index(self) -> int:
        """The next gesture's number, in script order."""
        self.index += 1
        return self.index - 1


def _visible_span(
    timeline: HumanTimeline, view: ViewTest, t0: float, t1: float
) -> tuple[float, float] | None:
    """First and last instant in [t0, t1] at which the arm is in view (to 1 ms).

    A coarse scan finds a visible sample, bisection sharpens both ends. A gesture enters and
    leaves once (reaches are monotonic), so the span is one interval.
    """

    def seen(t: float) -> bool:
        return view.visible(timeline.primitives(timeline.state(t)))

    step = 0.04
    samples = np.arange(t0, t1 + step, step)
    hits = [float(t) for t in samples if t < t1 and seen(float(t))]
    if not hits:
        return None

    def edge(outside: float, inside: float) -> float:
        while abs(inside - outside) > 5e-4:
            mid = (inside + outside) / 2
            if seen(mid):
                inside = mid
            else:
                outside = mid
        return inside

    first = edge(max(hits[0] - step, t0), hits[0])
    last = edge(min(hits[-1] + step, t1), hits[-1])
    return first, last


def plan_human(
    world: World,
    steps: Sequence[Step],
    view: ViewTest,
    *,
    style: HumanStyle | None = None,
    seed: int | Sequence[int] = 0,
    start_t: float = 0.0,
    first_index: int = 0,
    scenario_id: str = "",
) -> HumanTimeline:
    """Plan ``steps`` against ``world`` (not modified) from ``start_t``; seeded.

    The first gesture starts after ``style.lead_in_s``, gestures are ``style.idle_s`` apart
    (plus any :class:`Pause`), and the timeline ends ``style.tail_s`` after the last one.
    Raises ValueError when the style's rest pose is in view or a step names a missing block.
    """
    style = style or HumanStyle()
    rng = np.random.default_rng([*_key(seed), 72])
    planner = _Planner(world, style, rng, view, first_index)
    rest_pose = HandPose(vec3(style.rest_point()), 0.3)
    if view.visible(arm_primitives(rest_pose, style, world.table_z)):
        raise ValueError(f"HumanStyle.rest {style.rest} is in the camera's view")
    t = start_t + style.lead_in_s
    gestures: list[Gesture] = []
    for i, step in enumerate(steps):
        if isinstance(step, Pause):
            t += step.seconds
            continue
        chained = isinstance(step, Move) and step.chained and planner.hand is not None
        if gestures and not chained:
            t += float(rng.uniform(*style.idle_s))
        if isinstance(step, Move):
            if step.block_id not in planner.world.blocks:
                raise ValueError(f"Move: no block {step.block_id} in the world")
            after = steps[i + 1] if i + 1 < len(steps) else None
            stay = isinstance(after, Move) and after.chained
            gesture = planner.move(step, t, stay=stay)
        else:
            gesture = planner.hover(step, t)
        gestures.append(gesture)
        t = gesture.truth.end_t
    end_t = t + style.tail_s
    timeline = HumanTimeline(
        gestures, start_t, end_t, style, world.table_z, rng.uniform(0, 2 * math.pi, 3)
    )
    for g in gestures:
        span = _visible_span(timeline, view, g.truth.start_t, g.truth.end_t)
        g.truth = _with(
            g.truth,
            visible_from_t=None if span is None else span[0],
            visible_until_t=None if span is None else span[1],
            scenario_id=scenario_id,
        )
    return timeline


def _key(seed: int | Sequence[int]) -> list[int]:
    return [seed] if isinstance(seed, int) else list(seed)


def _with(truth: ActionTruth, **changes: object) -> ActionTruth:
    return replace(truth, **changes)  # type: ignore[arg-type]


def steps_for(
    actions: Sequence[tuple[int, Pose2D, bool]],
    style: HumanStyle,
    seed: int | Sequence[int] = 0,
) -> list[Step]:
    """Moves for (block id, target, chained) triples; each hesitates with
    ``style.hesitation_prob``; a chained one follows the move before it in one interaction."""
    rng = np.random.default_rng([*_key(seed), 73])
    steps: list[Step] = []
    for block_id, target, chained in actions:
        hesitate = 0.0
        where: Literal["reach", "carry"] = "carry"
        if rng.random() < style.hesitation_prob:
            hesitate = float(rng.uniform(*style.hesitation_s))
            where = "reach" if rng.random() < 0.5 else "carry"
        steps.append(Move(block_id, target, hesitate, where, chained=chained))
    return steps
