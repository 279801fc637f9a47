"""``assistd eval``: the paper's protocol in the simulator, one closed-loop trial per decision
point.

A trial is one scenario of a suite in one mode. The scene starts with every human action but
the last interaction's already done (so the trial holds exactly one decision point, as the
paper's do); the scripted person performs the last interaction (one move, or two without the
hand leaving); the whole daemon pipeline runs — the monitor
(or the always-on trigger), the parser, the planner, the emulated arm through pymycobot, the
verification — and the trial ends after its decision and robot phase. Always-on queries on its
schedule until a confident decision (:func:`is_confident`), at most three queries (the paper's
cap). The simulator's truth
before and after the robot phase, with the decision and the object map the planner saw, makes
the :class:`~assistd.eval.trial.TrialRecord` that :mod:`assistd.eval.metrics` scores.
"""

from __future__ import annotations

import asyncio
import logging
import math
import multiprocessing
import pickle
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from assistd.config import CalibrationConfig, Config, MonitorConfig, SimCamera
from assistd.errors import ConfigError, Interrupted
from assistd.eval.trial import Region, TrialObject, TrialRecord
from assistd.geometry.calibration import Calibration, load_from_config
from assistd.logs import configure_logging, get_logger
from assistd.loop.controller import ActResult, EventSink
from assistd.loop.session_sink import SessionEventSink
from assistd.loop.supervisor import handle_stop_signals
from assistd.planning.base import MODES, Mode, PlannerPayload, PlanResult
from assistd.session.recorder import SessionRecorder
from assistd.sim.human import HumanStyle
from assistd.sim.render_process import RenderProcess
from assistd.sim.scenario import Scenario
from assistd.sim.scenarios import suite
from assistd.sim.scene import SimScene
from assistd.sim.world import World
from assistd.types import Decision, DecisionStatus, Event, WaitAction

log = get_logger("assistd.eval")


class EventLike(Protocol):
    """A multiprocessing Event, as the workers see it."""

    def is_set(self) -> bool: ...

    def set(self) -> None: ...


STOP_GRACE_S = 15.0
"""After a stop signal, how long a worker's trial has to stop before the worker is killed."""
ALWAYS_ON_MAX_QUERIES = 3
"""The paper caps each always-on trial at three planner queries."""
MOVED_TOLERANCE_M = 0.006
"""A block of the expression that moved further than this was disturbed."""


@dataclass(frozen=True)
class EvalSettings:
    suite: str = "sim40"
    modes: tuple[Mode, ...] = ("proposed",)
    concurrency: int = 1
    speed: float = 20.0
    """Simulated seconds per wall second asked of the source (rendering caps it in practice)."""
    seed: int = 0
    trial_timeout_s: float = 300.0
    limit: int | None = None
    """Run only the first N scenarios of the suite (smoke runs)."""
    slips: int = 0
    """Grasps that slip in each trial (:attr:`~assistd.sim.world.World.slips`): a scripted
    execution failure, to measure re-planning."""


def one_decision_point(scenario: Scenario) -> Scenario:
    """The scenario with every human action but those of the last interaction already done
    (one move, or two chained ones)."""
    last = scenario.last_interaction()
    if len(last) == len(scenario.actions):
        return scenario
    done = {a.block_id: a.target for a in scenario.actions[: len(scenario.actions) - len(last)]}
    blocks = tuple(replace(b, pose=done[b.id]) if b.id in done else b for b in scenario.blocks)
    return replace(scenario, blocks=blocks, actions=last)


