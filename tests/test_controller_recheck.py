"""The controller's last steps before the arm: the pre-motion re-check (a plan whose block moved
after I+ is stale, never acted), and the event's files held back until the arm's turn.

The frames are the simulator's and the parser is the real one; the planner and the robot phase
are small stand-ins (a plan fixed in advance, an actuator that records that it was called): the
question is only whether the controller lets the arm move.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from assistd.channels import Channel, Overflow
from assistd.config import Config
from assistd.geometry.calibration import load_default
from assistd.loop.controller import ActResult, Actuator, Controller
from assistd.perception.parser import Parser
from assistd.planning.base import Mode, PlannerPayload, PlanRequest, PlanResult
from assistd.sim.scenarios import get_scenario
from assistd.sim.scene import SimScene
from assistd.sim.world import Pose2D
from assistd.types import (
    Decision,
    DecisionStatus,
    Event,
    EventSnapshot,
    Frame,
    ObjectMap,
    Outcome,
    PickAction,
    PlaceAction,
    Plan,
    Trigger,
)


class FixedPlanner:
    """Answers every event with the same plan: pick the first object, place it right of the
    second."""

    name = "fixed"

    def __init__(self) -> None:
        self.requests: list[PlanRequest] = []

    async def plan(self, request: PlanRequest) -> PlanResult:
        self.requests.append(request)
        ids = request.event.object_map.ids()
        plan = Plan(
            reasoning="test",
            goal="test",
            actions=[
                PickAction(type="pick", target_id=ids[0]),
                PlaceAction(
                    type="place", reference_id=ids[1], relative_pos="right", offset_scale=1.0
                ),
            ],
        )
        return PlanResult("fixed", request.mode, request.event_id, plan, None)

    async def aclose(self) -> None:
        pass


class RecordingActuator:
    def __init__(self, log: list[str] | None = None) -> None:
        self.plans: list[Plan] = []
        self.log = [] if log is None else log

    async def act(self, plan: Plan, objects: ObjectMap, event: Event) -> ActResult:
        self.plans.append(plan)
        self.log.append("arm")
        return ActResult(Outcome(verified=True, attempts=1))


class OrderSink:
    """An event sink that only notes when each of its writes runs."""

    def __init__(self, log: list[str]) -> None:
        self.log = log

    async def event(self, event: Event, payload: PlannerPayload) -> None:
        self.log.append("event files")

    async def plan(self, event_id: str, result: PlanResult) -> None:
        self.log.append("plan files")

    async def act(self, event_id: str, result: ActResult) -> None:
        self.log.append("act files")

    async def decision(self, decision: Decision) -> None:
        self.log.append(f"decision {decision.status.value}")


class IdleGate:
    def pause(self) -> None:
        pass

    def resume(self) -> None:
        pass

    def busy(self) -> bool:
        return False


def empty_payload(snapshot: EventSnapshot, objects: ObjectMap, mode: Mode) -> PlannerPayload:
    return PlannerPayload(images=(), objects=())


@pytest.fixture(scope="module")
def frames() -> tuple[Frame, Frame, Frame]:
    """I+, a later frame of the same table, and a later frame with the first object's block
    pushed 15 mm (no hand in view: a teleport, as a nudge the monitor might miss)."""
    scene = SimScene(get_scenario("demo"), seed=0)
    post = scene.render(0)
    still = scene.renderer.render(scene.world, frame_number=3)
    objects = Parser.from_config(Config(), load_default()).parse(post)
    x, y, _ = load_default().camera_to_base(np.array(objects[objects.ids()[0]].centroid_cam))
    world = scene.world.copy()
    block = world.block_under(float(x), float(y))
    assert block is not None
    world.move_block(block.id, Pose2D(block.x, block.y + 0.015, block.yaw))
    moved = scene.renderer.render(world, frame_number=3)
    return post, still, moved


def make_controller(
    events: Channel[EventSnapshot], newest: Frame, actuator: Actuator, **options: Any
) -> Controller:
    """A controller on the real parser with the fixed planner; ``options`` as Controller's."""
    return Controller(
        events=events,
        gate=IdleGate(),
        parser=Parser.from_config(Config(), load_default()),
        payloads=empty_payload,
        planner=FixedPlanner(),
        mode="proposed",
        actuator=actuator,
        latest_frame=lambda: newest,
        **options,
    )


async def decide(
    post: Frame, newest: Frame, log: list[str] | None = None
) -> tuple[Controller, RecordingActuator]:
    events: Channel[EventSnapshot] = Channel("events", 4, Overflow.BLOCK)
    actuator = RecordingActuator(log)
    controller = make_controller(
        events, newest, actuator, sink=None if log is None else OrderSink(log)
    )
    snapshot = EventSnapshot("ev0001", Trigger.EVENT, None, post, 0, 0, 0.0, 0.0)
    await events.put(snapshot)
    events.close()
    await controller.run()
    return controller, actuator


async def test_a_block_moved_after_I_plus_makes_the_plan_stale(
    frames: tuple[Frame, Frame, Frame],
) -> None:
    post, _, moved = frames
    controller, actuator = await decide(post, moved)
    assert actuator.plans == []
    assert controller.stats.by_status == {DecisionStatus.STALE.value: 1}
    assert controller.stats.stale_on_recheck == 1


async def test_a_still_table_lets_the_plan_run(frames: tuple[Frame, Frame, Frame]) -> None:
    post, still, _ = frames
    controller, actuator = await decide(post, still)
    assert len(actuator.plans) == 1
    assert controller.stats.by_status == {DecisionStatus.EXECUTED.value: 1}


async def test_no_motion_before_the_event_files_and_an_executing_line(
    frames: tuple[Frame, Frame, Frame],
) -> None:
    """The event's files wait for the plan (written beside planning they slowed it several
    times over), but the arm waits for them and for the decision's "executing" line: no
    motion without its record. The final decision comes after the robot phase's files."""
    post, still, moved = frames
    log: list[str] = []
    await decide(post, still, log)
    assert log == [
        "event files",
        "plan files",
        "decision executing",
        "arm",
        "act files",
        "decision executed",
    ]
    log.clear()
    await decide(post, moved, log)  # no robot phase: the files are written all the same
    assert log == ["event files", "plan files", "decision stale"]
