"""The scripted person: enters from the person's side (the image top), grasps, carries, places,
leaves completely; the ground truth says exactly when the hand is in view and what changed."""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np
import numpy.typing as npt
import pytest

from assistd.geometry.calibration import Calibration
from assistd.sim.human import Hover, HumanStyle, Move
from assistd.sim.human_geometry import PINCH_BELOW_TOP_M, HandPose, arm_primitives
from assistd.sim.human_plan import plan_human
from assistd.sim.primitives import Box, Cylinder, Primitive, Sphere
from assistd.sim.render import Renderer
from assistd.sim.scenario import Scenario
from assistd.sim.scenarios import get_scenario
from assistd.sim.scene import SimScene, scaled_intrinsics
from assistd.sim.scene_truth import FrameTruth
from assistd.sim.sensor_noise import NoiseModel
from assistd.sim.visibility import ViewTest
from assistd.sim.world import Block, Pose2D, World

Mask = npt.NDArray[np.bool_]
PLACEMENT_TOLERANCE_M = 0.005  # 5σ of the default 1 mm placement noise
PLACEMENT_TOLERANCE_RAD = math.radians(8.0)


@pytest.fixture(scope="module")
def demo() -> Scenario:
    return get_scenario("demo")  # the paper's case: "2+" stands, the person adds "3" and "="


def _poses(world: World) -> dict[int, tuple[float, float, float, float]]:
    return {b.id: (b.x, b.y, b.z, b.yaw) for b in world}


def _hand_pixels(scene: SimScene, frame: int) -> Mask:
    """Pixels where the rendered frame differs from the same world rendered without the hand."""
    got = scene.render(frame)
    bare = scene.renderer.render(scene.world, (), frame_number=frame)
    return np.asarray((got.color != bare.color).any(axis=2) | (got.depth != bare.depth))


@dataclass
class Run:
    scene: SimScene
    truth: list[FrameTruth]
    hand: list[Mask]
    poses: list[dict[int, tuple[float, float, float, float]]]
    initial: World


@pytest.fixture(scope="module")
def run(demo: Scenario) -> Run:
    """Every frame of the demo scenario, noise-free at 320×240 and 10 FPS (the hand moves at
    most a few centimetres a frame), with the hand's pixels and the block poses per frame."""
    scene = SimScene(demo, fps=10, seed=5, scale=0.5, noise=NoiseModel.none())
    initial = scene.world.copy()
    assert scene.n_frames is not None
    truth, hand, poses = [], [], []
    for k in range(scene.n_frames):
        hand.append(_hand_pixels(scene, k))
        truth.append(scene.truth(k))
        poses.append(_poses(scene.world))
    return Run(scene, truth, hand, poses, initial)


# --- visibility -------------------------------------------------------------------------


def test_truth_says_exactly_when_hand_pixels_exist(run: Run) -> None:
    shown = [bool(m.any()) for m in run.hand]
    said = [t.hand_visible for t in run.truth]
    # Never a hand pixel where the truth says there is none: that is what I⁻/I⁺ tests need.
    assert not [k for k, (s, v) in enumerate(zip(said, shown, strict=True)) if v and not s]
    # The converse is conservative only at the edge of the image: a sub-pixel sliver.
    actions = run.scene.actions()
    assert len(actions) == 2
    for a in actions:
        assert a.first_visible_frame is not None and a.last_visible_frame is not None
        frames = range(a.first_visible_frame, a.last_visible_frame + 1)
        assert all(said[k] for k in frames)
        blank = [k for k in frames if not shown[k]]
        assert set(blank) <= {a.first_visible_frame, a.last_visible_frame}, blank
        # Hidden before it enters and after it leaves, and the frame numbers match the times.
        assert a.visible_from_t is not None and a.visible_until_t is not None
        assert not said[a.first_visible_frame - 1] and not said[a.last_visible_frame + 1]
        assert a.first_visible_frame - 1 < a.visible_from_t * 10 <= a.first_visible_frame
        assert a.last_visible_frame <= a.visible_until_t * 10 < a.last_visible_frame + 1
    assert not said[0] and not said[-1] and not shown[-1]


