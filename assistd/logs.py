"""Structured logging (structlog) for the daemon.

Every log line is a structlog event; stages bind ``stage`` and, where one exists, ``event_id``.
Secrets registered with :func:`register_secret` are replaced by ``***`` in every rendered line,
whatever field or message they appear in, and in whatever form (escaped, URL-encoded, inside
exception text or a library's log record): the last line of defence for the API key.
:func:`scrub` is that one scrub, used as well for every record assistd writes to disk.

structlog (and the rich it imports, ~0.15 s) loads at the first log line, not before: a
command that logs nothing (``version``, ``status``, ``check-config`` on a good file) starts
without it.
"""

from __future__ import annotations

import functools
import logging
import re
import sys
from collections.abc import Iterable, MutableMapping
from typing import Any, TextIO

_secrets: set[str] = set()
_MIN_SECRET = 4
"""Shorter values would mask too much of every line."""
_BACKSLASHES = r"\\+"
"""An escape's backslash, doubled once per level of quoting (JSON inside JSON, a repr)."""
_SHORT_ESCAPES = {"\n": "n", "\r": "r", "\t": "t", "\b": "b", "\f": "f", "\v": "v", "\0": "0"}


def register_secret(value: str) -> None:
    """Never let ``value`` reach a log line or a record on disk (see :func:`scrub`)."""
    if len(value) >= _MIN_SECRET:
        _secrets.add(value)


def _char_forms(char: str) -> list[str]:
    """Regex alternatives for one character of a secret: itself and every escape a JSON
    encoder, a ``repr``, a URL encoder or a model echoing it could write (hex any case)."""
    code = ord(char)
    forms = [r"\\*" + re.escape(char) if char in "\"\\/'" else re.escape(char)]
    if char in _SHORT_ESCAPES:
        forms.append(_BACKSLASHES + _SHORT_ESCAPES[char])
    if code > 0xFFFF:  # JSON writes a surrogate pair
        high, low = 0xD800 + ((code - 0x10000) >> 10), 0xDC00 + ((code - 0x10000) & 0x3FF)
        forms.append(f"{_BACKSLASHES}(?i:u{high:04x}){_BACKSLASHES}(?i:u{low:04x})")
    else:
        forms.append(f"{_BACKSLASHES}(?i:u{code:04x})")
    forms.append(f"{_BACKSLASHES}(?i:U{code:08x})")
    utf8 = char.encode("utf-8", "surrogatepass")
    forms.append("".join(f"{_BACKSLASHES}(?i:x{byte:02x})" for byte in utf8))  # bytes repr
    forms.append("".join(f"(?i:%(?:25)*{byte:02x})" for byte in utf8))  # URL, once or more
    if char == " ":
        forms.append(r"\+")  # quote_plus
    forms.append(f"&#0*{code};")
    forms.append(f"(?i:&#x0*{code:x};)")
    return forms


@functools.lru_cache(maxsize=64)
def _pattern(secret: str) -> re.Pattern[str]:
    """Matches ``secret`` with any subset of its characters escaped in any of the forms of
    :func:`_char_forms` (a model may echo a key with only some characters ``\\u``-escaped).

    A match that opens with backslashes opens at the first of them: trying every backslash
    of a long run as a start would take quadratic time (a hostile answer of backslashes)."""
    first, *rest = (_char_forms(c) for c in secret)
    first = [rf"(?<!\\){form}" if form.startswith("\\\\") else form for form in first]
    return re.compile("".join(f"(?:{'|'.join(forms)})" for forms in [first, *rest]))


def _scrub_with(value: Any, patterns: list[re.Pattern[str]]) -> Any:
    if isinstance(value, str):
        for pattern in patterns:
            value = pattern.sub("***", value)
        return value
    if isinstance(value, dict):
        return {_scrub_with(k, patterns): _scrub_with(v, patterns) for k, v in value.items()}
    if isinstance(value, list):
        return [_scrub_with(v, patterns) for v in value]
    if isinstance(value, tuple):
        return tuple(_scrub_with(v, patterns) for v in value)
    return value


