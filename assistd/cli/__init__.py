"""The ``assistd`` command line (typer).

Results go to stdout, logs to stderr. Exit codes: 0 success, 1 the run failed, 2 bad input
(config, recording, arguments).

One module per command group, each a thin layer over functions in the rest of assistd:
:mod:`.run` (run, replay, record), :mod:`.status` (status, check-config, doctor, version),
:mod:`.plan`, :mod:`.eval`, :mod:`.report`, and the groups :mod:`.calibrate`, :mod:`.sim`,
:mod:`.bench` and :mod:`.arm`; :mod:`.common` holds what they share. Commands import their
heavy modules inside the function, so ``assistd --help`` and ``assistd version`` stay fast.
This module builds the ``app`` from them, in the order ``assistd --help`` lists them.
"""

from __future__ import annotations

import enum
import sys
from typing import Annotated

import typer

from assistd.cli import eval as eval_cli
from assistd.cli import plan, report, run, status
from assistd.cli.arm import arm_app
from assistd.cli.bench import bench_app
from assistd.cli.calibrate import calibrate_app
from assistd.cli.common import _log_override, _setup_logging
from assistd.cli.sim import sim_app

__all__ = ["app", "main"]

app = typer.Typer(
    name="assistd",
    help=(
        "Event-driven proactive assistance for a tabletop robot arm: watch the workspace with "
        "an RGB-D camera, detect completed human interactions, plan with a VLM, act with the "
        "arm, verify."
    ),
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    # Plain help, rewrapped to the terminal: rich markup would eat "[handeye]" and keep the
    # docstrings' own line breaks.
    rich_markup_mode=None,
)


class LogLevel(str, enum.Enum):
    debug = "debug"
    info = "info"
    warning = "warning"
    error = "error"


@app.callback()
def _main(
    verbose: Annotated[
        bool, typer.Option("--verbose", "-v", help="Log debug messages (as --log-level debug).")
    ] = False,
    log_level: Annotated[
        LogLevel | None,
        typer.Option(
            "--log-level", help="Log at this level, whatever the config's logging.level says."
        ),
    ] = None,
) -> None:
    _log_override.clear()
    if log_level is not None or verbose:
        _log_override.append(log_level.value if log_level is not None else "debug")
    _setup_logging()  # structlog itself loads at the first log line (assistd/logs.py)


# The order here is the order of `assistd --help` (commands first, then the groups).
app.command()(run.run)
app.command()(run.replay)
app.command()(run.record)
app.command("check-config")(status.check_config)
app.command()(status.doctor)
app.command("eval")(eval_cli.eval_command)
app.command()(report.report)
app.command()(status.status)
app.command("plan")(plan.plan_event)
app.command()(status.version)
app.add_typer(calibrate_app, name="calibrate")
app.add_typer(sim_app, name="sim")
app.add_typer(bench_app, name="bench")
app.add_typer(arm_app, name="arm")


def main() -> None:
    from assistd import signals

    # First: SIGINT/SIGTERM while `run` starts up are a clean stop (see assistd/signals.py).
    signals.arm_for(sys.argv[1:])
    with signals.stops_cleanly():
        from assistd.malloc_tuning import tune_malloc

        tune_malloc()  # before the daemon's threads start their arenas (assistd/malloc_tuning.py)
        app()