def test_hand_enters_and_leaves_through_the_top_edge(run: Run) -> None:
    h = run.hand[0].shape[0]
    for a in run.scene.actions():
        assert a.first_visible_frame is not None and a.last_visible_frame is not None
        for k in (a.first_visible_frame + 1, a.last_visible_frame - 1):
            rows = np.flatnonzero(run.hand[k].any(axis=1))
            assert rows.size and rows[0] == 0, f"frame {k}: the arm does not touch the top edge"
            assert rows[-1] < 0.45 * h, f"frame {k}: reaches row {rows[-1]} of {h} already"
        # In between it comes down to the block: the hand covers (or frames) the pick point.
        assert a.grasp_t is not None and a.pick is not None
        k = round(a.grasp_t * 10) - 1
        (u, v), _ = run.scene.calibration.base_to_pixel(
            (a.pick.x, a.pick.y, 0.03), run.scene.intrinsics
        )
        ys, xs = np.nonzero(run.hand[k])
        assert float(np.min(np.hypot(xs - u, ys - v))) < 6.0


def test_noisy_frames_without_the_hand_equal_the_hand_free_render(demo: Scenario) -> None:
    """With sensor noise: the frame just before the hand shows equals the no-hand render."""
    scene = SimScene(demo, fps=10, seed=5, scale=0.5)
    a = scene.actions()[0]
    assert a.first_visible_frame is not None
    before = a.first_visible_frame - 1
    assert scene.truth(before).phase == "reach"  # the arm is on its way, out of view
    for k in (before, a.first_visible_frame):
        got = scene.render(k)
        bare = scene.renderer.render(scene.world, (), frame_number=k)
        same = np.array_equal(got.color, bare.color) and np.array_equal(got.depth, bare.depth)
        assert same == (k == before)


# --- what the hand does to the world ------------------------------------------------------


def test_move_carries_the_block_lifted_and_puts_it_at_the_target(run: Run, demo: Scenario) -> None:
    table = run.scene.world.table_z
    for a in run.scene.actions():
        assert a.block_id is not None and a.grasp_t is not None and a.release_t is not None
        assert a.target is not None and a.pick is not None and a.world_changed
        carried = [k for k, t in enumerate(run.truth) if t.carrying == a.block_id]
        assert carried, "the block is never in hand"
        heights = [run.poses[k][a.block_id][2] - table for k in carried]
        assert max(heights) == pytest.approx(HumanStyle().carry_lift_m, abs=1e-3)
        for k in carried:  # the block hangs from the grip, where the fingers pinch it
            state = run.scene.hand_at(k / 10)
            assert state.pose is not None
            x, y, z, _ = run.poses[k][a.block_id]
            gx, gy, gz = state.pose.grip
            assert (x, y) == pytest.approx((gx, gy), abs=1e-9)
            assert z + 0.03 - PINCH_BELOW_TOP_M == pytest.approx(gz, abs=1e-9)
        before = run.poses[carried[0] - 1][a.block_id]
        assert before[:2] == pytest.approx((a.pick.x, a.pick.y), abs=1e-9)
        after = run.poses[carried[-1] + 1][a.block_id]
        assert after[2] == table
        assert math.hypot(after[0] - a.target.x, after[1] - a.target.y) < PLACEMENT_TOLERANCE_M
        assert abs(after[3] - a.target.yaw) < PLACEMENT_TOLERANCE_RAD
        assert a.placed is not None and after[:2] == pytest.approx((a.placed.x, a.placed.y))
    final = run.scene.world
    assert final.read() == demo.expression == "2+3="
    moved = {a.block_id for a in run.scene.actions()}
    start, end = _poses(run.initial), _poses(final)
    assert {i: p for i, p in end.items() if i not in moved} == {
        i: p for i, p in start.items() if i not in moved
    }
    assert not final.overlapping()


