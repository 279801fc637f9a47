"""Grounding: pixels ↔ base frame, where each relation lands, and every refusal.

No arm here: plans are grounded against object maps built from known base-frame poses through
the repository's nominal calibration (the camera-to-base transform and the D435i intrinsics
the simulator renders with), so every expected target is computed independently of the code
under test.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from assistd.config import ArmConfig, Config
from assistd.execution.grounded_plan import GroundedPlan, GroundingError, PickTarget, PlaceTarget
from assistd.execution.grounding import Grounder, GroundingSettings
from assistd.execution.table_frame import TableGeometry, clearance_mm
from assistd.geometry.calibration import load_default
from assistd.sim.render import Renderer
from assistd.sim.sensor_noise import NoiseModel
from assistd.sim.true_object_map import observe_world
from assistd.sim.world import Pose2D, World
from assistd.types import (
    Grasp,
    ObjectInstance,
    ObjectMap,
    PickAction,
    PlaceAction,
    Plan,
    Relation,
    WaitAction,
)

CAL = load_default()
K = CAL.resolve_intrinsics()
GEOMETRY = TableGeometry(CAL)
RIGHT = CAL.image_axes_on_table((0.2, 0.0))[0]
IMAGE_RIGHT_YAW = math.atan2(float(RIGHT[1]), float(RIGHT[0]))  # about -94.5° in the base


def grounder(**arm: object) -> Grounder:
    return Grounder.from_config(Config(arm=ArmConfig(**arm)), calibration=CAL)


def instance(
    object_id: int,
    x_mm: float,
    y_mm: float,
    yaw: float = IMAGE_RIGHT_YAW,
    size_mm: tuple[float, float, float] = (30.0, 30.0, 30.0),
    grasp_offset_mm: tuple[float, float] = (0.0, 0.0),
) -> ObjectInstance:
    """An object whose top-face centre is at (x, y) in the base frame, grasp axis at ``yaw``."""
    top = np.array([x_mm, y_mm, size_mm[2]]) / 1000.0
    grasp_at = top + np.array([*grasp_offset_mm, 0.0]) / 1000.0
    cam = CAL.base_to_camera(top)
    grasp_cam = CAL.base_to_camera(grasp_at)
    u, v = K.project(*cam)
    return ObjectInstance(
        id=object_id,
        box=(int(u) - 10, int(v) - 10, int(u) + 10, int(v) + 10),
        mask=np.zeros((K.height, K.width), np.bool_),
        score=1.0,
        anchor=(u, v),
        centroid_cam=(float(cam[0]), float(cam[1]), float(cam[2])),
        size_m=(size_mm[0] / 1000.0, size_mm[1] / 1000.0, size_mm[2] / 1000.0),
        grasp=Grasp(
            point_cam=(float(grasp_cam[0]), float(grasp_cam[1]), float(grasp_cam[2])),
            yaw=GEOMETRY.base_yaw_to_image(grasp_at * 1000.0, yaw),
            opening_m=min(size_mm[:2]) / 1000.0,
        ),
    )


def objects(*items: ObjectInstance) -> ObjectMap:
    return ObjectMap({o.id: o for o in items})


def pick_place(
    target: int, reference: int, relation: Relation = "right", scale: float = 1.0
) -> Plan:
    return Plan(
        reasoning="",
        goal="",
        actions=[
            PickAction(type="pick", target_id=target),
            PlaceAction(
                type="place", reference_id=reference, relative_pos=relation, offset_scale=scale
            ),
        ],
    )


def image_direction(relation: Relation, at_mm: tuple[float, float]) -> np.ndarray:
    right, up = CAL.image_axes_on_table((at_mm[0] / 1000.0, at_mm[1] / 1000.0))
    return {"right": right, "left": -right, "above": up, "below": -up}[relation]


# --- pixels and the base frame ------------------------------------------------------------


def test_pixel_to_base_to_pixel_round_trips_within_a_millimetre() -> None:
    rng = np.random.default_rng(1)
    points = np.column_stack(
        (rng.uniform(90, 260, 200), rng.uniform(-150, 150, 200), rng.uniform(0, 40, 200))
    )
    for p in points:
        (u, v), depth = GEOMETRY.base_mm_to_pixel(p)
        back = GEOMETRY.pixel_to_base_mm(u, v, depth)
        assert np.linalg.norm(back - p) < 1.0
        (u2, v2), _ = GEOMETRY.base_mm_to_pixel(back)
        assert math.hypot(u2 - u, v2 - v) < 0.01
        yaw = float(rng.uniform(-math.pi, math.pi))
        image_yaw = GEOMETRY.base_yaw_to_image(p, yaw)
        cam = CAL.base_to_camera(p / 1000.0)
        again = GEOMETRY.image_yaw_to_base((float(cam[0]), float(cam[1]), float(cam[2])), image_yaw)
        assert abs(math.remainder(again - yaw, 2 * math.pi)) < math.radians(0.1)


def test_rendered_depth_at_a_blocks_anchor_back_projects_onto_its_top_centre() -> None:
    world = World.from_calibration(CAL)
    for i, (x, y) in enumerate([(0.2, -0.05), (0.13, 0.08), (0.24, 0.06), (0.16, -0.12)]):
        world.add_block(str(i), Pose2D(x, y, 0.3 * i))
    frame = Renderer(CAL, noise=NoiseModel.none()).render(world, [])
    observed = observe_world(world, CAL)
    for map_id, obj in observed.map.objects.items():
        u, v = obj.anchor
        depth = frame.depth_m()[round(v), round(u)]
        point = GEOMETRY.pixel_to_base_mm(round(u), round(v), float(depth))
        block = world.block(observed.block_of[map_id])
        # The pixel is rounded (≤ 0.7 px ≈ 0.7 mm here) and depth quantised to 1 mm.
        assert math.dist(point[:2], (block.x * 1000, block.y * 1000)) < 1.5
        assert point[2] == pytest.approx(block.top_z * 1000, abs=1.0)


# --- pick -----------------------------------------------------------------------------------


def test_pick_targets_the_grasp_proposal_at_the_configured_heights() -> None:
    g = grounder(approach_height_mm=90.0, grasp_height_mm=16.0, lift_height_mm=70.0)
    held = instance(0, 210.0, 40.0, grasp_offset_mm=(3.0, -2.0))
    reference = instance(1, 200.0, -40.0)
    grounded = g.ground(pick_place(0, 1), objects(held, reference))
    pick, _ = grounded.pairs()[0]
    assert (pick.x_mm, pick.y_mm) == pytest.approx((213.0, 38.0), abs=1.0)  # the grasp point
    heights = {s.label: s.pose.z for s in pick.steps if s.pose is not None}
    assert heights == pytest.approx({"above": 90.0, "descend": 16.0, "lift": 70.0}, abs=1e-6)
    assert pick.opening_mm == pytest.approx(30.0 + 2 * 2.5)
    # Square: of the two axes 90° apart, the one nearest the preferred yaw (0°).
    assert abs(math.remainder(pick.yaw_deg - math.degrees(IMAGE_RIGHT_YAW), 90.0)) < 0.1
    assert abs(pick.yaw_deg) < 45.0
    assert [s.width_mm for s in pick.steps if s.kind == "open"] == [pick.opening_mm]


def test_the_grasp_axis_leaves_room_for_the_fingers() -> None:
    target = instance(0, 210.0, 40.0, yaw=0.0)
    # Neighbours 35 mm away along base x: closing along x would put a finger into them.
    crowd = [instance(2, 245.0, 40.0, yaw=0.0), instance(3, 175.0, 40.0, yaw=0.0)]
    reference = instance(1, 170.0, -60.0, yaw=0.0)
    seen = objects(target, reference, *crowd)
    pick, place = grounder().ground(pick_place(0, 1, "above"), seen).pairs()[0]
    assert abs(abs(pick.yaw_deg) - 90.0) < 0.1  # closes along y instead
    assert isinstance(pick, PickTarget) and isinstance(place, PlaceTarget)


# --- place ----------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("relation", "scale"),
    [("right", 1.0), ("right", 2.0), ("left", 1.0), ("left", 2.0), ("above", 1.0), ("below", 1.0)],
)
def test_each_relation_lands_where_documented(relation: Relation, scale: float) -> None:
    reference = instance(1, 200.0, 0.0)  # square, facing the image's axes
    held = instance(0, 215.0, 90.0, yaw=IMAGE_RIGHT_YAW + math.radians(20.0))
    # place_snap_deg=0: the literal image direction (the view's perspective makes image-up
    # not quite perpendicular to image-right, which snapping would round off).
    grounded = grounder(place_gap_mm=5.0, place_snap_deg=0.0).ground(
        pick_place(0, 1, relation, scale), objects(held, reference)
    )
    _, place = grounded.pairs()[0]
    u = image_direction(relation, (200.0, 0.0))
    # d = scale · (h_ref + h_obj + gap), h(u) = ½(L|u·a| + W|u·b|) of a footprint with axes
    # a, b: 15 mm for a 30 mm block facing u; image-up is 0.3° off the reference's axis here.
    a = np.array([math.cos(IMAGE_RIGHT_YAW), math.sin(IMAGE_RIGHT_YAW)])
    h = 15.0 * (abs(float(u @ a)) + abs(float(u @ np.array([-a[1], a[0]]))))
    assert h == pytest.approx(15.0, abs=0.1)
    expected = np.array([200.0, 0.0]) + scale * (2 * h + 5.0) * u
    assert (place.x_mm, place.y_mm) == pytest.approx(tuple(expected), abs=0.01)
    assert place.distance_mm == pytest.approx(scale * (2 * h + 5.0), abs=1e-6)
    # The held block is turned by -20° to face the reference, and keeps its printed side up.
    assert math.remainder(place.yaw_deg - grounded.pairs()[0][0].yaw_deg, 90.0) == pytest.approx(
        -20.0, abs=0.01
    )
    assert grounded.final[0].footprint.yaw == pytest.approx(grounded.final[1].footprint.yaw)


def test_the_offset_follows_the_footprints_extent_along_the_direction() -> None:
    turned = IMAGE_RIGHT_YAW + math.radians(30.0)
    reference = instance(1, 200.0, 0.0, yaw=turned)
    held = instance(0, 215.0, 90.0, yaw=turned)
    _, place = (
        grounder(place_snap_deg=0.0)
        .ground(pick_place(0, 1, "right"), objects(held, reference))
        .pairs()[0]
    )
    h = 15.0 * (math.cos(math.radians(30)) + math.sin(math.radians(30)))  # ½(L|cos|+W|sin|)
    assert place.distance_mm == pytest.approx(2 * h + 5.0, abs=1e-6)
    expected = np.array([200.0, 0.0]) + (2 * h + 5.0) * image_direction("right", (200.0, 0.0))
    assert (place.x_mm, place.y_mm) == pytest.approx(tuple(expected), abs=0.05)
    # A narrow object (20 × 40 mm, gripped across its 20 mm side) is aligned with the
    # reference's axis; here that puts its 40 mm side along the direction: h_obj = 20.
    narrow = instance(0, 215.0, 90.0, size_mm=(40.0, 20.0, 30.0))
    square = instance(1, 200.0, 0.0, yaw=IMAGE_RIGHT_YAW + math.pi / 2)
    _, place = grounder().ground(pick_place(0, 1, "right"), objects(narrow, square)).pairs()[0]
    assert place.distance_mm == pytest.approx(15.0 + 20.0 + 5.0, abs=0.01)
    assert place.opening_mm == pytest.approx(20.0 + 5.0)
    # Turned the other way its jaws would close towards the reference: refused.
    reason = grounder().ground_check(pick_place(0, 1), objects(narrow, instance(1, 200.0, 0.0)))
    assert reason is not None and "opening fingers would reach a neighbour" in reason


def test_rows_along_the_table_are_continued_along_the_row_not_the_camera() -> None:
    # A reference square to the table (yaw -90°): 4.5° from the camera's image-right.
    reference = instance(1, 200.0, 0.0, yaw=-math.pi / 2)
    held = instance(0, 215.0, 90.0, yaw=-math.pi / 2)
    plan, seen = pick_place(0, 1), objects(held, reference)
    _, snapped = grounder().ground(plan, seen).pairs()[0]
    assert (snapped.x_mm, snapped.y_mm) == pytest.approx((200.0, -35.0), abs=0.05)
    _, literal = grounder(place_snap_deg=0.0).ground(plan, seen).pairs()[0]
    assert np.array(literal.direction) == pytest.approx(image_direction("right", (200.0, 0.0)))
    assert literal.distance_mm > 35.0  # rotated 4.5° to the direction: reaches further


def test_a_second_pair_is_placed_relative_to_where_the_first_was_put() -> None:
    eq, five, six = instance(0, 200.0, 20.0), instance(1, 230.0, 80.0), instance(2, 170.0, 95.0)
    plan = Plan(
        reasoning="",
        goal="",
        actions=[
            *pick_place(1, 0).actions,
            PickAction(type="pick", target_id=2),
            PlaceAction(type="place", reference_id=1, relative_pos="right", offset_scale=1.0),
        ],
    )
    grounded = grounder().ground(plan, objects(eq, five, six))
    (_, first), (_, second) = grounded.pairs()
    assert (second.x_mm - first.x_mm, second.y_mm - first.y_mm) == pytest.approx(
        (first.x_mm - 200.0, first.y_mm - 20.0), abs=0.05
    )
    assert grounded.final[1].xy == pytest.approx((first.x_mm, first.y_mm))
    assert grounded.moved == {1, 2}


def test_the_first_pair_of_a_grounded_plan_is_answered_from_it(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """The robot phase grounds the plan's first pair on its own right after the whole plan
    (validation): the answer is the whole plan's first pair, the same as grounding it anew."""
    eq, five, six = instance(0, 200.0, 20.0), instance(1, 230.0, 80.0), instance(2, 170.0, 95.0)
    seen = objects(eq, five, six)
    second = [
        PickAction(type="pick", target_id=2),
        PlaceAction(type="place", reference_id=1, relative_pos="right", offset_scale=1.0),
    ]
    whole = Plan(reasoning="r", goal="g", actions=[*pick_place(1, 0).actions, *second])
    first = Plan(reasoning="r", goal="g", actions=pick_place(1, 0).actions)
    fresh = grounder().ground(first, seen)
    remembering = grounder()
    remembering.ground(whole, seen)
    monkeypatch.setattr(remembering, "_ground", lambda *a: pytest.fail("grounded again"))
    answered = remembering.ground(first, seen)
    assert answered.plan is first
    assert answered.targets == fresh.targets
    assert answered.objects == fresh.objects and answered.final == fresh.final
    assert 1 in answered.final and answered.final[2] == answered.objects[2]
    # Not a prefix (the first pair to another side), or the same pair on another map:
    # grounded anew.
    monkeypatch.undo()
    other = Plan(reasoning="r", goal="g", actions=pick_place(1, 0, "above").actions)
    assert remembering.ground(other, seen).targets == grounder().ground(other, seen).targets
    moved = objects(eq, instance(1, 240.0, 80.0), six)
    assert remembering.ground(first, moved).targets != fresh.targets


