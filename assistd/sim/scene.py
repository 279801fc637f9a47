"""A simulated workspace over time: world, renderer and scripted person, frame by frame.

Frame ``k`` shows simulated time ``k / fps``; the same arguments give the same frames (the
renderer's noise is seeded per frame number, the person per seed). Frames are rendered in
order: the person's effect on the world is applied incrementally, so other code — the arm
emulator's world hooks — may change the world between frames and its changes stay.

Hooks for that other code:

* :attr:`SimScene.lock` (re-entrant) serialises world access: :meth:`SimScene.render` holds
  it while it advances the person and copies the world, then renders the copy without it.
  Code on another thread that changes ``scene.world`` should hold it too.
* :meth:`SimScene.add_primitive_source`: a callable of simulated time returning extra
  primitives (the robot arm), drawn into the same z-buffer as the scene.
* :meth:`SimScene.add_before_frame`: a callable of simulated time run (under the lock) before
  each frame, e.g. to step an arm model on the simulated clock.
* ``scene.world`` is *replaced* when a continuing scene cuts to its next scenario; read it
  through the scene, or rebind in a :meth:`SimScene.add_on_new_world` hook.

Scene events (:class:`ExposureStep`, :class:`Flicker`, :class:`Dropout`) are the camera's
own disturbances, independent of the person: an exposure step that stays, a one- or
two-frame brightness spike, frames with extra missing depth.

Ground truth: :meth:`SimScene.truth` describes any frame (:class:`FrameTruth`),
:meth:`SimScene.actions` every gesture planned so far (:class:`ActionTruth`, with the first and
last frame in which the hand is visible), :meth:`SimScene.truth_range` all of it for a clip
as a JSON-ready :class:`SceneTruth`.
"""

from __future__ import annotations

import bisect
import math
import threading
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import cv2
import numpy as np

from assistd.fonts import typeface
from assistd.geometry.calibration import Calibration, load_default
from assistd.sim.human import (
    ActionTruth,
    HandState,
    HumanActor,
    HumanStyle,
    HumanTimeline,
    Phase,
    Step,
    ViewTest,
    plan_human,
    steps_for,
)
from assistd.sim.render import NoiseModel, Primitive, Renderer
from assistd.sim.render_process import RenderProcess
from assistd.sim.scenarios import SUITES, Scenario, get_scenario, suite
from assistd.sim.world import Pose2D, World
from assistd.types import Frame, Intrinsics

TRUTH_VERSION = 1

# --- camera disturbances --------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class ExposureStep:
    """From ``at_s`` on, the exposure gain is multiplied by ``gain`` (auto-exposure settling)."""

    at_s: float
    gain: float = 1.12


@dataclass(frozen=True, slots=True)
class Flicker:
    """``frames`` frames from ``at_s`` whose brightness is multiplied by ``gain``."""

    at_s: float
    frames: int = 2
    gain: float = 1.6


@dataclass(frozen=True, slots=True)
class Dropout:
    """``frames`` frames from ``at_s`` losing about ``fraction`` of their depth, in blobs."""

    at_s: float
    frames: int = 1
    fraction: float = 0.5


SceneEvent = ExposureStep | Flicker | Dropout


def _event_json(event: SceneEvent) -> dict[str, Any]:
    return {"kind": type(event).__name__, **asdict(event)}


# --- ground truth ---------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class FrameTruth:
    """What is true of one frame."""

    frame: int
    t: float
    episode: int
    """Index of the scenario in a continuing scene (0 for the first)."""
    scenario_id: str
    hand_visible: bool
    """Any pixel of the person's hand or arm may be in the image (conservative: False
    guarantees none is)."""
    action: int | None
    """The gesture in progress (hand away from rest), by :attr:`ActionTruth.index`."""
    phase: Phase
    carrying: int | None
    """Id of the block in the hand, lifted off the table."""
    world_changed: bool
    """The blocks differ from the previous frame (carried, put down, or a scene cut)."""
    changes_done: int
    """World-changing gestures completed (block put down) up to this frame, all episodes."""
    gain: float
    """Exposure gain relative to the noise model's (steps and flicker)."""
    flicker: bool
    dropout: bool
    scene_cut: bool
    """The first frame of a new scenario: the world was replaced, no hand involved."""


