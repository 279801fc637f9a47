"""The event monitor on simulated footage: N human actions and distractors give exactly N
events, with hand-free I⁻ and I⁺ and a timely offset. The footage is the simulator's (a
D435i-like renderer with depth noise and holes); nothing in the monitor is mocked."""

from __future__ import annotations

import functools
from collections.abc import Sequence

import numpy as np
import pytest

from assistd.config import MonitorConfig
from assistd.events.always_on import AlwaysOnTrigger
from assistd.events.monitor import EventMonitor, Phase
from assistd.events.roi import workspace_roi
from assistd.geometry.calibration import load_default
from assistd.sim.human import Hover, Move, Pause, Step
from assistd.sim.primitives import Box
from assistd.sim.scenarios import get_scenario
from assistd.sim.scene import SimScene
from assistd.sim.scene_events import Dropout, ExposureStep, Flicker, SceneEvent
from assistd.sim.world import Pose2D
from assistd.types import EventSnapshot, Frame, Trigger

CONFIG = MonitorConfig()
FPS = 30


def monitor() -> EventMonitor:
    return EventMonitor(CONFIG, functools.partial(workspace_roi, load_default()), trace=True)


def footage(steps: Sequence[Step], events: Sequence[SceneEvent] = (), seed: int = 0) -> SimScene:
    return SimScene(get_scenario("demo"), fps=FPS, seed=seed, steps=list(steps), events=events)


def run(scene: SimScene, mon: EventMonitor, frames: int | None = None) -> list[EventSnapshot]:
    count = frames if frames is not None else scene.n_frames
    assert count is not None
    found = []
    for k in range(count):
        snapshot = mon.feed(scene.render(k))
        if snapshot is not None:
            found.append(snapshot)
    return found


def assert_events_match_actions(scene: SimScene, events: list[EventSnapshot]) -> None:
    """One event per world-changing action, each framing it with hand-free snapshots."""
    changes = [a for a in scene.actions() if a.world_changed]
    assert len(events) == len(changes), [(e.onset_frame, e.offset_frame) for e in events]
    for event, action in zip(events, changes, strict=True):
        assert event.pre is not None
        assert action.first_visible_frame is not None and action.last_visible_frame is not None
        assert action.visible_until_t is not None
        assert event.pre.frame_number < action.first_visible_frame, "I⁻ shows the hand"
        assert event.post.frame_number > action.last_visible_frame, "I⁺ shows the hand"
        for snap in (event.pre, event.post):
            assert not scene.truth(snap.frame_number).hand_visible
        assert action.first_visible_frame <= event.onset_frame <= action.last_visible_frame
        # Offset no later than the stability time plus 0.2 s after the hand leaves.
        assert event.offset_t <= action.visible_until_t + CONFIG.stability_s + 0.2
        assert event.offset_t > action.visible_until_t


def block_targets(n: int) -> list[Move]:
    scenario = get_scenario("demo")
    return [Move(a.block_id, a.target) for a in scenario.actions[:n]]


def distractor_footage() -> SimScene:
    """Two real moves (one with a 1.5 s hold mid-carry), a hover that moves nothing, an
    exposure step, a two-frame flicker and a depth dropout, all in one piece of footage."""
    scenario = get_scenario("demo")
    first, second = scenario.actions[:2]
    steps: list[Step] = [
        Pause(1.0),
        Move(first.block_id, first.target, hesitate_s=1.5, hesitate_at="carry"),
        Hover(at=(0.13, 0.0), hold_s=1.2),
        Move(second.block_id, second.target, hesitate_s=1.0, hesitate_at="reach"),
    ]
    events: list[SceneEvent] = [
        ExposureStep(at_s=2.0, gain=1.15),
        Flicker(at_s=2.6, frames=2, gain=1.6),
        Dropout(at_s=3.0, frames=2, fraction=0.5),
    ]
    return footage(steps, events, seed=3)


@pytest.fixture(scope="module")
def distractor_run() -> tuple[SimScene, EventMonitor, list[EventSnapshot]]:
    scene = distractor_footage()
    mon = monitor()
    return scene, mon, run(scene, mon)