def test_a_wait_grounds_to_nothing() -> None:
    plan = Plan(
        reasoning="",
        goal="",
        actions=[WaitAction(type="wait", code="no_valid_completion", reason="no result")],
    )
    grounded = grounder().ground(plan, objects(instance(0, 200.0, 0.0)))
    assert isinstance(grounded, GroundedPlan) and not grounded.acts and str(grounded) == "wait"


# --- refusals -------------------------------------------------------------------------------


def refusal(plan: Plan, seen: ObjectMap, **arm: object) -> str:
    reason = grounder(**arm).ground_check(plan, seen)
    assert reason is not None
    with pytest.raises(GroundingError) as excinfo:
        grounder(**arm).ground(plan, seen)
    assert excinfo.value.reason == reason
    return reason


def test_targets_outside_the_envelope_are_refused() -> None:
    seen = objects(instance(0, 210.0, 40.0), instance(1, 200.0, 185.0))
    reason = refusal(pick_place(0, 1, "left"), seen)
    assert reason.startswith("action 2 place(1, left, 1)") and "workspace envelope" in reason
    assert "y -200.0…200.0 mm" in reason
    assert grounder().ground_check(pick_place(0, 1, "right"), seen) is None


def test_targets_out_of_reach_are_refused() -> None:
    # Inside the envelope but 290 mm from the base axis (arm_reach_m = 0.28).
    far = objects(instance(0, 250.0, 131.0), instance(1, 200.0, -40.0))
    reason = refusal(pick_place(0, 1), far)
    assert "action 1 pick(0)" in reason and "beyond the arm's reach of 280 mm" in reason
    # Close to the base the 280 cannot fold far enough to hold a 100 mm tool straight down.
    near = objects(instance(0, 210.0, 40.0), instance(1, 128.0, 40.0, yaw=-math.pi / 2))
    reason = refusal(pick_place(0, 1, "right"), near)
    assert "action 2 place(1, right, 1)" in reason and "out of the arm's reach" in reason