@dataclass(frozen=True)
class SceneTruth:
    """Ground truth of frames ``0 … len(frames) - 1`` of a scene (JSON round-trip)."""

    fps: int
    seed: int
    width: int
    height: int
    scenarios: list[tuple[str, int]]
    """(scenario id, first frame) per episode."""
    events: list[dict[str, Any]]
    actions: list[ActionTruth]
    frames: list[FrameTruth]

    def to_json(self) -> dict[str, Any]:
        return {
            "version": TRUTH_VERSION,
            "fps": self.fps,
            "seed": self.seed,
            "width": self.width,
            "height": self.height,
            "n_frames": len(self.frames),
            "scenarios": [{"id": sid, "start_frame": k} for sid, k in self.scenarios],
            "events": self.events,
            "actions": [asdict(a) for a in self.actions],
            "frames": [asdict(f) for f in self.frames],
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> SceneTruth:
        if data.get("version") != TRUTH_VERSION:
            raise ValueError(f"truth version {data.get('version')!r}, expected {TRUTH_VERSION}")
        return cls(
            fps=int(data["fps"]),
            seed=int(data["seed"]),
            width=int(data["width"]),
            height=int(data["height"]),
            scenarios=[(str(s["id"]), int(s["start_frame"])) for s in data["scenarios"]],
            events=list(data["events"]),
            actions=[_action_from_json(a) for a in data["actions"]],
            frames=[FrameTruth(**f) for f in data["frames"]],
        )


def _action_from_json(data: dict[str, Any]) -> ActionTruth:
    fields = dict(data)
    for key in ("pick", "target", "placed"):
        if fields.get(key) is not None:
            fields[key] = Pose2D(**fields[key])
    if fields.get("hold") is not None:
        fields["hold"] = tuple(fields["hold"])
    return ActionTruth(**fields)


# --- scenario sequences ---------------------------------------------------------------------


def scenario_stream(
    name: str, seed: int = 0, calibration: Calibration | None = None
) -> Iterator[Scenario]:
    """Scenarios for a scene that goes on: ``name`` first, then its suite forever.

    ``name`` is a scenario id (``demo``, ``sim40-07-sub-solvable``), or a suite name
    (``sim40``, ``smoke``), in which case the seed also picks the first scenario. The suite,
    the one ``name`` is or whose prefix it has (``sim40`` otherwise), is cycled in seeded
    random order, never the same scenario twice in a row.
    """
    cal = calibration or load_default()
    prefix = name.split("-", 1)[0]
    suite_name = name if name in SUITES else prefix if prefix in SUITES else "sim40"
    members = suite(suite_name, cal)
    last: str | None = None
    if not (name in SUITES and all(sc.id != name for sc in members)):
        first = get_scenario(name, cal)
        yield first
        last = first.id
    rng = np.random.default_rng([seed, 74])
    while True:
        order = [members[int(i)] for i in rng.permutation(len(members))]
        if len(order) > 1 and order[0].id == last:
            order = order[1:] + order[:1]
        yield from order
        last = order[-1].id


# --- the scene ------------------------------------------------------------------------------


@dataclass(slots=True)
class _Episode:
    index: int
    scenario: Scenario
    timeline: HumanTimeline
    start_frame: int
    end_frame: int
    """First frame after the timeline's end (where a continuing scene cuts)."""
    actions: list[ActionTruth] = field(default_factory=list)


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
        :func:`~assistd.sim.typefaces.names`) forces the face for all of them."""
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
        self._gain_steps = sorted(
            (self._frame_at(e.at_s), e.gain) for e in self.events if isinstance(e, ExposureStep)
        )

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
        return self._episode_for(math.floor(t * self.fps + 1e-9)).timeline.state(t)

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
            for source in self._primitive_sources:
                prims.extend(source(t))
            world = _snapshot(self._world)
        gain, _flicker = self._gain(frame)
        base_gain = self.renderer.noise.gain
        out = self.renderer.render(
            world,
            prims,
            frame_number=frame,
            timestamp=t,
            gain=None if gain == 1.0 else base_gain * gain,
        )
        fraction = self._dropout(frame)
        if fraction > 0:
            np.copyto(out.depth, np.uint16(0), where=self._dropout_mask(frame, fraction))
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
            nxt = self._episodes[self._current]
            self._world = nxt.scenario.initial_world(self.seed, typeface=self.block_font)
            self._actor = HumanActor(nxt.timeline)
            for hook in self._on_new_world:
                hook(self._world)

    # --- planning -----------------------------------------------------------------------

    def _frame_at(self, t: float) -> int:
        """The first frame at or after simulated time ``t``."""
        return max(0, math.ceil(t * self.fps - 1e-9))

    def _plan_episode(
        self, scenario: Scenario, steps: Sequence[Step] | None, start_frame: int
    ) -> None:
        index = len(self._episodes)
        key = (self.seed, index)
        if steps is None:
            steps = steps_for([(a.block_id, a.target) for a in scenario.actions], self.style, key)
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

    # --- camera disturbances ------------------------------------------------------------

    def _gain(self, frame: int) -> tuple[float, bool]:
        gain = 1.0
        for k, g in self._gain_steps:
            if frame >= k:
                gain *= g
        flicker = False
        for e in self.events:
            if isinstance(e, Flicker) and 0 <= frame - self._frame_at(e.at_s) < e.frames:
                gain *= e.gain
                flicker = True
        return gain, flicker

    def _dropout(self, frame: int) -> float:
        fraction = 0.0
        for e in self.events:
            if isinstance(e, Dropout) and 0 <= frame - self._frame_at(e.at_s) < e.frames:
                fraction = max(fraction, e.fraction)
        return fraction

    def _dropout_mask(self, frame: int, fraction: float) -> np.ndarray[Any, np.dtype[np.bool_]]:
        """Blob-shaped holes covering about ``fraction`` of the image (an IR-dark frame)."""
        k = self.intrinsics
        rng = np.random.default_rng([self.seed, 75, frame])
        coarse = rng.standard_normal((6, 8)).astype(np.float32)
        smooth = cv2.resize(coarse, (k.width, k.height), interpolation=cv2.INTER_CUBIC)
        if fraction >= 1.0:
            return np.ones((k.height, k.width), np.bool_)
        threshold = float(np.quantile(smooth, fraction))
        mask: np.ndarray[Any, np.dtype[np.bool_]] = smooth < threshold
        return mask

    # --- ground truth -------------------------------------------------------------------

    def truth(self, frame: int) -> FrameTruth:
        """Ground truth of frame ``frame``; renders nothing, but plans the scenarios up to it
        if need be (about 0.1 s of CPU each: keep it off the event loop in bulk)."""
        episode = self._episode_for(frame)
        t = self.time(frame)
        state = episode.timeline.state(t)
        visible = self.view.visible(episode.timeline.primitives(state))
        cut = frame == episode.start_frame and episode.index > 0
        changed = cut or self._carried_moved(episode, frame)
        done = sum(
            1
            for e in self._episodes
            for a in e.actions
            if a.world_changed and a.release_t is not None and a.release_t <= t
        )
        gain, flicker = self._gain(frame)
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
            dropout=self._dropout(frame) > 0,
            scene_cut=cut,
        )

    def _carried_moved(self, episode: _Episode, frame: int) -> bool:
        if frame == episode.start_frame:
            return False
        now = episode.timeline.state(self.time(frame))
        before = episode.timeline.state(self.time(frame - 1))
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
            events=[_event_json(e) for e in self.events],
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
    )
