"""The model API key: from the environment, else a key file; only ever a ``SecretStr``.

Secrets never live in the config file. The key comes from the environment variable named by
``planner.api_key_env`` (default ``ASSISTD_VLM_API_KEY``) when it is set, otherwise from
``planner.api_key_file`` (e.g. a systemd credential). Errors never quote the key.
"""

from __future__ import annotations

import os
from typing import TYPE_CHECKING

from pydantic import SecretStr

from assistd.config.paths import unset_variables
from assistd.errors import ConfigError

if TYPE_CHECKING:
    from assistd.config.sections import PlannerConfig

DEFAULT_API_KEY_ENV = "ASSISTD_VLM_API_KEY"


def _check_key_text(key: str, source: str) -> None:
    """Refuse a key that is not one printable ASCII token: whitespace (a second line, a
    comment), control or non-ASCII characters would end up in an HTTP error that quotes the
    header, past the scrub. The one-line error names ``source``, never the key or any of it."""
    for char in key:
        if "!" <= char <= "~":
            continue
        what = (
            "whitespace"
            if char.isspace()
            else "a non-ASCII character"
            if ord(char) > 0x7F
            else "a control character"
        )
        raise ConfigError(
            f"{source}: the API key holds {what}; it must be one printable ASCII token "
            "(the key alone, no comment, no quotes around it)"
        )


def resolve_api_key(planner: PlannerConfig) -> SecretStr | None:
    """The model API key, by one rule: the environment variable ``planner.api_key_env`` when
    it is set and not empty; otherwise ``planner.api_key_file``; otherwise None (requests go
    without one, as a local server expects). A key file that cannot be read, is empty, or
    names an unset variable, or a key that is not printable ASCII (:func:`_check_key_text`),
    is a :class:`ConfigError` naming the key path."""
    value = os.environ.get(planner.api_key_env, "").strip()
    if value:
        _check_key_text(value, planner.api_key_env)
        return SecretStr(value)
    path = planner.api_key_file
    if path is None:
        return None
    missing = unset_variables(str(path))
    if missing:
        hint = (
            " (systemd sets it for LoadCredential=)"
            if missing[0] == "CREDENTIALS_DIRECTORY"
            else ""
        )
        raise ConfigError(
            f"planner.api_key_file: {path}: ${{{missing[0]}}} is not set{hint}, nor is "
            f"{planner.api_key_env}: export {planner.api_key_env} or set {missing[0]}"
        )
    try:
        key = path.read_text(encoding="utf-8").strip()
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) else "not UTF-8 text"
        raise ConfigError(f"planner.api_key_file: cannot read {path}: {reason}") from exc
    if not key:
        raise ConfigError(f"planner.api_key_file: {path} is empty")
    if len(key.splitlines()) > 1:
        raise ConfigError(
            f"planner.api_key_file: {path} holds {len(key.splitlines())} lines; it must hold "
            "only the key"
        )
    _check_key_text(key, f"planner.api_key_file: {path}")
    return SecretStr(key)


def describe_api_key(planner: PlannerConfig) -> str:
    """A masked description of where the key comes from, safe to print and log."""
    try:
        key = resolve_api_key(planner)
    except ConfigError as exc:
        return f"error: {exc}"
    if key is None:
        return f"not set (export {planner.api_key_env} or set planner.api_key_file)"
    from_env = bool(os.environ.get(planner.api_key_env, "").strip())
    origin = f"env {planner.api_key_env}" if from_env else f"file {planner.api_key_file}"
    return f"******** ({len(key.get_secret_value())} characters, from {origin})"