class _Recorder:
    """Wraps the session sink: keeps what scoring needs (the map, the plan, the truth)."""

    def __init__(self, inner: EventSink, scene: SimScene) -> None:
        self.inner = inner
        self.scene = scene
        self.events: dict[str, Event] = {}
        self.plans: dict[str, PlanResult] = {}
        self.acts: dict[str, ActResult] = {}
        self.decisions: list[Decision] = []
        self.world_at_event: dict[str, World] = {}

    async def event(self, event: Event, payload: PlannerPayload) -> None:
        with self.scene.lock:
            self.world_at_event[event.event_id] = self.scene.world.copy()
        self.events[event.event_id] = event
        await self.inner.event(event, payload)

    async def plan(self, event_id: str, result: PlanResult) -> None:
        self.plans[event_id] = result
        await self.inner.plan(event_id, result)

    async def act(self, event_id: str, result: ActResult) -> None:
        self.acts[event_id] = result
        await self.inner.act(event_id, result)

    async def decision(self, decision: Decision) -> None:
        if decision.status is not DecisionStatus.EXECUTING:  # its outcome follows
            self.decisions.append(decision)
        await self.inner.decision(decision)


def _region(world: World, x: float, y: float) -> Region:
    for name, region in (("work_area", "work_area"), ("candidate_tray", "tray")):
        rect = world.regions.get(name)
        if rect is not None and rect.contains(x, y, margin=0.01):
            return region  # type: ignore[return-value]
    return "other"


def _truth_objects(event: Event, world: World, calibration: Calibration) -> list[TrialObject]:
    """Each ID of the map the planner saw, with the symbol of the block it really is."""
    out: list[TrialObject] = []
    for object_id in event.object_map.ids():
        obj = event.object_map[object_id]
        x, y, _ = calibration.camera_to_base(np.asarray(obj.centroid_cam, np.float64))
        nearest = min(world, key=lambda b: math.hypot(b.x - x, b.y - y), default=None)
        if nearest is None or math.hypot(nearest.x - x, nearest.y - y) > 0.02:
            true_symbol = "?"
        else:
            true_symbol = nearest.symbol
        out.append(
            TrialObject(
                id=object_id,
                true_symbol=true_symbol,
                read_symbol=obj.symbol,
                region=_region(world, float(x), float(y)),
            )
        )
    return out


def _moved_fixed(before: World, after: World) -> list[int]:
    moved = []
    for block in before.blocks_in("work_area"):
        now = after.blocks.get(block.id)
        if now is None or math.hypot(now.x - block.x, now.y - block.y) > MOVED_TOLERANCE_M:
            moved.append(block.id)
    return moved


def _with_sim_intrinsics(calibration: CalibrationConfig) -> CalibrationConfig:
    """The simulated camera needs a camera model; a live camera would bring its own."""
    if calibration.intrinsics_override is None and (calibration.dir / "intrinsics.json").is_file():
        return calibration.model_copy(update={"intrinsics_override": "intrinsics.json"})
    return calibration


def _trial_config(base: Config, scenario: Scenario, mode: Mode, settings: EvalSettings) -> Config:
    font = base.camera.block_font if isinstance(base.camera, SimCamera) else None
    camera = SimCamera(
        scenario=scenario.id, seed=settings.seed, speed=settings.speed, block_font=font
    )
    monitor: MonitorConfig = base.monitor.model_copy(
        update={"mode": "always_on" if mode == "always_on" else "event"}
    )
    planner = base.planner.model_copy(update={"mode": mode})
    arm = base.arm.model_copy(update={"kind": "sim"})
    calibration = _with_sim_intrinsics(base.calibration)
    return base.model_copy(
        update={
            "camera": camera,
            "monitor": monitor,
            "planner": planner,
            "arm": arm,
            "calibration": calibration,
        }
    )


