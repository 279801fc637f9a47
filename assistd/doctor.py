"""``assistd doctor``: what a deployment needs, each check with how to fix a failure."""

from __future__ import annotations

import asyncio
import datetime as dt
import grp
import importlib
import importlib.metadata
import os
import sys
import tempfile
import threading
import warnings
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import httpx

from assistd.config import Config, RealSenseCamera, describe_api_key, load_config, resolve_api_key
from assistd.errors import ConfigError

UDEV_DIRS = (Path("/etc/udev/rules.d"), Path("/lib/udev/rules.d"), Path("/usr/lib/udev/rules.d"))
CALIBRATION_MAX_AGE_DAYS = 180
"""Older hand-eye calibrations still load, but doctor suggests re-running it: stands get bumped."""

NETWORK_DEADLINE_S = 3.0
"""One deadline for all of doctor's network checks (the model endpoint's): name lookup,
connecting and the answer's headers together, however slowly a server sends them."""
_DEADLINE_GRACE_S = 0.5

Status = Literal["ok", "warn", "fail"]


@dataclass(frozen=True)
class Check:
    name: str
    status: Status
    detail: str
    fix: str = ""


def _version(dist: str) -> str | None:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


def check_python() -> Check:
    ok = sys.version_info >= (3, 10)
    return Check(
        "python",
        "ok" if ok else "fail",
        sys.version.split()[0],
        "" if ok else "assistd needs Python >= 3.10 (JetPack 6 ships 3.10)",
    )


def check_libusb() -> Check:
    """libusb as pyrealsense2 will get it: the system's, else libusb-package's copy."""
    try:
        from assistd.sources.rs_sdk import load_libusb

        return Check("libusb", "ok", load_libusb())
    except ImportError as exc:
        return Check(
            "libusb",
            "fail",
            f"{exc} (pyrealsense2 cannot load without it)",
            "sudo apt-get install libusb-1.0-0, or pip install 'assistd[realsense]'",
        )


def check_package(dist: str, module: str, extra: str, needed: bool) -> Check:
    version = _version(dist)
    if version is None:
        status: Status = "fail" if needed else "warn"
        return Check(dist, status, "not installed", f"pip install 'assistd[{extra}]'")
    try:
        with warnings.catch_warnings():  # vendor SDKs warn on import; the check is for errors
            warnings.simplefilter("ignore")
            importlib.import_module(module)
    except Exception as exc:  # an SDK that installs but does not load is the common case
        return Check(dist, "fail", f"{version} installed but import failed: {exc}")
    return Check(dist, "ok", version)


def _listing(name: str, found: list[str], needed: bool, none_found: str, fix: str) -> Check:
    """A check that lists what it found: ok with the list, else a failure (a warning when the
    thing is not ``needed``) saying ``none_found``, with the ``fix``."""
    if found:
        return Check(name, "ok", ", ".join(found))
    return Check(name, "fail" if needed else "warn", none_found, fix)


def check_cameras(needed: bool) -> Check:
    try:
        from assistd.sources.rs_sdk import rs
    except Exception as exc:
        return Check("cameras", "fail" if needed else "warn", f"cannot query: {exc}")
    devices = [
        f"{d.get_info(rs.camera_info.name)} ({d.get_info(rs.camera_info.serial_number)})"
        for d in rs.context().query_devices()
    ]
    return _listing(
        "cameras",
        devices,
        needed,
        "no RealSense camera found",
        "plug the D435i into a USB3 port and install librealsense's udev rules",
    )


def check_serial_ports(port: str | None) -> Check:
    from serial.tools import list_ports

    ports = sorted(p.device for p in list_ports.comports())
    if port is None:
        return Check("serial ports", "ok", ", ".join(ports) or "none found")
    if Path(port).exists():
        return Check("serial ports", "ok", f"{port} present")
    return Check(
        "serial ports",
        "fail",
        f"configured port {port} not found (found: {', '.join(ports) or 'none'})",
        "check the cable, set arm.port, and add the user to the dialout group",
    )


def check_udev_rules(needed: bool, dirs: Iterable[Path] = UDEV_DIRS) -> Check:
    """librealsense's udev rules give a non-root user the camera's USB nodes."""
    found = [
        str(path)
        for directory in dirs
        if directory.is_dir()
        for path in sorted(directory.glob("*.rules"))
        if "realsense" in path.name.lower()
    ]
    return _listing(
        "udev rules",
        found,
        needed,
        "no RealSense udev rules found",
        "install librealsense's 99-realsense-libusb.rules into /etc/udev/rules.d, then "
        "`sudo udevadm control --reload-rules && sudo udevadm trigger`",
    )


