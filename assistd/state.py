"""The daemon's state for operators: ``assistd status`` reads what a running daemon publishes.

The daemon replaces one small JSON file atomically about once a second and on every phase
change, so a reader never sees half a file and needs no connection to the event loop (a stalled
daemon shows up as a stale ``updated_at``). The file lives under the runtime directory, which
systemd empties when the service stops.
"""

from __future__ import annotations

import contextlib
import json
import os
import stat
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from assistd.errors import AssistdError

SYSTEM_STATE_FILE = Path("/run/assistd/state.json")
"""Where the systemd unit's daemon publishes (``RuntimeDirectory=assistd``)."""


def default_state_file() -> Path:
    """Where the daemon publishes its state: ``$RUNTIME_DIRECTORY`` under systemd, else the
    per-user runtime folder, else ``/tmp/assistd-$UID``. Anyone can create that last one
    first (or plant a symlink there): :class:`StateFile` creates it 0700 and
    refuses it unless it is a real directory of this user's, writable by nobody else."""
    runtime = os.environ.get("RUNTIME_DIRECTORY")
    if runtime:
        return Path(runtime.split(":")[0]) / "state.json"
    xdg = os.environ.get("XDG_RUNTIME_DIR")
    if xdg:
        return Path(xdg) / "assistd" / "state.json"
    return Path(f"/tmp/assistd-{os.getuid()}") / "state.json"


def state_file_candidates() -> list[Path]:
    """Where ``assistd status`` looks, in order: ``$RUNTIME_DIRECTORY``, the system service's
    ``/run/assistd/state.json``, then the per-user default (a shell has no
    ``$RUNTIME_DIRECTORY``, yet the service it asks about publishes under /run)."""
    runtime = os.environ.get("RUNTIME_DIRECTORY")
    found = [Path(runtime.split(":")[0]) / "state.json"] if runtime else []
    found.append(SYSTEM_STATE_FILE)
    found.append(default_state_file())
    return list(dict.fromkeys(found))


class StateError(AssistdError):
    """No daemon state to show, or a state file that cannot be read."""


@dataclass
class DaemonState:
    phase: str = "starting"
    """starting, monitoring, planning, confirming (a plan waits for OK on the operator page),
    executing, verifying, stopping, stopped."""
    pid: int = field(default_factory=os.getpid)
    started_at: float = field(default_factory=time.time)
    updated_at: float = field(default_factory=time.time)
    interval_s: float = 1.0
    session: str | None = None
    camera: str = ""
    planner: str = ""
    planner_status: str = "unknown"
    arm: str = ""
    arm_status: str = "not connected"
    """not connected, connecting, ready, acting, failed: <reason>."""
    last_event: dict[str, Any] | None = None
    last_decision: dict[str, Any] | None = None
    ui_url: str | None = None
    """Where the operator page is served (``assistd run --ui``), when it is."""
    counters: dict[str, int] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def _unsafe_directory(directory: Path) -> str | None:
    """Why ``directory`` is no place to write the state (None: it is safe): it must be a real
    directory (not a symlink another user planted), owned by this process's user and writable
    by nobody else, or another user could redirect our writes or spoof ``assistd status``."""
    try:
        st = os.lstat(directory)
    except OSError as exc:
        return f"cannot be inspected: {exc.strerror}"
    if stat.S_ISLNK(st.st_mode):
        return "is a symbolic link (another user may have planted it)"
    if not stat.S_ISDIR(st.st_mode):
        return "is not a directory"
    if st.st_uid != os.geteuid():
        return f"is owned by uid {st.st_uid}, not by this user (uid {os.geteuid()})"
    if st.st_mode & 0o022:
        return f"is writable by group or others (mode {stat.S_IMODE(st.st_mode):04o})"
    return None


class StateFile:
    """Publishes a :class:`DaemonState` atomically (write a sibling, fsync, rename).

    The directory is created 0700 when missing and must be safe (:func:`_unsafe_directory`);
    the file is 0600 and its temporary sibling is opened ``O_EXCL | O_NOFOLLOW``, so nothing
    another user planted is followed or overwritten. The state is scrubbed of secrets."""

    def __init__(self, path: Path) -> None:
        self.path = path
        directory = path.parent
        try:
            if not os.path.lexists(directory):
                directory.parent.mkdir(parents=True, exist_ok=True)
                with contextlib.suppress(FileExistsError):  # created meanwhile: checked below
                    os.mkdir(directory, 0o700)
        except OSError as exc:
            raise StateError(f"state file {path}: cannot create its directory: {exc}") from exc
        why = _unsafe_directory(directory)
        if why:
            raise StateError(f"state file {path}: refusing its directory {directory}: it {why}")

    def write(self, state: DaemonState) -> None:
        """Replace the state file; OSError when it cannot be written (the daemon logs it)."""
        directory = self.path.parent
        why = _unsafe_directory(directory)  # again: a long-running daemon outlives checks
        if why:
            raise PermissionError(f"refusing the state directory {directory}: it {why}")
        from assistd.logs import scrub  # structlog: not for `assistd status`, which only reads

        state.updated_at = time.time()
        text = scrub(json.dumps(scrub(state.to_json()), indent=2, sort_keys=True, default=str))
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}.tmp")
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)  # a stale one of ours (the directory is nobody else's)
        flags = os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_NOFOLLOW | os.O_CLOEXEC
        fd = os.open(tmp, flags, 0o600)
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as fh:
                os.fchmod(fh.fileno(), 0o600)  # whatever the umask
                fh.write(text + "\n")
                fh.flush()
                os.fsync(fh.fileno())
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
            raise
        os.replace(tmp, self.path)