def test_truth_of_changes_follows_the_world(run: Run) -> None:
    for k in range(1, len(run.truth)):
        moved = run.poses[k] != run.poses[k - 1]
        assert run.truth[k].world_changed == moved, k
    done = [t.changes_done for t in run.truth]
    assert done[0] == 0 and done[-1] == 2 and done == sorted(done)
    for a in run.scene.actions():
        assert a.release_t is not None
        k = math.ceil(a.release_t * 10)
        assert done[k] == done[k - 1] + 1


def test_hover_distractor_changes_nothing(cal: Calibration, demo: Scenario) -> None:
    work = cal.workspace.regions.work_area
    steps = [Hover(at=work.centre, hold_s=1.2)]
    scene = SimScene(demo, fps=10, seed=2, scale=0.25, noise=NoiseModel.none(), steps=steps)
    start = _poses(scene.world)
    assert scene.n_frames is not None
    seen = []
    for k in range(scene.n_frames):
        pixels = _hand_pixels(scene, k)
        truth = scene.truth(k)
        assert truth.hand_visible or not pixels.any()
        assert not truth.world_changed and truth.changes_done == 0 and truth.carrying is None
        if truth.phase == "hold":
            assert pixels.any(), "the hand hovers out of sight"
        seen.append(bool(pixels.any()))
    assert _poses(scene.world) == start
    (a,) = scene.actions()
    assert a.kind == "hover" and not a.world_changed and a.block_id is None
    assert a.hold is not None and a.hold[1] - a.hold[0] == pytest.approx(1.2)
    assert any(seen) and not seen[0] and not seen[-1]


@pytest.mark.parametrize("where", ["reach", "carry"])
def test_hesitation_holds_the_hand_still_over_the_table(demo: Scenario, where: str) -> None:
    action = demo.actions[0]
    steps = [Move(action.block_id, action.target, hesitate_s=1.4, hesitate_at=where)]  # type: ignore[arg-type]
    scene = SimScene(demo, fps=10, seed=1, scale=0.25, noise=NoiseModel.none(), steps=steps)
    (a,) = scene.actions()
    assert a.hold is not None and a.hold[1] - a.hold[0] == pytest.approx(1.4)
    assert a.grasp_t is not None and a.visible_from_t is not None
    if where == "reach":
        assert a.visible_from_t < a.hold[0] < a.hold[1] < a.grasp_t
    else:
        assert a.release_t is not None and a.grasp_t < a.hold[0] < a.hold[1] < a.release_t
    held = range(math.ceil(a.hold[0] * 10), math.floor(a.hold[1] * 10) + 1)
    assert len(held) >= 13
    frames = [scene.render(k) for k in held]
    truths = [scene.truth(k) for k in held]
    assert all(t.hand_visible and t.phase == "hold" for t in truths[1:-1])
    assert all(t.world_changed is False for t in truths[1:])
    # Perfectly still (noise-free): consecutive frames are identical while it holds.
    for f0, f1 in itertools.pairwise(frames):
        assert np.array_equal(f0.color, f1.color) and np.array_equal(f0.depth, f1.depth)
    # …and the hand stands far above the table in depth, the cue the monitor can use.
    bare = scene.renderer.render(scene.world, (), frame_number=held[0])
    hand = frames[0].depth != bare.depth
    assert hand.any()
    lifted = bare.depth[hand].astype(float) - frames[0].depth[hand].astype(float)
    assert np.median(lifted) > 40  # mm nearer the camera than the table/blocks behind it


# --- timing ---------------------------------------------------------------------------------


def _grip_path(scene: SimScene, t0: float, t1: float, dt: float) -> npt.NDArray[np.float64]:
    points = []
    for t in np.arange(t0, t1, dt):
        pose = scene.hand_at(float(t)).pose
        assert pose is not None
        points.append(pose.grip)
    return np.array(points)


