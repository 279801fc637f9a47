"""A simulated workspace over time: world, renderer and scripted person, frame by frame.

Frame ``k`` shows simulated time ``k / fps``; the same arguments give the same frames. Frames
are rendered in order and the person's effect on the world is applied incrementally, so other
code (the arm emulator's world hooks, see :meth:`SimScene.add_before_frame` and
:attr:`SimScene.lock`) may change the world between frames and its changes stay. A continuing
scene cuts to its next scenario when the person's tail idle ends. The hooks, the camera events
and the ground truth: docs/simulator.md.
"""

from __future__ import annotations

import bisect
import math
import threading
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from assistd.fonts import typeface
from assistd.geometry.calibration import Calibration, load_default
from assistd.sim.human import HumanStyle, Step
from assistd.sim.human_actor import HumanActor
from assistd.sim.human_plan import plan_human, steps_for
from assistd.sim.human_timeline import ActionTruth, HandState, HumanTimeline
from assistd.sim.primitives import Primitive
from assistd.sim.render import Renderer
from assistd.sim.render_process import RenderProcess
from assistd.sim.scenario import Scenario
from assistd.sim.scene_events import CameraEvents, SceneEvent, event_json, first_frame_at
from assistd.sim.scene_truth import FrameTruth, SceneTruth
from assistd.sim.sensor_noise import NoiseModel
from assistd.sim.visibility import ViewTest
from assistd.sim.world import World
from assistd.types import Frame, Intrinsics


@dataclass(slots=True)
class _Episode:
    index: int
    scenario: Scenario
    timeline: HumanTimeline
    start_frame: int
    end_frame: int
    """First frame after the timeline's end (where a continuing scene cuts)."""
    actions: list[ActionTruth] = field(default_factory=list)
    reactions: list[tuple[HumanTimeline, HumanActor]] = field(default_factory=list)
    """What the person did in reply to the robot (:meth:`SimScene.perform`), in order."""

    def timeline_at(self, t: float) -> HumanTimeline:
        """The timeline whose gesture is in progress at ``t`` (the script's, or a reaction's
        while the person reacts)."""
        for timeline, _ in self.reactions:
            if timeline.state(t).action is not None:
                return timeline
        return self.timeline


def scaled_intrinsics(base: Intrinsics, scale: float) -> Intrinsics:
    """``base`` resampled to ``round(width·scale) × round(height·scale)`` pixels."""
    width, height = round(base.width * scale), round(base.height * scale)
    if width < 16 or height < 16:
        raise ValueError(f"scale {scale} gives a {width}x{height} image (16x16 at least)")
    sx, sy = width / base.width, height / base.height
    return Intrinsics(
        width=width,
        height=height,
        fx=base.fx * sx,
        fy=base.fy * sy,
        ppx=(base.ppx + 0.5) * sx - 0.5,
        ppy=(base.ppy + 0.5) * sy - 0.5,
        coeffs=base.coeffs,
    )