def _group_names(gids: Iterable[int]) -> set[str]:
    names = set()
    for gid in gids:
        try:
            names.add(grp.getgrgid(gid).gr_name)
        except KeyError:
            continue
    return names


def check_groups(needed: Iterable[str], gids: Iterable[int] | None = None) -> Check:
    """The serial port and the camera belong to groups the daemon's user must be in."""
    wanted = sorted(set(needed))
    if os.geteuid() == 0 and gids is None:
        return Check("groups", "ok", "running as root")
    have = _group_names(os.getgroups() if gids is None else gids)
    missing = [g for g in wanted if g not in have]
    if not missing:
        return Check("groups", "ok", ", ".join(wanted) or "none needed")
    return Check(
        "groups",
        "fail",
        f"not in group(s) {', '.join(missing)}",
        f"sudo usermod -aG {','.join(missing)} $USER (then log in again); under systemd use "
        "SupplementaryGroups= as systemd/assistd.service does",
    )


def check_port_access(port: str) -> Check:
    if not Path(port).exists():
        return Check("serial access", "fail", f"{port} does not exist", "set arm.port")
    if os.access(port, os.R_OK | os.W_OK):
        return Check("serial access", "ok", f"{port} is readable and writable")
    return Check(
        "serial access",
        "fail",
        f"{port} exists but this user cannot open it for reading and writing",
        "add the user to the port's group (usually dialout) or install a udev rule for it",
    )


def check_endpoint(config: Config, timeout_s: float = NETWORK_DEADLINE_S) -> Check:
    """The model server answers at all (any HTTP status: a 401 is a key problem, not a network
    one); the key is sent only so that the answer says whether it is accepted. The whole
    check has one deadline, ``timeout_s``, and reads no body."""
    url = config.planner.base_url.rstrip("/") + "/models"
    headers: dict[str, str] = {}
    try:
        key = resolve_api_key(config.planner)
    except ConfigError:
        key = None
    if key:
        headers["Authorization"] = f"Bearer {key.get_secret_value()}"
    fix = (
        "check planner.base_url and the network (the daemon keeps monitoring while the "
        "model is unreachable)"
    )
    try:
        status = _status_within(url, headers, timeout_s)
    except TimeoutError:
        return Check(
            "model endpoint", "fail", f"{url} unreachable: no answer within {timeout_s:g} s", fix
        )
    except httpx.HTTPError as exc:
        return Check(
            "model endpoint", "fail", f"{url} unreachable: {type(exc).__name__}: {exc}", fix
        )
    if status in (401, 403):
        return Check(
            "model endpoint",
            "fail",
            f"{url} answered HTTP {status}: the API key is missing or refused",
            f"check {config.planner.api_key_env} or planner.api_key_file",
        )
    return Check("model endpoint", "ok", f"{url} answered HTTP {status}")


async def _probe(url: str, headers: dict[str, str], timeout_s: float) -> int:
    """The status of ``GET url``. Only the status line and headers are read, never the body:
    a server may send one without end, and the status is all the check needs."""
    async with (
        httpx.AsyncClient(timeout=timeout_s, follow_redirects=False) as client,
        client.stream("GET", url, headers=headers) as response,
    ):
        return response.status_code


def _status_within(url: str, headers: dict[str, str], timeout_s: float) -> int:
    """:func:`_probe` under one overall deadline of ``timeout_s`` for everything (name lookup,
    connecting, headers), run on a thread of its own so that even a resolver that hangs
    cannot hold doctor up; TimeoutError past the deadline."""
    outcome: dict[str, Any] = {}

    def probe() -> None:
        try:
            outcome["status"] = asyncio.run(
                asyncio.wait_for(_probe(url, headers, timeout_s), timeout_s)
            )
        except BaseException as exc:  # handed to the caller's thread
            outcome["error"] = exc

    thread = threading.Thread(target=probe, name="doctor-endpoint", daemon=True)
    thread.start()
    thread.join(timeout_s + _DEADLINE_GRACE_S)
    error = outcome.get("error")
    if thread.is_alive() or isinstance(error, asyncio.TimeoutError | TimeoutError):
        raise TimeoutError(f"no answer within {timeout_s:g} s")
    if error is not None:
        raise error
    return int(outcome["status"])


