"""``assistd plan``: re-plan one recorded event."""

from __future__ import annotations

import enum
from pathlib import Path
from typing import Annotated

import typer

from assistd.cli.common import _check_key, _fail, _load_or_default
from assistd.errors import AssistdError


class PlanPlannerChoice(str, enum.Enum):
    rules = "rules"
    openai = "openai"
    replay = "replay"


class PlanModeChoice(str, enum.Enum):
    proposed = "proposed"
    post_only = "post_only"
    always_on = "always_on"
    request_driven = "request_driven"


def plan_event(
    event_dir: Annotated[Path, typer.Argument(help="An event directory (e.g. a session's).")],
    planner: Annotated[
        PlanPlannerChoice, typer.Option(help="rules, openai (any OpenAI-compatible VLM), replay.")
    ] = PlanPlannerChoice.rules,
    mode: Annotated[
        PlanModeChoice | None, typer.Option(help="Default: planner.mode of the config.")
    ] = None,
    config: Annotated[
        Path | None,
        typer.Option(
            "--config",
            "-c",
            help="Planner and calibration settings (default: built-in, ./calibration).",
        ),
    ] = None,
    session: Annotated[
        Path | None, typer.Option(help="replay: the session to answer from (default: EVENT_DIR).")
    ] = None,
    out: Annotated[
        Path | None, typer.Option(help="Write request.json, response.json, plan.json here.")
    ] = None,
) -> None:
    """Re-plan one recorded event: print the request, the raw answer and the plan or rejection.

    Exit codes: 0 a validated plan (acting or waiting), 1 rejected, 2 bad input.
    """
    from assistd.plan_event import plan_recorded, report

    cfg = _load_or_default(config)
    _check_key(
        cfg.model_copy(update={"planner": cfg.planner.model_copy(update={"kind": planner.value})})
    )
    try:
        import asyncio

        event, request, result = asyncio.run(
            plan_recorded(
                event_dir,
                planner.value,
                mode.value if mode else None,
                cfg,
                session=session,
                out=out,
            )
        )
    except AssistdError as exc:
        _fail(exc)
    typer.echo(report(event, request, result))
    raise typer.Exit(0 if result.ok else 1)
