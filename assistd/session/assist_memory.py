"""The assist memory: what the robot did, and what the person undid, kept for the session.

Without it every decision sees one event only, and a person who puts the robot's "5" back in
the tray is served the same "5" again at the next event. The memory keeps a bounded list of
records, one JSON object a line of ``<session>/memory.jsonl`` (appended and fsynced like
``decisions.jsonl``; in RAM only without a session), and is restored from that file when a
daemon starts again on the same session directory:

``decision``  each final decision: ``event_id``, ``t`` (UTC), ``status``, ``verified``,
              ``expression`` (the work area as read for the event: ``"2+3="``), ``goal``,
              ``wait_code``, ``replan_of`` and ``placed``: every block the plan put down
              (``object_id``, ``symbol``, ``relation`` and ``reference`` symbol, ``target_mm``:
              x, y in the robot base frame, where the grounded plan put it)
``undone``    the person reversed an assist: ``event_id`` of the change, ``assist_event_id``,
              the ``expression`` the work area now reads, the ``symbols`` taken back, and
              whether the policy ``blocks`` repeating it
``released``  an undone assist no longer holds: the expression changed
``closed``    an assist is no longer watched for an undo: the work area moved on

**Undo.** After each verified assist (status ``executed``) the memory watches the events that
follow (:meth:`AssistMemory.observe`). While the work area reads the completed expression
(``"2+3=5"``), the assist stands. When it reads the expression as it was before the robot
acted, or with only the first of the placed symbols (``"9+1=1"`` after a ``"10"``), and no
block with a taken-back symbol lies within ``undo_distance_mm`` of where the robot put it,
the person undid it: an ``undone`` record, a log line with the event, and — with
``after_undo = "do_not_repeat"`` — a block on placing those symbols while the work area reads
that expression (:class:`~assistd.planning.history.AssistHistory.blocked`), released by the
first event that reads anything else. Any other reading closes the watch.

A line that cannot be read back (a crash mid-write, a hand edit) is skipped with one warning
naming the file and line; a file grown past twice ``max_entries`` is rewritten atomically
with its newest ``max_entries`` records. A record that cannot be written is logged once and
kept in RAM: the memory advises the planner, it never stops the daemon.
"""

from __future__ import annotations

import datetime as dt
import json
import math
import os
import threading
from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from assistd.config.sections import MemoryConfig
from assistd.logs import get_logger, scrub
from assistd.planning.history import AssistEntry, AssistHistory
from assistd.session.layout import MEMORY_FILE
from assistd.storage import replace_atomically

log = get_logger("assistd.memory")

KINDS = ("decision", "undone", "released", "closed")
_PLACING = ("executed", "failed")
"""Decision statuses whose plan moved blocks (a dry run moved none)."""


@dataclass(frozen=True, slots=True)
class Placement:
    """One block a plan put down, as the memory keeps it."""

    object_id: int
    symbol: str | None
    target_mm: tuple[float, float] | None
    """x, y in the robot base frame (mm) of the grounded place target; None when unknown."""
    relation: str | None = None
    reference: str | None = None
    """The reference block's symbol (its ID when unread)."""

    def as_json(self) -> dict[str, Any]:
        return {
            "object_id": self.object_id,
            "symbol": self.symbol,
            "target_mm": None if self.target_mm is None else [round(v, 1) for v in self.target_mm],
            "relation": self.relation,
            "reference": self.reference,
        }

    @classmethod
    def from_json(cls, data: Any) -> Placement:
        if not isinstance(data, dict):
            raise ValueError("placed: expected objects")
        object_id, symbol, target = data.get("object_id"), data.get("symbol"), data.get("target_mm")
        if not isinstance(object_id, int) or isinstance(object_id, bool):
            raise ValueError(f"placed.object_id: expected an integer, got {object_id!r}")
        if symbol is not None and not isinstance(symbol, str):
            raise ValueError(f"placed.symbol: expected a string or null, got {symbol!r}")
        xy: tuple[float, float] | None = None
        if target is not None:
            if not (isinstance(target, list) and len(target) == 2) or not all(
                isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
                for v in target
            ):
                raise ValueError(f"placed.target_mm: expected [x, y], got {target!r}")
            xy = (float(target[0]), float(target[1]))
        relation, reference = data.get("relation"), data.get("reference")
        return cls(
            object_id,
            symbol,
            xy,
            None if relation is None else str(relation),
            None if reference is None else str(reference),
        )


