"""Ground truth of a simulated scene: what is true of each frame, and of a clip as JSON.

:class:`FrameTruth` describes one frame (hand visible, gesture and phase, world changed,
exposure, scene cut); :class:`SceneTruth` is a clip's frames, gestures and camera events,
round-tripping through JSON (``TRUTH_VERSION``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

from assistd.sim.human_timeline import ActionTruth, Phase
from assistd.sim.world import Pose2D

TRUTH_VERSION = 1


@dataclass(frozen=True, slots=True)
class FrameTruth:
    """What is true of one frame."""

    frame: int
    t: float
    episode: int
    """Index of the scenario in a continuing scene (0 for the first)."""
    scenario_id: str
    hand_visible: bool
    """Any pixel of the person's hand or arm may be in the image (conservative: False
    guarantees none is)."""
    action: int | None
    """The gesture in progress (hand away from rest), by :attr:`ActionTruth.index`."""
    phase: Phase
    carrying: int | None
    """Id of the block in the hand, lifted off the table."""
    world_changed: bool
    """The blocks differ from the previous frame (carried, put down, or a scene cut)."""
    changes_done: int
    """World-changing gestures completed (block put down) up to this frame, all episodes."""
    gain: float
    """Exposure gain relative to the noise model's (steps and flicker)."""
    flicker: bool
    dropout: bool
    scene_cut: bool
    """The first frame of a new scenario: the world was replaced, no hand involved."""


@dataclass(frozen=True)
class SceneTruth:
    """Ground truth of frames ``0 … len(frames) - 1`` of a scene (JSON round-trip)."""

    fps: int
    seed: int
    width: int
    height: int
    scenarios: list[tuple[str, int]]
    """(scenario id, first frame) per episode."""
    events: list[dict[str, Any]]
    actions: list[ActionTruth]
    frames: list[FrameTruth]

    def to_json(self) -> dict[str, Any]:
        return {
            "version": TRUTH_VERSION,
            "fps": self.fps,
            "seed": self.seed,
            "width": self.width,
            "height": self.height,
            "n_frames": len(self.frames),
            "scenarios": [{"id": sid, "start_frame": k} for sid, k in self.scenarios],
            "events": self.events,
            "actions": [asdict(a) for a in self.actions],
            "frames": [asdict(f) for f in self.frames],
        }

    @classmethod
    def from_json(cls, data: dict[str, Any]) -> SceneTruth:
        if data.get("version") != TRUTH_VERSION:
            raise ValueError(f"truth version {data.get('version')!r}, expected {TRUTH_VERSION}")
        return cls(
            fps=int(data["fps"]),
            seed=int(data["seed"]),
            width=int(data["width"]),
            height=int(data["height"]),
            scenarios=[(str(s["id"]), int(s["start_frame"])) for s in data["scenarios"]],
            events=list(data["events"]),
            actions=[_action_from_json(a) for a in data["actions"]],
            frames=[FrameTruth(**f) for f in data["frames"]],
        )


def _action_from_json(data: dict[str, Any]) -> ActionTruth:
    fields = dict(data)
    for key in ("pick", "target", "placed"):
        if fields.get(key) is not None:
            fields[key] = Pose2D(**fields[key])
    if fields.get("hold") is not None:
        fields["hold"] = tuple(fields["hold"])
    return ActionTruth(**fields)
