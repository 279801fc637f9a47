"""Writes a session directory (format in :mod:`assistd.session.layout`).

Nothing a decision depends on is lost on a crash: ``decisions.jsonl`` is appended and fsynced
line by line, and ``session.json`` is replaced atomically, so a reader always finds complete
records. Blocking file I/O is offered as coroutines that run in a worker thread.
"""

from __future__ import annotations

import asyncio
import datetime as dt
import functools
import importlib.metadata
import os
import platform
import re
import secrets
import shutil
import sys
import threading
from pathlib import Path
from typing import Any

from assistd import __version__
from assistd.config import Config, effective_config
from assistd.errors import SessionError
from assistd.logs import scrub
from assistd.session import layout
from assistd.storage import check_free, recording, write_json
from assistd.types import Decision

_VERSIONED = (
    "numpy",
    "opencv-python-headless",
    "pydantic",
    "httpx",
    "structlog",
    "pyrealsense2",
    "pymycobot",
    "ultralytics",
    "torch",
)


def new_session_id(now: dt.datetime | None = None) -> str:
    now = now or dt.datetime.now(dt.timezone.utc)
    return f"{now:%Y%m%dT%H%M%SZ}-{secrets.token_hex(2)}"


def library_versions() -> dict[str, str]:
    versions = {"python": platform.python_version(), "assistd": __version__}
    for name in _VERSIONED:
        try:
            versions[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            versions[name] = "not installed"
    return versions


_write_record = functools.partial(write_json, fsync=True, sort_keys=True, default=str)
"""The session's own files: fsynced, for a reader that must find them whole after a crash."""


class SessionRecorder:
    """One session directory, created on construction (or continued: :meth:`resume`)."""

    def __init__(self, root: Path, config: Config, command: str, *, resume: bool = False) -> None:
        self.root = root
        self.id = root.name
        self._lock = threading.Lock()  # decisions may be written from worker threads
        self._counters: dict[str, int] = {}
        self.event_offset = 0
        """Events recorded by the runs before this one: the monitor numbers on from there."""
        now = dt.datetime.now(dt.timezone.utc).isoformat()
        try:
            root.mkdir(parents=True, exist_ok=True)
            if resume and (root / layout.SESSION_FILE).exists():
                self._manifest = self._continued(command, now)
            elif any(root.iterdir()):
                raise SessionError(f"{root}: session directory is not empty")
            else:
                (root / layout.EVENTS_DIR).mkdir()
                self._manifest = {
                    "format": layout.FORMAT_VERSION,
                    "id": self.id,
                    "command": command,
                    "argv": sys.argv,
                    "started_at": now,
                    "ended_at": None,
                    "status": "running",
                    "counters": {},
                }
            _write_record(root / layout.SESSION_FILE, self._manifest)
            _write_record(root / layout.CONFIG_FILE, effective_config(config))
            _write_record(root / layout.VERSIONS_FILE, library_versions())
            self._copy_calibration(config)
            self._decisions = (root / layout.DECISIONS_FILE).open("a", encoding="utf-8")
        except OSError as exc:
            raise SessionError(f"{root}: cannot write session directory: {exc}") from exc

    @classmethod
    def create(
        cls,
        config: Config,
        command: str,
        session_dir: Path | None = None,
        *,
        resume: bool = False,
    ) -> SessionRecorder:
        """A new session under ``--session-dir`` or ``<data_dir>/sessions/<id>``; with
        ``resume``, the session already in ``session_dir`` continued (a new one when there is
        none yet)."""
        if session_dir is None:
            session_dir = config.session.resolved_data_dir() / "sessions" / new_session_id()
        check_free(session_dir, config.session.min_free_mb)
        return cls(session_dir, config, command, resume=resume)

    def _continued(self, command: str, now: str) -> dict[str, Any]:
        """The manifest of the session in :attr:`root`, marked running again with this run
        appended to its ``runs``; a write a crash tore is cut off its JSONL files first, so
        the lines appended now read back. SessionError when it is not a session of ours."""
        from assistd.session.reader import SessionReader  # the one reader of a manifest

        manifest = SessionReader(self.root).manifest
        for name in (layout.DECISIONS_FILE, layout.EVENTS_FILE, layout.MEMORY_FILE):
            cut_torn_tail(self.root / name)
        (self.root / layout.EVENTS_DIR).mkdir(exist_ok=True)
        self.event_offset = recorded_events(self.root)
        self._counters = {str(k): int(v) for k, v in (manifest.get("counters") or {}).items()}
        runs = list(manifest.get("runs") or [])
        if not runs:  # the session's first run, as it was recorded
            runs.append({k: manifest.get(k) for k in ("command", "argv", "started_at")})
            runs[0].update(ended_at=manifest.get("ended_at"), status=manifest.get("status"))
        runs.append({"command": command, "argv": sys.argv, "started_at": now})
        manifest.update(runs=runs, status="running", ended_at=None)
        manifest.pop("failure", None)
        return manifest

    def _copy_calibration(self, config: Config) -> None:
        source = config.calibration.dir
        target = self.root / layout.CALIBRATION_DIR
        target.mkdir(exist_ok=True)
        if source.is_dir():
            for path in sorted(source.glob("*.json")):
                shutil.copy2(path, target / path.name)

    def event_dir(self, event_id: str) -> Path:
        path = self.root / layout.EVENTS_DIR / event_id
        path.mkdir(parents=True, exist_ok=True)
        return path

    def count(self, name: str, n: int = 1) -> None:
        self._counters[name] = self._counters.get(name, 0) + n

    def record_decision(self, decision: Decision) -> None:
        """Append one line, in one write, flushed and fsynced (StorageError if it cannot be)."""
        line = scrub(decision.model_dump_json())  # the goal and reasons are model text
        with self._lock, recording(self.root / layout.DECISIONS_FILE):
            self._decisions.write(line + "\n")
            self._decisions.flush()
            os.fsync(self._decisions.fileno())
        self.count(f"decisions_{decision.status.value}")

    async def arecord_decision(self, decision: Decision) -> None:
        await asyncio.to_thread(self.record_decision, decision)

    def close(self, status: str, failure: str | None = None, **counters: int) -> None:
        """Finish the manifest (``failure``: why the run failed); safe to call twice (the
        last status wins)."""
        self._counters.update(counters)
        self._manifest.update(
            ended_at=dt.datetime.now(dt.timezone.utc).isoformat(),
            status=status,
            counters=dict(sorted(self._counters.items())),
        )
        if failure is not None:
            self._manifest["failure"] = failure
        runs = self._manifest.get("runs")
        if runs:
            runs[-1].update(ended_at=self._manifest["ended_at"], status=status)
        with self._lock:
            if not self._decisions.closed:
                self._decisions.close()
        _write_record(self.root / layout.SESSION_FILE, self._manifest)


_EVENT_NUMBER = re.compile(r"^[a-z]+(\d{4,})$")


def recorded_events(root: Path) -> int:
    """The highest event number recorded in the session at ``root`` (``ev0007`` → 7; 0 for
    none): its event folders and its decisions' IDs, so a continued run numbers on."""
    names = [p.name for p in (root / layout.EVENTS_DIR).iterdir() if p.is_dir()]
    decisions = root / layout.DECISIONS_FILE
    if decisions.is_file():
        for line in decisions.read_text(encoding="utf-8", errors="replace").splitlines():
            found = re.search(r'"event_id":\s*"([^"]+)"', line)
            if found:
                names.append(found.group(1))
    numbers = [int(m.group(1)) for n in names if (m := _EVENT_NUMBER.match(n))]
    return max(numbers, default=0)


def cut_torn_tail(path: Path) -> None:
    """Cut a last line that a crash left without its newline off a JSONL file, so the next
    line appended does not join it (the reader would then find damage mid-file)."""
    if not path.is_file():
        return
    with path.open("rb+") as f:
        data = f.read()
        if data and not data.endswith(b"\n"):
            f.truncate(data.rfind(b"\n") + 1)
