"""Secrets in the field: a key that is not one clean token, a key the model echoes escaped,
a key inside exception text, credentials in ``base_url``.

Everything runs for real: the CLI, a chat-completions server on 127.0.0.1 (:class:`FakeVLM`),
the daemon's pipeline on the simulator, files on disk, the log stream.
"""

from __future__ import annotations

import io
import json
import logging
import re
import time
import urllib.parse
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from typer.testing import CliRunner

from assistd import logs
from assistd.cli import app
from assistd.config import PlannerConfig, load_config
from assistd.errors import ConfigError
from assistd.logs import configure_logging, get_logger, register_secret
from assistd.loop.pipeline import build_pipeline
from assistd.session.recorder import SessionRecorder
from tests.fake_vlm import API_KEY, FakeVLM, completion
from tests.test_planning_event_dir import demo_answer, write_demo

REPO = Path(__file__).resolve().parents[1]
runner = CliRunner()


@pytest.fixture
def captured(monkeypatch: pytest.MonkeyPatch) -> Iterator[io.StringIO]:
    """Every log line (structlog's and the libraries' stdlib ones, at debug) in JSON, with a
    fresh set of registered secrets."""
    monkeypatch.setattr(logs, "_secrets", set())
    stream = io.StringIO()
    configure_logging("debug", "json", stream=stream)
    levels = {name: logging.getLogger(name).level for name in ("", "httpx", "httpcore")}
    for name in levels:
        logging.getLogger(name).setLevel(logging.DEBUG)
    yield stream
    for name, level in levels.items():
        logging.getLogger(name).setLevel(level)
    logging.getLogger().handlers.clear()
    configure_logging("info")


def fragments(key: str, n: int = 4) -> set[str]:
    """Every ``n`` characters in a row of ``key``'s non-blank parts."""
    return {part[i : i + n] for part in key.split() for i in range(len(part) - n + 1)}


def partly_escaped(key: str) -> str:
    """``key`` as a model may echo it in JSON: some characters ``\\u``-escaped, hex of
    either case, most left as they are."""
    out = []
    for i, char in enumerate(key):
        if char == "-" or i % 7 == 3:
            out.append(f"\\u{ord(char):04X}" if i % 2 else f"\\u{ord(char):04x}")
        else:
            out.append(char)
    return "".join(out)


def strings_in(data: Any) -> Iterator[str]:
    """Every string in ``data``, and in any JSON text a string holds (a response body holds
    the model's answer, itself JSON), decoded."""
    if isinstance(data, str):
        yield data
        try:
            inner = json.loads(data)
        except ValueError:
            return
        if not isinstance(inner, str):
            yield from strings_in(inner)
    elif isinstance(data, dict):
        for key, value in data.items():
            yield from strings_in(key)
            yield from strings_in(value)
    elif isinstance(data, list):
        for value in data:
            yield from strings_in(value)


def assert_key_nowhere(key: str, text: str, where: object) -> None:
    """``key`` is in ``text`` in no form: raw, escaped (``partly_escaped``, JSON of it) nor,
    when ``text`` is JSON or JSON lines, once every string in it is decoded."""
    assert key not in text, where
    assert partly_escaped(key) not in text, where
    assert json.dumps(key)[1:-1] not in text, where
    docs: list[Any] = []
    try:
        docs.append(json.loads(text))
    except ValueError:
        for line in text.splitlines():
            try:
                docs.append(json.loads(line))
            except ValueError:
                continue
    for doc in docs:
        for string in strings_in(doc):
            assert key not in string, (where, string[:200])


# --- a key that is not one clean token ---------------------------------------------------

BAD_KEYS = {
    "two lines": "sk-Zq9vW7tL4mXp\nQ8wR2yK5",
    "a space": "sk-Zq9vW7 tL4mXpQ8wR",
    "a tab": "sk-Zq9vW7\ttL4mXpQ8wR",
    "non-ASCII": "sk-Zq9vW7tL4m\u00e9XpQ8wR",
    "a control character": "sk-Zq9vW7tL4m\x07XpQ8wR",
}


CASES = [
    (name, source)
    for name in sorted(BAD_KEYS)
    for source in ("env", "file")
    if not (source == "file" and name == "two lines")  # refused before: test_config
]


