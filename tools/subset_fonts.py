"""Make the simulator's block fonts: Debian's font files cut down to the symbols blocks carry.

The simulator prints each scenario's blocks in one of these faces (``assistd/data/fonts``);
the symbol reader is trained on *other* families (``tools/train_symbol_reader.py``), so the
simulator's blocks are held out from it. Each file keeps only the glyphs of
:data:`CHARACTERS` (a few kB instead of hundreds), with its licence copied beside it.

Run on Debian (as root, once: ``apt-get install`` the packages named in :data:`FACES`)::

    python tools/subset_fonts.py            # rewrites assistd/data/fonts/
"""

from __future__ import annotations

import json
import shutil
import subprocess
from pathlib import Path

from fontTools import subset
from fontTools.ttLib import TTFont

CHARACTERS = "0123456789+-*/=\u00d7\u00f7\u2212"
"""Digits, ASCII operators, ×, ÷ and the minus sign U+2212."""

OUT = Path(__file__).resolve().parent.parent / "assistd" / "data" / "fonts"

# (Debian package, file, family, style, in the simulator's rotation)
FACES: tuple[tuple[str, str, str, str, bool], ...] = (
    (
        "fonts-liberation",
        "truetype/liberation/LiberationSans-Regular.ttf",
        "Liberation Sans",
        "Regular",
        True,
    ),
    (
        "fonts-liberation",
        "truetype/liberation/LiberationSans-Bold.ttf",
        "Liberation Sans",
        "Bold",
        True,
    ),
    (
        "fonts-liberation",
        "truetype/liberation/LiberationSerif-Regular.ttf",
        "Liberation Serif",
        "Regular",
        True,
    ),
    (
        "fonts-liberation",
        "truetype/liberation/LiberationSerif-Bold.ttf",
        "Liberation Serif",
        "Bold",
        True,
    ),
    (
        "fonts-liberation",
        "truetype/liberation/LiberationMono-Regular.ttf",
        "Liberation Mono",
        "Regular",
        True,
    ),
    (
        "fonts-liberation",
        "truetype/liberation/LiberationMono-Bold.ttf",
        "Liberation Mono",
        "Bold",
        True,
    ),
    (
        "fonts-crosextra-carlito",
        "truetype/crosextra/Carlito-Regular.ttf",
        "Carlito",
        "Regular",
        True,
    ),
    ("fonts-crosextra-carlito", "truetype/crosextra/Carlito-Bold.ttf", "Carlito", "Bold", True),
    (
        "fonts-crosextra-caladea",
        "truetype/crosextra/Caladea-Regular.ttf",
        "Caladea",
        "Regular",
        True,
    ),
    ("fonts-crosextra-caladea", "truetype/crosextra/Caladea-Bold.ttf", "Caladea", "Bold", True),
    (
        "fonts-roboto-unhinted",
        "truetype/roboto/unhinted/RobotoTTF/Roboto-Regular.ttf",
        "Roboto",
        "Regular",
        True,
    ),
    (
        "fonts-roboto-unhinted",
        "truetype/roboto/unhinted/RobotoTTF/Roboto-Bold.ttf",
        "Roboto",
        "Bold",
        True,
    ),
    (
        "fonts-comic-neue",
        "opentype/comic-neue/ComicNeue-Regular.otf",
        "Comic Neue",
        "Regular",
        True,
    ),
    ("fonts-comic-neue", "opentype/comic-neue/ComicNeue-Bold.otf", "Comic Neue", "Bold", True),
    ("fonts-b612", "opentype/b612/B612-Regular.otf", "B612", "Regular", True),
    ("fonts-b612", "opentype/b612/B612-Bold.otf", "B612", "Bold", True),
    ("fonts-sil-andika", "truetype/andika/Andika-Regular.ttf", "Andika", "Regular", True),
    ("fonts-sil-andika", "truetype/andika/Andika-Bold.ttf", "Andika", "Bold", True),
    (
        "fonts-league-spartan",
        "opentype/league-spartan/LeagueSpartan-Regular.otf",
        "League Spartan",
        "Regular",
        True,
    ),
    (
        "fonts-league-spartan",
        "opentype/league-spartan/LeagueSpartan-Bold.otf",
        "League Spartan",
        "Bold",
        True,
    ),
    # A handwriting face, outside the rotation: blocks the default reader does not know, for
    # teaching it a user's own blocks (`assistd calibrate symbols`; camera.block_font).
    ("fonts-dkg-handwriting", "truetype/fifthhorseman/dkg.ttf", "DkgHandwriting", "Regular", False),
)


def _version(package: str) -> str:
    out = subprocess.run(
        ["dpkg-query", "-W", "-f=${Version}", package], capture_output=True, text=True, check=True
    )
    return out.stdout.strip()


def main() -> None:
    if OUT.exists():
        shutil.rmtree(OUT)
    (OUT / "licenses").mkdir(parents=True)
    manifest = []
    for package, rel, family, style, rotation in FACES:
        source = Path("/usr/share/fonts") / rel
        font = TTFont(source)
        cmap = font.getBestCmap()
        chars = "".join(c for c in CHARACTERS if ord(c) in cmap)
        options = subset.Options()
        options.name_IDs = ["*"]  # keep the names, the copyright and the licence notice
        options.notdef_outline = True
        subsetter = subset.Subsetter(options)
        subsetter.populate(text=chars)
        subsetter.subset(font)
        name = source.name
        font.save(OUT / name)
        shutil.copyfile(f"/usr/share/doc/{package}/copyright", OUT / "licenses" / f"{package}.txt")
        manifest.append(
            {
                "file": name,
                "family": family,
                "style": style,
                "rotation": rotation,
                "characters": chars,
                "package": package,
                "version": _version(package),
                "license": f"licenses/{package}.txt",
            }
        )
    (OUT / "faces.json").write_text(json.dumps(manifest, indent=1, ensure_ascii=False) + "\n")
    print(f"{len(manifest)} faces in {OUT}")


if __name__ == "__main__":
    main()
