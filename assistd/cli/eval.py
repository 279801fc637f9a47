"""``assistd eval``: the paper's evaluation in the simulator."""

from __future__ import annotations

import enum
import signal
import time
from pathlib import Path
from typing import Annotated, Any

import typer

from assistd.cli.common import _check_key, _fail, _load_or_default, _setup_logging
from assistd.errors import AssistdError, ConfigError, Interrupted


class EvalPlanner(str, enum.Enum):
    rules = "rules"
    openai = "openai"
    replay = "replay"


def eval_command(
    out: Annotated[Path, typer.Option("--out", help="Where results.json, report.md go.")],
    suite: Annotated[str, typer.Option(help="Scenario suite: sim40, smoke, demo.")] = "sim40",
    modes: Annotated[
        str, typer.Option(help="Comma-separated: proposed,post_only,always_on,request_driven.")
    ] = "proposed",
    planner: Annotated[EvalPlanner, typer.Option(help="The planner under test.")] = (
        EvalPlanner.rules
    ),
    base_url: Annotated[
        str | None, typer.Option("--base-url", help="OpenAI-compatible endpoint (openai).")
    ] = None,
    model: Annotated[str | None, typer.Option(help="Model name (openai).")] = None,
    config: Annotated[
        Path | None, typer.Option("--config", "-c", help="Base config (planner, perception...).")
    ] = None,
    concurrency: Annotated[int, typer.Option(help="Trials run at once.", min=1)] = 1,
    limit: Annotated[
        int | None, typer.Option(help="Only the first N scenarios of the suite.", min=1)
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed of the scripted person and noise.")] = 0,
) -> None:
    """Reproduce the paper's evaluation in the simulator: one closed-loop trial per scenario
    and mode; writes results.json and report.md (the paper's tables beside ours), then the
    figures (skipped with a warning without the plot extra)."""
    from assistd.eval.report import write_results
    from assistd.eval.runner import EvalSettings, parse_modes, run_eval

    base = _load_or_default(config)
    updates: dict[str, Any] = {"kind": planner.value}
    if base_url is not None:
        updates["base_url"] = base_url
    if model is not None:
        updates["model"] = model
    try:  # validated as if written in the file (a --base-url with user:password@ is refused)
        from assistd.config import PlannerConfig

        planner_config = PlannerConfig.model_validate({**base.planner.model_dump(), **updates})
    except (ConfigError, ValueError) as exc:
        _fail(ConfigError(f"--base-url: {exc}"))
    base = base.model_copy(update={"planner": planner_config})
    _check_key(base)
    _setup_logging(base, level="warning")
    try:
        settings = EvalSettings(
            suite=suite, modes=parse_modes(modes), concurrency=concurrency, seed=seed, limit=limit
        )
        started = time.monotonic()
        import asyncio

        trials = asyncio.run(run_eval(base, settings, out, progress=typer.echo))
        meta = {
            "suite": suite,
            "planner": planner.value,
            "model": base.planner.model if planner is EvalPlanner.openai else "-",
            "modes": ",".join(settings.modes),
            "seed": seed,
            "seconds": round(time.monotonic() - started, 1),
        }
        written = write_results(out, trials, meta)
    except Interrupted as exc:
        typer.echo(
            f"error: stopped by {exc.signal_name} ({exc}); no results written, the trials "
            f"run so far are in {out / 'trials'}",
            err=True,
        )
        raise typer.Exit(128 + signal.Signals[exc.signal_name].value) from exc
    except (AssistdError, OSError) as exc:
        _fail(exc if isinstance(exc, AssistdError) else ConfigError(str(exc)))
    typer.echo((out / "report.md").read_text())
    typer.echo("wrote " + ", ".join(str(p) for p in written.paths))
    for warning in written.warnings:  # e.g. no figures without the plot extra; still exit 0
        typer.echo(f"warning: {warning}", err=True)
