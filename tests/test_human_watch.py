"""The robot-phase watch: a person's hand stops the arm; the arm itself and blocks do not."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from assistd.events.human_watch import HumanWatch, corridor_mask
from assistd.geometry.calibration import load_default
from assistd.sim.primitives import Cylinder
from assistd.sim.scenarios import get_scenario
from assistd.sim.scene import SimScene
from assistd.sim.scene_truth import FrameTruth
from assistd.types import Frame


@pytest.fixture(scope="module")
def recorded() -> list[tuple[FrameTruth, Frame]]:
    """Every 4th frame of the demo's first seconds (scenes only go forwards: render once)."""
    scene = SimScene(get_scenario("demo"), seed=3, scale=0.5)
    return [(scene.truth(i), scene.render(i)) for i in range(0, 400, 4)]


def test_the_hand_is_seen_and_a_still_scene_is_clear(
    recorded: list[tuple[FrameTruth, Frame]],
) -> None:
    baseline = next(f for t, f in recorded if not t.hand_visible)
    watch = HumanWatch()
    watch.begin(baseline, corridor=None)
    # Far into a reach the hand covers a good part of the table: the watch must say so.
    reaching = [f for t, f in recorded if t.carrying is not None][:3]
    assert reaching, "the scripted person never carried a block"
    for frame in reaching:
        watch.feed(frame)
    assert not watch.clear()
    # Once the hand has gone, the moved block alone (30 mm tall) is not a person.
    after = [f for t, f in recorded if not t.hand_visible and t.changes_done >= 1][:3]
    assert after
    for frame in after:
        watch.feed(frame)
    assert watch.clear()
    watch.end()
    assert watch.clear() and watch.feed(reaching[0]) == 0.0


@pytest.mark.parametrize("width", [None, 160])
def test_the_arm_inside_its_corridor_is_not_a_person(width: int | None) -> None:
    calibration = load_default()
    scene = SimScene(get_scenario("demo"), seed=3, scale=0.5)
    frame = scene.render(0)
    T_camera_base = np.linalg.inv(calibration.T_base_camera)
    waypoints = [(0.20, 0.0, 0.15), (0.20, 0.0, 0.05)]
    chains = [[(0.0, 0.0, 0.1), *waypoints]]
    corridor = corridor_mask(frame.intrinsics, T_camera_base, chains, width=width)
    assert 0.01 < corridor.mean() < 0.5
    # A stand-in for the arm: a thick cylinder from the base to the first waypoint.
    arm = [Cylinder((0.0, 0.0, 0.1), waypoints[0], 0.03, (60, 60, 60))]
    with_arm = scene.renderer.render(scene.world, arm, frame_number=1)
    watched = HumanWatch(persistence_frames=1)
    watched.begin(frame, corridor)
    watched.feed(with_arm)
    assert watched.clear()
    unmasked = HumanWatch(persistence_frames=1)
    unmasked.begin(frame, None)
    unmasked.feed(with_arm)
    assert not unmasked.clear()


def test_a_corridor_drawn_at_the_watchs_width_covers_the_full_one() -> None:
    """The robot phase draws the corridor at the watch's 160 pixels (16x fewer to fill): it
    must cover what the full-resolution one covers once the watch shrinks that."""
    calibration = load_default()
    intrinsics = calibration.resolve_intrinsics()
    T_camera_base = np.linalg.inv(calibration.T_base_camera)
    chains = [
        [(0.0, 0.0, 0.1), (0.05 * k, 0.02 * k - 0.1, 0.12), (0.2, 0.03 * k - 0.1, 0.04)]
        for k in range(8)
    ]
    full = corridor_mask(intrinsics, T_camera_base, chains)
    small = corridor_mask(intrinsics, T_camera_base, chains, width=160)
    assert small.shape == (120, 160)
    shrunk = cv2.resize(full.astype(np.uint8), (160, 120), interpolation=cv2.INTER_NEAREST) > 0
    assert shrunk.any()
    assert np.count_nonzero(shrunk & ~small) == 0
    assert small.mean() < 1.25 * shrunk.mean()  # and not much more


def test_a_joint_without_a_link_in_view_is_still_a_disc() -> None:
    calibration = load_default()
    intrinsics = calibration.resolve_intrinsics()
    T_camera_base = np.linalg.inv(calibration.T_base_camera)
    alone = corridor_mask(intrinsics, T_camera_base, [[(0.2, 0.0, 0.05)]], width=160)
    behind_the_lens = (0.0, 0.0, 5.0)  # the next joint is out of view: no link drawn
    cut = corridor_mask(intrinsics, T_camera_base, [[(0.2, 0.0, 0.05), behind_the_lens]], width=160)
    assert 200 < np.count_nonzero(alone) < 2000  # a 6 cm radius at about half a metre
    assert np.array_equal(alone, cut)
