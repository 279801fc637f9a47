"""The renderer agrees with the camera model, shows the symbols, and is imperfect like a D435i."""

from __future__ import annotations

import math

import cv2
import numpy as np
import numpy.typing as npt
import pytest

from assistd.geometry.calibration import Calibration
from assistd.sim.primitives import Box, Cylinder, Polygon, Sphere
from assistd.sim.render import Renderer, glyph_texture
from assistd.sim.scenarios import suite
from assistd.sim.sensor_noise import NoiseModel
from assistd.sim.typefaces import BlockPrint, choose_print
from assistd.sim.world import BLOCK_COLOR, SYMBOLS, Block, Pose2D, World
from assistd.types import Frame


@pytest.fixture(scope="module")
def noisy(cal: Calibration) -> Renderer:
    return Renderer(cal, seed=7)


@pytest.fixture(scope="module")
def perfect(cal: Calibration) -> Renderer:
    return Renderer(cal, seed=7, noise=NoiseModel.none())


def _scenes(cal: Calibration) -> list[World]:
    """Seeded scenes: scenario worlds, plus loose blocks at random poses, sizes and yaws
    (each in a print of its own)."""
    worlds = [sc.final_world() for sc in suite("sim40", cal)[::5]]
    rng = np.random.default_rng(3)
    for k in range(4):
        world = World.from_calibration(cal)
        world.block_print = choose_print(900 + k)
        for _ in range(8):
            size = float(rng.uniform(0.025, 0.04))
            pose = Pose2D(
                float(rng.uniform(0.08, 0.3)),
                float(rng.uniform(-0.18, 0.18)),
                float(rng.uniform(-math.pi, math.pi)),
            )
            block = Block(0, "0", pose.x, pose.y, pose.yaw, 0.0, size, size)
            others = list(world.blocks.values())
            if any(math.hypot(o.x - block.x, o.y - block.y) < 0.06 for o in others):
                continue
            world.add_block(
                str(rng.choice(list(SYMBOLS))),
                pose,
                size=size,
                height=float(rng.uniform(0.02, 0.035)),
            )
        worlds.append(world)
    return worlds


