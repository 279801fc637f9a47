"""Secrets (the model API key, the operator page's token): from the environment, else a file;
only ever a ``SecretStr``.

Secrets never live in the config file. The key comes from the environment variable named by
``planner.api_key_env`` (default ``ASSISTD_VLM_API_KEY``) when it is set, otherwise from
``planner.api_key_file`` (e.g. a systemd credential); the page's token likewise from
``ui.token_env`` or ``ui.token_file``. Errors never quote the secret.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

from pydantic import SecretStr

from assistd.config.paths import unset_variables
from assistd.errors import ConfigError

if TYPE_CHECKING:
    from assistd.config.sections import PlannerConfig

DEFAULT_API_KEY_ENV = "ASSISTD_VLM_API_KEY"
DEFAULT_UI_TOKEN_ENV = "ASSISTD_UI_TOKEN"


def _check_key_text(key: str, source: str, what: str = "API key") -> None:
    """Refuse a key that is not one printable ASCII token: whitespace (a second line, a
    comment), control or non-ASCII characters would end up in an HTTP error that quotes the
    header, past the scrub. The one-line error names ``source``, never the key or any of it."""
    for char in key:
        if "!" <= char <= "~":
            continue
        kind = (
            "whitespace"
            if char.isspace()
            else "a non-ASCII character"
            if ord(char) > 0x7F
            else "a control character"
        )
        raise ConfigError(
            f"{source}: the {what} holds {kind}; it must be one printable ASCII token "
            "(the key alone, no comment, no quotes around it)"
        )


def resolve_api_key(planner: PlannerConfig) -> SecretStr | None:
    """The model API key, by one rule: the environment variable ``planner.api_key_env`` when
    it is set and not empty; otherwise ``planner.api_key_file``; otherwise None (requests go
    without one, as a local server expects). See :func:`resolve_secret`."""
    return resolve_secret(
        planner.api_key_env, planner.api_key_file, "planner.api_key_file", "API key"
    )


def resolve_secret(env: str, path: Path | None, field: str, what: str) -> SecretStr | None:
    """A secret (the model's API key, the operator page's token) by one rule: the environment
    variable ``env`` when it is set and not empty; otherwise the file ``path``; otherwise None.
    A file that cannot be read, is empty, holds more than one line or names an unset
    variable, or a secret that is not printable ASCII (:func:`_check_key_text`), is a
    :class:`ConfigError` naming ``field`` and the path, never the secret."""
    value = os.environ.get(env, "").strip()
    if value:
        _check_key_text(value, env, what)
        return SecretStr(value)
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
            f"{field}: {path}: ${{{missing[0]}}} is not set{hint}, nor is "
            f"{env}: export {env} or set {missing[0]}"
        )
    try:
        key = path.read_text(encoding="utf-8").strip()
    except (OSError, UnicodeDecodeError) as exc:
        reason = exc.strerror if isinstance(exc, OSError) else "not UTF-8 text"
        raise ConfigError(f"{field}: cannot read {path}: {reason}") from exc
    if not key:
        raise ConfigError(f"{field}: {path} is empty")
    if len(key.splitlines()) > 1:
        raise ConfigError(
            f"{field}: {path} holds {len(key.splitlines())} lines; it must hold only the "
            f"{'key' if what == 'API key' else what}"
        )
    _check_key_text(key, f"{field}: {path}", what)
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
