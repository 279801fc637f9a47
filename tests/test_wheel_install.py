"""The wheel as a user installs it: ``systemd/install.sh`` (what the README's systemd section
runs) into a scratch root, then the installed ``assistd`` from a folder outside the checkout.

Nothing here imports the checkout's code into the installed commands: they run in their own
virtual environment (its dependencies installed by pip from the package index, as on the
robot), with the working directory elsewhere, so a file that only exists next to the source
tree (prompts, the default calibration) is missed here as it would be on the robot.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from packaging.requirements import Requirement

from tests.fake_vlm import API_KEY, FakeVLM, completion
from tests.test_planning_event_dir import demo_answer, openai_plan_args, write_demo

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - JetPack 6's Python 3.10
    import tomli as tomllib

REPO = Path(__file__).resolve().parents[1]
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A scratch root with /opt/assistd/venv, /etc/assistd and the unit, as install.sh made it."""
    root = tmp_path_factory.mktemp("root")
    # The robot's extras, and sim for the simulator the tests below run the daemon on.
    env = {
        **os.environ,
        "DESTDIR": str(root),
        "PYTHON": sys.executable,
        "EXTRAS": "realsense,mycobot,sim",
    }
    done = subprocess.run(
        ["bash", str(REPO / "systemd" / "install.sh")],
        env=env,
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "installed assistd" in done.stdout
    return root


@pytest.fixture()
def away(tmp_path: Path) -> Path:
    """A working directory outside the checkout."""
    folder = tmp_path / "elsewhere"
    folder.mkdir()
    return folder


def assistd(
    root: Path, cwd: Path, *args: str, env: dict[str, str] | None = None, timeout: float = 120
) -> subprocess.CompletedProcess[str]:
    base = {k: v for k, v in os.environ.items() if k not in ("ASSISTD_VLM_API_KEY", "PYTHONPATH")}
    base.pop("CREDENTIALS_DIRECTORY", None)
    return subprocess.run(
        [str(root / "opt/assistd/venv/bin/assistd"), *args],
        cwd=cwd,
        env={**base, **(env or {})},
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_the_installed_package_is_the_wheel_not_the_checkout(root: Path, away: Path) -> None:
    python = root / "opt/assistd/venv/bin/python"
    code = "import assistd, assistd.package_data as d; print(assistd.__file__, d.PROMPTS_DIR)"
    done = subprocess.run([str(python), "-c", code], cwd=away, capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    module, prompts = done.stdout.split()
    assert Path(module).is_relative_to(root / "opt/assistd/venv")
    assert (Path(prompts) / "system.md").is_file() and not Path(prompts).is_symlink()
    assert (root / "etc/assistd/calibration/camera_to_base.json").is_file()


def test_check_config_of_the_robot_config_from_a_shell(root: Path, away: Path) -> None:
    config = away / "jetcobot.toml"
    shutil.copy(root / "etc/assistd/jetcobot.toml", config)
    with_key = assistd(root, away, "check-config", str(config), env={"ASSISTD_VLM_API_KEY": "x"})
    assert with_key.returncode == 0, with_key.stderr
    assert json.loads(with_key.stdout)["planner"]["api_key"].startswith("********")

    without = assistd(root, away, "check-config", str(config))
    assert without.returncode == 2
    lines = without.stderr.strip().splitlines()
    assert len(lines) == 1, without.stderr
    assert "ASSISTD_VLM_API_KEY" in lines[0] and "${CREDENTIALS_DIRECTORY}" in lines[0]

    # Under systemd: LoadCredential= sets CREDENTIALS_DIRECTORY and the file holds the key.
    creds = away / "creds"
    creds.mkdir()
    (creds / "vlm_api_key").write_text("sk-from-credential\n")
    systemd = assistd(
        root, away, "check-config", str(config), env={"CREDENTIALS_DIRECTORY": str(creds)}
    )
    assert systemd.returncode == 0, systemd.stderr
    assert "sk-from-credential" not in systemd.stdout + systemd.stderr


def test_plan_with_the_model_server_uses_the_shipped_prompts(root: Path, away: Path) -> None:
    event_dir = write_demo(away)
    with FakeVLM([completion(demo_answer(event_dir))]) as vlm:
        config = vlm.config(away)
        done = assistd(
            root, away, *openai_plan_args(event_dir, config), env={"ASSISTD_VLM_API_KEY": API_KEY}
        )
    assert done.returncode == 0, done.stdout + done.stderr
    assert "plan (act):" in done.stdout
    system = vlm.received[0].body["messages"][0]["content"]
    shipped = (REPO / "prompts" / "system.md").read_text(encoding="utf-8")
    assert shipped.splitlines()[0].strip() in system


def test_run_on_the_simulator_from_the_wheel(root: Path, away: Path) -> None:
    config = away / "sim.toml"
    shutil.copy(REPO / "configs" / "sim.toml", config)
    session = away / "session"
    done = assistd(
        root,
        away,
        "run",
        "--config",
        str(config),
        "--max-events",
        "1",
        "--session-dir",
        str(session),
        timeout=300,
    )
    assert done.returncode == 0, done.stdout + done.stderr
    decisions = (session / "decisions.jsonl").read_text().splitlines()
    assert len(decisions) == 1 and "decision " in done.stdout
    copied = session / "calibration" / "camera_to_base.json"
    assert copied.read_text() == (REPO / "calibration" / "camera_to_base.json").read_text()
    # The closed loop ran without torch: the robot's extras do not bring it.
    python = root / "opt/assistd/venv/bin/python"
    torch = subprocess.run([str(python), "-c", "import torch"], capture_output=True, text=True)
    assert torch.returncode != 0 and "No module named 'torch'" in torch.stderr


def test_make_demo_installs_no_torch() -> None:
    """make demo's extras, resolved through pyproject.toml, bring neither torch nor
    ultralytics (the demo is the same loop as the run above)."""
    makefile = (REPO / "Makefile").read_text()
    extras = re.search(r"^DEMO_EXTRAS \?= (.+)$", makefile, re.M)
    assert extras is not None
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    wanted = [*project["dependencies"]]
    for extra in extras.group(1).split(","):
        wanted += project["optional-dependencies"][extra.strip()]
    names = {Requirement(r).name.lower() for r in wanted}
    assert not names & {"torch", "torchvision", "ultralytics"}, names


def test_the_unit_file_verifies_against_the_installed_daemon(root: Path) -> None:
    if shutil.which("systemd-analyze") is None:
        message = "systemd-analyze missing: apt-get install systemd (make test does, as root)"
        if os.environ.get("CI"):
            pytest.fail(message)
        pytest.skip(message)
    unit = (root / "etc/systemd/system/assistd.service").read_text()
    assert "ExecStart=/opt/assistd/venv/bin/assistd run --config /etc/assistd/jetcobot.toml" in unit
    # The unit names the real paths; point them into the scratch root for the check.
    local = root / "assistd.service"
    local.write_text(unit.replace("/opt/assistd/", f"{root}/opt/assistd/"))
    done = subprocess.run(
        ["systemd-analyze", "verify", str(local)], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0 and not done.stderr.strip(), done.stderr
