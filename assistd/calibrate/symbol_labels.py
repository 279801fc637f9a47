"""Each surveyed block's label, for ``assistd calibrate symbols``: read, corrected or skipped.

Labels come typed block by block, or all at once from ``--labels`` (``"1=5,2=+,3=."``); a
symbol may be typed as its sign or its name.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

from assistd.calibrate.symbol_survey import SeenBlock
from assistd.errors import ConfigError
from assistd.perception.symbols import SYMBOLS

SKIP = "."

_WORDS: dict[str, str] = {
    "plus": "+",
    "minus": "-",
    "times": "*",
    "divide": "/",
    "equals": "=",
    "×": "*",
    "÷": "/",
    "−": "-",
    "–": "-",
}
SYMBOL_HELP = "0-9 + - * / =, or × ÷ −, or plus minus times divide equals; . skips"


def parse_symbol(text: str) -> str | None:
    """A typed label as an internal symbol; None for :data:`SKIP`. ValueError otherwise."""
    value = text.strip()
    if value == SKIP:
        return None
    symbol = _WORDS.get(value.lower(), value)
    if symbol not in SYMBOLS:
        raise ValueError(f"{value!r} is not a symbol ({SYMBOL_HELP})")
    return symbol


def parse_labels(text: str) -> dict[int, str | None]:
    """``"1=5,2=+,3=."`` → ``{1: "5", 2: "+", 3: None}`` (ConfigError naming the bad entry)."""
    labels: dict[int, str | None] = {}
    for entry in (e.strip() for e in text.split(",")):
        if not entry:
            continue
        number, sep, value = entry.partition("=")
        number = number.strip().lstrip("#")
        if not sep or not number.isdigit():
            raise ConfigError(f"--labels {entry!r}: expected BLOCK=SYMBOL, e.g. 3=5 or 4=.")
        if not value.strip():
            raise ConfigError(f"--labels {entry!r}: no symbol for block {number}")
        try:
            symbol = parse_symbol(value)
        except ValueError as exc:
            raise ConfigError(f"--labels {entry!r}: {exc}") from None
        if int(number) in labels:
            raise ConfigError(f"--labels: block {number} is labelled twice")
        labels[int(number)] = symbol
    return labels


@dataclass(frozen=True)
class Decision:
    block: SeenBlock
    label: str | None
    """None: skipped."""
    how: str
    """``read`` (reading accepted), ``labelled`` (given or corrected), ``skipped``."""

    def describe(self) -> str:
        b = self.block
        if self.label is None:
            why = "" if self.how == "skipped" else f" ({self.how})"
            return f"#{b.number} skipped{why}"
        if self.how == "labelled" and b.reading.symbol not in (None, self.label):
            return f"#{b.number} {self.label} (labelled; read {b.read})"
        return f"#{b.number} {self.label} ({self.how})"


def decide_from_labels(blocks: list[SeenBlock], labels: Mapping[int, str | None]) -> list[Decision]:
    """Blocks named in ``labels`` take their label; the others keep their reading, or are
    skipped when it abstained. A number not in the table is a ConfigError."""
    numbers = {b.number for b in blocks}
    unknown = sorted(set(labels) - numbers)
    if unknown:
        listed = ", ".join(f"#{n}" for n in unknown)
        raise ConfigError(f"--labels: no block {listed} in the table (it has #1-#{len(blocks)})")
    decisions = []
    for b in blocks:
        if b.number in labels:
            label = labels[b.number]
            decisions.append(Decision(b, label, "labelled" if label is not None else "skipped"))
        elif b.reading.symbol is not None:
            decisions.append(Decision(b, b.reading.symbol, "read"))
        else:
            decisions.append(Decision(b, None, "not read, no label"))
    return decisions


def ask_each(
    blocks: list[SeenBlock], ask: Callable[[str], str], say: Callable[[str], None]
) -> list[Decision]:
    """Ask for every block: Enter accepts the reading (skips an unread block), a symbol
    corrects it, ``.`` skips it; anything else is asked again."""
    say(f"for each block: Enter accepts its reading, a symbol corrects it ({SYMBOL_HELP})")
    decisions = []
    for b in blocks:
        if b.reading.symbol is not None:
            prompt = f"#{b.number} reads {b.reading.symbol} ({b.reading.confidence:.2f})"
        else:
            prompt = f"#{b.number} not read (Enter skips it)"
        while True:
            answer = ask(prompt).strip()
            if not answer:
                label, how = b.reading.symbol, "read" if b.reading.symbol else "skipped"
                break
            try:
                label = parse_symbol(answer)
            except ValueError as exc:
                say(f"  {exc}")
                continue
            how = (
                "skipped" if label is None else "read" if label == b.reading.symbol else "labelled"
            )
            break
        decisions.append(Decision(b, label, how))
    return decisions