@dataclass(frozen=True, slots=True)
class DecisionRecord:
    """What the decision stage tells the memory of one final decision."""

    event_id: str
    status: str
    verified: bool = False
    expression: str | None = None
    goal: str | None = None
    wait_code: str | None = None
    replan_of: str | None = None
    placed: tuple[Placement, ...] = ()


@dataclass(frozen=True, slots=True)
class Seen:
    """One block of an event's object map, on the table: its read symbol and base-frame x, y."""

    symbol: str | None
    x_mm: float
    y_mm: float


def _now() -> str:
    return dt.datetime.now(dt.timezone.utc).isoformat(timespec="milliseconds")


def _symbols(value: Any, where: str) -> list[str]:
    if not isinstance(value, list) or not all(isinstance(s, str) for s in value):
        raise ValueError(f"{where}: expected a list of symbols")
    return value


def check_record(data: Any) -> dict[str, Any]:
    """``data`` when it is a memory record this version reads, else ValueError saying why."""
    if not isinstance(data, dict):
        raise ValueError("not a JSON object")
    kind = data.get("kind")
    if kind not in KINDS:
        raise ValueError(f"kind {kind!r} is not one of {', '.join(KINDS)}")
    if not isinstance(data.get("event_id"), str):
        raise ValueError("event_id: expected a string")
    expression = data.get("expression")
    if expression is not None and not isinstance(expression, str):
        raise ValueError("expression: expected a string or null")
    if kind == "decision":
        if not isinstance(data.get("status"), str):
            raise ValueError("status: expected a string")
        placed = data.get("placed", [])
        if not isinstance(placed, list):
            raise ValueError("placed: expected a list")
        for item in placed:
            Placement.from_json(item)
    else:
        if not isinstance(data.get("assist_event_id"), str):
            raise ValueError("assist_event_id: expected a string")
        if kind == "undone":
            _symbols(data.get("symbols"), "symbols")
            if not isinstance(expression, str):
                raise ValueError("expression: expected a string")
        if kind == "released" and not isinstance(data.get("undone_event_id"), str):
            raise ValueError("undone_event_id: expected a string")
    return data