def _deprojected_top_errors(
    cal: Calibration, frame: Frame, world: World, window: int
) -> list[float]:
    """Per block: |deproject(top-centre pixel, rendered depth) − true top centre|, metres.

    The pixel is the projection of the ground-truth top centre, rounded to a pixel centre;
    its depth is the median of the valid depths in a ``window``×``window`` patch (1 = the pixel
    alone), as grounding code reads a RealSense depth image.
    """
    errors = []
    half = window // 2
    for block in world:
        top = np.array(block.top_centre())
        uv, _ = cal.base_to_pixel(top, frame.intrinsics)
        u, v = round(float(uv[0])), round(float(uv[1]))
        patch = frame.depth[v - half : v + half + 1, u - half : u + half + 1]
        values = patch[patch > 0]
        assert values.size >= max(1, patch.size // 2), f"block {block.id}: no depth at its top"
        depth_m = float(np.median(values)) * frame.depth_scale
        point = cal.pixel_to_base(uv[0], uv[1], depth_m, frame.intrinsics)
        errors.append(float(np.linalg.norm(point - top)))
    return errors


def test_noise_free_top_centre_pixel_deprojects_to_the_block(
    cal: Calibration, perfect: Renderer
) -> None:
    checked = 0
    for world in _scenes(cal):
        frame = perfect.render(world)
        errors = _deprojected_top_errors(cal, frame, world, window=1)
        for block, error in zip(world, errors, strict=True):
            top = np.array(block.top_centre())
            uv, z = cal.base_to_pixel(top, frame.intrinsics)
            u, v = round(float(uv[0])), round(float(uv[1]))
            # Exactly what a perfect camera sees at that pixel: its ray meets the top face.
            on_face = cal.pixel_to_table(u, v, height=block.top_z - world.table_z)
            seen = cal.pixel_to_base(u, v, frame.depth[v, u] * 1e-3, frame.intrinsics)
            assert np.linalg.norm(seen - on_face) < 0.56e-3  # 1 mm depth quantisation only
            # Rounding to the pixel centre moves ≤ 0.71 px, i.e. 0.71·z/f metres.
            assert error < 0.71 * float(z) / frame.intrinsics.fx + 0.56e-3
            checked += 1
    assert checked > 60


def test_top_centre_pixel_deprojects_within_2mm_with_d435i_noise(
    cal: Calibration, noisy: Renderer
) -> None:
    errors: list[float] = []
    n_blocks = 0
    for i, world in enumerate(_scenes(cal)):
        frame = noisy.render(world, frame_number=i)
        errors += _deprojected_top_errors(cal, frame, world, window=5)
        n_blocks += len(world)
    assert n_blocks > 60
    assert max(errors) < 2.0e-3, sorted(errors)[-5:]


def test_depth_noise_follows_the_stereo_model(cal: Calibration) -> None:
    model = NoiseModel(sparse_holes=0.0, blobs_per_frame=0.0)
    renderer = Renderer(cal, seed=1, noise=model)
    empty = World.from_calibration(cal)
    truth = renderer.table_depth_m()
    for rows, cols in ((slice(60, 120), slice(200, 440)), (slice(380, 440), slice(200, 440))):
        z = truth[rows, cols]
        errors = []
        for n in range(3):
            frame = renderer.render(empty, frame_number=n)
            errors.append(frame.depth[rows, cols] * 1e-3 - z)
        err = np.concatenate([e.ravel() for e in errors])
        z_mean = float(z.mean())
        sigma_model = float(model.depth_sigma(z_mean))
        expected = math.sqrt(sigma_model**2 + (1e-3) ** 2 / 12)  # plus 1 mm quantisation
        assert abs(float(err.std()) / expected - 1.0) < 0.1, (z_mean, err.std(), expected)
        assert abs(float(err.mean())) < 1e-4
    # Like a D435i: about 1-2 mm RMS at the working distance, growing with z².
    assert 0.8e-3 < float(model.depth_sigma(0.6)) < 2.0e-3
    assert float(model.depth_sigma(1.2)) == pytest.approx(4 * float(model.depth_sigma(0.6)))


def test_depth_holes_exist_but_are_few(cal: Calibration, noisy: Renderer) -> None:
    for i, world in enumerate(_scenes(cal)[:4]):
        frame = noisy.render(world, frame_number=i)
        hole_fraction = float((frame.depth == 0).mean())
        assert 0.001 < hole_fraction < 0.03, hole_fraction


def test_occlusion_holes_lie_left_of_nearer_surfaces(cal: Calibration) -> None:
    only_shadows = NoiseModel(
        depth_subpixel=0.0, edge_dropout=0.0, sparse_holes=0.0, blobs_per_frame=0.0
    )
    renderer = Renderer(cal, seed=2, noise=only_shadows)
    world = suite("smoke", cal)[0].final_world()
    frame = renderer.render(world)
    holes = frame.depth == 0
    assert holes.sum() > 20
    truth_mm = renderer.table_depth_m() * 1000.0
    raised = (frame.depth > 0) & (frame.depth < truth_mm - 10)  # block pixels
    # Every hole has a nearer (block) pixel a few pixels to its right, on the same row.
    near_right = np.zeros_like(holes)
    for k in range(1, 12):
        near_right[:, :-k] |= raised[:, k:]
    assert np.all(near_right[holes])
    # And a block in the air casts a wider band than one on the table.
    lifted = world.copy()
    for block in lifted:
        block.z += 0.1
    assert (renderer.render(lifted).depth == 0).sum() > 2 * holes.sum()


def _rectified_top(
    cal: Calibration, frame: Frame, block: Block, size: int = 64
) -> npt.NDArray[np.float64]:
    """The block's top face warped back to an upright ``size``×``size`` square."""
    corners = block.corners()[[7, 6, 5, 4]]  # TL, TR, BR, BL of the printed face
    uv, _ = cal.base_to_pixel(corners, frame.intrinsics)
    square = np.array(
        [[-0.5, -0.5], [size - 0.5, -0.5], [size - 0.5, size - 0.5], [-0.5, size - 0.5]],
        np.float32,
    )
    h = cv2.getPerspectiveTransform(uv.astype(np.float32), square)
    top = cv2.warpPerspective(frame.color, h, (size, size), flags=cv2.INTER_LINEAR)
    return cv2.cvtColor(top, cv2.COLOR_BGR2GRAY).astype(np.float64)


def _ncc(a: npt.NDArray[np.float64], b: npt.NDArray[np.float64]) -> float:
    m = 6  # ignore the rim, where the side faces and the table bleed in
    a, b = a[m:-m, m:-m], b[m:-m, m:-m]
    a, b = a - a.mean(), b - b.mean()
    return float((a * b).sum() / math.sqrt((a * a).sum() * (b * b).sum() + 1e-12))


def _templates(block_print: BlockPrint) -> dict[str, npt.NDArray[np.float64]]:
    return {
        s: cv2.cvtColor(
            glyph_texture(s, BLOCK_COLOR, block_print=block_print), cv2.COLOR_BGR2GRAY
        ).astype(np.float64)
        for s in SYMBOLS
    }


def test_every_top_face_reads_as_its_own_symbol(cal: Calibration, noisy: Renderer) -> None:
    checked, exact = 0, 0
    worlds = _scenes(cal)
    assert len({w.block_print.typeface for w in worlds}) >= 6  # several faces, not one
    for i, world in enumerate(worlds):
        frame = noisy.render(world, frame_number=i)
        templates = _templates(world.block_print)
        for block in world:
            top = _rectified_top(cal, frame, block)
            scores = {s: _ncc(top, t) for s, t in templates.items()}
            best = max(scores, key=lambda s: scores[s])
            # Its own template matches best, or all but ties with the best (a compact ÷ on a
            # small far block blurs towards +; real fonts keep their own proportions).
            assert scores[block.symbol] > scores[best] - 0.01, (
                block.symbol,
                world.block_print,
                sorted(scores.items(), key=lambda x: -x[1])[:3],
            )
            assert scores[block.symbol] > 0.6
            # The printed face is not a blank one: a blank face varies only by the ~2 DN noise.
            assert float(top[8:-8, 8:-8].std()) > 6  # a thin "-" is little ink
            checked += 1
            exact += best == block.symbol
    assert checked > 60
    assert exact >= checked - 2


def test_glyphs_differ_from_a_blank_face() -> None:
    blank = np.empty((64, 64, 3), np.uint8)
    blank[:] = BLOCK_COLOR
    for symbol in SYMBOLS:
        glyph = glyph_texture(symbol, BLOCK_COLOR)
        ink = np.abs(glyph.astype(int) - blank.astype(int)).sum(axis=2) > 120
        assert 0.01 < ink[4:-4, 4:-4].mean() < 0.4, symbol
    # 6 and 9 are not each other turned round: the underline tells them apart.
    six, nine = glyph_texture("6", BLOCK_COLOR), glyph_texture("9", BLOCK_COLOR)
    assert np.abs(np.rot90(six, 2).astype(int) - nine.astype(int)).mean() > 5


def test_textures_are_cached_per_print(cal: Calibration, perfect: Renderer) -> None:
    world = suite("demo", cal)[0].final_world()
    serif = world.copy()
    serif.block_print = BlockPrint("Liberation Serif Bold", 0.6)
    a, b = perfect.render(world).color, perfect.render(serif).color
    assert not np.array_equal(a, b)  # the same blocks, printed otherwise
    assert np.array_equal(perfect.render(world).color, a)
    keys = {key[2] for key in perfect._textures}
    assert {world.block_print, serif.block_print} <= keys


def test_exposure_gain_changes_brightness(cal: Calibration, noisy: Renderer) -> None:
    world = suite("demo", cal)[0].final_world()
    base = noisy.render(world, frame_number=5, gain=1.0).color.astype(np.float64)
    for gain in (0.8, 1.15):
        frame = noisy.render(world, frame_number=5, gain=gain).color.astype(np.float64)
        unsaturated = (base < 200) & (base > 20)
        ratio = frame[unsaturated].mean() / base[unsaturated].mean()
        assert ratio == pytest.approx(gain, rel=0.02)
    flicker = Renderer(cal, seed=7, noise=NoiseModel(gain_jitter=0.02))
    means = [flicker.render(world, frame_number=n).color.mean() for n in range(6)]
    assert np.ptp(means) > 0.5


def test_colour_noise_and_determinism(cal: Calibration, noisy: Renderer) -> None:
    world = suite("demo", cal)[0].final_world()
    a = noisy.render(world, frame_number=3)
    b = noisy.render(world, frame_number=3)
    c = noisy.render(world, frame_number=4)
    assert np.array_equal(a.color, b.color) and np.array_equal(a.depth, b.depth)
    diff = a.color.astype(np.float64) - c.color.astype(np.float64)
    assert 1.5 < float(diff.std()) / math.sqrt(2) < 3.0  # σ ≈ 2 DN per frame
    assert not np.array_equal(a.depth, c.depth)


def test_frame_contract(cal: Calibration, noisy: Renderer) -> None:
    frame = noisy.render(World.from_calibration(cal), frame_number=9, timestamp=1.5)
    assert frame.color.shape == (480, 640, 3) and frame.color.dtype == np.uint8
    assert frame.depth.shape == (480, 640) and frame.depth.dtype == np.uint16
    assert frame.depth_scale == 0.001
    assert frame.frame_number == 9 and frame.timestamp == 1.5
    k = frame.intrinsics
    assert abs(k.fx - 615) < 5 and abs(k.fy - 615) < 5
    assert abs(k.ppx - 320) < 5 and abs(k.ppy - 240) < 5


def _pixel_point(cal: Calibration, frame: Frame, point: tuple[float, float, float]) -> np.ndarray:
    uv, _ = cal.base_to_pixel(np.array(point), frame.intrinsics)
    u, v = round(float(uv[0])), round(float(uv[1]))
    return cal.pixel_to_base(u, v, frame.depth[v, u] * frame.depth_scale, frame.intrinsics)


def test_primitives_share_the_z_buffer(cal: Calibration, perfect: Renderer) -> None:
    world = suite("demo", cal)[0].final_world()
    target = world.reading_order(world.blocks_in("work_area"))[0]
    # A box hovering 5 cm above a block hides it; its top face is where it should be.
    box_top = (target.x, target.y, target.top_z + 0.05 + 0.02)
    box = Box((target.x, target.y, target.top_z + 0.06), (0.05, 0.04, 0.02), (40, 40, 200), 0.3)
    frame = perfect.render(world, [box])
    assert np.linalg.norm(_pixel_point(cal, frame, box_top) - box_top) < 1e-3
    uv, _ = cal.base_to_pixel(np.array(box_top))
    u, v = round(float(uv[0])), round(float(uv[1]))
    assert tuple(frame.color[v, u]) != tuple(perfect.render(world).color[v, u])
    # A sphere: the pixel of its centre sees its surface, one radius from the centre.
    centre = (0.2, 0.05, 0.08)
    frame = perfect.render(world, [Sphere(centre, 0.02, (120, 160, 210))])
    hit = _pixel_point(cal, frame, centre)
    assert abs(float(np.linalg.norm(hit - np.array(centre))) - 0.02) < 1.2e-3
    # A cylinder standing on the table: its top cap at the right height.
    frame = perfect.render(
        world, [Cylinder((0.25, -0.15, 0.0), (0.25, -0.15, 0.1), 0.02, (90,) * 3)]
    )
    top = _pixel_point(cal, frame, (0.25, -0.15, 0.1))
    assert np.linalg.norm(top - np.array([0.25, -0.15, 0.1])) < 1e-3
    # A flat polygon under a block does not hide it (z-test), over it does.
    under = Polygon(((0.05, -0.2, 0.01), (0.3, -0.2, 0.01), (0.3, 0.2, 0.01)), (0, 0, 255))
    frame = perfect.render(world, [under])
    point = _pixel_point(cal, frame, target.top_centre())
    assert np.linalg.norm(point - np.array(target.top_centre())) < 1e-3


def test_a_face_seen_edge_on_writes_no_depth_in_front_of_its_block(
    cal: Calibration, perfect: Renderer
) -> None:
    """sim40-02's final scene: one block's side is seen almost edge-on. The outline of a
    rasterised face takes pixels its plane only extrapolates to; there that side's plane lay
    up to 90 mm in front of the block (and its stereo shadow cut a hole in the neighbour's
    top). Nothing in the frame may be nearer than both the bare table there and the nearest
    block corner, to a pixel's worth (5 mm)."""
    world = suite("sim40", cal)[1].final_world()
    assert not world.props  # blocks only: the nearest thing is a block's corner
    frame = perfect.render(world)
    corners = np.vstack([b.corners() for b in world.blocks.values()])
    nearest_m = float(cal.base_to_camera(corners)[:, 2].min())
    depth_m = frame.depth.astype(np.float64) * frame.depth_scale
    table_m = perfect.table_depth_m()
    wrong = (depth_m > 0) & (depth_m < np.minimum(table_m, nearest_m) - 0.005)
    assert not wrong.any(), [(int(u), int(v)) for v, u in zip(*np.nonzero(wrong), strict=True)]