def test_each_human_action_is_one_event_with_clean_snapshots(
    distractor_run: tuple[SimScene, EventMonitor, list[EventSnapshot]],
) -> None:
    scene, _, events = distractor_run
    assert_events_match_actions(scene, events)
    assert [e.event_id for e in events] == ["ev0001", "ev0002"]
    assert all(e.trigger is Trigger.EVENT for e in events)


def test_the_hover_is_discarded_and_distractors_start_nothing(
    distractor_run: tuple[SimScene, EventMonitor, list[EventSnapshot]],
) -> None:
    scene, mon, _ = distractor_run
    hovers = [a for a in scene.actions() if a.kind == "hover"]
    assert len(hovers) == 1 and not hovers[0].world_changed
    assert mon.stats.discarded == 1, "the hover was seen as an event and then discarded"
    assert mon.stats.too_long == 0


def test_a_still_hand_does_not_end_the_event(
    distractor_run: tuple[SimScene, EventMonitor, list[EventSnapshot]],
) -> None:
    scene, mon, _ = distractor_run
    held = [a for a in scene.actions() if a.world_changed and a.hold is not None]
    assert held, "the footage must hold the hand still mid-action"
    assert mon.trace is not None
    for action in held:
        assert action.hold is not None
        hold_start, hold_end = action.hold
        assert hold_end - hold_start >= 0.9
        during = [p for p in mon.trace if hold_start + 0.1 <= p.t <= hold_end - 0.1]
        assert during and max(p.rho for p in during) < CONFIG.offset_threshold, "really still"
        assert all(p.phase is Phase.HUMAN_ACTION for p in during)


@pytest.mark.parametrize(
    "disturbance",
    [
        ExposureStep(at_s=1.5, gain=1.2),
        Flicker(at_s=1.5, frames=1, gain=1.8),
        Flicker(at_s=1.5, frames=2, gain=1.6),
        Dropout(at_s=1.5, frames=3, fraction=0.6),
    ],
    ids=["exposure-step", "flicker-1", "flicker-2", "dropout"],
)
def test_camera_disturbances_alone_give_no_event(disturbance: SceneEvent) -> None:
    scene = footage([Pause(3.0)], [disturbance], seed=5)
    mon = monitor()
    assert run(scene, mon, frames=FPS * 3) == []
    assert mon.phase is Phase.PRE_EVENT
    assert mon.stats.discarded == 0


def test_gated_robot_motion_is_never_an_event() -> None:
    """While gated, a box standing in for the arm sweeps over the table and moves a block; on
    resume the monitor re-baselines on the new scene, then sees the next human action."""
    scene = footage([Pause(4.0), *block_targets(1)], seed=7)
    arm_window = (1.2, 2.4)

    def arm(t: float) -> list[Box]:
        if not arm_window[0] <= t <= arm_window[1]:
            return []
        x = 0.08 + 0.1 * (t - arm_window[0]) / (arm_window[1] - arm_window[0])
        return [Box(centre=(x, 0.05, 0.08), size=(0.05, 0.05, 0.16), color=(60, 60, 200))]

    scene.add_primitive_source(arm)
    human_moves = {a.block_id for a in get_scenario("demo").actions[:1]}
    robot_block = next(
        b.id
        for b in get_scenario("demo").blocks
        if b.role == "candidate" and b.id not in human_moves
    )
    moved = False
    mon = monitor()
    events = []
    n = scene.n_frames
    assert n is not None
    for k in range(n):
        t = scene.time(k)
        if t >= arm_window[0] - 0.1 and t <= arm_window[1] + 0.1:
            mon.pause()
        else:
            mon.resume()
        if t > 2.0 and not moved:
            with scene.lock:  # the robot's own change: a tray block moves 4 cm
                block = scene.world.block(robot_block)
                scene.world.move_block(
                    robot_block, Pose2D(block.pose.x, block.pose.y + 0.04, block.pose.yaw)
                )
                moved = True
        snapshot = mon.feed(scene.render(k))
        if snapshot is not None:
            events.append(snapshot)
    assert mon.stats.gated_frames > 30
    assert_events_match_actions(scene, events)


