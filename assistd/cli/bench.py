"""``assistd bench``: speed benchmarks on simulated footage (:mod:`assistd.bench`).

Each command runs one bench and prints its figures as JSON (--json) or as the text of its
``format_*`` function here, which tests can call on a result of their own."""

from __future__ import annotations

import enum
import json
from collections.abc import Callable, Coroutine
from pathlib import Path
from typing import Annotated, Any

import typer

from assistd.cli.common import _fail, _setup_logging
from assistd.errors import AssistdError, ConfigError

bench_app = typer.Typer(help="Speed benchmarks on simulated footage, one core.")
JsonOption = Annotated[bool, typer.Option("--json", help="Print the figures as one JSON object.")]
ScenarioOption = Annotated[str, typer.Option(help="Scenario or suite the person starts with.")]
SeedOption = Annotated[int, typer.Option(help="Simulation seed.")]


def _show(result: dict[str, Any], json_out: bool, text: Callable[[dict[str, Any]], str]) -> None:
    typer.echo(json.dumps(result) if json_out else text(result))


def _run_and_show(
    bench: Coroutine[Any, Any, dict[str, Any]],
    json_out: bool,
    text: Callable[[dict[str, Any]], str],
) -> None:
    """Run an asynchronous bench with only errors logged, then show its figures."""
    _setup_logging(level="error")
    import asyncio

    _show(asyncio.run(bench), json_out, text)


def format_monitor(result: dict[str, Any]) -> str:
    """`bench monitor`: the event monitor against full-resolution Farneback."""
    return (
        f"monitor:   {result['monitor_fps']:8.1f} frames/s "
        f"({result['monitor_ms_per_frame']} ms/frame), {result['monitor_events']} events\n"
        f"farneback: {result['farneback_fps']:8.1f} frames/s "
        f"({result['farneback_ms_per_frame']} ms/frame), {result['farneback_events']} events\n"
        f"speed-up {result['speedup']}x over {result['frames']} frames of "
        f"{result['resolution']}; same events: {result['same_events']}"
    )


def format_sim(result: dict[str, Any]) -> str:
    """`bench sim`: the simulator's rendering speed."""
    return (
        f"sim: {result['sim_fps']} frames/s at {result['resolution']} "
        f"({result['ms_per_frame']} ms/frame, {result['real_time_factor_at_30fps']}x real time)"
    )


def format_segment(r: dict[str, Any]) -> str:
    """`bench segment`: parse time, instance recall/precision, grasp error, symbols."""
    return (
        f"{r['backend']}: segment {r['segment_ms_mean']} ms/frame (p95 {r['segment_ms_p95']}, "
        f"max {r['segment_ms_max']}), whole parse {r['parse_ms_mean']} ms/frame, "
        f"{r['frames']} frames of {r['resolution']}, one core\n"
        f"instances: recall {r['recall']}, precision {r['precision']} over {r['blocks']} "
        f"blocks, mean IoU {r['mean_iou']}\n"
        f"grasp point error: mean {r['grasp_error_mm_mean']} mm, p95 {r['grasp_error_mm_p95']} "
        f"mm, max {r['grasp_error_mm_max']} mm (base frame)\n"
        f"symbols: {r['symbol_accuracy']} correct on {r['symbols_legible']} legible "
        f"({r['symbols_misread']} misread, the rest abstained); "
        f"{r['occluded_abstained']}/{r['symbols_occluded']} occluded abstained, "
        f"{r['occluded_misread']} misread"
    )


def format_symbols(r: dict[str, Any]) -> str:
    """`bench symbols`: a table of faces, then the time per block and the misreads."""
    width = max(len(name) for name in r["faces"])
    lines = [f"{'face'.ljust(width)}  blocks   read  misread  abstained"]
    for name, c in [*r["faces"].items(), ("all", r["all"])]:
        lines.append(
            f"{name.ljust(width)}  {c['blocks']:6d}  {c['read_share']:6.1%}  "
            f"{c['misread_share']:6.2%}  {c['abstained']:9d}"
        )
    lines.append(
        f"per block (rectified crop to answer, one core): median {r['ms_per_block_median']} ms, "
        f"p95 {r['ms_per_block_p95']} ms; distances {r['distances_m']} m"
    )
    lines += [f"misread: {what} ×{n}" for what, n in sorted(r["misreads"].items())]
    return "\n".join(lines)


