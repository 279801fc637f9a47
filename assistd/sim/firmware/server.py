"""The emulator proper: the firmware on a pseudo-terminal, served by one daemon thread.

The thread reads frames from the pty, has :class:`~assistd.sim.firmware.state.Firmware`
execute them, writes the replies (late, or not at all, as :class:`FirmwareFaults` says) and
ticks the motion. See docs/firmware-emulator.md.
"""

from __future__ import annotations

import contextlib
import heapq
import logging
import os
import select
import threading
import time
import tty
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from assistd.sim.firmware.config import EmulatorConfig, FirmwareFaults, Silence
from assistd.sim.firmware.hooks import ArmSnapshot, ArmWorldHooks, NullWorldHooks
from assistd.sim.firmware.protocol import (
    MAX_REPLY_LEN,
    QUERY_COMMANDS,
    Cmd,
    FrameParser,
    encode_angles,
    encode_frame,
    i16,
    u8,
)
from assistd.sim.firmware.state import Firmware

log = logging.getLogger(__name__)

# A partial frame this long without a further byte is line noise that happened to contain a
# header (a host writes each frame in one go); it is given up so it cannot swallow real frames.
_STALE_PARTIAL_S = 0.05


@dataclass(frozen=True, slots=True)
class ReceivedFrame:
    """One well-formed frame the firmware received, for tests that check command sequences."""

    time: float  # the emulator clock
    cmd: int
    payload: bytes
    monotonic: float = 0.0
    """When it arrived on this process's monotonic clock (how fast a command got here)."""


@dataclass(order=True)
class _PendingReply:
    due: float
    seq: int
    frame: bytes = field(compare=False)


_IDLE_WAIT_S = 0.2
"""How long the emulator thread sleeps between looks when the arm is still and the host silent."""


