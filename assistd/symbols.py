"""The number blocks' symbol alphabet, in one place for the simulator and the stages.

Symbols are internal ASCII: ``0``–``9``, ``+``, ``-``, ``*`` (printed ×), ``/`` (÷) and ``=``.
"""

from __future__ import annotations

SYMBOLS: tuple[str, ...] = (*"0123456789", "+", "-", "*", "/", "=")
DIGITS = frozenset("0123456789")
OPERATORS = frozenset("+-*/")
DISPLAY: dict[str, str] = {s: s for s in SYMBOLS} | {"*": "×", "/": "÷"}
"""The printed form of each symbol."""
GLYPHS: dict[str, str] = {
    "×": "*",
    "x": "*",
    "X": "*",
    "·": "*",
    "÷": "/",
    ":": "/",
    "−": "-",
    "–": "-",
}
"""Printed or typed forms of the symbols (a reader's output, a user's string), mapped to the
internal symbols."""