def test_targets_not_clear_of_other_objects_are_refused() -> None:
    held, reference = instance(0, 215.0, 90.0), instance(1, 200.0, 0.0)
    # Something already stands where "right of 1" would go.
    blocker = instance(2, 197.0, -38.0)
    reason = refusal(pick_place(0, 1), objects(held, reference, blocker))
    assert "not clear of object 2" in reason and "overlaps it by" in reason
    # Overlapping its own reference (offset below adjacent).
    reason = refusal(pick_place(0, 1, scale=0.6), objects(held, reference))
    assert "not clear of object 1" in reason
    # Clear for the block, but not for the opening fingers across it.
    finger_blocker = instance(2, 237.0, -35.0)
    reason = refusal(pick_place(0, 1), objects(held, reference, finger_blocker))
    assert "action 2 place" in reason and "opening fingers would reach a neighbour" in reason
    # Boxed in on both axes: no way to open the jaws around it.
    crowd = [
        instance(i + 2, 215 + dx, 90 + dy)
        for i, (dx, dy) in enumerate([(34.0, 0.0), (-34.0, 0.0), (0.0, 34.0), (0.0, -34.0)])
    ]
    reason = refusal(pick_place(0, 1), objects(held, reference, *crowd))
    assert "action 1 pick(0): no grasp axis leaves room for the open fingers" in reason