def check_calibration(config: Config, today: dt.date | None = None) -> Check:
    from assistd.geometry.calibration import load_from_config

    try:
        calibration = load_from_config(config.calibration)
    except ConfigError as exc:
        return Check(
            "calibration", "fail", str(exc), "fix the file, or run `assistd calibrate` to redo it"
        )
    obtained = calibration.camera_file.obtained
    age = ((today or dt.date.today()) - obtained.date).days
    detail = f"{config.calibration.dir}: {obtained.method}, {obtained.date} ({age} days old)"
    on_robot = config.arm.kind == "mycobot"
    if on_robot and "nominal" in obtained.method.lower():
        return Check(
            "calibration",
            "warn",
            detail + "; this is the nominal design pose, not a measurement",
            "run `assistd calibrate --config ...` with the marker on the gripper",
        )
    if on_robot and age > CALIBRATION_MAX_AGE_DAYS:
        return Check(
            "calibration",
            "warn",
            detail + f"; older than {CALIBRATION_MAX_AGE_DAYS} days",
            "re-run `assistd calibrate` if the camera stand may have moved",
        )
    return Check("calibration", "ok", detail)


def check_data_dir(config: Config) -> Check:
    directory = config.session.resolved_data_dir()
    try:
        directory.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=directory, prefix=".doctor-"):
            pass
    except OSError as exc:
        return Check(
            "session storage",
            "fail",
            f"{directory} is not writable: {exc}",
            "set session.data_dir, or StateDirectory= under systemd",
        )
    free_gb = os.statvfs(directory).f_bavail * os.statvfs(directory).f_frsize / 1e9
    status: Status = "ok" if free_gb >= 1.0 else "warn"
    return Check(
        "session storage",
        status,
        f"{directory} writable, {free_gb:.1f} GB free",
        "" if status == "ok" else "free some space: each event keeps its snapshots",
    )


def check_config_file(path: Path) -> tuple[Check, Config | None]:
    try:
        config = load_config(path)
    except ConfigError as exc:
        return Check("config", "fail", str(exc), "run `assistd check-config` for details"), None
    return Check("config", "ok", f"{path} is valid"), config


def check_api_key(config: Config) -> Check:
    """The key as ``run`` resolves it (:func:`resolve_api_key`): it fails exactly where
    ``run`` would (a key file that cannot be read, or one naming an unset variable)."""
    if config.planner.kind != "openai":
        return Check("model API key", "ok", f"not needed (planner.kind = {config.planner.kind})")
    try:
        key = resolve_api_key(config.planner)
    except ConfigError as exc:
        return Check(
            "model API key",
            "fail",
            str(exc),
            f"export {config.planner.api_key_env}=..., or fix planner.api_key_file",
        )
    if key is None:
        return Check(
            "model API key",
            "warn",
            "none: requests go without one (right for a local server that wants none)",
            f"export {config.planner.api_key_env}=... or set planner.api_key_file",
        )
    return Check("model API key", "ok", describe_api_key(config.planner))


def run_checks(config_path: Path | None) -> list[Check]:
    config: Config | None = None
    checks = [check_python()]
    if config_path is not None:
        config_check, config = check_config_file(config_path)
        checks.append(config_check)
    needs_camera = config is not None and isinstance(config.camera, RealSenseCamera)
    needs_realsense = needs_camera or (config is not None and config.camera.kind == "recording")
    needs_arm = config is not None and config.arm.kind in ("mycobot", "sim")
    checks.append(check_libusb())
    checks.append(
        check_package("pyrealsense2", "assistd.sources.rs_sdk", "realsense", needs_realsense)
    )
    checks.append(check_package("pymycobot", "pymycobot", "mycobot", needs_arm))
    needs_emulator = config is not None and config.arm.kind == "sim"
    checks.append(check_package("ikpy", "ikpy", "sim", needs_emulator))
    checks.append(check_package("ultralytics", "ultralytics", "fastsam", False))
    checks.append(check_cameras(needs_camera))
    checks.append(
        check_serial_ports(config.arm.port if config and config.arm.kind == "mycobot" else None)
    )
    checks.append(check_udev_rules(needs_camera))
    if config is not None:
        needed_groups = (["dialout"] if config.arm.kind == "mycobot" else []) + (
            ["plugdev", "video"] if needs_camera else []
        )
        checks.append(check_groups(needed_groups))
        if config.arm.kind == "mycobot":
            checks.append(check_port_access(config.arm.port))
        checks.append(check_calibration(config))
        checks.append(check_data_dir(config))
        checks.append(check_api_key(config))
        if config.planner.kind == "openai":
            checks.append(check_endpoint(config))
    return checks
