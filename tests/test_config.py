"""Config validation: every bad input is named by file and key path; secrets stay out."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from assistd.config import (
    Config,
    RecordingCamera,
    describe_api_key,
    effective_config,
    load_config,
    resolve_api_key,
)
from assistd.errors import ConfigError

REPO = Path(__file__).resolve().parents[1]


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "assistd.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("name", ["sim.toml", "jetcobot.toml", "recording.toml"])
def test_shipped_configs_are_valid(name: str) -> None:
    config = load_config(REPO / "configs" / name)
    assert isinstance(config, Config)


def test_empty_file_gives_defaults(tmp_path: Path) -> None:
    config = load_config(write(tmp_path, ""))
    assert config == Config()
    assert config.camera.kind == "sim"


@pytest.mark.parametrize(
    ("toml", "key", "words"),
    [
        ("[camera]\nkind='realsense'\nfps = -1", "camera.fps", "greater than 0"),
        ("[camera]\nkind='realsense'\nwidth = 'wide'", "camera.width", "integer"),
        ("[monitor]\nstability_s = nan", "monitor.stability_s", "finite"),
        ("[monitor]\nmax_event_s = inf", "monitor.max_event_s", "finite"),
        ("[monitor]\nonset_threshold = -0.5", "monitor.onset_threshold", "greater than 0"),
        ("[arm]\nspeed = 500", "arm.speed", "less than or equal to 100"),
        ("[arm]\nbogus = 1", "arm.bogus", "Extra inputs"),
        ("[nonsense]\nx = 1", "nonsense", "Extra inputs"),
        ("[camera]\nkind = 'webcam'", "camera", "kind"),
        ("[camera]\nkind = 'recording'", "camera.path", "Field required"),
        ("[supervisor.restart]\ninitial_s = 0", "supervisor.restart.initial_s", "greater"),
    ],
)
def test_bad_values_name_file_and_key(tmp_path: Path, toml: str, key: str, words: str) -> None:
    path = write(tmp_path, toml)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    message = str(info.value)
    assert message.startswith(f"{path}: {key}:"), message
    assert words in message


def test_every_error_is_reported_at_once(tmp_path: Path) -> None:
    path = write(tmp_path, "[arm]\nspeed = 0\nbaud = -1\n")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    lines = str(info.value).splitlines()
    assert [line.split(":")[1].strip() for line in lines] == ["arm.baud", "arm.speed"]


def test_invalid_toml_names_the_file_and_line(tmp_path: Path) -> None:
    path = write(tmp_path, "[camera\nkind = 'sim'")
    with pytest.raises(ConfigError, match=r"assistd.toml: not valid TOML: .*line 1"):
        load_config(path)


def test_missing_file(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="config file not found"):
        load_config(tmp_path / "nope.toml")


@pytest.mark.parametrize("key", ["api_key", "token", "password"])
def test_secrets_are_refused_in_the_file(tmp_path: Path, key: str) -> None:
    path = write(tmp_path, f"[planner]\nkind = 'openai'\n{key} = 'sk-live-123456'\n")
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert f"planner.{key}: secrets do not belong in the config file" in str(info.value)
    assert "sk-live-123456" not in str(info.value)


def test_relative_paths_resolve_against_the_config_folder(tmp_path: Path) -> None:
    (tmp_path / "sub").mkdir()
    path = tmp_path / "sub" / "c.toml"
    path.write_text("[camera]\nkind = 'recording'\npath = 'rec.db3'\n")
    camera = load_config(path).camera
    assert isinstance(camera, RecordingCamera)
    assert camera.path == tmp_path / "sub" / "rec.db3"


def test_api_key_from_environment(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    config = load_config(write(tmp_path, "[planner]\nkind = 'openai'\n"))
    monkeypatch.delenv("ASSISTD_VLM_API_KEY", raising=False)
    assert resolve_api_key(config.planner) is None
    assert describe_api_key(config.planner).startswith("not set")
    monkeypatch.setenv("ASSISTD_VLM_API_KEY", "sk-test-abcdef")
    key = resolve_api_key(config.planner)
    assert key is not None and key.get_secret_value() == "sk-test-abcdef"
    described = json.dumps(effective_config(config))
    assert "sk-test-abcdef" not in described
    assert "14 characters, from env ASSISTD_VLM_API_KEY" in described


def test_api_key_env_wins_then_the_credential_file(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    (tmp_path / "creds").mkdir()
    (tmp_path / "creds" / "vlm_api_key").write_text("sk-from-file-999\n")
    monkeypatch.setenv("CREDENTIALS_DIRECTORY", str(tmp_path / "creds"))
    monkeypatch.setenv("ASSISTD_VLM_API_KEY", "sk-env-wins")
    path = write(
        tmp_path,
        "[planner]\nkind = 'openai'\napi_key_file = '${CREDENTIALS_DIRECTORY}/vlm_api_key'\n",
    )
    key = resolve_api_key(load_config(path).planner)
    assert key is not None and key.get_secret_value() == "sk-env-wins"
    # Under systemd (LoadCredential=) the environment holds no key: the file is read.
    monkeypatch.delenv("ASSISTD_VLM_API_KEY")
    key = resolve_api_key(load_config(path).planner)
    assert key is not None and key.get_secret_value() == "sk-from-file-999"
    assert "from file" in describe_api_key(load_config(path).planner)


def test_key_file_under_an_unset_variable(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    # From a shell there is no CREDENTIALS_DIRECTORY: the config still loads, the exported key
    # is used, and without it one line names both the variable and the key.
    monkeypatch.delenv("CREDENTIALS_DIRECTORY", raising=False)
    path = write(
        tmp_path,
        "[planner]\nkind = 'openai'\napi_key_file = '${CREDENTIALS_DIRECTORY}/vlm_api_key'\n",
    )
    planner = load_config(path).planner
    monkeypatch.setenv("ASSISTD_VLM_API_KEY", "sk-shell")
    key = resolve_api_key(planner)
    assert key is not None and key.get_secret_value() == "sk-shell"
    monkeypatch.delenv("ASSISTD_VLM_API_KEY")
    with pytest.raises(ConfigError) as caught:
        resolve_api_key(planner)
    message = str(caught.value)
    assert "\n" not in message and message.startswith("planner.api_key_file: ")
    assert "${CREDENTIALS_DIRECTORY} is not set" in message and "ASSISTD_VLM_API_KEY" in message


def test_an_unset_variable_in_a_path_names_it_and_the_key(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    monkeypatch.delenv("ASSISTD_NOT_SET", raising=False)
    path = write(tmp_path, "[session]\ndata_dir = '${ASSISTD_NOT_SET}/sessions'\n")
    with pytest.raises(ConfigError, match=r"session\.data_dir: .*\$\{ASSISTD_NOT_SET\} is not set"):
        load_config(path)
    monkeypatch.setenv("ASSISTD_NOT_SET", str(tmp_path))
    assert load_config(path).session.data_dir == tmp_path / "sessions"


def test_a_key_file_of_two_lines_is_refused_without_showing_it(tmp_path: Path) -> None:
    (tmp_path / "two.key").write_text("sk-secret-line\n# my key\n")
    path = write(tmp_path, "[planner]\napi_key_file = 'two.key'\n")
    with pytest.raises(ConfigError, match="holds 2 lines") as caught:
        resolve_api_key(load_config(path).planner)
    assert "sk-secret-line" not in str(caught.value)


def test_unreadable_or_empty_key_file(tmp_path: Path) -> None:
    path = write(tmp_path, "[planner]\napi_key_file = 'missing.key'\n")
    with pytest.raises(ConfigError, match=r"planner.api_key_file: cannot read .*missing.key"):
        resolve_api_key(load_config(path).planner)
    (tmp_path / "empty.key").write_text("\n")
    path = write(tmp_path, "[planner]\napi_key_file = 'empty.key'\n")
    with pytest.raises(ConfigError, match="is empty"):
        resolve_api_key(load_config(path).planner)


def test_the_marker_dictionaries_are_opencvs_own() -> None:
    """The config names the ArUco dictionaries so that reading it needs no OpenCV; the list
    is checked against cv2.aruco itself."""
    import cv2

    from assistd.config.handeye import ARUCO_DICTIONARIES

    assert set(ARUCO_DICTIONARIES) == {n for n in dir(cv2.aruco) if n.startswith("DICT_")}


IMAGE_LIBRARIES = ("numpy", "cv2", "torch", "pyrealsense2")
LOOP_AND_LOGS = ("asyncio", "structlog", "rich")


@pytest.mark.parametrize(
    ("argv", "exit_code", "unwanted"),
    [
        (["version"], 0, IMAGE_LIBRARIES + LOOP_AND_LOGS + ("pydantic",)),
        (["check-config", "configs/sim.toml"], 0, IMAGE_LIBRARIES + LOOP_AND_LOGS),
        # no daemon there
        (
            ["status", "--state-file", "/nonexistent/state.json"],
            1,
            IMAGE_LIBRARIES + LOOP_AND_LOGS + ("pydantic",),
        ),
    ],
)
def test_commands_that_read_no_images_import_no_opencv_nor_numpy(
    argv: list[str], exit_code: int, unwanted: tuple[str, ...]
) -> None:
    """What an operator types to see a daemon or a config starts fast (issue 20): none of the
    image libraries, not even numpy, is imported; they log nothing and run no event loop, so
    neither structlog (nor the rich it brings) nor asyncio loads; ``version`` and ``status``
    read no config, so pydantic does not load (typer 0.29 would load it for any option)."""
    code = (
        "import sys\n"
        "from assistd.cli import main\n"
        f"sys.argv = ['assistd', *{argv!r}]\n"
        "try:\n    main()\nexcept SystemExit as e:\n"
        f"    assert (e.code or 0) == {exit_code}, e.code\n"
        f"heavy = sorted(m for m in {unwanted!r} if m in sys.modules)\n"
        "print('HEAVY', heavy)\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, check=True
    )
    assert "HEAVY []" in out.stdout, out.stdout + out.stderr


LAZY_LOGS = """
import sys
from assistd.logs import configure_logging, get_logger, register_secret
log = get_logger("assistd.test", stage="probe")  # at import time, as the modules do
configure_logging("info", "json")
assert "structlog" not in sys.modules  # nothing logged yet: not loaded
register_secret("sk-lazy-secret")
log.debug("hidden")
log.info("hello", key="sk-lazy-secret", event_id="ev0001")
"""


def test_a_logger_made_before_structlog_loads_logs_as_configured() -> None:
    out = subprocess.run(
        [sys.executable, "-c", LAZY_LOGS], cwd=REPO, capture_output=True, text=True, check=True
    )
    lines = [json.loads(line) for line in out.stderr.splitlines()]
    assert len(lines) == 1, out.stderr  # debug filtered out at the configured level
    assert lines[0]["event"] == "hello" and lines[0]["level"] == "info"
    assert lines[0]["key"] == "***" and lines[0]["event_id"] == "ev0001"
    assert lines[0]["stage"] == "probe" and "timestamp" in lines[0]