def test_always_on_samples_five_frames_one_every_five() -> None:
    scene = footage([Pause(4.0)])
    trigger = AlwaysOnTrigger(CONFIG)
    snaps = [s for k in range(FPS * 4) if (s := trigger.feed(scene.render(k))) is not None]
    assert len(snaps) == 1  # every 3 s by default, after a full window
    clip = snaps[0].clip
    numbers = [f.frame_number for f in clip]
    assert len(clip) == 5 and np.all(np.diff(numbers) == 5)
    assert clip[-1].timestamp - clip[0].timestamp == pytest.approx(20 / FPS)
    assert snaps[0].trigger is Trigger.PERIODIC


def test_monitor_config_rejects_inverted_hysteresis() -> None:
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match="must not exceed"):
        MonitorConfig(onset_threshold=0.2, offset_threshold=0.5)


def test_the_post_candidate_is_known_before_the_event_and_is_its_i_plus() -> None:
    scene = footage([Pause(1.0), *block_targets(2)], seed=1)
    mon = monitor()
    candidates: list[tuple[int, int]] = []  # (frame fed, candidate frame number)
    events: list[tuple[int, EventSnapshot]] = []
    for k in range(scene.n_frames or 0):
        snapshot = mon.feed(scene.render(k))
        if snapshot is not None:
            events.append((k, snapshot))
        elif (candidate := mon.post_candidate()) is not None:
            candidates.append((k, candidate.frame_number))
    assert len(events) == 2
    for fed, snapshot in events:
        ahead = [(k, n) for k, n in candidates if k < fed and n == snapshot.post.frame_number]
        assert ahead, f"{snapshot.event_id}: I+ was never announced before the event"
        # Announced a good part of the stability period before the event came out.
        lead_s = (fed - ahead[0][0]) / FPS
        assert lead_s >= CONFIG.stability_s - CONFIG.snapshot_guard_s - 0.1, lead_s
    # Outside a stable period after an action there is no candidate.
    assert mon.post_candidate() is None


class KeepEverything(EventMonitor):
    """The monitor as it was before its buffers forgot frames: every quiet frame up to
    pre_buffer_frames, every frame of the stable period up to post_buffer_frames."""

    def _oldest_candidate(self, frames: Sequence[Frame]) -> int:
        return 0


def test_the_buffers_keep_only_frames_that_can_still_be_a_snapshot(
    distractor_run: tuple[SimScene, EventMonitor, list[EventSnapshot]],
) -> None:
    """Forgetting frames that can no longer be I⁻ or I⁺ changes no snapshot, on footage with
    holds, a hover and camera disturbances, and holds a few frames instead of a second's."""
    _, _, expected = distractor_run
    scene = distractor_footage()
    lean = monitor()
    everything = KeepEverything(CONFIG, functools.partial(workspace_roi, load_default()))
    held_lean, held_all, found, reference = 0, 0, [], []
    for k in range(scene.n_frames or 0):
        frame = scene.render(k)
        for mon, out in ((lean, found), (everything, reference)):
            snapshot = mon.feed(frame)
            if snapshot is not None:
                out.append(snapshot)
        held_lean = max(held_lean, frames_held(lean))
        held_all = max(held_all, frames_held(everything))

    def numbers(events: list[EventSnapshot]) -> list[tuple[int | None, int, int, int]]:
        return [
            (
                e.pre.frame_number if e.pre else None,
                e.post.frame_number,
                e.onset_frame,
                e.offset_frame,
            )
            for e in events
        ]

    assert numbers(found) == numbers(reference) == numbers(expected)
    guard_frames = round(CONFIG.snapshot_guard_s * FPS)
    assert held_lean <= 2 * (guard_frames + 2) + 2, held_lean
    assert held_all >= CONFIG.pre_buffer_frames  # what it saves: a second of frames


def frames_held(mon: EventMonitor) -> int:
    pending = mon._pending
    return len(mon._quiet) + (len(pending.post) if pending is not None else 0)
