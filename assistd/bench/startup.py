"""``assistd bench startup``: how long ``assistd run`` takes from process start to systemd's
READY=1, and what takes it.

Each run starts ``assistd run`` as systemd would, with a real ``NOTIFY_SOCKET`` (a unix
datagram socket this bench reads), once on the simulator (``configs/sim.toml``'s loop: the
render process, the emulated arm's bring-up) and once on a recording (the demo exported to a
``.db3``, played by the real pyrealsense2, no arm). The daemon's log lines are timestamped as
they arrive, so the time to READY splits into: imports and building the pipeline (until
"parser ready" or "pipeline built"), the camera's start ("source started"), the arm's bring-up
("arm ready") and the rest. Then it is stopped with SIGTERM. Last, the commands an operator
types (``version``, ``status``, ``check-config``) are timed from process start to exit.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from assistd.bench.sim_loop import load_1min, machine, work_dir

MARKS = {
    "parser ready": "built",
    "source started": "camera",
    "arm ready": "arm",
}
"""Log messages that end a phase of the start-up, and the phase's name."""
READY_TIMEOUT_S = 120.0


def start_once(config: Path, session: Path, folder: Path) -> dict[str, Any]:
    """One ``assistd run`` to READY=1: seconds from the process's start to each mark."""
    path = folder / "notify.sock"
    with socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM) as notify:
        notify.bind(str(path))
        notify.settimeout(0.05)
        env = {**os.environ, "NOTIFY_SOCKET": str(path), "PYTHONUNBUFFERED": "1"}
        command = [sys.executable, "-m", "assistd", "--log-level", "info", "run"]
        started = time.monotonic()
        daemon = subprocess.Popen(
            [*command, "--config", str(config), "--session-dir", str(session)],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
            text=True,
        )
        marks: dict[str, float] = {}
        reader = threading.Thread(target=_read_marks, args=(daemon, started, marks), daemon=True)
        reader.start()
        try:
            ready = _wait_ready(notify, daemon, started)
        finally:
            daemon.send_signal(signal.SIGTERM)
            try:
                daemon.wait(30)
            except subprocess.TimeoutExpired:
                daemon.kill()
                daemon.wait()
            reader.join(5)
            if daemon.stderr is not None:
                daemon.stderr.close()
    return {"ready_s": ready, **{k: round(v, 3) for k, v in sorted(marks.items())}}


def _read_marks(daemon: subprocess.Popen[str], started: float, marks: dict[str, float]) -> None:
    assert daemon.stderr is not None
    for line in daemon.stderr:
        for message, name in MARKS.items():
            if message in line and name not in marks:
                marks[name] = time.monotonic() - started


def _wait_ready(notify: socket.socket, daemon: subprocess.Popen[str], started: float) -> float:
    deadline = started + READY_TIMEOUT_S
    while time.monotonic() < deadline:
        try:
            data = notify.recv(4096).decode()
        except (TimeoutError, OSError):
            if daemon.poll() is not None:
                code = daemon.returncode
                raise RuntimeError(f"assistd run exited with {code} before READY") from None
            continue
        if "READY=1" in data.split("\n"):
            return round(time.monotonic() - started, 3)
    raise RuntimeError(f"no READY=1 within {READY_TIMEOUT_S:g} s")


def _recording_config(folder: Path, recording: Path) -> Path:
    path = folder / "recording.toml"
    path.write_text(
        f'[camera]\nkind = "recording"\npath = "{recording}"\nreal_time = true\n'
        f'[planner]\nkind = "none"\n[session]\ndata_dir = "{folder / "data"}"\n'
        f'[supervisor]\nstate_file = "{folder / "run" / "state.json"}"\n'
    )
    return path


def bench_startup(sim_config: Path, runs: int = 3, out: Path | None = None) -> dict[str, Any]:
    """``runs`` start-ups on the simulator (``sim_config``) and on a recording; the median."""
    from assistd.sim.export import export_scenario  # the simulator: the sim extra

    load = load_1min()
    results: dict[str, Any] = {}
    with work_dir(out) as work:
        recording = work / "demo.db3"
        export_scenario("demo", recording, seconds=3.0)
        configs = {"sim": sim_config, "recording": _recording_config(work, recording)}
        results["commands"] = time_commands(sim_config, runs)
        for name, config in configs.items():
            samples = [
                start_once(config, work / f"{name}-{i}" / "session", _fresh(work / f"{name}-{i}"))
                for i in range(runs)
            ]
            samples.sort(key=lambda s: s["ready_s"])
            results[name] = {"median": samples[len(samples) // 2], "runs": samples}
    results["machine"] = machine(load)
    return results


COMMANDS = {
    "version": (["version"], 0),
    "status": (["status", "--state-file", "/nonexistent/assistd/state.json"], 1),  # no daemon
    "check-config": (["check-config"], 0),
}
"""What an operator types to see a daemon or a config (issue 20's target: ≤ 0.3 s each), and
the exit status each must give: a command that failed early would only look fast."""


def time_commands(config: Path, runs: int) -> dict[str, dict[str, float]]:
    """Wall seconds from process start to exit of each of :data:`COMMANDS`, ``runs`` times
    (at least 3: the first start also reads the bytecode from disk); the median and best."""
    out: dict[str, dict[str, float]] = {}
    for name, (argv, expected) in COMMANDS.items():
        full = [sys.executable, "-m", "assistd", *argv]
        if name == "check-config":
            full.append(str(config))
        times = []
        for _ in range(max(runs, 3)):
            started = time.perf_counter()
            done = subprocess.run(full, capture_output=True, text=True, check=False)
            times.append(time.perf_counter() - started)
            if done.returncode != expected:
                raise RuntimeError(
                    f"`assistd {' '.join(argv)}` exited {done.returncode}, not {expected}: "
                    f"{done.stderr.strip()[-300:]}"
                )
        times.sort()
        out[name] = {"median_s": round(times[len(times) // 2], 3), "best_s": round(times[0], 3)}
    return out


def _fresh(folder: Path) -> Path:
    folder.mkdir(parents=True)
    return folder