def test_motion_is_smooth_and_human_paced(demo: Scenario) -> None:
    style = HumanStyle()
    scene = SimScene(demo, fps=30, style=style)
    actions = scene.actions()
    for a in actions:
        assert 3.0 < a.end_t - a.start_t < 8.0
        dt = 1e-3
        path = _grip_path(scene, a.start_t, a.end_t, dt)
        v = np.linalg.norm(np.diff(path, axis=0), axis=1) / dt
        acc = np.linalg.norm(np.diff(path, n=2, axis=0), axis=1) / dt**2
        assert 0.5 < v.max() < 2.0  # m/s: a brisk but human reach
        assert acc.max() < 15.0  # m/s²: no jumps anywhere, keyframes included
        assert v[0] < 0.01 and v[-1] < 0.05  # starts and ends at rest
    gap = actions[1].start_t - actions[0].end_t
    assert style.idle_s[0] <= gap <= style.idle_s[1]
    assert actions[0].start_t == pytest.approx(style.lead_in_s)
    assert scene.n_frames == math.ceil((actions[-1].end_t + style.tail_s) * 30 - 1e-9)
    # Speeds are configurable: a slower person takes longer for the same moves.
    slow = SimScene(demo, fps=30, style=replace(style, reach_speed_m_s=0.25))
    for fast_a, slow_a in zip(actions, slow.actions(), strict=True):
        assert slow_a.end_t - slow_a.start_t > 1.3 * (fast_a.end_t - fast_a.start_t)


def test_scenes_are_reproducible_from_the_seed(demo: Scenario) -> None:
    a = SimScene(demo, fps=10, seed=4, scale=0.25)
    b = SimScene(demo, fps=10, seed=4, scale=0.25)
    c = SimScene(demo, fps=10, seed=5, scale=0.25)
    assert a.actions() == b.actions()
    assert [x.start_t for x in a.actions()] != [x.start_t for x in c.actions()]
    k = a.actions()[0].first_visible_frame
    assert k is not None
    fa, fb = a.render(k + 5), b.render(k + 5)
    assert np.array_equal(fa.color, fb.color) and np.array_equal(fa.depth, fb.depth)


# --- the person's build ----------------------------------------------------------------------


def test_either_hand_enters_from_the_persons_side(demo: Scenario) -> None:
    """A right hand's shoulder is at the person's right: image left (and a left one's right)."""
    crossing = {}
    handedness: Literal["right", "left"]
    for handedness in ("right", "left"):
        style = HumanStyle(handedness=handedness)
        scene = SimScene(demo, fps=10, scale=0.5, noise=NoiseModel.none(), style=style)
        a = scene.actions()[0]
        assert a.first_visible_frame is not None
        rows, cols = np.nonzero(_hand_pixels(scene, a.first_visible_frame + 2))
        assert rows.min() == 0
        crossing[handedness] = float(cols[rows == 0].mean())
    assert crossing["left"] > crossing["right"] + 30, crossing


def test_rest_pose_in_view_is_refused(cal: Calibration, demo: Scenario) -> None:
    view = ViewTest(cal, cal.resolve_intrinsics())
    style = HumanStyle(rest=(0.2, 0.0, 0.1))
    with pytest.raises(ValueError, match="in the camera's view"):
        plan_human(demo.initial_world(), [], view, style=style)
    with pytest.raises(ValueError, match="no block 99"):
        plan_human(demo.initial_world(), [Move(99, Pose2D(0.1, 0.0))], view)


def test_view_test_is_conservative_for_every_pose(cal: Calibration) -> None:
    """Random hand poses over and beyond the table: no pixel ever where the test says none."""
    renderer = Renderer(cal, noise=NoiseModel.none())
    view = ViewTest(cal, renderer.intrinsics)
    world = World.from_calibration(cal)
    bare = renderer.render(world)
    rng = np.random.default_rng(0)
    verdicts = []
    for _ in range(30):
        x, y, z = rng.uniform((0.1, -0.3, 0.02), (0.9, 0.3, 0.25))
        grip = (float(x), float(y), float(z))
        prims = arm_primitives(HandPose(grip, float(rng.random())), HumanStyle())
        frame = renderer.render(world, prims)
        shown = bool(((frame.color != bare.color).any(axis=2) | (frame.depth != bare.depth)).any())
        said = view.visible(prims)
        assert said or not shown, grip
        verdicts.append((said, shown))
    assert (True, True) in verdicts and (False, False) in verdicts