def format_execution(result: dict[str, Any]) -> str:
    """`bench execution`: one line per physics condition and retry budget."""
    lines = [
        f"{result['scenarios']} scenarios × {len(result['seeds'])} seeds, "
        f"clock ×{result['clock_rate']:g}"
    ]
    for condition in result["conditions"]:
        for key, figures in condition.items():
            if key.startswith("retries_"):
                lines.append(
                    f"{condition['physics']}, {key.replace('_', ' ')}: "
                    f"{figures['verified']}/{figures['executed']} verified "
                    f"({figures['success_rate']}), refused by grounding "
                    f"{figures['refused_by_grounding']}, failures {figures['failures']}"
                )
    return "\n".join(lines)


def format_pipeline(r: dict[str, Any]) -> str:
    """`bench pipeline`: overhead to the arm, loop lag, payload and planner calls."""
    o, st, lag, busy = (
        r["local_overhead_ms"],
        r["overhead_stages_ms"],
        r["loop_lag"],
        r["loop_lag_deciding"],
    )
    statuses = ", ".join(f"{k} {v}" for k, v in r["by_status"].items())
    lines = [
        f"{r['decisions']} decisions ({statuses}) in {r['wall_s']} s wall, "
        f"{r['simulated_s']} s simulated, {r['fps']} frames/s, {r['frames_dropped']} dropped; "
        f"stopped: {r['stop_reason']}\n"
        f"local overhead, event → first arm command: p50 {o['p50']} ms, max {o['max']} ms "
        f"over {o['n']} decisions that moved the arm (target ≤ 100 ms)\n"
        "  stages p50: " + ", ".join(f"{name} {fig['p50']}" for name, fig in st.items()) + " ms\n"
        f"event → decision without the arm: p50 {r['decision_without_arm_ms']['p50']} ms, "
        f"max {r['decision_without_arm_ms']['max']} ms; planner p50 "
        f"{r['planner_latency_ms']['p50']} ms\n"
        f"event-loop lag: p50 {lag['p50_ms']} ms, p99 {lag['p99_ms']} ms, max {lag['max_ms']} ms; "
        f"while deciding p50 {busy['p50_ms']}, p99 {busy['p99_ms']} ms (target p99 ≤ 20 ms)\n"
        f"payload per decision: p50 {r['payload_bytes']['p50']:.0f} B, max "
        f"{r['payload_bytes']['max']:.0f} B (event directory p50 "
        f"{r['event_dir_bytes']['p50']:.0f} B)\n"
        f"planner calls per decision: {r['planner_calls_per_decision']}, exactly one each: "
        f"{r['one_planner_call_per_decision']}"
    ]
    page = r.get("page")
    if page:
        answers = page["answers"]
        lines.append(
            f"operator page open at {page['image_fps']:g} images/s: "
            f"{answers.get('live', 0)} live images, {answers.get('state', 0)} state updates, "
            f"{answers.get('event_images', 0)} event images, {answers.get('errors', 0)} errors"
        )
    points = r.get("calls_per_decision_point")
    if points:
        for mode in ("proposed", "always_on"):
            m = points[mode]
            lines.append(
                f"{points['suite']} decision points, {mode}: planner calls mean "
                f"{m['calls']['mean']}, max {m['calls']['max']} over {m['trials']} trials; "
                f"payload mean {m['payload_bytes']['mean']:.0f} B per decision point"
            )
    return "\n".join(lines)


