"""What the command modules share: config loading, the one-line error exit, logging set-up,
the model key check and the options several commands take. The config models and structlog
are imported where used: ``assistd status`` and ``version`` need neither."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, NoReturn

import typer

from assistd.errors import AssistdError, ConfigError, RecordingError, SessionError

if TYPE_CHECKING:  # pydantic, the config models and structlog load when a command uses them
    from pydantic import SecretStr

    from assistd.config import Config

_log_override: list[str] = []
"""The level -v / --log-level asked for (at most one entry): it wins over every default."""


ConfigOption = Annotated[
    Path,
    typer.Option("--config", "-c", help="TOML config file (see configs/).", show_default=False),
]
SessionDirOption = Annotated[
    Path | None,
    typer.Option(
        "--session-dir",
        help="Write the session here instead of <session.data_dir>/sessions/<id>.",
    ),
]


RerunOption = Annotated[
    Path | None,
    typer.Option(
        "--rerun",
        help="Log snapshots, ρ(t), object maps, targets and decisions to a Rerun .rrd file "
        "(needs the viz extra).",
    ),
]


def _is_bad_input(exc: BaseException | None) -> bool:
    return isinstance(exc, ConfigError | RecordingError | SessionError)


def _fail(exc: AssistdError) -> NoReturn:
    typer.echo(f"error: {exc}", err=True)
    raise typer.Exit(2 if _is_bad_input(exc) else 1)


def _load(path: Path, overrides: Mapping[str, Mapping[str, Any]] | None = None) -> Config:
    from assistd.config import load_config

    try:
        return load_config(path, overrides)
    except AssistdError as exc:
        _fail(exc)


def _load_or_default(path: Path | None) -> Config:
    """The config file's, or the defaults (the simulator) without one."""
    if path is not None:
        return _load(path)
    from assistd.config import Config

    return Config()


def _check_key(config: Config) -> None:
    """Resolve the model key when ``config`` plans with the model: exit 2 with one line naming
    what is wrong, else register it for scrubbing. Nothing that does not plan needs it."""
    if config.planner.kind != "openai":
        return
    from assistd.config import resolve_api_key

    _register_secret(lambda: resolve_api_key(config.planner))


def _register_secret(resolve: Callable[[], SecretStr | None]) -> None:
    """Resolve a secret (the API key, the page's token): exit 2 with the one line naming what
    is wrong, else register it, so that no log line or record ever shows it."""
    from assistd.logs import register_secret

    try:
        secret = resolve()
    except ConfigError as exc:
        _fail(exc)
    if secret is not None:
        register_secret(secret.get_secret_value())


def _setup_logging(config: Config | None = None, level: str | None = None) -> None:
    """Logging as the config's ``[logging]`` says, at ``level`` when a command wants its own
    default; -v / --log-level win over both."""
    from assistd.logs import configure_logging

    default = level or (config.logging.level if config is not None else "info")
    fmt = config.logging.format if config is not None else "console"
    configure_logging(_log_override[0] if _log_override else default, fmt)