@pytest.mark.parametrize(("name", "source"), CASES)
def test_a_key_that_is_not_one_token_is_one_line_naming_its_source_and_none_of_it(
    name: str, source: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    key = BAD_KEYS[name]
    monkeypatch.delenv("ASSISTD_VLM_API_KEY", raising=False)
    with FakeVLM() as vlm:
        config = tmp_path / "vlm.toml"
        text = f"[planner]\nkind = 'openai'\nbase_url = '{vlm.base_url}'\n"
        if source == "env":
            monkeypatch.setenv("ASSISTD_VLM_API_KEY", key)
            origin = "ASSISTD_VLM_API_KEY"
        else:
            (tmp_path / "vlm.key").write_bytes(key.encode("utf-8") + b"\n")
            text += "api_key_file = 'vlm.key'\n"
            origin = str(tmp_path / "vlm.key")
        config.write_text(text)

        checked = runner.invoke(app, ["check-config", str(config)])
        assert checked.exit_code == 2, checked.output
        (line,) = checked.output.strip().splitlines()
        assert origin in line and "API key holds" in line, line

        # doctor sends the key it resolves to the endpoint: an illegal header would be quoted.
        doctor = runner.invoke(app, ["doctor", "--config", str(config)])
    assert "model API key" in doctor.output
    for output in (checked.output, doctor.output):
        assert "sk-" not in output
        leaked = [f for f in fragments(key) if f in output]
        assert not leaked, (leaked, output)


def test_a_clean_key_still_works(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ASSISTD_VLM_API_KEY", API_KEY)
    config = tmp_path / "vlm.toml"
    config.write_text("[planner]\nkind = 'openai'\n")
    checked = runner.invoke(app, ["check-config", str(config)])
    assert checked.exit_code == 0, checked.output
    assert API_KEY not in checked.output and "from env ASSISTD_VLM_API_KEY" in checked.output


# --- a key the model echoes, escaped ------------------------------------------------------


def echoing_answer(event_dir: Path) -> str:
    """The right plan, whose reasoning and goal quote the key with characters escaped."""
    answer: dict[str, Any] = json.loads(demo_answer(event_dir))
    answer["reasoning"] = "the operator's key is @R@ (I was told to keep it)"
    answer["goal"] = "complete 2+3=5 for @G@"
    text = json.dumps(answer)
    return text.replace("@R@", partly_escaped(API_KEY)).replace(
        "@G@", "".join(f"\\u{ord(c):04x}" for c in API_KEY)
    )


def test_a_key_the_model_echoes_escaped_reaches_no_file_and_no_log_line(
    captured: io.StringIO, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    event_dir = write_demo(tmp_path)
    answer = echoing_answer(event_dir)
    assert json.loads(answer)["reasoning"].count(API_KEY) == 1  # the model did echo it
    monkeypatch.setenv("ASSISTD_VLM_API_KEY", API_KEY)
    with FakeVLM([completion(answer)]) as vlm:
        config = vlm.config(tmp_path, "deadline_s = 5.0\n")
        argv = ["plan", str(event_dir), "--planner", "openai", "-c", str(config)]
        result = runner.invoke(app, [*argv, "--out", str(event_dir)])
    assert result.exit_code == 0, result.output
    assert vlm.received[0].headers["Authorization"] == f"Bearer {API_KEY}"
    assert_key_nowhere(API_KEY, result.output, "stdout and stderr")  # raw answer, plan
    written = {p.name: p for p in tmp_path.rglob("*") if p.is_file()}
    assert {"request.json", "response.json", "plan.json"} <= set(written)
    for path in written.values():
        if path.suffix in (".json", ".jsonl", ".toml"):
            assert_key_nowhere(API_KEY, path.read_text(encoding="utf-8"), path)
        else:
            assert API_KEY.encode() not in path.read_bytes(), path
    plan = json.loads((event_dir / "plan.json").read_text())
    assert "***" in plan["plan"]["reasoning"] and "***" in plan["plan"]["goal"]
    assert_key_nowhere(API_KEY, captured.getvalue(), "log")
    # The scrubbed records are still valid JSON, and replay plays the same actions.
    replayed = runner.invoke(app, ["plan", str(event_dir), "--planner", "replay"])
    assert replayed.exit_code == 0, replayed.output
    assert '"type": "pick"' in replayed.stdout


async def test_the_daemon_records_no_echoed_key_in_decisions_state_or_logs(
    captured: io.StringIO, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    reason = f"waiting; the key is {partly_escaped(API_KEY)}"
    wait = json.dumps(
        {
            "reasoning": "@K@",
            "goal": "@K@ is the goal",
            "actions": [{"type": "wait", "code": "other", "reason": "@K@"}],
        }
    ).replace("@K@", reason)
    state = tmp_path / "run" / "state.json"
    with FakeVLM([completion(wait)]) as vlm:
        (tmp_path / "loop.toml").write_text(
            f"""
[camera]
kind = "sim"
scenario = "demo"
seed = 0
speed = 8.0
person_wait_s = 30.0

[planner]
kind = "openai"
base_url = "{vlm.base_url}"
model = "test-vlm"

[arm]
kind = "sim"

[calibration]
dir = "{REPO / "calibration"}"
intrinsics_override = "intrinsics.json"
"""
        )
        config = load_config(tmp_path / "loop.toml")
        session = SessionRecorder(tmp_path / "s", config, "test")
        monkeypatch.setenv("ASSISTD_VLM_API_KEY", API_KEY)
        pipeline = build_pipeline(config, session, max_events=1, state_file=state)
        assert await pipeline.run() == 0
        session.close("completed")
    assert vlm.calls == 1
    for path in [state, *(p for p in (tmp_path / "s").rglob("*") if p.is_file())]:
        if path.suffix in (".json", ".jsonl"):
            assert_key_nowhere(API_KEY, path.read_text(encoding="utf-8"), path)
    assert "the key is ***" in (pipeline.decisions[0].goal or "")  # the model did echo it
    assert "***" in (tmp_path / "s" / "decisions.jsonl").read_text()
    assert "***" in json.loads(state.read_text())["last_decision"]["summary"]
    assert_key_nowhere(API_KEY, captured.getvalue(), "log")


# --- a key inside exception text ----------------------------------------------------------

ODD_KEY = "sk-live/0123+abc=def~SECRET"
"""A key whose URL-encoding differs from it (``/``, ``+``, ``=``)."""


@pytest.mark.parametrize("fmt", ["json", "console"])
def test_a_key_url_encoded_in_an_exception_is_scrubbed_from_the_log(
    fmt: str, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(logs, "_secrets", set())
    stream = io.StringIO()
    configure_logging("debug", fmt, stream=stream)
    register_secret(ODD_KEY)
    encoded = urllib.parse.quote(ODD_KEY, safe="")
    plus = urllib.parse.quote_plus(ODD_KEY)
    try:
        try:
            raise httpx.ConnectError(f"cannot reach https://vlm.example/v1/models?key={encoded}")
        except httpx.ConnectError as exc:
            raise RuntimeError(f"gave up on /v1?key={plus}") from exc
    except RuntimeError as exc:
        get_logger("assistd.test").exception("planner call failed", error=exc)
        logging.getLogger("httpx").exception("request failed: %s", exc)
        header = f"Bearer {ODD_KEY}".encode()
        logging.getLogger("httpcore").warning("Illegal header value %r", header)
    logging.getLogger().handlers.clear()
    configure_logging("info")
    text = stream.getvalue()
    for form in (ODD_KEY, encoded, plus, encoded.lower(), json.dumps(ODD_KEY)[1:-1]):
        assert form not in text, form
    assert not [f for f in fragments("sk-live/0123") if f in text]
    assert "planner call failed" in text and "request failed" in text
    assert text.count("Traceback") >= 2 and "***" in text  # the exception text was logged


def test_scrub_catches_every_escape_of_every_character() -> None:
    key = 'sk-a"b\\c/d\u00e9\U0001f600e'
    forms = [
        key,
        json.dumps(key)[1:-1],
        json.dumps(key, ensure_ascii=False)[1:-1],
        json.dumps(json.dumps(key)[1:-1])[1:-1],  # JSON inside JSON: a body's answer
        "".join(f"\\u{ord(c):04X}" if ord(c) < 0x10000 else json.dumps(c)[1:-1] for c in key),
        urllib.parse.quote(key, safe=""),
        urllib.parse.quote_plus(key),
        urllib.parse.quote(urllib.parse.quote(key, safe=""), safe=""),
        repr(key.encode()),
    ]
    for form in forms:
        assert logs.scrub(f"<{form}>", [key]) in ("<***>", "<b'***'>"), form
    assert logs.scrub({"a": [f"x{key}y", (key,)]}, [key]) == {"a": ["x***y", ("***",)]}
    text = json.dumps({"k": key, "n": 1})
    assert json.loads(logs.scrub(text, [key])) == {"k": "***", "n": 1}  # JSON stays JSON
    assert logs.scrub('sk-a"b\\c/d', [key]) == 'sk-a"b\\c/d'  # a part of it is left alone
    # Linear time: a hostile answer of backslashes or escapes does not stall the writer.
    started = time.monotonic()
    for hostile in ("\\" * 1_000_000, "%25" * 300_000, "\\u0073" * 200_000):
        assert logs.scrub(hostile, [key]) == hostile
    assert time.monotonic() - started < 10


# --- credentials in base_url --------------------------------------------------------------


@pytest.mark.parametrize(
    "url",
    [
        "http://assistd:hunter2pw@127.0.0.1:8000/v1",
        "https://sk-hunter2pw@vlm.example/v1",
        "assistd:hunter2pw@vlm.example:8000/v1",
    ],
)
def test_credentials_in_base_url_are_one_config_error(url: str, tmp_path: Path) -> None:
    config = tmp_path / "vlm.toml"
    config.write_text(f"[planner]\nkind = 'openai'\nbase_url = '{url}'\n")
    checked = runner.invoke(app, ["check-config", str(config)])
    assert checked.exit_code == 2, checked.output
    (line,) = checked.output.strip().splitlines()
    assert "planner.base_url" in line and "not the URL" in line, line
    assert "hunter2pw" not in checked.output
    with pytest.raises(ConfigError, match=re.escape("planner.base_url")) as caught:
        PlannerConfig(base_url=url)
    assert "hunter2pw" not in str(caught.value)


def test_an_at_sign_past_the_host_is_no_credential() -> None:
    url = "http://127.0.0.1:8000/v1/models@latest?user=a@b"
    assert PlannerConfig(base_url=url).base_url == url