async def run_trial(
    base: Config,
    scenario: Scenario,
    mode: Mode,
    settings: EvalSettings,
    out_dir: Path,
) -> TrialRecord:
    from assistd.loop.pipeline import build_pipeline
    from assistd.sources.sim import SimSource

    trial_id = f"{scenario.id}@{mode}"
    config = _trial_config(base, scenario, mode, settings)
    calibration = load_from_config(config.calibration)
    assert isinstance(config.camera, SimCamera)
    point = one_decision_point(scenario)
    # Rendering in a process of its own, as `assistd run` does: in this one it would hold the
    # GIL that the daemon, the serial thread and the emulator share.
    renderer = _render_process(calibration, settings.seed) if config.camera.render_process else None
    # The person waits for the robot's turn for as long as a trial may last at the source's
    # speed, so the scene never ends before the trial's decision and robot phase (a 40 s tail
    # ran out under a fast renderer during an always-on trial's third query).
    tail_s = settings.trial_timeout_s * settings.speed
    scene = SimScene(
        point,
        fps=config.camera.fps,
        seed=settings.seed,
        calibration=calibration,
        style=HumanStyle.person(settings.seed, tail_s=tail_s),
        block_font=config.camera.block_font,
        renderer=renderer,
    )
    scene.world.slips = settings.slips
    source = SimSource(config.camera, calibration=calibration, continuous=False, scene=scene)
    session = SessionRecorder(out_dir / "trials" / trial_id.replace("@", "_"), config, "eval")
    recorder = _Recorder(SessionEventSink(session), scene)
    pipeline = build_pipeline(config, session, source=source)
    assert pipeline.controller is not None, "eval needs a planner (planner.kind != none)"
    pipeline.controller.sink = recorder

    def decided(event_id: str) -> None:
        # Re-plans are extra queries of the same decision point, not always-on's schedule.
        queries = sum(d.replan_of is None for d in recorder.decisions)
        last = recorder.decisions[-1] if recorder.decisions else None
        confident = last is not None and is_confident(last)
        if mode != "always_on" or confident or queries >= ALWAYS_ON_MAX_QUERIES:
            pipeline.supervisor.request_stop(f"trial {trial_id} decided")

    pipeline.controller.on_event_done = _chain(pipeline.controller.on_event_done, decided)
    started = time.monotonic()
    try:
        await asyncio.wait_for(pipeline.run(), settings.trial_timeout_s)
    except asyncio.TimeoutError:
        log.error("trial timed out", trial=trial_id)
    stop = pipeline.supervisor.stop_reason or ""
    if stop.startswith("signal "):  # the trial's supervisor took it: the whole run stops
        name = stop.removeprefix("signal ")
        raise Interrupted(f"during trial {trial_id}", name)
    with scene.lock:
        final_world = scene.world.copy()
    return _record(trial_id, scenario, mode, config, recorder, final_world, calibration, started)


_render: tuple[bytes, RenderProcess] | None = None
"""This process's render process and the camera it renders for (see _render_process)."""


def _render_process(calibration: Calibration, seed: int) -> RenderProcess:
    """The render process for this camera, started once per process and reused by its trials:
    starting one is ~1.2 s of CPU (an interpreter, its imports, the renderer's tables), a tenth
    of a short trial, and its frames depend only on what each call sends."""
    global _render
    key = pickle.dumps((calibration, seed))
    if _render is not None and _render[0] == key and _render[1].alive:
        return _render[1]
    close_render_process()
    renderer = RenderProcess(calibration, seed=seed)
    _render = (key, renderer)
    return renderer


def close_render_process() -> None:
    """End this process's render process (at the end of an evaluation; a worker's ends with
    the worker)."""
    global _render
    if _render is not None:
        _render[1].close()
        _render = None


def is_confident(decision: Decision) -> bool:
    """Always-on's stop (§IV-A.2, "until a confident decision"): a plan that acts, or a wait
    coded ``no_valid_completion``; any other wait is queried again on the schedule."""
    if decision.status is DecisionStatus.REJECTED:
        return False
    waits = [a for a in decision.actions if isinstance(a, WaitAction)]
    return not waits or all(w.code == "no_valid_completion" for w in waits)


def _chain(first: Callable[[str], None], then: Callable[[str], None]) -> Callable[[str], None]:
    def both(event_id: str) -> None:
        first(event_id)
        then(event_id)

    return both


