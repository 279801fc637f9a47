"""``assistd report``: a session as a static HTML page."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from assistd.cli.common import _fail
from assistd.errors import AssistdError, SessionError


def report(
    session: Annotated[Path, typer.Argument(help="A session directory.")],
    out: Annotated[
        Path | None, typer.Option("--out", help="Where to write (default SESSION/report.html).")
    ] = None,
) -> None:
    """Write a static HTML page of a session: each event's snapshots, plan, reasoning, outcome."""
    from assistd.session.report import write_report

    try:
        path = write_report(session, out)
    except (AssistdError, OSError) as exc:
        _fail(exc if isinstance(exc, AssistdError) else SessionError(str(exc)))
    typer.echo(f"wrote {path}")
