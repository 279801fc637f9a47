"""``assistd check-config``, ``doctor``, ``status`` and ``version``: what a deployment and a
running daemon look like. Light: nothing here imports a stage at import time."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated

import typer

from assistd import __version__
from assistd.cli.common import _check_key, _fail, _load
from assistd.errors import AssistdError


def check_config(
    file: Annotated[Path, typer.Argument(help="TOML config file to validate.")],
) -> None:
    """Validate a config file and print the effective config (secrets masked) as JSON."""
    from assistd.config import effective_config

    cfg = _load(file)
    _check_key(cfg)
    typer.echo(json.dumps(effective_config(cfg), indent=2, sort_keys=True, default=str))


def doctor(
    config: Annotated[
        Path | None, typer.Option("--config", "-c", help="Also validate this config.")
    ] = None,
) -> None:
    """Check what a deployment needs: packages, libusb, cameras, serial ports, config."""
    from assistd.doctor import run_checks

    checks = run_checks(config)
    width = max(len(c.name) for c in checks)
    for check in checks:
        mark = {"ok": "ok  ", "warn": "warn", "fail": "FAIL"}[check.status]
        typer.echo(f"[{mark}] {check.name.ljust(width)}  {check.detail}")
        if check.fix and check.status != "ok":
            typer.echo(f"       {' ' * width}  fix: {check.fix}")
    failed = [c for c in checks if c.status == "fail"]
    typer.echo(f"{len(checks)} checks, {len(failed)} failed")
    raise typer.Exit(1 if failed else 0)


def status(
    config: Annotated[
        Path | None, typer.Option("--config", "-c", help="Read state_file from this config.")
    ] = None,
    state_file: Annotated[
        Path | None, typer.Option("--state-file", help="The daemon's state file.")
    ] = None,
    json_out: Annotated[bool, typer.Option("--json", help="Print the raw state as JSON.")] = False,
) -> None:
    """Show a running daemon's phase, last event and decision, arm and counters.

    Exit 0 when the daemon is running and publishing; 1 when it is stale, dead, stopped or
    there is no state to read."""
    from assistd.state import StateError, describe, health, read_state, state_file_candidates

    path = state_file or (_load(config).supervisor.resolved_state_file() if config else None)
    if path is None:
        candidates = state_file_candidates()
        path = next((p for p in candidates if p.exists()), None)
        if path is None:
            _fail(
                StateError(
                    "no state file in "
                    + ", ".join(str(p) for p in candidates)
                    + "; is assistd running? (systemd: `systemctl status assistd`; otherwise "
                    "pass --state-file or --config)"
                )
            )
    try:
        state = read_state(path)
    except AssistdError as exc:
        _fail(exc)
    # Which file answered goes to stderr with --json, so stdout stays one JSON document.
    typer.echo(f"state file: {path}", err=json_out)
    typer.echo(json.dumps(state, indent=2, sort_keys=True) if json_out else describe(state))
    raise typer.Exit(0 if health(state) == "ok" else 1)


def version() -> None:
    """Print the assistd version."""
    typer.echo(f"assistd {__version__} (Python {sys.version.split()[0]})")
