"""The TOML configuration, as pydantic models: one place for defaults and validation.

Every section rejects unknown keys, wrong types, NaN/inf and out-of-range limits; the error
names the file and the key path (``camera.fps``). Relative paths are resolved against the
directory of the config file; a ``${VAR}`` in a path that is not set is an error naming both.
Secrets never live in the file: the model API key comes from the environment variable named by
``planner.api_key_env`` (default ``ASSISTD_VLM_API_KEY``) when it is set, otherwise from
``planner.api_key_file`` (e.g. a systemd credential), and is only ever held as a ``SecretStr``.

The schema is in :mod:`~assistd.config.sections` (the calibration routine's in
:mod:`~assistd.config.handeye`), its path types in :mod:`~assistd.config.paths`, the reading
in :mod:`~assistd.config.loading`, the API key in :mod:`~assistd.config.api_key`.
"""

from assistd.config.api_key import (
    DEFAULT_API_KEY_ENV,
    describe_api_key,
    resolve_api_key,
    resolve_secret,
)
from assistd.config.handeye import (
    HandEyeConfig,
    MarkerConfig,
)
from assistd.config.loading import (
    effective_config,
    load_config,
    parse_config,
)
from assistd.config.paths import (
    ConfigPath,
    KeyFilePath,
    PositiveSeconds,
    Section,
    unset_variables,
)
from assistd.config.sections import (
    ArmConfig,
    Backoff,
    CalibrationConfig,
    CameraConfig,
    Config,
    LoggingConfig,
    MonitorConfig,
    MotionSettings,
    PerceptionConfig,
    PlannerConfig,
    RealSenseCamera,
    RecordingCamera,
    SafetyConfig,
    SessionConfig,
    SimCamera,
    SupervisorConfig,
    UiConfig,
    parse_listen,
)
from assistd.state import SYSTEM_STATE_FILE, default_state_file, state_file_candidates

__all__ = [
    "DEFAULT_API_KEY_ENV",
    "SYSTEM_STATE_FILE",
    "ArmConfig",
    "Backoff",
    "CalibrationConfig",
    "CameraConfig",
    "Config",
    "ConfigPath",
    "HandEyeConfig",
    "KeyFilePath",
    "LoggingConfig",
    "MarkerConfig",
    "MonitorConfig",
    "MotionSettings",
    "PerceptionConfig",
    "PlannerConfig",
    "PositiveSeconds",
    "RealSenseCamera",
    "RecordingCamera",
    "SafetyConfig",
    "Section",
    "SessionConfig",
    "SimCamera",
    "SupervisorConfig",
    "UiConfig",
    "default_state_file",
    "describe_api_key",
    "effective_config",
    "load_config",
    "parse_config",
    "parse_listen",
    "resolve_api_key",
    "resolve_secret",
    "state_file_candidates",
    "unset_variables",
]
