"""Reading and evaluating a number-block expression, exactly.

A row of blocks reads as a string of internal symbols (``0-9 + - * / =``). Consecutive digits
form one number (``1 2`` is twelve); a ``-`` at the start or after an operator is a sign. The
left-hand side is evaluated with the usual precedence (``*`` and ``/`` before ``+`` and
``-``) in exact fractions, so ``7/2`` is known not to be a whole number instead of being
rounded.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

from assistd.symbols import DIGITS, GLYPHS, OPERATORS, SYMBOLS
from assistd.types import WaitCode


class ExpressionError(ValueError):
    """The symbols do not form an arithmetic expression; the message says why, and
    ``wait_code`` what a planner waiting on it means: still being written (``not_finished``),
    complete but without a value (``no_valid_completion``), or not an expression
    (``ambiguous``)."""

    def __init__(self, message: str, wait_code: WaitCode = "ambiguous") -> None:
        super().__init__(message)
        self.wait_code: WaitCode = wait_code


def normalise(symbol: str) -> str | None:
    """The internal symbol for a reader's output, or None when it is not one of ours."""
    text = symbol.strip()
    text = GLYPHS.get(text, text)
    return text if text in SYMBOLS else None


@dataclass(frozen=True, slots=True)
class _Parser:
    tokens: list[str]

    def parse(self) -> Fraction:
        value, pos = self._sum(0)
        if pos != len(self.tokens):
            raise ExpressionError(f"unexpected {self.tokens[pos]!r} at symbol {pos + 1}")
        return value

    def _sum(self, pos: int) -> tuple[Fraction, int]:
        value, pos = self._product(pos)
        while pos < len(self.tokens) and self.tokens[pos] in "+-":
            op = self.tokens[pos]
            rhs, pos = self._product(pos + 1)
            value = value + rhs if op == "+" else value - rhs
        return value, pos

    def _product(self, pos: int) -> tuple[Fraction, int]:
        value, pos = self._signed(pos)
        while pos < len(self.tokens) and self.tokens[pos] in "*/":
            op = self.tokens[pos]
            rhs, pos = self._signed(pos + 1)
            if op == "/" and rhs == 0:
                raise ExpressionError("division by zero", "no_valid_completion")
            value = value * rhs if op == "*" else value / rhs
        return value, pos

    def _signed(self, pos: int) -> tuple[Fraction, int]:
        if pos < len(self.tokens) and self.tokens[pos] == "-":
            value, pos = self._number(pos + 1)
            return -value, pos
        return self._number(pos)

    def _number(self, pos: int) -> tuple[Fraction, int]:
        if pos >= len(self.tokens):
            raise ExpressionError("the expression ends with an operator", "not_finished")
        token = self.tokens[pos]
        if not token.isdigit():
            raise ExpressionError(f"expected a number at symbol {pos + 1}, found {token!r}")
        return Fraction(int(token)), pos + 1


def tokenize(symbols: str) -> list[str]:
    """Numbers and operators of ``symbols`` (no ``=``)."""
    tokens: list[str] = []
    for ch in symbols:
        if ch in DIGITS and tokens and tokens[-1].isdigit():
            tokens[-1] += ch
        elif ch in DIGITS or ch in OPERATORS:
            tokens.append(ch)
        else:
            raise ExpressionError(f"{ch!r} cannot appear on the left of '='")
    return tokens


def evaluate(lhs: str) -> Fraction:
    """The exact value of a left-hand side such as ``"12+3*4"``."""
    if not lhs:
        raise ExpressionError("nothing stands left of '='", "not_finished")
    tokens = tokenize(lhs)
    if not any(t.isdigit() for t in tokens):
        raise ExpressionError("the left of '=' has no number")
    if not any(t in OPERATORS for t in tokens[1:]):
        raise ExpressionError("the left of '=' has no operator")
    return _Parser(tokens).parse()


def spell(value: Fraction) -> str | None:
    """The blocks that write ``value`` (``"-4"``, ``"56"``), or None when it is not whole."""
    if value.denominator != 1:
        return None
    return str(value.numerator)