def _record(
    trial_id: str,
    scenario: Scenario,
    mode: Mode,
    config: Config,
    recorder: _Recorder,
    final_world: World,
    calibration: Calibration,
    started: float,
) -> TrialRecord:
    initial = one_decision_point(scenario).final_world()
    expression = initial.read("work_area")
    # Planner queries, as the paper counts them (HTTP retries of one query are not queries;
    # they are in each decision's planner_calls and plan.json).
    calls = len(recorder.plans)
    tokens_in = sum(p.prompt_tokens for p in recorder.plans.values())
    tokens_out = sum(p.completion_tokens for p in recorder.plans.values())
    latency = sum(p.latency_s for p in recorder.plans.values()) if recorder.plans else None
    # The decision that counts: always-on's last query, else the only one.
    decision = recorder.decisions[-1] if recorder.decisions else None
    common: dict[str, Any] = {
        "trial_id": trial_id,
        "scenario_id": scenario.id,
        "mode": mode,
        "planner": config.planner.kind,
        "solvable": scenario.solvable,
        "expression": expression,
        "expected_result": scenario.expected_result if scenario.solvable else None,
        "planner_calls": calls,
        "tokens_in": tokens_in,
        "tokens_out": tokens_out,
        "latency_s": latency,
        "final_expression": final_world.read("work_area"),
    }
    if decision is None:
        # No event was detected (or the run failed before deciding): nothing was done.
        return TrialRecord(
            **common,
            status=DecisionStatus.REJECTED,
            rejection_reason="no decision was made in this trial",
            moved_fixed=_moved_fixed(initial, final_world),
        )
    event = recorder.events.get(decision.event_id)
    # A re-plan is judged against the world before the interaction, not after its failure.
    before = recorder.world_at_event.get(decision.replan_of or decision.event_id, initial)
    act = recorder.acts.get(decision.event_id)
    outcome = decision.verification
    wait_reasons = [a.reason for a in decision.actions if isinstance(a, WaitAction)]
    planned = recorder.plans.get(decision.event_id)
    return TrialRecord(
        **common,
        objects=_truth_objects(event, before, calibration) if event is not None else [],
        status=decision.status,
        actions=list(decision.actions),
        goal=decision.goal,
        reasoning=planned.plan.reasoning if planned and planned.plan else None,
        wait_code_inferred=decision.wait_code_inferred,
        wait_reason=wait_reasons[0] if wait_reasons else None,
        rejection_reason=decision.rejection_reason,
        verified=outcome.verified if outcome is not None else None,
        verification_failure=outcome.failure if outcome is not None else None,
        execution_error=(outcome.detail if outcome and not outcome.verified else None)
        if act is not None
        else None,
        moved_fixed=_moved_fixed(before, final_world),
    )


async def run_eval(
    base: Config, settings: EvalSettings, out_dir: Path, *, progress: Callable[[str], None]
) -> list[TrialRecord]:
    if base.planner.kind == "none":
        raise ConfigError("eval needs a planner: --planner rules|openai|replay")
    for mode in settings.modes:
        if mode not in MODES:
            raise ConfigError(f"--modes: unknown mode {mode!r} (choose from {', '.join(MODES)})")
    try:
        scenarios = suite(settings.suite, load_from_config(_with_sim_intrinsics(base.calibration)))
    except KeyError as exc:
        raise ConfigError(f"--suite {settings.suite!r}: {exc.args[0]}") from exc
    if settings.limit is not None:
        scenarios = scenarios[: settings.limit]
    trials_dir = out_dir / "trials"
    if trials_dir.is_dir() and any(trials_dir.iterdir()):
        raise ConfigError(
            f"--out {out_dir}: it already holds the trials of an earlier run; "
            "choose another folder or remove it (results are never overwritten)"
        )
    jobs = [(s, m) for m in settings.modes for s in scenarios]
    results: dict[int, TrialRecord] = {}

    def done(index: int, record: TrialRecord) -> None:
        results[index] = record
        progress(
            f"[{len(results)}/{len(jobs)}] {record.trial_id}: {record.status.value}"
            + (f" ({record.final_expression})" if record.final_expression else "")
        )

    if settings.concurrency <= 1:
        from assistd.malloc_tuning import FRAMES_ON_HEAP, tune_malloc

        tune_malloc(FRAMES_ON_HEAP)  # as in a worker (_start_worker)
        try:
            for i, (scenario, mode) in enumerate(jobs):
                done(i, await run_trial(base, scenario, mode, settings, out_dir))
        finally:
            close_render_process()
    else:
        await _run_in_workers(base, settings, out_dir, jobs, done)
    return [results[i] for i in range(len(jobs))]