class SimScene:
    """Renders a scenario (and, with ``then``, the scenarios after it) as RGB-D frames."""

    def __init__(
        self,
        scenario: Scenario,
        *,
        fps: int = 30,
        seed: int = 0,
        calibration: Calibration | None = None,
        style: HumanStyle | None = None,
        steps: Sequence[Step] | None = None,
        events: Sequence[SceneEvent] = (),
        noise: NoiseModel | None = None,
        scale: float = 1.0,
        renderer: Renderer | RenderProcess | None = None,
        then: Iterable[Scenario] | None = None,
        block_font: str | None = None,
    ) -> None:
        """``steps`` scripts the first scenario (default: its actions as moves, hesitating
        with ``style.hesitation_prob``); scenarios from ``then`` follow, each after the
        previous one's tail idle, with the default script. ``scale`` renders smaller frames
        (intrinsics scaled alike); ignored when a ``renderer`` is given. Each scenario's
        blocks are printed in its own seeded print; ``block_font`` (a face name, see
        :func:`~assistd.fonts.names`) forces the face for all of them."""
        if fps <= 0:
            raise ValueError(f"fps must be positive (got {fps})")
        if block_font is not None:
            typeface(block_font)  # an unknown name fails here, not at the first frame
        self.fps = fps
        self.seed = seed
        self.block_font = block_font
        self.calibration = calibration or load_default()
        if renderer is None:
            base = self.calibration.resolve_intrinsics()
            intrinsics = base if scale == 1.0 else scaled_intrinsics(base, scale)
            renderer = Renderer(self.calibration, seed=seed, noise=noise, intrinsics=intrinsics)
        self.renderer: Renderer | RenderProcess = renderer
        self.intrinsics = renderer.intrinsics
        self.view = ViewTest(self.calibration, self.intrinsics)
        self.style = style or HumanStyle()
        self.events = tuple(events)
        self.lock = threading.RLock()
        self._then = iter(then) if then is not None else None
        self._primitive_sources: list[Callable[[float], Sequence[Primitive]]] = []
        self._before_frame: list[Callable[[float], None]] = []
        self._on_new_world: list[Callable[[World], None]] = []
        self._holds: list[Callable[[], bool]] = []
        self._episodes: list[_Episode] = []
        self._plan_episode(scenario, steps, start_frame=0)
        self._current = 0
        self._world = scenario.initial_world(seed, typeface=block_font)
        self._actor = HumanActor(self._episodes[0].timeline)
        self._missed: list[int] = []
        self._last_frame = -1
        self._camera = CameraEvents(self.events, fps, seed)

    # --- hooks --------------------------------------------------------------------------

    def add_primitive_source(self, source: Callable[[float], Sequence[Primitive]]) -> None:
        """Draw ``source(t)``'s primitives into every frame (t: simulated seconds)."""
        self._primitive_sources.append(source)

    def add_before_frame(self, hook: Callable[[float], None]) -> None:
        """Run ``hook(t)`` under :attr:`lock` before each frame is rendered."""
        self._before_frame.append(hook)

    def add_on_new_world(self, hook: Callable[[World], None]) -> None:
        """Run ``hook(world)`` under :attr:`lock` when a scene cut replaces the world, so
        code bound to the old one (the arm's world hooks) can rebind."""
        self._on_new_world.append(hook)

    def add_hold(self, hold: Callable[[], bool]) -> None:
        """While ``hold()`` is true when the person's idle tail ends, the next scenario waits:
        the person waits for the robot's turn (the arm's binding holds while the arm moves)."""
        self._holds.append(hold)

    # --- state --------------------------------------------------------------------------

    @property
    def world(self) -> World:
        """The current world (replaced at a scene cut; hold :attr:`lock` to change it)."""
        return self._world

    @property
    def last_frame(self) -> int:
        """The frame rendered last (-1 before the first)."""
        return self._last_frame

    @property
    def scenario(self) -> Scenario:
        return self._episodes[self._current].scenario

    @property
    def n_frames(self) -> int | None:
        """Frames until the last scenario's tail idle ends; None when the scene continues."""
        if self._then is not None:
            return None
        return self._episodes[-1].end_frame

    def time(self, frame: int) -> float:
        return frame / self.fps

    def hand_at(self, t: float) -> HandState:
        """The person's hand at simulated time ``t``, as planned (renders nothing)."""
        return self._episode_for(math.floor(t * self.fps + 1e-9)).timeline_at(t).state(t)

    @property
    def missed(self) -> list[int]:
        """Moves whose block was not where the plan expected when the hand closed (the
        hand closed on air; the block stayed where other code had put it)."""
        return self._missed + self._actor.missed

    def actions(self) -> list[ActionTruth]:
        """Every gesture planned so far (episodes are planned as frames or truth need them)."""
        return [a for e in self._episodes for a in e.actions]

    # --- rendering ----------------------------------------------------------------------

    def render(self, frame: int) -> Frame:
        """Frame number ``frame`` at simulated time ``frame / fps``; frames go forwards only
        (the same number again re-renders the current state)."""
        if frame < self._last_frame:
            raise ValueError(
                f"frame {frame} is before frame {self._last_frame}: scenes only advance"
            )
        t = self.time(frame)
        with self.lock:
            self._advance_to(frame)
            for hook in self._before_frame:
                hook(t)
            episode = self._episodes[self._current]
            state = self._actor.advance(self._world, t)
            prims = self.view.cull(episode.timeline.primitives(state))
            for timeline, actor in episode.reactions:
                prims.extend(self.view.cull(timeline.primitives(actor.advance(self._world, t))))
            layers = [source(t) for source in self._primitive_sources]
            world = _snapshot(self._world)
        gain, _flicker = self._camera.gain(frame)
        base_gain = self.renderer.noise.gain
        out = self.renderer.render(
            world,
            prims,
            frame_number=frame,
            timestamp=t,
            gain=None if gain == 1.0 else base_gain * gain,
            layers=layers,
        )
        fraction = self._camera.dropout(frame)
        if fraction > 0:
            np.copyto(
                out.depth,
                np.uint16(0),
                where=self._camera.dropout_mask(
                    frame, fraction, self.intrinsics.width, self.intrinsics.height
                ),
            )
        return replace(out, device_time_ms=t * 1000.0)

    def _advance_to(self, frame: int) -> None:
        """Cut to later episodes whose first frame has come (a fresh world each)."""
        self._last_frame = frame
        while True:
            episode = self._episodes[self._current]
            if frame < episode.end_frame:
                return
            last_planned = self._current + 1 == len(self._episodes)
            if last_planned and self._then is not None and any(h() for h in self._holds):
                episode.end_frame = frame + 1  # the person stays idle a frame longer
                return
            if not self._ensure_next():
                return
            self._current += 1
            self._missed += self._actor.missed
            for _, actor in episode.reactions:
                self._missed += actor.missed
            nxt = self._episodes[self._current]
            self._world = nxt.scenario.initial_world(self.seed, typeface=self.block_font)
            self._actor = HumanActor(nxt.timeline)
            for hook in self._on_new_world:
                hook(self._world)

    # --- the person's reactions ------------------------------------------------------------

    def perform(self, steps: Sequence[Step], *, lead_in_s: float = 0.5) -> HumanTimeline:
        """The person reacts to what happened (undoes what the robot did, say): ``steps`` are
        planned against the world as it is now (blocks where the arm left them) and played
        from the last rendered frame's time, after ``lead_in_s``, within the current scenario.
        The reaction ends with the style's idle tail (the robot's turn), and the scenario no
        earlier: a continuing scene cuts to the next one only after it.

        ValueError while the person is still busy with the script, or once the next scenario is
        planned (a scene continues to it at the current one's end)."""
        with self.lock:
            episode = self._episodes[self._current]
            if self._current + 1 < len(self._episodes):
                raise ValueError("the next scenario is already planned: too late to react")
            t = self.time(max(self._last_frame, 0))
            if episode.timeline_at(t).state(t).action is not None:
                raise ValueError("the person is still busy: a reaction waits for the hand")
            index = len(episode.reactions) + 1
            timeline = plan_human(
                self._world,
                steps,
                self.view,
                style=replace(self.style, lead_in_s=lead_in_s),
                seed=(self.seed, episode.index, index),
                start_t=t,
                first_index=sum(len(e.actions) for e in self._episodes),
                scenario_id=episode.scenario.id,
            )
            episode.reactions.append((timeline, HumanActor(timeline)))
            episode.actions += [self._with_frames(timeline, a) for a in timeline.actions]
            episode.end_frame = max(episode.end_frame, self._frame_at(timeline.end_t))
            return timeline

    # --- planning -----------------------------------------------------------------------

    def _frame_at(self, t: float) -> int:
        """The first frame at or after simulated time ``t``."""
        return first_frame_at(t, self.fps)

    def _plan_episode(
        self, scenario: Scenario, steps: Sequence[Step] | None, start_frame: int
    ) -> None:
        index = len(self._episodes)
        key = (self.seed, index)
        if steps is None:
            moves = [(a.block_id, a.target, a.chained) for a in scenario.actions]
            steps = steps_for(moves, self.style, key)
        first_index = sum(len(e.actions) for e in self._episodes)
        timeline = plan_human(
            scenario.initial_world(self.seed, typeface=self.block_font),
            steps,
            self.view,
            style=self.style,
            seed=key,
            start_t=self.time(start_frame),
            first_index=first_index,
            scenario_id=scenario.id,
        )
        end_frame = max(self._frame_at(timeline.end_t), start_frame + 1)
        episode = _Episode(index, scenario, timeline, start_frame, end_frame)
        episode.actions = [self._with_frames(timeline, a) for a in timeline.actions]
        self._episodes.append(episode)

    def _with_frames(self, timeline: HumanTimeline, action: ActionTruth) -> ActionTruth:
        """The first and last frame in which the hand is visible, tested frame by frame."""
        if action.visible_from_t is None or action.visible_until_t is None:
            return action
        lo = self._frame_at(action.visible_from_t) - 1
        hi = math.floor(action.visible_until_t * self.fps) + 1
        seen = [
            k
            for k in range(max(lo, 0), hi + 1)
            if self.view.visible(timeline.primitives(timeline.state(self.time(k))))
        ]
        if not seen:  # visible only between two frames
            return action
        return replace(action, first_visible_frame=seen[0], last_visible_frame=seen[-1])

    def _ensure_next(self) -> bool:
        """True when there is an episode after the current one (planning it if need be)."""
        return self._current + 1 < len(self._episodes) or self._plan_next()

    def _plan_next(self) -> bool:
        """Plan the episode after the last one planned, if there is a next scenario."""
        if self._then is None:
            return False
        with self.lock:
            scenario = next(self._then, None)
            if scenario is None:
                self._then = None
                return False
            self._plan_episode(scenario, None, self._episodes[-1].end_frame)
        return True

    def _episode_for(self, frame: int) -> _Episode:
        while frame >= self._episodes[-1].end_frame and self._plan_next():
            pass
        starts = [e.start_frame for e in self._episodes]
        # The last scenario stays on after its end: the hand never returns.
        return self._episodes[max(bisect.bisect_right(starts, frame) - 1, 0)]

    # --- ground truth -------------------------------------------------------------------

    def truth(self, frame: int) -> FrameTruth:
        """Ground truth of frame ``frame``; renders nothing, but plans the scenarios up to it
        if need be (about 0.1 s of CPU each: keep it off the event loop in bulk)."""
        episode = self._episode_for(frame)
        t = self.time(frame)
        timeline = episode.timeline_at(t)
        state = timeline.state(t)
        visible = self.view.visible(timeline.primitives(state))
        cut = frame == episode.start_frame and episode.index > 0
        changed = cut or self._carried_moved(episode, frame)
        done = sum(
            1
            for e in self._episodes
            for a in e.actions
            if a.world_changed and a.release_t is not None and a.release_t <= t
        )
        gain, flicker = self._camera.gain(frame)
        return FrameTruth(
            frame=frame,
            t=t,
            episode=episode.index,
            scenario_id=episode.scenario.id,
            hand_visible=visible,
            action=state.action,
            phase=state.phase,
            carrying=state.carrying,
            world_changed=changed,
            changes_done=done,
            gain=gain,
            flicker=flicker,
            dropout=self._camera.dropout(frame) > 0,
            scene_cut=cut,
        )

    def _carried_moved(self, episode: _Episode, frame: int) -> bool:
        if frame == episode.start_frame:
            return False
        t_now, t_before = self.time(frame), self.time(frame - 1)
        now = episode.timeline_at(t_now).state(t_now)
        before = episode.timeline_at(t_before).state(t_before)
        if now.carrying is None and before.carrying is None:
            return False
        if now.carrying != before.carrying or now.pose is None or before.pose is None:
            return True  # picked up or put down between the two frames
        return bool(
            not np.allclose(now.pose.grip, before.pose.grip, atol=1e-6)
            or abs(now.block_yaw - before.block_yaw) > 1e-6
        )

    def truth_range(self, n_frames: int) -> SceneTruth:
        """Ground truth of frames ``0 … n_frames - 1``, with the gestures that start in it."""
        frames = [self.truth(k) for k in range(n_frames)]
        end_t = self.time(n_frames)
        return SceneTruth(
            fps=self.fps,
            seed=self.seed,
            width=self.intrinsics.width,
            height=self.intrinsics.height,
            scenarios=[
                (e.scenario.id, e.start_frame) for e in self._episodes if e.start_frame < n_frames
            ],
            events=[event_json(e) for e in self.events],
            actions=[a for a in self.actions() if a.start_t < end_t],
            frames=frames,
        )


def _snapshot(world: World) -> World:
    """A copy of the blocks for rendering outside the lock (regions are immutable)."""
    return World(
        table_z=world.table_z,
        regions=world.regions,
        reading_dir=world.reading_dir,
        physics=world.physics,
        seed=world.seed,
        blocks={i: replace(b) for i, b in world.blocks.items()},
        block_print=world.block_print,
        props=world.props,
    )
