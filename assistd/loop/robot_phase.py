"""The robot phase as the controller sees it: ground, execute, observe, verify, retry, recover.

:class:`RobotPhase` adapts :class:`~assistd.loop.controller_step.ControllerStep` to the
controller's :class:`~assistd.loop.controller.Actuator`: it watches for people outside the arm's
corridor while the arm moves (:mod:`assistd.events.human_watch`), and observes through the
pipeline's frame tap and the same parser that made the plan's object map, so verification
compares like with like.
"""

from __future__ import annotations

import asyncio
import itertools
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from assistd.arms.base import Arm
from assistd.arms.dry_run import DryRunArm
from assistd.arms.mycobot import MyCobotArm, MyCobotSettings
from assistd.config import Config
from assistd.errors import AssistdError
from assistd.events.human_watch import HumanWatch, corridor_mask
from assistd.execution.executor import Executor
from assistd.execution.grounded_plan import GroundedPlan, GroundingError
from assistd.execution.grounding import Grounder
from assistd.execution.motion_plan import MotionConfig
from assistd.execution.primitives import Primitives
from assistd.execution.safety_limits import SafetyLimits
from assistd.execution.verify import Verifier, VerifySettings
from assistd.geometry.calibration import Calibration
from assistd.geometry.kinematics import dh_frames_many, inverse_kinematics
from assistd.logs import get_logger
from assistd.loop.controller import ActResult, Parser
from assistd.loop.controller_step import ControllerStep
from assistd.loop.latest_frame import FrameTap
from assistd.types import Event, Frame, Intrinsics, ObjectMap, Outcome, Plan

log = get_logger("assistd.robot_phase")


def arm_chains_m(
    grounded: GroundedPlan,
    settings: MyCobotSettings,
    *,
    samples_per_move: int = 8,
) -> list[list[list[float]]]:
    """The arm's stick figure (joint origins and tool point, metres, base frame) at
    configurations along the plan: from the observation pose through every commanded pose
    and back, interpolated in joint space as the firmware moves."""
    tool = np.eye(4)
    tool[:3, 3] = settings.tool_offset_mm
    tool_inv = np.linalg.inv(tool)
    configurations = [np.asarray(settings.home_angles, np.float64)]
    for target in grounded.targets:
        for step in target.steps:
            if step.pose is None:
                continue
            angles = inverse_kinematics(step.pose.matrix() @ tool_inv, configurations[-1])
            if angles is not None:
                configurations.append(np.asarray(angles, np.float64))
    configurations.append(configurations[0])
    fractions = np.linspace(0.0, 1.0, samples_per_move)[:, None]
    path = np.concatenate([a + fractions * (b - a) for a, b in itertools.pairwise(configurations)])
    frames = dh_frames_many(path)
    origins = frames[:, :, :3, 3]
    tips = (frames[:, -1] @ tool)[:, None, :3, 3]
    chains: list[list[list[float]]] = (np.concatenate([origins, tips], axis=1) / 1000.0).tolist()
    return chains