def format_soak(r: dict[str, Any]) -> str:
    """`bench soak`: memory, loop lag, dropped frames and tasks over the long run."""
    rss, lag = r["rss"], r["loop_lag"]
    statuses = ", ".join(f"{k} {v}" for k, v in r["by_status"].items())
    return (
        f"{r['simulated_min']} simulated min in {r['wall_min']} wall min "
        f"({r['real_time_factor']}x real time); stopped: {r['stop_reason']}\n"
        f"{r['decisions']} decisions ({statuses}), {r['frames']} frames, "
        f"{r['frames_dropped']} dropped\n"
        f"resident memory: {rss.get('first_frame_mb')} MB at the first frame, "
        f"{rss.get('warm_mb')} MB warm ({rss.get('warm_at_sim_min')} sim min), "
        f"{rss.get('end_mb')} MB at the end, max {rss.get('max_mb')} MB: growth "
        f"{rss.get('growth_mb')} MB since warm, trend {rss.get('trend_mb_per_30_sim_min')} MB "
        f"per 30 sim min (target ≤ {r['targets']['rss_growth_mb_per_30_sim_min']:g} MB); "
        f"{rss.get('growth_second_half_mb')} MB in the second half (from "
        f"{rss.get('half_way_mb')} MB at {rss.get('half_way_at_sim_min')} sim min); "
        f"low-water mark {rss.get('floor_warm_mb')} -> {rss.get('floor_end_mb')} MB "
        f"({rss.get('floor_growth_mb')} MB, lowest of {rss.get('floor_window_sim_min')} sim min "
        "after warm and at the end)\n"
        f"event-loop lag: p50 {lag['p50_ms']} ms, p99 {lag['p99_ms']} ms, max {lag['max_ms']} ms\n"
        f"tasks alive: {r['tasks_alive_before']} before, {r['tasks_alive_after']} after; "
        f"threads: {r['threads_before'] or 'none'} before, {r['threads_after'] or 'none'} after"
    )


@bench_app.command("monitor")
def bench_monitor_cmd(
    json_out: JsonOption = False,
    frames: Annotated[int | None, typer.Option(help="Limit the footage to N frames.")] = None,
) -> None:
    """The event monitor (640×480 RGB-D in, decisions out) against full-resolution Farneback."""
    from assistd.bench.monitor import bench_monitor

    _setup_logging(level="warning")  # the monitor's per-event lines would drown the figures
    _show(bench_monitor(max_frames=frames), json_out, format_monitor)


@bench_app.command("sim")
def bench_sim_cmd(json_out: JsonOption = False) -> None:
    """Simulator rendering speed at 640×480 with the person in view."""
    from assistd.bench.monitor import bench_sim

    _setup_logging(level="warning")
    _show(bench_sim(), json_out, format_sim)


class SegmentBackend(str, enum.Enum):
    depth = "depth"
    fastsam = "fastsam"


@bench_app.command("segment")
def bench_segment_cmd(
    json_out: JsonOption = False,
    backend: Annotated[
        SegmentBackend, typer.Option(help="Segmenter to time.")
    ] = SegmentBackend.depth,
    weights: Annotated[
        Path | None, typer.Option(help="FastSAM weights file (the fastsam backend).")
    ] = None,
    device: Annotated[str, typer.Option(help="cpu, cuda or cuda:N (the fastsam backend).")] = "cpu",
    frames: Annotated[int | None, typer.Option(help="Only the first N scenes.", min=1)] = None,
) -> None:
    """Parsing of 640×480 simulator scenes: ms per frame, recall/precision, grasp error."""
    from assistd.bench.segment import bench_segment

    _setup_logging(level="warning")
    try:
        r = bench_segment(backend.value, weights=weights, device=device, frames=frames)
    except AssistdError as exc:
        _fail(exc)
    _show(r, json_out, format_segment)


