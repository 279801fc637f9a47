"""What the renderer keeps between frames changes no frame: the table with its blocks, each
layer (the arm), and the pixel-by-pixel z-test of thin faces give the frames of drawing
everything again, densely, in one list."""

from __future__ import annotations

import math

import numpy as np
import pytest

import assistd.sim.render as render_module
from assistd.geometry.calibration import Calibration
from assistd.sim.primitives import Box, Cylinder, Polygon, Primitive, Sphere
from assistd.sim.render import Renderer
from assistd.sim.scenarios import suite
from assistd.sim.world import World
from assistd.types import Frame


def _arm(swing: float) -> list[Primitive]:
    """An arm-like chain over the table: links seen along diagonals, joints, a gripper."""
    base = np.array([0.0, 0.0, 0.02])
    elbow = base + np.array([0.08 * math.cos(swing), 0.08 * math.sin(swing), 0.16])
    wrist = elbow + np.array([0.12, -0.05 + 0.1 * swing, -0.06])
    tool = wrist + np.array([0.0, 0.0, -0.07])

    def v(p: np.ndarray) -> tuple[float, float, float]:
        return (float(p[0]), float(p[1]), float(p[2]))

    return [
        Cylinder(v(base), v(elbow), 0.022, (200, 200, 205)),
        Cylinder(v(elbow), v(wrist), 0.018, (190, 190, 200)),
        Cylinder(v(wrist), v(tool), 0.012, (60, 60, 60)),
        Sphere(v(elbow), 0.025, (40, 40, 40)),
        Sphere(v(wrist), 0.02, (40, 40, 40)),
        Box(v(tool), (0.05, 0.02, 0.03), (30, 30, 30), yaw=swing),
    ]


def _hand(x: float) -> list[Primitive]:
    return [
        Sphere((x, 0.05, 0.09), 0.012, (120, 150, 210)),
        Polygon(((x, 0.02, 0.1), (x + 0.06, 0.02, 0.12), (x + 0.06, 0.09, 0.12)), (110, 140, 200)),
    ]


def _frames(cal: Calibration) -> list[tuple[World, list[Primitive], list[Primitive]]]:
    """A block moving, the arm moving and still, the hand in view and gone: (world, the
    hand, the arm) per frame."""
    world = suite("sim40", cal)[0].final_world()
    moved = world.copy()
    block = next(iter(moved.blocks.values()))
    block.x += 0.01
    block.z += 0.03  # lifted: its shadow changes too
    return [
        (world, [], _arm(0.3)),
        (world, [], _arm(0.3)),
        (world, _hand(0.25), _arm(0.3)),
        (moved, _hand(0.24), _arm(0.3)),
        (moved, [], _arm(0.5)),
        (moved, [], _arm(0.5)),
        (world, [], _arm(0.5)),
    ]


def _same(a: Frame, b: Frame) -> bool:
    return np.array_equal(a.color, b.color) and np.array_equal(a.depth, b.depth)


def _count_calls(monkeypatch: pytest.MonkeyPatch, renderer: Renderer, method: str) -> list[int]:
    """A list that grows by one each time ``renderer``'s ``method`` runs (it still runs)."""
    calls: list[int] = []
    real = getattr(renderer, method)
    monkeypatch.setattr(renderer, method, lambda *a: calls.append(1) or real(*a))
    return calls


def test_cached_world_and_layers_give_the_frames_of_drawing_everything(
    cal: Calibration, monkeypatch: pytest.MonkeyPatch
) -> None:
    cached = Renderer(cal, seed=5)
    drawn = _count_calls(monkeypatch, cached, "_block")
    blocks_per_frame = []
    for n, (world, hand, arm) in enumerate(_frames(cal)):
        before = len(drawn)
        layered = cached.render(world, hand, frame_number=n, layers=[arm])
        blocks_per_frame.append(len(drawn) - before)
        flat = Renderer(cal, seed=5).render(world, hand + arm, frame_number=n)
        assert _same(layered, flat), f"frame {n} differs"
    # The table and blocks were drawn again only when a block moved (frames 0, 3 and 6).
    assert [b > 0 for b in blocks_per_frame] == [True, False, False, True, False, False, True]


def test_thin_faces_z_tested_pixel_by_pixel_match_the_dense_test(
    cal: Calibration, monkeypatch: pytest.MonkeyPatch
) -> None:
    sparse = Renderer(cal, seed=5)
    calls = _count_calls(monkeypatch, sparse, "_depth_test_sparse")
    frames = [sparse.render(w, h + a, frame_number=n) for n, (w, h, a) in enumerate(_frames(cal))]
    assert calls, "no face took the pixel-by-pixel path"
    monkeypatch.setattr(render_module, "_SPARSE_MIN_PX", 10**9)  # every face dense
    dense = Renderer(cal, seed=5)
    for n, (world, hand, arm) in enumerate(_frames(cal)):
        assert _same(frames[n], dense.render(world, hand + arm, frame_number=n)), f"frame {n}"