@dataclass(eq=False)
class RobotPhase:
    config: Config
    arm: Arm
    calibration: Calibration
    parser: Parser
    tap: FrameTap
    watch: HumanWatch
    primitives: Primitives = field(init=False)
    executor: Executor = field(init=False)
    _grounders: dict[Intrinsics, Grounder] = field(init=False, default_factory=dict)

    def __post_init__(self) -> None:
        config = self.config
        limits = SafetyLimits.from_workspace(self.calibration.workspace, config.safety)
        self.primitives = Primitives.from_config(
            self.arm, limits, config.safety, MotionConfig.from_config(config.arm)
        )
        guard = self.watch.is_clear if config.safety.pause_on_human_motion else None
        self.executor = Executor(self.arm, self.primitives, is_clear=guard)

    def grounder(self, intrinsics: Intrinsics) -> Grounder:
        """One grounder per camera model: a live camera's intrinsics come with its frames."""
        if intrinsics not in self._grounders:
            self._grounders[intrinsics] = Grounder.from_config(
                self.config, calibration=self.calibration, intrinsics=intrinsics
            )
        return self._grounders[intrinsics]

    def ground_check(self, plan: Plan, objects: ObjectMap, intrinsics: Intrinsics) -> str | None:
        return self.grounder(intrinsics).ground_check(plan, objects)

    async def act(self, plan: Plan, objects: ObjectMap, event: Event) -> ActResult:
        intrinsics = event.snapshot.post.intrinsics
        grounder = self.grounder(intrinsics)
        if isinstance(self.arm, DryRunArm):
            return await self._dry_run(grounder, plan, objects)
        verifier = Verifier(grounder.geometry, VerifySettings.from_config(self.config.arm))
        seen: list[tuple[Frame, ObjectMap]] = []

        async def observe() -> ObjectMap:
            frame = await self.tap.fresh(settle_s=self.config.arm.observe_settle_s)
            previous = seen[-1][1] if seen else objects
            fresh = await asyncio.to_thread(self.parser.parse, frame, previous)
            seen.append((frame, fresh))
            return fresh

        baseline = self.tap.latest() or event.snapshot.post
        corridor = await asyncio.to_thread(self._corridor, grounder, plan, objects)
        self.watch.begin(baseline, corridor)
        step = ControllerStep(
            grounder, self.executor, verifier, observe, max_retries=self.config.arm.max_retries
        )
        try:
            result = await step.run(plan, objects)
        finally:
            self.watch.end()
        last = seen[-1] if seen else None
        after = (
            None if result.outcome.verified or not result.attempts else await self._look(objects)
        )
        return ActResult(
            result.outcome,
            steps=[result.to_json()],
            verify_frame=last[0] if last else None,
            verify_map=result.final_map if result.final_map is not None else None,
            after_frame=after[0] if after else None,
            after_map=after[1] if after else None,
        )

    async def _look(self, objects: ObjectMap) -> tuple[Frame, ObjectMap] | None:
        """A look at the workspace after a failed phase's recovery (the arm back at its
        observation pose), for a re-plan: IDs follow the event's map ``objects``, so what the
        planner is told it tried names the same blocks. None when it cannot be had."""
        try:
            frame = await self.tap.fresh(settle_s=self.config.arm.observe_settle_s)
            return frame, await asyncio.to_thread(self.parser.parse, frame, objects)
        except AssistdError as exc:
            log.warning("no observation after the failed robot phase", error=str(exc))
            return None

    async def _dry_run(self, grounder: Grounder, plan: Plan, objects: ObjectMap) -> ActResult:
        """``arm.kind = "none"``: ground (every check runs) and log the motions, move nothing."""
        try:
            grounded = await asyncio.to_thread(grounder.ground, plan, objects)
        except GroundingError as exc:
            outcome = Outcome(verified=False, attempts=0, failure="Grounding", detail=exc.reason)
            return ActResult(outcome, dry_run=True)
        report = await self.executor.execute(grounded)
        detail = f"dry run: {grounded}"
        outcome = Outcome(verified=False, attempts=0, detail=detail)
        return ActResult(outcome, steps=[report.to_json()], dry_run=True)

    def _corridor(
        self, grounder: Grounder, plan: Plan, objects: ObjectMap
    ) -> npt.NDArray[np.bool_] | None:
        """Where the arm will be in the image along the plan; None when the plan does not
        ground (the robot phase then refuses it before anything moves)."""
        try:
            grounded = grounder.ground(plan, objects)
        except GroundingError:
            return None
        T_camera_base = np.linalg.inv(self.calibration.T_base_camera).astype(np.float64)
        settings = self.arm.settings if isinstance(self.arm, MyCobotArm) else MyCobotSettings()
        chains = arm_chains_m(grounded, settings)
        intrinsics = grounder.geometry.intrinsics
        return corridor_mask(intrinsics, T_camera_base, chains, width=self.watch.width)
