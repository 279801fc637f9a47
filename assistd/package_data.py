"""Files read at run time that ship inside the wheel: the prompts, the nominal calibration and
the operator page.

They live in the repository's top-level ``prompts/`` and ``calibration/``; ``assistd/data/``
holds links to both, which setuptools follows when it builds the wheel, so an installed
daemon finds them through :mod:`importlib.resources` wherever it was installed.
"""

from __future__ import annotations

from importlib.resources import files
from pathlib import Path


def data_dir(name: str) -> Path:
    """The folder ``assistd/data/<name>`` of the installed package.

    A directory on disk, not a zip member: the daemon and its tools read these files by path
    (and copy them into each session), so a zipped install is refused here, by name.
    """
    folder = files("assistd") / "data" / name
    if not isinstance(folder, Path) or not folder.is_dir():
        raise RuntimeError(f"assistd's package data {name!r} is missing at {folder}")
    return folder


PROMPTS_DIR = data_dir("prompts")
"""The system prompt, the mode blocks and the user-message framing (``prompts/``)."""
CALIBRATION_DIR = data_dir("calibration")
"""The nominal calibration of the simulated workspace (``calibration/``): the default."""
UI_PAGE = data_dir("ui") / "index.html"
"""The operator page (:mod:`assistd.ui`): one HTML file with its script and style."""
