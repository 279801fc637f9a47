"""Write a scenario's footage as a RealSense recording (.db3) with its ground truth beside it.

``export_scenario`` renders the scene frame by frame straight into
:func:`~assistd.sources.rs_writer.write_recording` (``rs.software_device`` + ``rs.recorder``),
so every replay path — ``RealSenseSource`` with a ``RecordingCamera`` config, the RealSense
Viewer — plays realistic footage of known content. Frame numbers start at 0 and each frame's
device timestamp is its simulated time (``1000 · k / fps`` ms), so the truth's frame numbers
are the ones playback reports.

Size. Sensor noise defeats compression: a 640×480 noisy RGB-D frame takes about 0.7 MB in a
.db3 (20 MB a second at 30 FPS). Tests should export short clips (``seconds``), or smaller
frames: ``scale=0.25`` renders 160×120 directly (intrinsics scaled alike, same geometry) at
about 1/16 the size; a lower ``fps`` also helps.

Ground truth. The :class:`~assistd.sim.scene_truth.SceneTruth` of the exported frames is returned
and written as JSON to :func:`truth_path` (``clip.db3`` → ``clip.truth.json``); read it back
with :func:`load_truth`.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator, Sequence
from pathlib import Path

from assistd.errors import RecordingError
from assistd.geometry.calibration import Calibration, load_default
from assistd.logs import get_logger
from assistd.sim.human import HumanStyle, Step
from assistd.sim.scenarios import get_scenario
from assistd.sim.scene import SimScene
from assistd.sim.scene_events import SceneEvent
from assistd.sim.scene_truth import SceneTruth
from assistd.sim.sensor_noise import NoiseModel
from assistd.sources.rs_writer import write_recording
from assistd.types import Frame

log = get_logger(__name__)


def truth_path(recording: Path) -> Path:
    """Where the ground truth of ``recording`` lives: ``x.db3`` → ``x.truth.json``."""
    return Path(recording).with_suffix(".truth.json")


def load_truth(recording_or_json: Path) -> SceneTruth:
    """The ground truth written next to an exported recording (or the JSON file itself)."""
    path = Path(recording_or_json)
    if path.suffix != ".json":
        path = truth_path(path)
    return SceneTruth.from_json(json.loads(path.read_text(encoding="utf-8")))


def export_scenario(
    scenario_id: str,
    out: Path,
    fps: int = 30,
    seconds: float | None = None,
    seed: int = 0,
    *,
    scale: float = 1.0,
    steps: Sequence[Step] | None = None,
    events: Sequence[SceneEvent] = (),
    style: HumanStyle | None = None,
    noise: NoiseModel | None = None,
    calibration: Calibration | None = None,
) -> SceneTruth:
    """Render ``scenario_id`` to the .db3 file ``out`` and return (and write) its truth.

    ``seconds`` None exports the whole scenario: lead-in, every action, tail idle. ``scale``
    shrinks the frames (0.25 → 160×120); ``steps``, ``events``, ``style`` and ``noise`` are
    passed to :class:`~assistd.sim.scene.SimScene` (distractors, hesitation, flicker…).
    Raises RecordingError for an unusable output path (nothing is rendered then).
    """
    out = Path(out)
    if out.suffix.lower() != ".db3":
        raise RecordingError(f"{out}: recordings are written as .db3")
    if not out.parent.is_dir():
        raise RecordingError(f"{out}: folder {out.parent} does not exist")
    if seconds is not None and not seconds > 0:
        raise ValueError(f"seconds must be positive (got {seconds})")
    cal = calibration or load_default()
    scene = SimScene(
        get_scenario(scenario_id, cal),
        fps=fps,
        seed=seed,
        calibration=cal,
        style=style,
        steps=steps,
        events=events,
        noise=noise,
        scale=scale,
    )
    n_total = scene.n_frames
    assert n_total is not None  # a scene without ``then`` is finite
    n = n_total if seconds is None else max(1, math.floor(seconds * fps + 1e-9))
    write_recording(out, _frames(scene, n), fps)
    truth = scene.truth_range(n)
    truth_path(out).write_text(json.dumps(truth.to_json(), indent=1), encoding="utf-8")
    log.info(
        "sim.exported",
        scenario=scenario_id,
        out=str(out),
        frames=n,
        fps=fps,
        width=scene.intrinsics.width,
        height=scene.intrinsics.height,
        actions=len(truth.actions),
    )
    return truth


def _frames(scene: SimScene, n: int) -> Iterator[Frame]:
    for k in range(n):
        yield scene.render(k)
