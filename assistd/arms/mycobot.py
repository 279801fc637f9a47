"""``arm.kind = "mycobot"`` (and ``"sim"``): the myCobot 280 through ``pymycobot.MyCobot280``.

:class:`MyCobotArm` speaks the :class:`~assistd.arms.base.Arm` protocol: every call on one serial
worker thread, every failure an :class:`ArmError` after a best-effort stop, arrival confirmed by
polling the position. What pymycobot does and what the driver does about it: docs/mycobot.md.
Over 400 lines because it is one class: the protocol's commands share one connection, one lock
and one error path, which a split would scatter.
"""

from __future__ import annotations

import asyncio
import logging
import math
import operator
from collections.abc import Awaitable, Callable, Sequence
from typing import Any, Literal, SupportsIndex, TypeVar

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from assistd.arms.base import (
    OBSERVATION_ANGLES,
    Angles,
    ArmStatus,
    Grip,
    Pose,
    gripper_value,
    wrap_deg,
)
from assistd.arms.mycobot_replies import (
    FIRMWARE_ERRORS,
    BadReply,
    Six,
    flange_reading,
    gripper_reading,
    joint_reading,
)
from assistd.arms.pymycobot_workarounds import (
    MAX_BYTE_TIMEOUT_S,
    SERIAL_ERRORS,
    TRIES,
    honour_reply_timeout,
    import_pymycobot,
    wire_value,
)
from assistd.arms.serial_worker import SerialWorker, bounded
from assistd.config import ArmConfig
from assistd.errors import ArmError
from assistd.geometry.kinematics import JOINT_MAX_DEG, JOINT_MIN_DEG
from assistd.logs import get_logger

log = get_logger("assistd.arm")

R = TypeVar("R")


class MyCobotSettings(BaseModel):
    """Tuning of the myCobot driver that :class:`~assistd.config.ArmConfig` does not hold."""

    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, frozen=True)

    tool_offset_mm: tuple[float, float, float] = (0.0, 0.0, 100.0)
    """The TCP in the flange frame: the adaptive gripper's fingertip midpoint, ~100 mm out
    along the flange z axis (measure it on the real gripper)."""
    home_angles: Six = OBSERVATION_ANGLES
    position_tolerance_mm: float = Field(default=3.0, gt=0)
    orientation_tolerance_deg: float = Field(default=3.0, gt=0)
    joint_tolerance_deg: float = Field(default=1.5, gt=0)
    reading_margin: float = Field(default=5.0, ge=0)
    """How far (degrees, or mm for x/y/z) past the 280's limits a reading may lie before it is a
    bad reply: a servo overshoots a little; a garbled frame is far out (327.67° is 0x7FFF)."""
    confirm_readings: int = Field(default=2, ge=1)
    """Consecutive in-tolerance readings that confirm arrival (one could be a stale reply)."""
    poll_interval_s: float = Field(default=0.05, gt=0)
    settle_rate: float = Field(default=5.0, gt=0)
    """mm/s, °/s or joint °/s between two readings below which the arm counts as stopped."""
    stall_s: float = Field(default=0.4, gt=0)
    """Standing still this long short of the target: ask the firmware for its error code."""
    check_firmware_errors: bool = True
    """Clear the firmware's error code before each move and read it when the arm stalls."""
    fresh_mode: Literal[0, 1] | None = 0
    """Set at connect: 0 queues motions, and is the mode in which the 280 honours linear
    moves (pymycobot issue #124). None leaves the firmware's setting alone."""
    gripper_timeout_s: float = Field(default=3.0, gt=0)
    gripper_settle_s: float = Field(default=0.2, ge=0)
    """The jaws count as stopped once the value holds this long and is_gripper_moving is 0."""
    gripper_empty_max: int = Field(default=5, ge=0, le=100)
    """A closed gripper reading at most this closed on nothing (0 on the 280's gripper)."""
    gripper_open_min: int = Field(default=85, ge=0, le=100)
    """An open gripper reads at least this; a "closed" one reading this did not close."""
    gripper_value_tolerance: int = Field(default=5, ge=0, le=100)
    """A partial open (``open_gripper(width_mm=…)``) reads at most this below its target."""
    close_timeout_s: float = Field(default=2.0, gt=0)