def test_view_test_is_tight_at_the_image_edge(cal: Calibration) -> None:
    """A sphere sliding out over the top edge, and a long cylinder lying across the image
    with both ends outside it (only its hull is in view): the test says visible exactly
    when pixels appear, give or take its one-pixel margin."""
    intrinsics = scaled_intrinsics(cal.resolve_intrinsics(), 0.5)
    renderer = Renderer(cal, noise=NoiseModel.none(), intrinsics=intrinsics)
    view = ViewTest(cal, intrinsics)
    world = World.from_calibration(cal)
    bare = renderer.render(world)
    w = intrinsics.width

    def at(u: float, v: float, height: float) -> tuple[float, float, float]:
        x, y, z = cal.pixel_to_table(u, v, height=height, intrinsics=intrinsics)
        return (float(x), float(y), float(z))

    def sphere(v: float) -> list[Primitive]:
        return [Sphere(at(w / 2, v, 0.05), 0.01, (120, 150, 200))]

    def rod(v: float) -> list[Primitive]:
        return [Cylinder(at(-80, v, 0.05), at(w + 80, v, 0.05), 0.004, (120, 150, 200))]

    for shape in (sphere, rod):
        said, shown = [], []
        for v in np.arange(-14.0, 3.0, 0.5):
            prims = shape(float(v))
            frame = renderer.render(world, prims)
            diff = (frame.color != bare.color).any(axis=2) | (frame.depth != bare.depth)
            said.append(view.visible(prims))
            shown.append(bool(diff.any()))
        assert all(s or not p for s, p in zip(said, shown, strict=True)), shape.__name__
        assert not said[0] and shown[-1]
        # The verdict flips at most 2 px (4 steps) before the first pixel shows.
        assert 0 <= shown.index(True) - said.index(True) <= 4, (shape.__name__, said, shown)


# --- other code sharing the world -------------------------------------------------------------


def test_others_may_change_the_world_and_draw_between_frames(demo: Scenario) -> None:
    scene = SimScene(demo, fps=10, scale=0.25, noise=NoiseModel.none())
    ticks: list[float] = []
    scene.add_before_frame(ticks.append)
    arm = Box((0.05, 0.0, 0.15), (0.04, 0.04, 0.3), (90, 90, 90))
    scene.add_primitive_source(lambda t: [arm] if t >= 0.5 else [])
    f0 = scene.render(4)
    f1 = scene.render(5)
    assert ticks == [0.4, 0.5]
    assert (f0.depth != f1.depth).sum() > 50  # the "arm" appeared
    # The robot moves the block the person has just put down: the person never undoes it.
    first = scene.actions()[0]
    assert first.block_id is not None and first.release_t is not None
    placed = math.ceil(first.release_t * 10) + 1
    scene.render(placed)
    aside = Pose2D(0.22, 0.12, 0.0)
    with scene.lock:
        scene.world.move_block(first.block_id, aside)
    end = scene.n_frames
    assert end is not None
    for k in range(placed + 1, end, 3):
        scene.render(k)
    assert scene.world.block(first.block_id).pose == aside
    assert scene.world.read() == "2+="
    with pytest.raises(ValueError, match="only advance"):
        scene.render(3)


def test_a_block_taken_away_before_the_grasp_is_not_teleported(demo: Scenario) -> None:
    scene = SimScene(demo, fps=10, scale=0.25, noise=NoiseModel.none())
    a = scene.actions()[0]
    assert a.block_id is not None and a.grasp_t is not None and a.target is not None
    scene.render(1)
    with scene.lock:
        block: Block = scene.world.block(a.block_id)
        away = Pose2D(block.x, block.y + 0.08, block.yaw)
        scene.world.move_block(a.block_id, away)
    for k in range(2, math.ceil(a.end_t * 10) + 1):
        scene.render(k)
    assert scene.world.block(a.block_id).pose == away  # the hand closed on air
    assert scene.missed == [a.index]
