"""An ``assistd run`` reads its calibration once and passes it to every part that needs it
(the simulated camera, the monitor's region of interest, the parser, the rules planner, the
robot phase and the emulated arm's world).

The reads are counted at the one place the calibration files are opened
(``assistd.geometry.calibration._read_json``), during a real run of the command on the
simulator: camera, monitor, rules planner, the emulated arm, one decision."""

from __future__ import annotations

from collections import Counter
from pathlib import Path
from typing import Any

import pytest
from typer.testing import CliRunner

import assistd.geometry.calibration as calibration_module
from assistd.cli import app

CONFIG = """
[camera]
kind = "sim"
scenario = "demo"
speed = 8.0
person_wait_s = 30.0
render_process = false

[planner]
kind = "rules"

[arm]
kind = "sim"

[session]
data_dir = "{data}"

[logging]
level = "warning"
"""


def test_a_run_reads_each_calibration_file_once(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    reads: Counter[str] = Counter()
    real = calibration_module._read_json

    def counting(path: Path) -> Any:
        reads[Path(path).name] += 1
        return real(path)

    monkeypatch.setattr(calibration_module, "_read_json", counting)
    config = tmp_path / "sim.toml"
    config.write_text(CONFIG.format(data=tmp_path / "data"))
    result = CliRunner().invoke(app, ["run", "--config", str(config), "--max-events", "1"])
    assert result.exit_code == 0, result.output
    assert "decision ev0001" in result.output
    assert reads == Counter(
        {"camera_to_base.json": 1, "workspace.json": 1, "intrinsics.json": 1}
    ), reads