def _spoofable(path: Path) -> str | None:
    """Why the state at ``path`` may be another user's forgery (None: it is not). The file
    may well be another user's (the ``assistd`` system user's, read by an operator), so what
    is refused is what someone else could have planted: a symlink, a file in a directory
    writable by others than its owner, or in a directory anyone could have created (not ours
    nor root's, inside a directory others can write, as /tmp)."""
    try:
        if stat.S_ISLNK(os.lstat(path).st_mode):
            return "is a symbolic link"
        directory = path.parent
        st = os.stat(directory)
        if st.st_mode & 0o022:
            return (
                f"is in {directory}, which is writable by group or others "
                f"(mode {stat.S_IMODE(st.st_mode):04o})"
            )
        if st.st_uid not in (os.geteuid(), 0) and os.stat(directory.parent).st_mode & 0o022:
            return (
                f"is in {directory}, owned by uid {st.st_uid}, which anyone could have "
                f"created in {directory.parent}"
            )
    except FileNotFoundError:
        return None  # reading it says so
    except OSError as exc:
        return f"cannot be inspected: {exc.strerror}"
    return None


def read_state(path: Path) -> dict[str, Any]:
    """The state a daemon published at ``path``; StateError (one line) when there is none, it
    cannot be read, or another user could have forged it (:func:`_spoofable`)."""
    why = _spoofable(path)
    if why:
        raise StateError(f"{path}: refusing the state file: it {why}")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise StateError(
            f"{path}: no state file; is assistd running? (systemd: `systemctl status assistd`; "
            "otherwise pass --state-file or set supervisor.state_file in the config)"
        ) from exc
    except PermissionError as exc:
        raise StateError(
            f"{path}: unreadable state file: permission denied (it is 0600: run `assistd "
            "status` as the daemon's user or root)"
        ) from exc
    except (OSError, ValueError) as exc:
        raise StateError(f"{path}: unreadable state file: {exc}") from exc
    if not isinstance(data, dict) or "phase" not in data:
        raise StateError(f"{path}: not an assistd state file")
    return data


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True  # someone else's process: it exists
    return True


def health(state: dict[str, Any], now: float | None = None) -> str:
    """``ok``, ``stale`` (the loop stopped publishing), ``dead`` (no such process) or
    ``stopped`` (a clean exit)."""
    now = time.time() if now is None else now
    if state.get("phase") == "stopped":
        return "stopped"
    if not _alive(int(state.get("pid", -1))):
        return "dead"
    if now - float(state.get("updated_at", 0.0)) > 3 * float(state.get("interval_s", 1.0)) + 2:
        return "stale"
    return "ok"


def describe(state: dict[str, Any], now: float | None = None) -> str:
    """The human-readable ``assistd status`` text."""
    now = time.time() if now is None else now
    lines = [
        f"assistd: {health(state, now)} (pid {state.get('pid')}, phase {state.get('phase')}, "
        f"up {now - float(state.get('started_at', now)):.0f} s, "
        f"updated {now - float(state.get('updated_at', now)):.1f} s ago)",
        f"  session: {state.get('session') or '-'}",
        f"  camera:  {state.get('camera') or '-'}",
        f"  planner: {state.get('planner') or '-'} ({state.get('planner_status', 'unknown')})",
        f"  arm:     {state.get('arm') or '-'} ({state.get('arm_status', 'unknown')})",
    ]
    if state.get("ui_url"):
        lines.append(f"  operator page: {state['ui_url']}")
    event = state.get("last_event")
    if event:
        lines.append(f"  last event:    {event.get('event_id')} at t={event.get('offset_t')}")
    decision = state.get("last_decision")
    if decision:
        lines.append(
            f"  last decision: {decision.get('event_id')} {decision.get('status')}"
            + (f" — {decision.get('summary')}" if decision.get("summary") else "")
        )
    counters = state.get("counters") or {}
    if counters:
        lines.append("  counters: " + ", ".join(f"{k}={v}" for k, v in sorted(counters.items())))
    return "\n".join(lines)
