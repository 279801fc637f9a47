"""The simulated camera: frames of a :class:`~assistd.sim.scene.SimScene` as a FrameSource.

Clock. ``Frame.timestamp`` is the *simulated* clock (frame ``k`` at ``k / fps`` seconds) and
``frame_number`` the sim tick, whatever the pacing. Pacing follows ``SimCamera.speed``:
simulated seconds per wall-clock second, 1 for real time; from :data:`UNPACED_SPEED` up,
frames are rendered as fast as the consumer takes them. Frames are never skipped — the
footage is the same on a fast and a slow machine — so a machine that cannot render at the
asked rate runs the simulated clock slower than asked (logged once per start).

Rendering runs in a child process by default (:mod:`assistd.sim.render_process`; waited on
from a worker thread), else in the worker thread itself: about 15–20 ms a 640×480 frame with
the hand in view, on one core here. A frame is rendered when it is due, so it shows the world
(and the arm) as they are at that moment.

Continuity. For the daemon, the scripted person never stops: after the configured scenario's
actions and an idle period the scene cuts to the next scenario of a seeded sequence from its
suite (see :func:`~assistd.sim.scenarios.scenario_stream`). ``continuous=False`` ends the stream
(``EndOfStream``) after the one scenario. ``stop()`` then ``start()`` resumes the same clock,
so a restarted capture stage never sees frame numbers or timestamps go back.
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import replace

from assistd.config import SimCamera
from assistd.errors import ConfigError, EndOfStream, SourceError
from assistd.geometry.calibration import Calibration, load_default
from assistd.logs import get_logger
from assistd.sim.human import HumanStyle
from assistd.sim.render_process import RenderProcess
from assistd.sim.scenarios import scenario_stream
from assistd.sim.scene import SimScene
from assistd.types import Frame

log = get_logger(__name__)

UNPACED_SPEED = 1000.0
"""``speed`` at and above which frames are not paced at all."""
_MAX_LAG_S = 1.0
"""Wall seconds behind schedule after which the pacing clock is re-anchored (no bursts)."""


class SimSource:
    """A :class:`~assistd.sources.base.FrameSource` over the simulated workspace."""

    def __init__(
        self,
        config: SimCamera,
        *,
        calibration: Calibration | None = None,
        continuous: bool = True,
        style: HumanStyle | None = None,
        scene: SimScene | None = None,
    ) -> None:
        """``scene`` replaces the one built from ``config`` (whose fps and speed still apply
        to pacing); ``style`` defaults to a person seeded by ``config.seed``."""
        self._config = config
        self._calibration = calibration
        self._continuous = continuous
        self._style = style
        self._scene = scene
        self._owns_scene = scene is None
        """A scene passed in is the caller's, render process and all (eval reuses one)."""
        self._next = 0
        self._started = False
        self._anchor: tuple[float, float] | None = None
        """(wall monotonic time, simulated time) that pacing counts from."""
        self._behind_logged = False

    def __str__(self) -> str:
        return f"Sim({self._config.scenario})"

    @property
    def scene(self) -> SimScene:
        """The scene being rendered (built by :meth:`start`)."""
        if self._scene is None:
            raise SourceError(f"{self}: no scene before start()")
        return self._scene

    def ensure_scene(self) -> SimScene:
        """Build the scene now (start() would), for parts bound to it before the first frame:
        the emulated arm's world hooks and rendering."""
        if self._scene is None:
            self._scene = self._build()
        return self._scene

    @property
    def next_frame(self) -> int:
        return self._next

    # --- FrameSource ------------------------------------------------------------------------

    async def start(self) -> None:
        if self._scene is None:
            self._scene = await asyncio.to_thread(self._build)
        self._started = True
        self._anchor = None
        self._behind_logged = False
        log.info(
            "source.started",
            source=str(self),
            fps=self._scene.fps,
            speed=self._config.speed,
            width=self._scene.intrinsics.width,
            height=self._scene.intrinsics.height,
            next_frame=self._next,
        )

    async def read(self) -> Frame:
        if not self._started or self._scene is None:
            raise SourceError(f"{self}: read() before start() or after stop()")
        scene = self._scene
        k = self._next
        n = scene.n_frames
        if n is not None and k >= n:
            raise EndOfStream(f"{self}: end of scenario after {n} frames")
        await self._when_due(scene.time(k))
        frame = await asyncio.to_thread(scene.render, k)
        self._next = k + 1
        return frame

    async def stop(self) -> None:
        """Stop delivering; the scene and its clock are kept for a later start()."""
        if self._started:
            log.info("source.stopped", source=str(self), frames=self._next)
        self._started = False

    def close(self) -> None:
        """End the render process of a scene this source built, if it has one (for good: no
        start() after)."""
        renderer = self._scene.renderer if self._scene is not None and self._owns_scene else None
        if isinstance(renderer, RenderProcess):
            renderer.close()

    # --- internals ----------------------------------------------------------------------------

    def _build(self) -> SimScene:
        cfg = self._config
        cal = self._calibration or load_default()
        stream = scenario_stream(cfg.scenario, cfg.seed, cal)
        try:
            first = next(stream)
        except KeyError as exc:
            raise ConfigError(
                f"camera.scenario = {cfg.scenario!r}: {exc.args[0]} (a scenario id such as "
                "'demo' or 'sim40-07-sub-solvable', or a suite: sim40, smoke, demo)"
            ) from exc
        style = self._style or HumanStyle.person(cfg.seed)
        if cfg.person_wait_s is not None:
            style = replace(style, tail_s=cfg.person_wait_s)
        renderer = RenderProcess(cal, seed=cfg.seed) if cfg.render_process else None
        return SimScene(
            first,
            fps=cfg.fps,
            seed=cfg.seed,
            calibration=cal,
            style=style,
            renderer=renderer,
            then=stream if self._continuous else None,
            block_font=cfg.block_font,
        )

    async def _when_due(self, t: float) -> None:
        speed = self._config.speed
        if speed >= UNPACED_SPEED:
            return
        now = time.monotonic()
        if self._anchor is None:
            self._anchor = (now, t)
            return
        wall0, t0 = self._anchor
        due = wall0 + (t - t0) / speed
        if due > now:
            await asyncio.sleep(due - now)
        elif now - due > _MAX_LAG_S:
            # Rendering cannot keep up with this speed: restart the schedule here rather than
            # deliver a burst; the simulated clock simply runs slower than asked.
            if not self._behind_logged:
                log.warning(
                    "sim.behind_schedule",
                    source=str(self),
                    speed=speed,
                    behind_s=round(now - due, 3),
                )
                self._behind_logged = True
            self._anchor = (now, t)
