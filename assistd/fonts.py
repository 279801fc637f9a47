"""The block faces shipped with assistd: TrueType/OpenType fonts cut down to the symbols
blocks carry (``assistd/data/fonts``, made by ``tools/subset_fonts.py``, listed in
``faces.json``). The simulator prints with them; the config names them (``block_font``)."""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass
from pathlib import Path

from assistd.package_data import data_dir

__all__ = ["Typeface", "names", "rotation", "typeface", "typefaces"]


@dataclass(frozen=True, slots=True)
class Typeface:
    """One font file of ``assistd/data/fonts``."""

    family: str
    style: str
    path: Path
    characters: str
    """The glyphs the (subsetted) file holds."""
    rotation: bool = True
    """In the simulator's seeded rotation (:func:`choose_print`)."""

    @property
    def name(self) -> str:
        """``"Liberation Serif Bold"``: family and style."""
        return f"{self.family} {self.style}"

    def has(self, char: str) -> bool:
        return char in self.characters


@functools.cache
def typefaces() -> tuple[Typeface, ...]:
    """Every face in ``faces.json``, in its order."""
    folder = data_dir("fonts")
    entries = json.loads((folder / "faces.json").read_text(encoding="utf-8"))
    return tuple(
        Typeface(
            family=e["family"],
            style=e["style"],
            path=folder / e["file"],
            characters=e["characters"],
            rotation=bool(e["rotation"]),
        )
        for e in entries
    )


def rotation() -> tuple[Typeface, ...]:
    """The faces the simulator chooses from."""
    return tuple(f for f in typefaces() if f.rotation)


def names() -> tuple[str, ...]:
    """The known face names."""
    return tuple(f.name for f in typefaces())


def typeface(name: str) -> Typeface:
    """The face called ``name`` (``"DkgHandwriting Regular"``); ValueError naming the known."""
    for face in typefaces():
        if face.name == name:
            return face
    raise ValueError(f"unknown typeface {name!r}; known: {', '.join(names())}")