@bench_app.command("symbols")
def bench_symbols_cmd(
    json_out: JsonOption = False,
    scenes: Annotated[
        int, typer.Option(help="Scenes per face and distance (half upright, half turned).", min=1)
    ] = 4,
    face: Annotated[
        list[str] | None, typer.Option("--face", help="Only this face (repeatable).")
    ] = None,
) -> None:
    """The default symbol reader on blocks printed in held-out fonts, at 0.5–0.7 m."""
    from assistd.bench.symbols import bench_symbols

    _setup_logging(level="warning")
    try:
        r = bench_symbols(faces=face, scenes=scenes)
    except ValueError as exc:
        _fail(ConfigError(str(exc)))
    _show(r, json_out, format_symbols)


@bench_app.command("execution")
def bench_execution_cmd(
    json_out: JsonOption = False,
    seeds: Annotated[int, typer.Option(help="Seeds per scenario.", min=1)] = 1,
    limit: Annotated[int | None, typer.Option(help="Only the first N scenarios.", min=1)] = None,
) -> None:
    """Robot-phase success rate in the simulator, without and with retries."""
    from assistd.bench.execution import bench_execution

    _run_and_show(
        bench_execution(seeds=tuple(range(seeds)), limit=limit), json_out, format_execution
    )


@bench_app.command("pipeline")
def bench_pipeline_cmd(
    json_out: JsonOption = False,
    events: Annotated[int, typer.Option(help="Decisions to run the loop for.", min=1)] = 8,
    speed: Annotated[
        float, typer.Option(help="Simulated seconds per wall second (1: 30 FPS real time).")
    ] = 1.0,
    scenario: ScenarioOption = "sim40",
    seed: SeedOption = 0,
    suite: Annotated[
        str, typer.Option(help="Suite whose decision points compare proposed and always-on.")
    ] = "demo",
    trials: Annotated[
        int | None, typer.Option(help="Only the suite's first N scenarios (0: skip).", min=0)
    ] = None,
    out: Annotated[
        Path | None, typer.Option(help="Keep the session and trials here (default: a temp dir).")
    ] = None,
    ui: Annotated[
        float | None,
        typer.Option(
            "--ui",
            metavar="FPS",
            help="Serve the operator page with a viewer on it taking FPS live images a second.",
            min=0.1,
            max=30.0,
        ),
    ] = None,
) -> None:
    """The closed loop, zero-latency planner: overhead to the arm, loop lag, payload, calls."""
    from assistd.bench.pipeline import bench_pipeline

    _run_and_show(
        bench_pipeline(
            events=events,
            speed=speed,
            scenario=scenario,
            seed=seed,
            suite=suite,
            trials=trials,
            out=out,
            page_fps=ui,
        ),
        json_out,
        format_pipeline,
    )


@bench_app.command("frames")
def bench_frames_cmd(
    recording: Annotated[
        Path | None,
        typer.Argument(help="A RealSense recording (.bag, .db3); default: the demo, exported."),
    ] = None,
    json_out: JsonOption = False,
    config: Annotated[
        Path | None,
        typer.Option("--config", "-c", help="Config for the monitor and the calibration."),
    ] = None,
    seconds: Annotated[
        float, typer.Option(help="Seconds of the demo to export when no recording is given.")
    ] = 20.0,
    runs: Annotated[
        int,
        typer.Option(help="Repeats of the four runs, interleaved (the median is shown).", min=1),
    ] = 3,
) -> None:
    """CPU per frame: the SDK's playback alone and the daemon's, at max speed and real time."""
    from assistd.bench.frames import bench_frames
    from assistd.cli.common import _load
    from assistd.errors import RecordingError

    if recording is not None and not recording.is_file():
        _fail(RecordingError(f"{recording}: no such recording"))
    cfg = _load(config) if config is not None else None
    _run_and_show(
        bench_frames(recording, config=cfg, seconds=seconds, runs=runs), json_out, format_frames
    )