class MyCobotArm:
    """The :class:`~assistd.arms.base.Arm` protocol over pymycobot's ``MyCobot280``."""

    def __init__(
        self,
        port: str,
        baud: int = 1_000_000,
        *,
        motion_timeout_s: float = 15.0,
        reply_timeout_s: float = 0.5,
        settings: MyCobotSettings | None = None,
        gripper_max_width_mm: float = 60.0,
    ) -> None:
        self.port = port
        self.baud = baud
        self.settings = settings or MyCobotSettings()
        self.motion_timeout_s = motion_timeout_s
        self.reply_timeout_s = reply_timeout_s
        self.gripper_max_width_mm = gripper_max_width_mm
        """Jaw opening at value 100: a partial open is sent as a proportional value."""
        self.byte_timeout_s = min(MAX_BYTE_TIMEOUT_S, reply_timeout_s / 5)
        """The serial port's per-byte read timeout: pymycobot's wait overshoots by this."""
        # A call's worst case is three tries of reply_timeout_s (pymycobot's wait, made ours
        # at connect); beyond that plus a margin the port is wedged, and waiting longer helps
        # nobody.
        self.call_timeout_s = TRIES * (reply_timeout_s + self.byte_timeout_s) + 1.0
        offset = np.eye(4)
        offset[:3, 3] = self.settings.tool_offset_mm
        self._tool = offset
        self._tool_inv = np.linalg.inv(offset)
        self._mc: Any = None
        self._worker: SerialWorker | None = None
        self._refusal: type[Exception] = ArmError  # pymycobot's argument check, once imported
        self._lock: asyncio.Lock | None = None
        self._lock_loop: asyncio.AbstractEventLoop | None = None

    @classmethod
    def from_config(
        cls,
        config: ArmConfig,
        settings: MyCobotSettings | None = None,
        *,
        port: str | None = None,
        baud: int | None = None,
    ) -> MyCobotArm:
        return cls(
            port or config.port,
            baud or config.baud,
            motion_timeout_s=config.motion_timeout_s,
            reply_timeout_s=config.reply_timeout_s,
            settings=settings,
            gripper_max_width_mm=config.gripper_max_width_mm,
        )

    def __str__(self) -> str:
        return f"MyCobot280({self.port}@{self.baud})"

    # --- connection -----------------------------------------------------------------------

    async def connect(self) -> None:
        if self._mc is not None:
            return
        robot_class, self._refusal = import_pymycobot()
        worker = self._worker = SerialWorker(f"mycobot {self.port}")
        try:
            # The constructor opens the port and sleeps 1.5 s: bounded like any call.
            construct = worker.submit(self._construct, robot_class)
            try:
                self._mc = await asyncio.wait_for(
                    asyncio.wrap_future(construct), self.call_timeout_s + 1.5
                )
            except asyncio.TimeoutError as exc:
                raise ArmError(f"{self}: opening {self.port} did not finish") from exc
            except Exception as exc:
                raise ArmError(
                    f"{self}: cannot open serial port {self.port} at {self.baud} baud: {exc}"
                ) from exc
            await self._check_firmware()
        except BaseException:
            await self.close()
            raise
        status = await self.status()
        log.info(
            "arm connected",
            arm=str(self),
            angles=list(status.angles),
            tcp=status.pose.as_list(),
            gripper=status.gripper,
        )

    def _construct(self, robot_class: Any) -> Any:
        """Runs on the worker: ``MyCobot280(port, baud)`` minus its root-logger side effect,
        waiting ``arm.reply_timeout_s`` for each reply."""
        root = logging.getLogger()
        handlers, level = list(root.handlers), root.level
        try:
            mc = robot_class(self.port, self.baud)
            if not honour_reply_timeout(mc, self.reply_timeout_s, self.byte_timeout_s):
                log.warning(
                    "arm: this pymycobot cannot be given arm.reply_timeout_s; its own wait applies",
                    arm=str(self),
                    reply_timeout_s=self.reply_timeout_s,
                )
            return mc
        finally:
            for handler in root.handlers[:]:
                if handler not in handlers:
                    root.removeHandler(handler)
            root.setLevel(level)

    async def _check_firmware(self) -> None:
        try:
            powered = await self._run("is_power_on", self._mc.is_power_on, stop_on_error=False)
        except ArmError as exc:
            raise ArmError(
                f"{self}: the firmware does not answer (is_power_on got no reply in "
                f"{self._tries_text()} on {self.port} at {self.baud} baud): check that "
                "the arm is switched on and connected, arm.port, and arm.baud (the JetCobot "
                "uses 1000000)"
            ) from exc
        if powered != 1:
            await self._call("power_on")
            for _ in range(10):
                if await self._call("is_power_on") == 1:
                    break
                await asyncio.sleep(0.1)
            else:
                raise ArmError(f"{self}: power_on was acknowledged but the arm is still off")
        if self.settings.fresh_mode is not None:
            await self._call("set_fresh_mode", self.settings.fresh_mode)

    async def close(self) -> None:
        worker, mc = self._worker, self._mc
        self._worker, self._mc = None, None
        if worker is None:
            return
        if mc is not None:
            try:
                await asyncio.wait_for(
                    asyncio.wrap_future(worker.submit(mc.close)), self.settings.close_timeout_s
                )
            except asyncio.TimeoutError:
                log.warning("arm: closing the port timed out", arm=str(self))
            except Exception as exc:  # a vanished port may refuse even to close
                log.debug("arm: closing the port failed", arm=str(self), error=repr(exc))
        worker.shutdown(wait=False, cancel_futures=True)
        try:
            await asyncio.wait_for(
                asyncio.shield(asyncio.wrap_future(worker.finished)), self.settings.close_timeout_s
            )
        except asyncio.TimeoutError:
            # A daemon thread: abandoning it cannot hang the process's exit.
            log.warning("arm: the serial worker is still busy; abandoning it", arm=str(self))
        log.info("arm closed", arm=str(self))

    # --- calls ----------------------------------------------------------------------------

    def _serial_lock(self) -> asyncio.Lock:
        # One lock per event loop: the connection outlives a loop (bring-up runs one
        # asyncio.run per command, tests share one connection), and an asyncio.Lock binds to
        # the loop it first waited on. The worker thread serialises across loops anyway.
        loop = asyncio.get_running_loop()
        if self._lock is None or self._lock_loop is not loop:
            self._lock, self._lock_loop = asyncio.Lock(), loop
        return self._lock

    async def _call(self, command: str, *args: Any) -> Any:
        """``mc.<command>(*args)`` on the worker, in turn; ArmError on -1 or any failure."""
        if self._mc is None:
            raise ArmError(f"{self}: not connected ({command})")
        async with self._serial_lock():
            return await self._run(command, getattr(self._mc, command), *args)

    async def _run(
        self,
        label: str,
        fn: Callable[..., Any],
        *args: Any,
        timeout: float | None = None,
        stop_on_error: bool = True,
    ) -> Any:
        worker = self._worker
        if worker is None:
            raise ArmError(f"{self}: not connected ({label})")
        timeout = timeout or self.call_timeout_s
        try:
            future = worker.submit(fn, *args)
        except RuntimeError as exc:  # shut down by a concurrent close()
            raise ArmError(f"{self}: closed while calling {label}") from exc
        try:
            result = await bounded(asyncio.wrap_future(future), timeout)
        except asyncio.TimeoutError as exc:
            error = ArmError(
                f"{self}: {label}: no result within {timeout:.1f} s ({self._tries_text()}, "
                "and a margin): is the port wedged?"
            )
            await self._after_error(error, stop_on_error)
            raise error from exc
        except SERIAL_ERRORS as exc:
            error = ArmError(
                f"{self}: serial error in {label} ({type(exc).__name__}: {exc}); "
                f"is the cable still connected to {self.port}?"
            )
            await self._after_error(error, stop_on_error)
            raise error from exc
        except self._refusal as exc:
            # pymycobot's own argument check: nothing was sent.
            raise ArmError(f"{self}: pymycobot refused {label}{list(args)}: {exc}") from exc
        except Exception as exc:
            error = ArmError(f"{self}: {label} failed: {type(exc).__name__}: {exc}")
            await self._after_error(error, stop_on_error)
            raise error from exc
        if isinstance(result, int) and not isinstance(result, bool) and result == -1:
            error = ArmError(
                f"{self}: {label}: no answer from the firmware (pymycobot returned -1 after "
                f"{self._tries_text()})"
            )
            await self._after_error(error, stop_on_error)
            raise error
        return result

    def _tries_text(self) -> str:
        return f"three tries of arm.reply_timeout_s = {self.reply_timeout_s:g} s"

    async def _reading(self, command: str, parse: Callable[[Any], R]) -> R:
        """``command``'s reply through ``parse``, which raises BadReply for one no 280 gives:
        that is asked for again, :data:`TRIES` times in all, then it is an ArmError naming
        the value (after a stop: where the arm is, is then unknown)."""
        problem = ""
        for attempt in range(1, TRIES + 1):
            value = await self._call(command)
            try:
                return parse(value)
            except BadReply as exc:
                problem = str(exc)
                log.warning(
                    "arm: bad reply", arm=str(self), command=command, attempt=attempt, why=problem
                )
        error = ArmError(f"{self}: {command}: a bad reply {TRIES} times in a row: {problem}")
        await self._after_error(error, True)
        raise error

    async def _after_error(self, error: ArmError, stop: bool) -> None:
        """Best effort: the arm may be moving, so try to stop it (jumping the queue)."""
        log.error("arm command failed", arm=str(self), error=str(error))
        if stop:
            await self._stop_quietly(str(error))

    async def _stop_quietly(self, reason: str) -> None:
        mc, worker = self._mc, self._worker
        if mc is None or worker is None:
            return
        try:
            result = await asyncio.wait_for(
                asyncio.wrap_future(worker.submit(mc.stop)), self.call_timeout_s
            )
        except Exception as exc:  # asyncio.TimeoutError, serial errors, a closed worker
            log.warning("arm stop after error failed", arm=str(self), error=repr(exc))
            return
        log.warning("arm stopped after error", arm=str(self), reason=reason, result=result)

    async def stop(self) -> None:
        """Halt now. Skips the asyncio queue (goes straight to the worker, behind at most the
        call already on the wire), so a stop is never stuck behind a poll loop."""
        if self._mc is None:
            return
        await self._run("stop", self._mc.stop, stop_on_error=False)
        log.info("arm stopped", arm=str(self))

    # --- conversions ----------------------------------------------------------------------

    def _speed(self, speed: object, what: str = "speed") -> int:
        """A Python int 1–100, as pymycobot demands (it rejects floats and numpy ints)."""
        value: int | None = None
        if isinstance(speed, bool):
            pass
        elif isinstance(speed, SupportsIndex):  # int, numpy integers
            value = operator.index(speed)
        elif isinstance(speed, float) and speed.is_integer():
            value = int(speed)
        if value is None:
            raise ArmError(f"{self}: {what} {speed!r} must be an integer 1–100")
        if not 1 <= value <= 100:
            raise ArmError(f"{self}: {what} {value} is outside 1–100")
        return value

    def flange_of(self, tcp: Pose) -> Pose:
        return Pose.from_matrix(tcp.matrix() @ self._tool_inv)

    def tcp_of(self, flange: Pose) -> Pose:
        return Pose.from_matrix(flange.matrix() @ self._tool)

    def _coords(self, tcp: Pose) -> list[float]:
        f = self.flange_of(tcp)
        return [wire_value(v, 10) for v in (f.x, f.y, f.z)] + [
            wire_value(wrap_deg(v), 100) for v in (f.rx, f.ry, f.rz)
        ]

    def _angles(self, angles: Sequence[float]) -> list[float]:
        if len(angles) != 6 or not all(math.isfinite(float(a)) for a in angles):
            raise ArmError(f"{self}: joint angles {list(angles)} must be six finite degrees")
        for i, (a, lo, hi) in enumerate(zip(angles, JOINT_MIN_DEG, JOINT_MAX_DEG, strict=True)):
            if not lo <= a <= hi:
                raise ArmError(f"{self}: joint {i + 1} angle {a}° is outside {lo}…{hi}°")
        return [wire_value(float(a), 100) for a in angles]

    # --- readings -------------------------------------------------------------------------

    async def _read_tcp(self) -> Pose:
        margin = self.settings.reading_margin
        flange = await self._reading("get_coords", lambda v: flange_reading(v, margin))
        return self.tcp_of(Pose(*flange))

    async def _read_angles(self) -> Angles:
        margin = self.settings.reading_margin
        return await self._reading("get_angles", lambda v: joint_reading(v, margin))

    async def _read_gripper(self) -> int:
        return await self._reading("get_gripper_value", gripper_reading)

    async def status(self) -> ArmStatus:
        angles = await self._read_angles()
        pose = await self._read_tcp()
        gripper = await self._read_gripper()
        powered = await self._call("is_power_on") == 1
        moving = await self._call("is_moving") == 1
        return ArmStatus(angles, pose, gripper, powered, moving)

    # --- motion ---------------------------------------------------------------------------

    async def move_to(self, pose: Pose, speed: int, *, linear: bool = False) -> Pose:
        coords, value = self._coords(pose), self._speed(speed)
        label = f"move_to {pose}{' (linear)' if linear else ''}"
        await self._before_motion()
        await self._call("send_coords", coords, value, 1 if linear else 0)
        s = self.settings

        def within(tcp: Pose) -> bool:
            return (
                tcp.distance_mm(pose) <= s.position_tolerance_mm
                and tcp.turn_deg(pose) <= s.orientation_tolerance_deg
            )

        def gap(tcp: Pose) -> str:
            return f"{tcp.distance_mm(pose):.1f} mm / {tcp.turn_deg(pose):.1f}° from the target"

        reached = await self._await_arrival(label, self._read_tcp, within, gap, moved_mm_deg)
        log.debug("arm at pose", arm=str(self), target=pose.as_list(), reached=reached.as_list())
        return reached

    async def move_joints(self, angles: Sequence[float], speed: int) -> Angles:
        target = self._angles(angles)
        value = self._speed(speed)
        label = f"move_joints {[round(a, 1) for a in target]}"
        await self._before_motion()
        await self._call("send_angles", target, value)
        tol = self.settings.joint_tolerance_deg

        def within(q: Angles) -> bool:
            return all(abs(a - b) <= tol for a, b in zip(q, target, strict=True))

        def gap(q: Angles) -> str:
            worst = max(abs(a - b) for a, b in zip(q, target, strict=True))
            return f"{worst:.1f}° from the target on the worst joint"

        return await self._await_arrival(label, self._read_angles, within, gap, moved_joints)

    async def home(self, speed: int) -> Angles:
        return await self.move_joints(self.settings.home_angles, speed)

    async def _before_motion(self) -> None:
        # A stale error code would be blamed on this move when it stalls.
        if self.settings.check_firmware_errors:
            await self._call("clear_error_information")

    async def _await_arrival(
        self,
        label: str,
        read: Callable[[], Awaitable[R]],
        within: Callable[[R], bool],
        gap: Callable[[R], str],
        moved: Callable[[R, R], float],
    ) -> R:
        """Poll ``read`` until ``confirm_readings`` consecutive readings are ``within`` and the
        last two show the arm at rest (``settle_rate``): stopped, not just passing through; a
        gripper closed while the arm still creeps down would grasp too high.

        Raises (after stopping the arm) when the motion timeout passes, or when the arm stands
        still short of the target and the firmware reports an error code for it."""
        s = self.settings
        loop = asyncio.get_running_loop()
        start = loop.time()
        deadline = start + self.motion_timeout_s
        hits, still_since = 0, start
        last: R | None = None
        last_at = start
        while True:
            reading = await read()
            now = loop.time()
            # Speed between readings, not distance: at 10 ms polls a slow linear move covers
            # less than any sensible distance threshold per poll.
            rate = math.inf if last is None else moved(reading, last) / max(now - last_at, 1e-3)
            still = rate <= s.settle_rate
            if within(reading):
                hits += 1
                if hits >= s.confirm_readings and still:
                    return reading
            else:
                hits = 0
                if not still:
                    still_since = now
                elif now - still_since >= s.stall_s:
                    await self._check_stalled(label, reading, gap)
                    still_since = now
            last, last_at = reading, now
            if now >= deadline:
                error = ArmError(
                    f"{self}: {label}: not reached within arm.motion_timeout_s = "
                    f"{self.motion_timeout_s:g} s; "
                    f"stopped {gap(reading)}"
                )
                await self._after_error(error, True)
                raise error
            await asyncio.sleep(s.poll_interval_s)

    async def _check_stalled(self, label: str, reading: R, gap: Callable[[R], str]) -> None:
        if not self.settings.check_firmware_errors:
            return
        code = await self._call("get_error_information")
        if not isinstance(code, int) or code == 0:
            return  # paused, or still accelerating: keep waiting (the timeout bounds it)
        if 1 <= code <= 6:
            reason = f"joint {code} would exceed its limit"
        else:
            reason = FIRMWARE_ERRORS.get(code, "firmware error")
        error = ArmError(
            f"{self}: {label}: refused by the firmware: {reason} (error {code}); "
            f"the arm stands {gap(reading)}"
        )
        await self._after_error(error, True)
        raise error

    # --- gripper --------------------------------------------------------------------------

    async def open_gripper(self, speed: int, width_mm: float | None = None) -> Grip:
        value_speed = self._speed(speed, "gripper speed")
        if width_mm is None:
            await self._call("set_gripper_state", 0, value_speed)
            expected, what = self.settings.gripper_open_min, "open"
        else:
            try:
                target = gripper_value(width_mm, self.gripper_max_width_mm)
            except ArmError as exc:
                raise ArmError(f"{self}: {exc}") from None
            await self._call("set_gripper_value", target, value_speed)
            expected = target - self.settings.gripper_value_tolerance
            what = f"open to {width_mm:.1f} mm (value {target})"
        value = await self._await_gripper(what)
        if value < expected:
            raise ArmError(
                f"{self}: the gripper did not {what} (value {value}, expected at least "
                f"{expected}): is something caught in it?"
            )
        return Grip(value, holding=False)

    async def close_gripper(self, speed: int) -> Grip:
        await self._call("set_gripper_state", 1, self._speed(speed, "gripper speed"))
        value = await self._await_gripper("close")
        if value >= self.settings.gripper_open_min:
            raise ArmError(f"{self}: the gripper did not close (value {value})")
        return Grip(value, holding=value > self.settings.gripper_empty_max)

    async def _await_gripper(self, what: str) -> int:
        """The value once the jaws stopped: not moving, and steady for ``gripper_settle_s``."""
        s = self.settings
        loop = asyncio.get_running_loop()
        deadline = loop.time() + s.gripper_timeout_s
        last: int | None = None
        steady_since = loop.time()
        while True:
            moving = await self._call("is_gripper_moving")
            value = await self._read_gripper()
            now = loop.time()
            if last is None or abs(value - last) > 1:
                last, steady_since = value, now
            elif moving == 0 and now - steady_since >= s.gripper_settle_s:
                return value
            if now >= deadline:
                error = ArmError(
                    f"{self}: gripper {what}: still moving after {s.gripper_timeout_s:.1f} s "
                    f"(value {value})"
                )
                await self._after_error(error, True)
                raise error
            await asyncio.sleep(s.poll_interval_s)


def moved_mm_deg(a: Pose, b: Pose) -> float:
    """How far two readings differ, mm and degrees on one scale (for stall detection)."""
    return max(a.distance_mm(b), a.turn_deg(b))


def moved_joints(a: Angles, b: Angles) -> float:
    return max(abs(x - y) for x, y in zip(a, b, strict=True))
