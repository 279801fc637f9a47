"""SIGINT and SIGTERM for ``assistd run``, from its first instruction to its last.

Python's defaults treat a daemon that is still starting badly: SIGTERM ends it at once with
status 143, SIGINT raises KeyboardInterrupt wherever the interpreter happens to be (a traceback,
status 130), and a session it has already created stays ``"running"`` for ever. Start-up is
long on the robot (imports, the SDKs, building the pipeline, bringing up the arm), and systemd
may stop the service at any moment of it. One mechanism covers the whole run, in three phases:

1. :func:`install`, first thing in the command: a signal is recorded and raises
   :class:`StopRequested`, which abandons a start-up that holds nothing yet (imports, the
   config); the command line catches it and exits 0.
2. :func:`hold`, once the start-up begins to create things (the session, the pipeline): a
   signal is only recorded, so nothing half built is torn apart mid-call. The start-up looks
   at :func:`requested` between its steps, and the supervisor, when it starts, stops at once
   without starting a stage and shuts down in order (the session is closed as ``"stopped"``).
   A second signal while held abandons anyway: a start-up that hangs can still be stopped.
3. While the supervisor runs, its own loop handlers take over; afterwards
   :func:`after_supervisor` puts a handler back that only records, so a signal during the
   last writes (closing the session, the summary) is neither fatal nor a traceback.

Only ``assistd run`` is armed (:func:`arm_for`): the other commands keep Python's defaults.
"""

from __future__ import annotations

import contextlib
import enum
import signal
import sys
from collections.abc import Iterator, Sequence
from types import FrameType
from typing import NoReturn

STOP_SIGNALS: tuple[signal.Signals, ...] = (signal.SIGINT, signal.SIGTERM)
DAEMON_COMMANDS = frozenset({"run"})
"""The commands whose stop by signal is a clean stop (exit 0), at any moment."""
_VALUE_OPTIONS = frozenset({"--log-level"})
"""Options of the ``assistd`` group itself that take a value (they come before the command)."""


class StopRequested(BaseException):
    """A stop signal abandoned the start-up. A BaseException, like KeyboardInterrupt, so that
    no ``except Exception`` on the way swallows it; unlike KeyboardInterrupt, typer does not
    turn it into exit status 130."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


class _Mode(enum.Enum):
    ABANDON = "abandon"  # record and raise StopRequested
    HOLD = "hold"  # record; a repeated signal raises
    RECORD = "record"  # record only


_mode = _Mode.ABANDON
_installed = False
_requested: str | None = None


def command_of(argv: Sequence[str]) -> str | None:
    """The sub-command ``argv`` (``sys.argv[1:]``) names, without importing the command line."""
    skip = False
    for token in argv:
        if skip:
            skip = False
        elif token in _VALUE_OPTIONS:
            skip = True
        elif not token.startswith("-"):
            return token
    return None


def arm_for(argv: Sequence[str]) -> bool:
    """:func:`install` when ``argv`` runs the daemon; whether it did."""
    if command_of(argv) not in DAEMON_COMMANDS:
        return False
    return install()


def install() -> bool:
    """Record SIGINT/SIGTERM from now on, abandoning the start-up (phase 1); a no-op when
    already installed, and False off the main thread (where Python cannot take signals)."""
    global _installed
    if _installed:
        return True
    try:
        for sig in STOP_SIGNALS:
            signal.signal(sig, _on_signal)
    except ValueError:  # not the main thread
        return False
    _installed = True
    return True


def installed() -> bool:
    return _installed


def hold() -> None:
    """From now on a signal is recorded, not raised (phase 2): the start-up creates things."""
    global _mode
    _mode = _Mode.HOLD


def after_supervisor() -> None:
    """Put the recording handler back once the supervisor's own handlers are gone (phase 3);
    nothing when :func:`install` was never called (tests, embedding)."""
    global _mode
    if not _installed:
        return
    _mode = _Mode.RECORD
    try:
        for sig in STOP_SIGNALS:
            signal.signal(sig, _on_signal)
    except ValueError:
        pass


def requested() -> str | None:
    """Why a stop was asked for before the supervisor ran (``"signal SIGTERM"``), or None."""
    return _requested


def request(reason: str) -> None:
    """Record a stop request as a signal does (the first reason is kept)."""
    global _requested
    if _requested is None:
        _requested = reason


def clear() -> None:
    """Forget a recorded request and go back to phase 1 (for tests)."""
    global _requested, _mode
    _requested, _mode = None, _Mode.ABANDON


def _on_signal(signum: int, frame: FrameType | None) -> None:
    repeated = _requested is not None
    reason = f"signal {signal.Signals(signum).name}"
    request(reason)
    if _mode is _Mode.ABANDON or (_mode is _Mode.HOLD and repeated):
        raise StopRequested(reason)


def exit_stopped(stop: StopRequested) -> NoReturn:
    """End the process as a clean stop: one line on stderr, status 0."""
    print(f"assistd: stopped by {stop.reason} during start-up", file=sys.stderr)
    raise SystemExit(0)


@contextlib.contextmanager
def stops_cleanly() -> Iterator[None]:
    """Make a :class:`StopRequested` a clean exit (:func:`exit_stopped`), also when a library
    raised another exception from it: a C extension's module initialisation that the signal
    lands in turns it into ``ImportError: initialization failed``, caused by the stop."""
    try:
        yield
    except BaseException as exc:
        stop = _stop_behind(exc)
        if stop is None:
            raise
        exit_stopped(stop)


def _stop_behind(exc: BaseException) -> StopRequested | None:
    """``exc`` itself, or the exception that caused it or was being handled, if a stop."""
    seen: set[int] = set()
    current: BaseException | None = exc
    while current is not None and id(current) not in seen:
        if isinstance(current, StopRequested):
            return current
        seen.add(id(current))
        current = current.__cause__ or current.__context__
    return None


def main() -> None:
    """The ``assistd`` entry point that arms the handlers before anything slow is imported:
    importing the command line (typer, pydantic, numpy, OpenCV) alone takes ~0.4 s here,
    before :func:`assistd.cli.main` runs its first instruction."""
    arm_for(sys.argv[1:])
    with stops_cleanly():
        from assistd.cli import main as cli_main

        cli_main()