class MyCobot280Emulator:
    """The firmware on a pseudo-terminal, served by one daemon thread.

    The thread starts in the constructor and owns all arm state; other threads read it through
    :meth:`snapshot` (published after every batch of commands and every tick, so it is current
    by the time the host has the reply) and change only :attr:`faults`.
    """

    def __init__(
        self,
        config: EmulatorConfig | None = None,
        *,
        hooks: ArmWorldHooks | None = None,
        faults: FirmwareFaults | None = None,
        clock: Callable[[], float] = time.monotonic,
        history: int = 10_000,
    ) -> None:
        self.config = config or EmulatorConfig()
        self.faults = faults or FirmwareFaults()
        self._misreport_for: FirmwareFaults | None = None  # the faults _misreported counts for
        self._misreported = 0
        self._clock = clock
        self._hooks: ArmWorldHooks = hooks or NullWorldHooks()
        self._model = Firmware(self.config, self._hooks, clock())
        self._parser = FrameParser()
        self._master, self._slave = os.openpty()
        # Raw from the start: until the host opens and configures the port, a cooked line
        # discipline would echo and translate bytes.
        tty.setraw(self._slave)
        os.set_blocking(self._master, False)
        self.port: str = os.ttyname(self._slave)
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_w, False)  # a wake-up must never block the caller
        self._stop = threading.Event()
        self._disconnect = threading.Event()
        self._disconnected = threading.Event()
        self._replies: list[_PendingReply] = []
        self._seq = 0
        self._history: deque[ReceivedFrame] = deque(maxlen=history)
        self._history_lock = threading.Lock()
        self._snapshot = self._model.snapshot()
        self._last_rx = time.monotonic()
        self._closed = False
        self._clock_lock = threading.Lock()
        self._new_clock: tuple[Callable[[], float], threading.Event] | None = None
        self._thread = threading.Thread(target=self._run, name="mycobot280-emulator", daemon=True)
        self._thread.start()

    # -- public API ------------------------------------------------------------------------

    def set_hooks(self, hooks: ArmWorldHooks) -> None:
        """Bind the arm to another world. Takes effect from the emulator's next tick; a
        held object stays "held" by the jaws until they open (the new world gets the open)."""
        self._hooks = hooks
        self._model.hooks = hooks

    def set_clock(self, clock: Callable[[], float], timeout: float = 2.0) -> None:
        """Run motion on ``clock`` from now on (e.g. a scene's simulated time).

        Applied on the emulator's thread between two ticks: motion is first advanced to now
        on the old clock, then continues on the new one from its current reading, so nothing
        jumps. Returns once applied (TimeoutError if the thread does not get to it)."""
        done = threading.Event()
        with self._clock_lock:
            self._new_clock = (clock, done)
        self._wake()
        if not done.wait(timeout):
            raise TimeoutError("emulator thread did not switch clocks")

    def _switch_clock(self) -> None:
        with self._clock_lock:
            pending, self._new_clock = self._new_clock, None
        if pending is None:
            return
        clock, done = pending
        self._model.advance(self._clock())
        self._clock = clock
        self._model.now = clock()
        done.set()

    def snapshot(self) -> ArmSnapshot:
        """The arm as of the last command batch or tick."""
        return self._snapshot

    def received(self) -> list[ReceivedFrame]:
        """Every well-formed frame received so far (bounded history), oldest first."""
        with self._history_lock:
            return list(self._history)

    @property
    def pending_replies(self) -> int:
        """Replies scheduled but not yet written (non-zero only with ``reply_delay_s``)."""
        return len(self._replies)

    @property
    def bad_frames(self) -> int:
        """Frames rejected for a bad length or footer."""
        return self._parser.bad_frames

    @property
    def is_connected(self) -> bool:
        return not self._disconnected.is_set() and not self._closed

    def disconnect(self, timeout: float = 2.0) -> None:
        """Pull the cable: close the pty master so the host's port hangs up (EIO)."""
        self._disconnect.set()
        self._wake()
        if not self._disconnected.wait(timeout):
            raise TimeoutError("emulator thread did not disconnect")

    def close(self, timeout: float = 2.0) -> None:
        """Stop the thread (bounded join) and release the pty; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        self._stop.set()
        self._wake()
        self._thread.join(timeout)
        if self._thread.is_alive():
            log.warning("emulator thread did not stop within %.1f s", timeout)
        self._close_pty()
        for fd in (self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)

    def __enter__(self) -> MyCobot280Emulator:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()

    # -- thread ----------------------------------------------------------------------------

    def _wake(self) -> None:
        with contextlib.suppress(OSError):
            os.write(self._wake_w, b"x")

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                if self._disconnect.is_set():
                    self._close_pty()
                    self._disconnected.set()
                    self._finish_motion()
                    return
                data = self._wait_for_input()
                self._serve(data)
        except Exception:
            # A dead firmware should look dead to the host (its port hangs up), not merely
            # silent; the exception still reaches threading.excepthook.
            log.exception("emulator thread crashed")
            self._close_pty()
            raise
        finally:
            self._disconnected.set()

    def _finish_motion(self) -> None:
        """With the cable pulled the firmware still runs: the arm finishes the move it was
        given (its snapshot and the world's hooks follow it), then the thread ends."""
        model = self._model
        while model.active() and not self._stop.wait(self.config.tick_s):
            self._switch_clock()
            model.advance(self._clock())
            if model.tick_due():
                self._snapshot = model.snapshot()
                self._call_tick(self._snapshot)
        self._snapshot = model.snapshot()

    def _wait_for_input(self) -> bytes:
        model = self._model
        # Ticking is for motion; a still arm waits for the host (or a wake-up) and spends
        # no CPU on the daemon's interpreter, which it shares.
        timeout = self.config.tick_s if model.active() else _IDLE_WAIT_S
        if self._replies:
            timeout = max(0.0, min(timeout, self._replies[0].due - time.monotonic()))
        readable, _, _ = select.select([self._master, self._wake_r], [], [], timeout)
        if self._wake_r in readable:
            os.read(self._wake_r, 1024)
        if self._master not in readable:
            return b""
        try:
            return os.read(self._master, 4096)
        except BlockingIOError:
            return b""
        except OSError:
            # EIO: no slave is open. Cannot happen while we hold our own slave fd, but a
            # spinning loop would be worse than missing a byte.
            time.sleep(self.config.tick_s)
            return b""

    def _serve(self, data: bytes) -> None:
        model = self._model
        self._switch_clock()
        model.advance(self._clock())
        for cmd, payload in self._frames(data):
            self._on_frame(cmd, payload)
        tick = model.tick_due()
        if tick or data:
            # Published before any reply is written, so snapshot() is never behind the host.
            self._snapshot = model.snapshot()
        if tick:
            self._call_tick(self._snapshot)
        self._flush_replies()

    def _frames(self, data: bytes) -> list[tuple[int, bytes]]:
        now = time.monotonic()
        if data:
            self._last_rx = now
            return self._parser.feed(data)
        if self._parser.pending and now - self._last_rx > _STALE_PARTIAL_S:
            return self._parser.expire()
        return []

    def _on_frame(self, cmd: int, payload: bytes) -> None:
        model = self._model
        with self._history_lock:
            self._history.append(ReceivedFrame(model.now, cmd, payload, time.monotonic()))
        faults = self.faults
        if faults.silence is Silence.ALL:
            return
        model.advance(self._clock())
        reply = model.handle(cmd, payload)
        if reply is None:
            return
        if faults.silence is Silence.SETS and cmd not in QUERY_COMMANDS:
            return
        reply = self._misreport(cmd, reply, faults)
        frame = encode_frame(cmd, reply)
        if len(frame) - 3 > MAX_REPLY_LEN:
            log.error("firmware reply for 0x%02X too long for pymycobot", cmd)
            return
        self._seq += 1
        heapq.heappush(
            self._replies, _PendingReply(time.monotonic() + faults.reply_delay_s, self._seq, frame)
        )

    def _misreport(self, cmd: int, reply: bytes, faults: FirmwareFaults) -> bytes:
        """The reply with a reading ``faults`` replaces (counted per faults object)."""
        if cmd == Cmd.GET_ANGLES and faults.angles_reading is not None:
            bad = encode_angles(faults.angles_reading)
        elif cmd == Cmd.GET_COORDS and faults.coords_reading is not None:
            c = faults.coords_reading
            bad = b"".join(i16(v * 10) for v in c[:3]) + b"".join(i16(v * 100) for v in c[3:])
        elif cmd == Cmd.GET_GRIPPER_VALUE and faults.gripper_reading is not None:
            bad = u8(faults.gripper_reading)
        else:
            return reply
        if faults is not self._misreport_for:
            self._misreport_for, self._misreported = faults, 0
        if faults.bad_readings is not None and self._misreported >= faults.bad_readings:
            return reply
        self._misreported += 1
        return bad

    def _flush_replies(self) -> None:
        now = time.monotonic()
        while self._replies and self._replies[0].due <= now:
            frame = heapq.heappop(self._replies).frame
            try:
                os.write(self._master, frame)
            except BlockingIOError:
                # The host is not reading and its buffer is full; a UART would drop it too.
                log.debug("firmware: host buffer full, reply dropped")
            except OSError as exc:
                log.debug("firmware: reply write failed: %s", exc)

    def _call_tick(self, snapshot: ArmSnapshot) -> None:
        try:
            self._hooks.on_tick(snapshot)
        except Exception:
            log.exception("world hook on_tick failed")

    def _close_pty(self) -> None:
        for attr in ("_master", "_slave"):
            fd = getattr(self, attr)
            if fd >= 0:
                with contextlib.suppress(OSError):
                    os.close(fd)
                setattr(self, attr, -1)
