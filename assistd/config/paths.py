"""The config's path types and the state file's default places.

A path in the config expands ``~`` and ``${VAR}`` and is anchored at the config file's folder;
a variable that is not set is an error naming it (a key file's path waits until it is read).
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Annotated

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationInfo

_VARIABLE = re.compile(r"\$(\w+)|\$\{(\w+)\}")


def unset_variables(text: str) -> list[str]:
    """The ``$VAR`` / ``${VAR}`` names in ``text`` that the environment does not set."""
    names = (a or b for a, b in _VARIABLE.findall(text))
    return [name for name in names if name not in os.environ]


def _expand(path: Path, info: ValidationInfo) -> Path:
    """Expand ``~`` and ``${VAR}``, and anchor relative paths at the config file's folder."""
    expanded = Path(os.path.expandvars(os.path.expanduser(str(path))))
    base = (info.context or {}).get("base_dir")
    if not expanded.is_absolute() and base is not None:
        expanded = Path(os.path.normpath(Path(base) / expanded))
    return expanded


def _resolve_path(path: Path, info: ValidationInfo) -> Path:
    missing = unset_variables(str(path))
    if missing:
        raise ValueError(f"${{{missing[0]}}} is not set")
    return _expand(path, info)


def _resolve_key_path(path: Path, info: ValidationInfo) -> Path:
    """As a path, but one naming an unset variable is kept as written: the key file is read
    only when the environment holds no key (:func:`resolve_api_key`), and only then is the
    unset variable an error."""
    return path if unset_variables(str(path)) else _expand(path, info)


ConfigPath = Annotated[Path, AfterValidator(_resolve_path)]
KeyFilePath = Annotated[Path, AfterValidator(_resolve_key_path)]
PositiveSeconds = Annotated[float, Field(gt=0)]


class Section(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)
