"""Reads a session directory back, with errors naming the file and line that is broken.

A crash mid-write leaves the last line of a JSONL file torn: that line is skipped with a
warning (the session is otherwise whole); damage anywhere else is an error, one line long.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from assistd.errors import SessionError
from assistd.logs import get_logger
from assistd.session import layout
from assistd.types import Decision

log = get_logger("assistd.session.reader")


class SessionReader:
    def __init__(self, root: Path) -> None:
        self.root = root
        self.warnings: list[str] = []
        """What was skipped while reading (a torn last line), one line each."""
        manifest = root / layout.SESSION_FILE
        if not manifest.is_file():
            raise SessionError(f"{root}: not a session directory (no {layout.SESSION_FILE})")
        self.manifest: dict[str, Any] = layout.read_json_object(manifest)
        if self.manifest.get("format") != layout.FORMAT_VERSION:
            raise SessionError(
                f"{manifest}: unsupported session format {self.manifest.get('format')!r}"
            )

    def config(self) -> dict[str, Any]:
        return layout.read_json_object(self.root / layout.CONFIG_FILE)

    def versions(self) -> dict[str, Any]:
        return layout.read_json_object(self.root / layout.VERSIONS_FILE)

    def decisions(self, *, lines: bool = False) -> list[Decision]:
        """Each event's decision: its last line in ``decisions.jsonl``, in the order the
        events were first recorded. An ``executing`` line (written before the arm moved) is
        replaced by the outcome after it; one left last means the daemon died mid-motion.
        ``lines=True`` gives every line as written. A last line that is not JSON is a write
        torn by a crash: it is skipped with a warning (:attr:`warnings`); a bad line before
        it is a SessionError naming the line."""
        path = self.root / layout.DECISIONS_FILE
        decisions = []
        for number, line, last in self.jsonl_lines(path):
            try:
                decisions.append(Decision.model_validate_json(line))
            except ValidationError as exc:
                if last and torn(line):
                    self.warn(f"{path}:{number}: skipped a torn last line ({len(line)} bytes)")
                    continue
                raise SessionError(f"{path}:{number}: not a decision: {one_line(exc)}") from exc
        if lines:
            return decisions
        return list({d.event_id: d for d in decisions}.values())

    def warn(self, message: str) -> None:
        """Keep (and log) a problem that did not stop the reading."""
        self.warnings.append(message)
        log.warning("session damaged", problem=message)

    def jsonl_lines(self, path: Path) -> Iterator[tuple[int, bytes, bool]]:
        """The non-blank lines of a JSONL file as (number, bytes, whether it is the last);
        bytes, because a torn line may end inside a UTF-8 character."""
        if not path.exists():
            return
        try:
            data = path.read_bytes()
        except OSError as exc:
            raise SessionError(f"{path}: unreadable: {exc}") from exc
        lines = [(n, line) for n, line in enumerate(data.split(b"\n"), start=1) if line.strip()]
        for i, (number, line) in enumerate(lines):
            yield number, line, i == len(lines) - 1

    def event_ids(self) -> list[str]:
        events = self.root / layout.EVENTS_DIR
        return sorted(p.name for p in events.iterdir() if p.is_dir()) if events.is_dir() else []


def torn(line: bytes) -> bool:
    """Whether a JSONL line is not JSON at all (cut short), rather than JSON of a wrong shape."""
    try:
        json.loads(line)
    except (ValueError, RecursionError):
        return True
    return False


def one_line(exc: ValidationError) -> str:
    """A validation error's first problem, on one line (the rest counted)."""
    errors = exc.errors(include_url=False)
    if not errors:
        return str(exc).splitlines()[0]
    first = errors[0]
    where = ".".join(str(p) for p in first["loc"]) or "(line)"
    more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
    return f"{where}: {first['msg']}{more}"