def test_objects_the_gripper_cannot_take_are_refused() -> None:
    reference = instance(1, 200.0, 0.0)
    wide = instance(0, 215.0, 90.0, size_mm=(58.0, 58.0, 30.0))
    assert "more than their 60 mm" in refusal(pick_place(0, 1), objects(wide, reference))
    flat = instance(0, 215.0, 90.0, size_mm=(30.0, 30.0, 16.0))
    assert "16.0 mm tall" in refusal(pick_place(0, 1), objects(flat, reference))


def test_sequences_one_gripper_cannot_execute_are_refused() -> None:
    seen = objects(instance(0, 215.0, 90.0), instance(1, 200.0, 0.0), instance(2, 230.0, -60.0))
    place = PlaceAction(type="place", reference_id=1, relative_pos="right", offset_scale=1.0)
    wait = WaitAction(type="wait", code="other", reason="x")
    cases = {
        "nothing is held": [place],
        "must be followed by its place: action 2 is a pick": [
            PickAction(type="pick", target_id=0),
            PickAction(type="pick", target_id=2),
            place,
        ],
        "the plan ends with it in the gripper": [PickAction(type="pick", target_id=0)],
        "a wait must stand alone": [wait, PickAction(type="pick", target_id=0), place],
        "object 7 is unknown": [PickAction(type="pick", target_id=7), place],
        "reference 0 is the held object": [
            PickAction(type="pick", target_id=0),
            PlaceAction(type="place", reference_id=0, relative_pos="left", offset_scale=1.0),
        ],
    }
    for expected, actions in cases.items():
        reason = refusal(Plan(reasoning="", goal="", actions=actions), seen)
        assert expected in reason, (expected, reason)


def test_clearance_is_a_signed_gap() -> None:
    square = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
    assert clearance_mm(square, square + np.array([13.0, 0.0])) == pytest.approx(3.0)
    assert clearance_mm(square, square + np.array([8.0, 1.0])) == pytest.approx(-2.0)
    settings = GroundingSettings.from_config(Config())
    assert (settings.finger_clearance_mm, settings.object_clearance_mm) == (2.5, 0.5)