def scrub(value: Any, extra: Iterable[str] = ()) -> Any:
    """``value`` (a string, or dicts/lists/tuples of them) with every registered secret, and
    every one of ``extra``, replaced by ``***`` in whatever form it appears: raw,
    JSON-escaped (wholly or in part, at any depth of quoting), in a ``repr``, URL-encoded.

    The one scrub of assistd: log lines (fields, rendered lines with exception text and
    tracebacks) and every record written with model or remote text (``request.json``,
    ``response.json``, ``plan.json``, ``decisions.jsonl``, ``state.json``) pass through it.
    Other objects are returned as they are: scrub the text they are rendered into."""
    secrets = {s for s in (*_secrets, *extra) if len(s) >= _MIN_SECRET}
    if not secrets:
        return value
    return _scrub_with(value, [_pattern(s) for s in sorted(secrets, key=len, reverse=True)])


class _ScrubRendered:
    """A renderer followed by the scrub of the line it rendered: every field, and exception
    text, tracebacks and the ``repr`` of non-string fields, which only become text here."""

    def __init__(self, renderer: Any) -> None:
        self._renderer = renderer

    def __call__(self, logger: Any, method: str, event_dict: MutableMapping[str, Any]) -> Any:
        return scrub(self._renderer(logger, method, event_dict))


class _ScrubFormatter(logging.Formatter):
    """Stdlib records (httpx, httpcore, pymycobot), tracebacks included, scrubbed too."""

    def format(self, record: logging.LogRecord) -> str:
        return str(scrub(super().format(record)))


class _CurrentStderr:
    """Writes to whatever ``sys.stderr`` is at the time of writing, not at configure time, so
    a logger outlives a redirected or replaced stderr (test runners, embedding)."""

    def write(self, text: str) -> int:
        return sys.stderr.write(text)

    def flush(self) -> None:
        sys.stderr.flush()


_pending: tuple[int, str, Any] | None = None
"""The configuration :func:`configure_logging` asked for, until structlog is loaded."""


def configure_logging(
    level: str = "info", fmt: str = "console", stream: TextIO | None = None
) -> None:
    """Configure structlog (and the stdlib root logger, which third-party libraries use).
    structlog itself is configured when it is first needed (at once if already loaded)."""
    global _pending
    numeric = logging.getLevelName(level.upper())
    out: Any = stream or _CurrentStderr()
    _pending = (numeric, fmt, out)
    if "structlog" in sys.modules:
        _configure_structlog()
    # Route stdlib logging (pymycobot, httpx, ultralytics) through the same level and stream.
    root = logging.getLogger()
    handler = logging.StreamHandler(out)
    handler.setFormatter(_ScrubFormatter())
    root.handlers[:] = [handler]
    root.setLevel(max(numeric, logging.WARNING))


def _configure_structlog() -> None:
    global _pending
    import structlog

    if _pending is None:
        return
    (numeric, fmt, out), _pending = _pending, None
    renderer: Any = (
        structlog.processors.JSONRenderer()
        if fmt == "json"
        else structlog.dev.ConsoleRenderer(colors=False)
    )
    structlog.configure(
        processors=[
            structlog.contextvars.merge_contextvars,
            structlog.processors.add_log_level,
            structlog.processors.TimeStamper(fmt="iso", utc=True),
            structlog.processors.format_exc_info,
            _ScrubRendered(renderer),
        ],
        wrapper_class=structlog.make_filtering_bound_logger(numeric),
        logger_factory=structlog.PrintLoggerFactory(out),
        cache_logger_on_first_use=False,
    )


class _Logger:
    """structlog's logger for ``name``, loaded (with structlog) at its first use; it follows
    :func:`configure_logging` even when created at import time."""

    def __init__(self, name: str, bound: dict[str, Any]) -> None:
        self._args = (name, bound)

    def __getattr__(self, attr: str) -> Any:
        if _pending is not None:
            _configure_structlog()
        real = self.__dict__.get("_real")
        if real is None:
            import structlog

            name, bound = self._args
            real = self.__dict__["_real"] = structlog.get_logger(name, **bound)
        return getattr(real, attr)


def get_logger(name: str, **bound: Any) -> Any:
    """A lazy logger (see :class:`_Logger`)."""
    return _Logger(name, bound)
