"""Reading a TOML config file into :class:`~assistd.config.sections.Config`.

Errors name the file and the key path the user wrote (``camera.fps``), one line each; a key
that looks like a secret is refused before anything else is read.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from assistd.config.api_key import DEFAULT_API_KEY_ENV, describe_api_key
from assistd.config.sections import Config
from assistd.errors import ConfigError

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - exercised on JetPack 6's Python 3.10
    import tomli as tomllib

_SECRET_KEYS = {"api_key", "apikey", "key", "token", "password", "secret"}


def _key_path(data: Any, loc: tuple[int | str, ...]) -> str:
    """Render a pydantic error location as the key path the user wrote.

    Discriminated unions insert the tag (``camera.realsense.fps``); parts of ``loc`` that are
    not in the user's data are such tags and are left out (``camera.fps``).
    """
    parts: list[str] = []
    node = data
    for part in loc:
        if isinstance(node, dict) and isinstance(part, str) and part not in node:
            if node.get("kind") == part:
                continue  # the union tag, not a key the user wrote
            parts.append(part)
            node = None
        elif isinstance(node, list) and isinstance(part, int):
            parts[-1:] = [f"{parts[-1]}[{part}]"] if parts else [f"[{part}]"]
            node = node[part] if part < len(node) else None
        else:
            parts.append(str(part))
            node = node.get(part) if isinstance(node, dict) else None
    return ".".join(parts) or "(top level)"


def _find_secrets(data: Any, prefix: str = "") -> list[str]:
    found: list[str] = []
    if isinstance(data, dict):
        for key, value in data.items():
            path = f"{prefix}.{key}" if prefix else str(key)
            if str(key).lower() in _SECRET_KEYS:
                found.append(path)
            found.extend(_find_secrets(value, path))
    return found


def parse_config(data: dict[str, Any], source: str, base_dir: Path | None = None) -> Config:
    """Validate already-parsed TOML data; ``source`` names the file in errors."""
    secrets = _find_secrets(data)
    if secrets:
        raise ConfigError(
            f"{source}: {secrets[0]}: secrets do not belong in the config file; set "
            f"{DEFAULT_API_KEY_ENV} or point planner.api_key_file at a file holding the key"
        )
    try:
        return Config.model_validate(data, context={"base_dir": base_dir})
    except ValidationError as exc:
        lines = [
            f"{source}: {_key_path(data, tuple(err['loc']))}: {err['msg']}"
            + (f" (got {err['input']!r})" if err["type"] != "missing" else "")
            for err in exc.errors(include_url=False)
        ]
        raise ConfigError("\n".join(lines)) from exc


def load_config(
    path: Path | str, overrides: Mapping[str, Mapping[str, Any]] | None = None
) -> Config:
    """Read and validate a TOML config file; ``overrides`` (section → key → value, from the
    command line) replace the file's keys before validation."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{path}: config file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read config file: {exc}") from exc
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from exc
    except RecursionError:
        raise ConfigError(f"{path}: not valid TOML: arrays or tables nested too deeply") from None
    except ValueError as exc:  # e.g. an integer past Python's digit limit
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    for section, values in (overrides or {}).items():
        table = data.setdefault(section, {})
        if isinstance(table, dict):
            table.update(values)
    try:
        return parse_config(data, str(path), base_dir=path.resolve().parent)
    except RecursionError:  # nested just below the parser's limit, too deep for validation
        raise ConfigError(f"{path}: values nested too deeply") from None


def effective_config(config: Config) -> dict[str, Any]:
    """The config as plain JSON data, with the secret's origin described and masked."""
    data: dict[str, Any] = json.loads(config.model_dump_json())
    data["planner"]["api_key"] = describe_api_key(config.planner)
    return data
