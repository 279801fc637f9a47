"""pymycobot 4.0.7 made fit for the driver: imported once, its reply wait made ours, values
pre-rounded for its truncating conversion, and the errors a broken port raises inside it.

What pymycobot does and why each workaround is needed: docs/mycobot.md.
"""

from __future__ import annotations

import functools
import inspect
import math
import termios
import warnings
from typing import Any

import serial

from assistd.errors import ArmError

# What a vanished or broken port raises inside pymycobot (see docs/mycobot.md).
SERIAL_ERRORS: tuple[type[BaseException], ...] = (serial.SerialException, termios.error, OSError)

TRIES = 3
"""pymycobot sends a command that got no reply three times; a bad reading is asked for as
often."""
MAX_BYTE_TIMEOUT_S = 0.1
"""pymycobot's per-byte serial timeout: its reply wait overshoots by up to this much."""


@functools.cache
def import_pymycobot() -> tuple[Any, type[Exception]]:
    """``MyCobot280`` and its argument-check exception, imported once on first connect.

    pymycobot is an optional extra. Its package ``__init__`` calls the deprecated
    ``locale.getdefaultlocale()`` on Python 3.11+; the warning is silenced for the import only
    (on the loop thread: ``warnings.catch_warnings`` is not thread-safe)."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            from pymycobot import MyCobot280
            from pymycobot.error import MyCobot280DataException
    except ImportError as exc:
        raise ArmError(
            "pymycobot is not installed: pip install 'assistd[mycobot]' (pymycobot 4.0.x)"
        ) from exc
    exc_type: type[Exception] = MyCobot280DataException
    return MyCobot280, exc_type


def wire_value(value: float, scale: int) -> float:
    """``value`` rounded to the wire's resolution (1/scale), nudged so that pymycobot's
    truncating ``int(v * scale)`` yields exactly the rounded integer."""
    k = round(value * scale)
    out = k / scale
    while int(out * scale) != k:
        out = math.nextafter(out, math.copysign(math.inf, k))
    return out


def honour_reply_timeout(mc: Any, reply_timeout_s: float, byte_timeout_s: float) -> bool:
    """Make ``mc`` wait ``reply_timeout_s`` for each reply instead of pymycobot's fixed 0.5 s.

    pymycobot 4.0.7's ``MyCobot280._res`` reads each reply with ``self._read(genre)``, i.e.
    ``pymycobot.common.read``, which waits 0.5 s (on Linux) unless it is given ``timeout``; it
    reads byte by byte, each read bounded by the serial port's timeout (the constructor's
    ``timeout``, 0.1 s), so that is lowered too. False where this pymycobot has no such
    parameter (the wait is then its own)."""
    read = type(mc)._read
    try:
        params = list(inspect.signature(read).parameters)
    except (TypeError, ValueError):
        return False
    if "timeout" not in params:
        return False
    # Positional parameters after (self, genre): method, command, _class, timeout, ...
    at = params.index("timeout") - 2

    def read_reply(genre: Any, *args: Any, **kwargs: Any) -> Any:
        if len(args) <= at:
            kwargs.setdefault("timeout", reply_timeout_s)
        return read(mc, genre, *args, **kwargs)

    mc._read = read_reply
    mc._serial_port.timeout = byte_timeout_s
    return True