class AssistMemory:
    """The session's assist memory (see the module docstring). Thread-safe: the decision
    stage records from the event loop's worker threads."""

    def __init__(self, config: MemoryConfig, path: Path | None = None) -> None:
        """``path``: the ``memory.jsonl`` to append to and restore from (None: RAM only)."""
        self.config = config
        self.path = path
        self._lock = threading.RLock()
        self._records: deque[dict[str, Any]] = deque(maxlen=config.max_entries)
        self._open: dict[str, dict[str, Any]] = {}
        """Verified assists watched for an undo, by event id."""
        self._blocked: dict[str, dict[str, Any]] = {}
        """Undone records in force (``blocks``), by undone event id and assist event id."""
        self._lines = 0
        """Lines in the file (what compaction counts)."""
        self._write_failed = False
        self._torn = False
        self.skipped = 0
        """Lines of the file that could not be read back."""
        if path is not None and path.is_file():
            self._restore(path)

    @classmethod
    def for_session(cls, config: MemoryConfig, session_root: Path | None) -> AssistMemory:
        """The memory of a session directory (restored when it has one), or in RAM."""
        return cls(config, session_root / MEMORY_FILE if session_root is not None else None)

    # --- what is kept -------------------------------------------------------------------

    @property
    def records(self) -> list[dict[str, Any]]:
        """The records kept, oldest first (a copy)."""
        with self._lock:
            return list(self._records)

    @property
    def blocked(self) -> list[dict[str, Any]]:
        """The undone records whose block is in force."""
        with self._lock:
            return list(self._blocked.values())

    @property
    def watched(self) -> list[str]:
        """Event ids of the assists watched for an undo."""
        with self._lock:
            return list(self._open)

    # --- recording ------------------------------------------------------------------------

    def record_decision(self, decision: DecisionRecord) -> dict[str, Any]:
        """Keep one final decision (and, for a verified assist, start watching it)."""
        record: dict[str, Any] = {
            "kind": "decision",
            "event_id": decision.event_id,
            "t": _now(),
            "status": decision.status,
            "verified": decision.verified,
            "expression": decision.expression,
            "goal": decision.goal,
            "wait_code": decision.wait_code,
            "replan_of": decision.replan_of,
            "placed": [p.as_json() for p in decision.placed],
        }
        with self._lock:
            self._keep(record)
        return record

    def observe(
        self, event_id: str, expression: str | None, seen: Sequence[Seen]
    ) -> list[dict[str, Any]]:
        """Compare a new event's work area (``expression``, the row as read) and blocks
        (``seen``) with the assists watched and the blocks in force; the records this adds."""
        added: list[dict[str, Any]] = []
        if expression is None:
            return added
        with self._lock:
            for key, undone in list(self._blocked.items()):
                if undone["expression"] != expression:
                    added.append(self._release(event_id, key, undone, expression))
            for assist in list(self._open.values()):
                if assist["event_id"] != event_id:
                    record = self._check_undo(event_id, assist, expression, seen)
                    if record is not None:
                        added.append(record)
        return added

    def _check_undo(
        self, event_id: str, assist: dict[str, Any], expression: str, seen: Sequence[Seen]
    ) -> dict[str, Any] | None:
        before = assist.get("expression") or ""
        placed = [Placement.from_json(p) for p in assist.get("placed", [])]
        symbols = [p.symbol or "?" for p in placed]
        if expression == before + "".join(symbols):
            return None  # the assist stands
        for kept in range(len(placed) - 1, -1, -1):
            if expression != before + "".join(symbols[:kept]):
                continue
            removed = placed[kept:]
            if any(self._present(p, seen) for p in removed):
                return None  # the row reads otherwise, yet the blocks are there: a misread
            record = {
                "kind": "undone",
                "event_id": event_id,
                "t": _now(),
                "assist_event_id": assist["event_id"],
                "before": before,
                "expression": expression,
                "symbols": [p.symbol or "?" for p in removed],
                "object_ids": [p.object_id for p in removed],
                "blocks": self.config.after_undo == "do_not_repeat",
            }
            self._keep(record)
            log.info(
                "assist undone by the person",
                event_id=event_id,
                assist_event_id=assist["event_id"],
                symbols=record["symbols"],
                expression=expression,
                policy=self.config.after_undo,
            )
            return record
        record = {
            "kind": "closed",
            "event_id": event_id,
            "t": _now(),
            "assist_event_id": assist["event_id"],
            "expression": expression,
        }
        self._keep(record)
        return record

    def _present(self, placement: Placement, seen: Sequence[Seen]) -> bool:
        """A block that may be ``placement``'s lies where the robot put it."""
        if placement.target_mm is None:
            return False
        x, y = placement.target_mm
        return any(
            math.hypot(s.x_mm - x, s.y_mm - y) <= self.config.undo_distance_mm
            and (s.symbol is None or placement.symbol is None or s.symbol == placement.symbol)
            for s in seen
        )

    def _release(
        self, event_id: str, key: str, undone: dict[str, Any], expression: str
    ) -> dict[str, Any]:
        record = {
            "kind": "released",
            "event_id": event_id,
            "t": _now(),
            "undone_event_id": undone["event_id"],
            "assist_event_id": undone["assist_event_id"],
            "expression": expression,
        }
        self._keep(record)
        log.info(
            "undone assist no longer blocks: the expression changed",
            event_id=event_id,
            undone_event_id=undone["event_id"],
            was=undone["expression"],
            expression=expression,
        )
        return record

    # --- what the planner is told -------------------------------------------------------

    def history(self, expression: str | None) -> AssistHistory:
        """The history for an event whose work area reads ``expression``."""
        entries: list[AssistEntry] = []
        with self._lock:
            for record in self._records:
                entry = _entry(record)
                if entry is not None:
                    entries.append(entry)
            blocked = [
                _undone_entry(r)
                for r in self._blocked.values()
                if expression is not None and r["expression"] == expression
            ]
        return AssistHistory(
            entries=tuple(entries[-self.config.history_items :]),
            expression=expression,
            blocked=tuple(blocked),
            tell_model=self.config.history_in_request,
            max_chars=self.config.history_max_chars,
        )

    # --- state, the file ----------------------------------------------------------------

    def _keep(self, record: dict[str, Any]) -> None:
        """Apply ``record`` to the state, keep it, append it to the file (lock held)."""
        self._apply(record)
        self._records.append(record)
        self._append(record)

    def _apply(self, record: dict[str, Any]) -> None:
        kind = record["kind"]
        if kind == "decision":
            watch = record["status"] == "executed" and record.get("verified")
            if watch and record.get("placed") and isinstance(record.get("expression"), str):
                self._open[record["event_id"]] = record
        elif kind == "undone":
            self._open.pop(record["assist_event_id"], None)
            if record.get("blocks"):
                self._blocked[f"{record['event_id']}/{record['assist_event_id']}"] = record
        elif kind == "released":
            self._blocked.pop(f"{record['undone_event_id']}/{record['assist_event_id']}", None)
        elif kind == "closed":
            self._open.pop(record["assist_event_id"], None)

    def _append(self, record: dict[str, Any]) -> None:
        if self.path is None:
            return
        line = scrub(json.dumps(record, ensure_ascii=False, sort_keys=True))  # goals: model text
        try:
            # Opened per record: no handle is left for the daemon to close.
            with self.path.open("a", encoding="utf-8") as fh:
                fh.write(("\n" if self._torn else "") + line + "\n")
                self._torn = False
                fh.flush()
                os.fsync(fh.fileno())
            self._lines += 1
            if self._lines > 2 * self.config.max_entries:
                self._compact()
        except OSError as exc:
            if not self._write_failed:
                log.error(
                    "assist memory not written: kept in RAM only",
                    path=str(self.path),
                    event_id=record.get("event_id"),
                    error=str(exc),
                )
            self._write_failed = True

    def _compact(self) -> None:
        """Rewrite the file with the records kept (atomically, fsynced)."""
        assert self.path is not None
        text = "".join(
            scrub(json.dumps(r, ensure_ascii=False, sort_keys=True)) + "\n" for r in self._records
        )
        replace_atomically(self.path, text.encode("utf-8"), fsync=True)
        self._lines = len(self._records)
        self._torn = False

    def _restore(self, path: Path) -> None:
        try:
            text = path.read_text(encoding="utf-8", errors="replace")
        except OSError as exc:
            log.warning("assist memory not restored", path=str(path), error=str(exc))
            return
        lines = text.splitlines()
        # A line torn by a crash: the next record starts on a line of its own.
        self._torn = bool(text) and not text.endswith("\n")
        records = list(self._parse(path, lines))
        with self._lock:
            for record in records:
                self._apply(record)
                self._records.append(record)
            self._lines = len(lines)
            if len(lines) > self.config.max_entries:
                try:
                    self._compact()
                except OSError as exc:
                    log.warning("assist memory not compacted", path=str(path), error=str(exc))
        log.info(
            "assist memory restored",
            path=str(path),
            records=len(self._records),
            watched=list(self._open),
            blocked=len(self._blocked),
            skipped=self.skipped,
        )

    def _parse(self, path: Path, lines: Iterable[str]) -> Iterable[dict[str, Any]]:
        for number, line in enumerate(lines, start=1):
            if not line.strip():
                continue
            try:
                yield check_record(json.loads(line))
            except (ValueError, RecursionError) as exc:
                self.skipped += 1
                log.warning(
                    "assist memory line skipped: not a record",
                    path=str(path),
                    line=number,
                    error=str(exc)[:200],
                )


def _entry(record: dict[str, Any]) -> AssistEntry | None:
    """The history entry of a record (None for those the planner is not told)."""
    if record["kind"] == "undone":
        return _undone_entry(record)
    if record["kind"] != "decision" or record["status"] not in _PLACING:
        return None
    placed = [Placement.from_json(p) for p in record.get("placed", [])]
    if not placed:
        return None
    first = placed[0]
    where = None
    if first.relation is not None and first.reference is not None:
        where = f"{first.relation} of {first.reference!r}"
    return AssistEntry(
        kind="assist",
        event_id=record["event_id"],
        expression=record.get("expression") or "",
        symbols=tuple(p.symbol or "?" for p in placed),
        verified=bool(record.get("verified")),
        status=record["status"],
        placed_at=where,
    )


def _undone_entry(record: dict[str, Any]) -> AssistEntry:
    return AssistEntry(
        kind="undone",
        event_id=record["event_id"],
        expression=record["expression"],
        symbols=tuple(record["symbols"]),
        assist_event_id=record["assist_event_id"],
    )