async def _run_in_workers(
    base: Config,
    settings: EvalSettings,
    out_dir: Path,
    jobs: list[tuple[Scenario, Mode]],
    done: Callable[[int, TrialRecord], None],
) -> None:
    """Each trial in a worker process of its own: a trial's daemon, serial thread and
    emulator share one GIL, so trials in one process would take turns on it."""
    loop = asyncio.get_running_loop()
    level = logging.getLevelName(logging.getLogger().getEffectiveLevel()).lower()
    signalled: list[str] = []
    context = multiprocessing.get_context("spawn")  # the parent has threads
    stop = context.Event()
    pool = ProcessPoolExecutor(
        max_workers=settings.concurrency,
        mp_context=context,
        initializer=_start_worker,
        initargs=(level, base.logging.format, stop),
    )

    async def one(index: int, scenario: Scenario, mode: Mode) -> None:
        args = (base, scenario, mode, settings, out_dir)
        done(index, await loop.run_in_executor(pool, _trial_in_worker, *args))

    def on_signal(name: str) -> None:
        # Trials already handed to a worker start no more; each worker's trial in progress
        # stops as `assistd run` does on SIGTERM; a worker between trials just ends.
        signalled.append(name)
        stop.set()
        for worker in multiprocessing.active_children():
            worker.terminate()

    handled = handle_stop_signals(loop, on_signal)
    try:
        await asyncio.gather(*(one(i, s, m) for i, (s, m) in enumerate(jobs)))
    except BrokenProcessPool as exc:
        if not signalled:
            raise
        raise Interrupted("the trials in progress were stopped", signalled[0]) from exc
    finally:
        if signalled:
            pool.shutdown(wait=False, cancel_futures=True)
            await _reap_workers(STOP_GRACE_S)
        pool.shutdown(wait=True, cancel_futures=True)
        for sig in handled:
            loop.remove_signal_handler(sig)
    if signalled:
        raise Interrupted("the trials in progress were stopped", signalled[0])


async def _reap_workers(grace_s: float) -> None:
    """Wait for the workers to end after a stop; kill those still there after ``grace_s`` (a
    worker whose trial took the pool's own terminate as a stop request idles on forever)."""
    await asyncio.to_thread(_join_workers, time.monotonic() + grace_s)
    for worker in multiprocessing.active_children():
        worker.kill()
        worker.join(5.0)


def _join_workers(deadline: float) -> None:
    for worker in multiprocessing.active_children():
        worker.join(max(0.0, deadline - time.monotonic()))


_stop_requested: EventLike | None = None
"""In a worker: set by the parent when a stop signal came (see _run_in_workers)."""


def _start_worker(level: str, fmt: str, stop: EventLike) -> None:
    from assistd.malloc_tuning import FRAMES_ON_HEAP, tune_malloc

    global _stop_requested
    _stop_requested = stop
    tune_malloc(FRAMES_ON_HEAP)  # a worker lives for one evaluation, not a daemon's months
    configure_logging(level, fmt)


def _trial_in_worker(
    base: Config, scenario: Scenario, mode: Mode, settings: EvalSettings, out_dir: Path
) -> TrialRecord:
    if _stop_requested is not None and _stop_requested.is_set():
        raise Interrupted(f"trial {scenario.id}@{mode} not started", "SIGTERM")
    return asyncio.run(run_trial(base, scenario, mode, settings, out_dir))


def parse_modes(text: str) -> tuple[Mode, ...]:
    modes = tuple(m.strip() for m in text.split(",") if m.strip())
    unknown = [m for m in modes if m not in MODES]
    if unknown or not modes:
        raise ConfigError(f"--modes {text!r}: choose from {', '.join(MODES)}")
    return modes  # type: ignore[return-value]