def format_frames(r: dict[str, Any]) -> str:
    """`bench frames`: the SDK's CPU per frame, the daemon's, and ours (the difference, of the
    whole process's CPU, and by thread with the SDK's playback left out)."""

    def each(pace: dict[str, Any], key: str) -> str:
        return ", ".join(str(p["daemon"].get(key)) for p in pace["runs"])

    lines = [f"recording: {r['recording']}"]
    for key, name in (("max_speed", "max speed"), ("real_time", "real time")):
        pace = r[key]
        last = pace["runs"][-1]["daemon"]
        lines.append(
            f"{name}, median of {len(pace['runs'])}: SDK alone {pace['sdk_ms_per_frame']} ms, "
            f"daemon {pace['daemon_ms_per_frame']} ms CPU per frame, ours "
            f"{pace['ours_ms_per_frame']} ms (target ≤ {r['target_ours_ms_per_frame']} ms; "
            f"each run {each(pace, 'ours_ms_per_frame')}), ours by thread (the SDK's "
            f"playback left out) {pace['ours_by_thread_ms_per_frame']} ms (each run "
            f"{each(pace, 'ours_by_thread_ms_per_frame')}); monitor "
            f"{pace['monitor_ms_mean']} ms; {last['frames']} frames at {last['fps']} frames/s, "
            f"{last['events']} events, {last['buffers_allocated']} frame buffers"
        )
    return "\n".join(lines)


@bench_app.command("startup")
def bench_startup_cmd(
    json_out: JsonOption = False,
    config: Annotated[
        Path, typer.Option("--config", "-c", help="The simulator config to start.")
    ] = Path("configs/sim.toml"),
    runs: Annotated[
        int, typer.Option(help="Start-ups of each kind (the median is shown).", min=1)
    ] = 3,
) -> None:
    """Time from `assistd run`'s start to systemd READY=1, on the simulator and a recording."""
    from assistd.bench.startup import bench_startup

    if not config.is_file():
        _fail(ConfigError(f"{config}: config file not found"))
    _setup_logging(level="error")
    try:
        result = bench_startup(config.resolve(), runs)
    except RuntimeError as exc:
        _fail(AssistdError(f"bench startup: {exc}"))
    _show(result, json_out, format_startup)


def format_startup(r: dict[str, Any]) -> str:
    """`bench startup`: seconds to READY=1 and to each mark on the way, the median run."""
    lines = []
    for name in ("sim", "recording"):
        m = r[name]["median"]
        steps = ", ".join(f"{k} {m[k]} s" for k in ("built", "camera", "arm") if k in m)
        lines.append(
            f"{name}: READY=1 after {m['ready_s']} s (median of {len(r[name]['runs'])}; "
            f"{steps or 'no marks'})"
        )
    commands = ", ".join(f"{k} {v['median_s']} s" for k, v in r["commands"].items())
    lines.append(f"commands (process start to exit, median): {commands}")
    return "\n".join(lines)


@bench_app.command("soak")
def bench_soak_cmd(
    json_out: JsonOption = False,
    minutes: Annotated[
        float, typer.Option(help="Simulated minutes to run the loop for.", min=0.1)
    ] = 30.0,
    speed: Annotated[
        float, typer.Option(help="Simulated seconds per wall second asked of the camera.")
    ] = 20.0,
    scenario: ScenarioOption = "sim40",
    seed: SeedOption = 0,
    wall_limit: Annotated[
        float | None, typer.Option(help="Stop after this many wall-clock minutes anyway.")
    ] = None,
    out: Annotated[
        Path | None, typer.Option(help="Keep the session here (default: a temp dir).")
    ] = None,
) -> None:
    """The daemon on accelerated simulated time: memory, loop lag, dropped frames, tasks."""
    from assistd.bench.soak import bench_soak

    _run_and_show(
        bench_soak(
            minutes=minutes,
            speed=speed,
            scenario=scenario,
            seed=seed,
            wall_limit_s=None if wall_limit is None else 60.0 * wall_limit,
            out=out,
        ),
        json_out,
        format_soak,
    )
