"""Seeded simulator scenes with ground truth, and the scores of a parse against it.

Used by ``assistd bench segment`` and by the perception tests. The scene set covers what the
parser must survive (see :func:`scene_set`): the task's own scenes (an expression with 2–8 mm
gaps and a tray of candidates), rows of touching or 2–3 mm-apart blocks, blocks rotated to any
yaw, packed clutter of 12 or more blocks, and frames that lost a large share of their depth.

Ground truth comes from the world, not from the renderer's pixels: each block's visible
silhouette is drawn far to near (painter's order, exact for cubes resting on a table), so
instance masks can be scored by IoU; block top centres are compared in the robot base frame.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass, field, replace
from typing import Literal

import cv2
import numpy as np
import numpy.typing as npt

from assistd.geometry.calibration import Calibration
from assistd.sim.primitives import Box
from assistd.sim.render import Renderer
from assistd.sim.scenarios import suite
from assistd.sim.sensor_noise import NoiseModel
from assistd.sim.world import SYMBOLS, Block, Pose2D, World
from assistd.types import Frame, Intrinsics, Mask, ObjectMap

I32 = npt.NDArray[np.int32]
SceneKind = Literal["expression", "touching", "rotated", "clutter", "dropout", "occluded"]

IOU_MATCH = 0.5
"""A detection and a block match when their masks overlap with IoU ≥ 0.5 (so at most once)."""


@dataclass(frozen=True, eq=False)
class Scene:
    """One rendered frame of a known world."""

    name: str
    kind: SceneKind
    world: World
    frame: Frame
    dropout_fraction: float = 0.0
    occluded: frozenset[int] = frozenset()
    """Blocks with a quarter or more of their glyph hidden (their symbol must not be read)."""
    partly_hidden: frozenset[int] = frozenset()
    """Blocks with a little of their glyph hidden (read or not, never misread)."""


# --- worlds ---------------------------------------------------------------------------------


def _reading(world: World) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64], float]:
    right = np.array(world.reading_dir, dtype=np.float64)
    up = np.array([-right[1], right[0]])
    return right, up, math.atan2(right[1], right[0])


def _attempts(world: World, count: int, most: int) -> Iterator[int]:
    """``range(most)``, cut short once ``world`` holds ``count`` blocks (checked before each)."""
    return itertools.takewhile(lambda _: len(world) < count, range(most))


def _try_add(world: World, symbol: str, pose: Pose2D) -> bool:
    """Add a block unless it would interpenetrate another (then leave the world as it was)."""
    block = world.add_block(symbol, pose)
    if any(block.id in pair for pair in world.overlapping(tolerance=1e-5)):
        del world.blocks[block.id]
        return False
    return True


def touching_row(
    calibration: Calibration, rng: np.random.Generator, gap_mm: tuple[float, float]
) -> World:
    """A row of 6–7 blocks across the work area, ``gap_mm`` apart, nearly upright."""
    world = World.from_calibration(calibration)
    right, up, yaw0 = _reading(world)
    centre = np.array(calibration.workspace.regions.work_area.centre)
    n = int(rng.integers(6, 8))
    along = -0.5 * n * 0.032
    for _ in range(n):
        p = centre + right * (along + 0.015) + up * rng.normal(0.0, 0.0008)
        yaw = yaw0 + math.radians(rng.uniform(-3.0, 3.0))
        # Small yaw turns a square's corner into the gap: retry a touch further along.
        for extra in (0.0, 0.0005, 0.001, 0.002):
            pose = Pose2D(float(p[0] + right[0] * extra), float(p[1] + right[1] * extra), yaw)
            if _try_add(world, str(rng.choice(SYMBOLS)), pose):
                break
        along += 0.030 + rng.uniform(*gap_mm) / 1000.0
    # A second row behind the first, touching it, makes blocks meet along both image axes.
    for block in list(world.blocks.values())[: n // 2]:
        p = np.array((block.x, block.y)) + up * (0.030 + rng.uniform(*gap_mm) / 1000.0)
        _try_add(world, str(rng.choice(SYMBOLS)), Pose2D(float(p[0]), float(p[1]), block.yaw))
    return world


def rotated_blocks(calibration: Calibration, rng: np.random.Generator, count: int = 9) -> World:
    """Blocks at any yaw, spread over the work area and the tray, a few millimetres apart."""
    world = World.from_calibration(calibration)
    for _ in _attempts(world, count, 400):
        pose = Pose2D(
            float(rng.uniform(0.095, 0.26)),
            float(rng.uniform(-0.15, 0.15)),
            float(rng.uniform(-math.pi, math.pi)),
        )
        near = any(math.hypot(b.x - pose.x, b.y - pose.y) < 0.046 for b in world)
        if not near:
            _try_add(world, str(rng.choice(SYMBOLS)), pose)
    return world


def clutter(calibration: Calibration, rng: np.random.Generator, count: int = 14) -> World:
    """12+ blocks in small touching clusters (pairs and triples sharing a yaw) and singles."""
    world = World.from_calibration(calibration)
    for _ in _attempts(world, count, 600):
        x, y = float(rng.uniform(0.09, 0.265)), float(rng.uniform(-0.16, 0.16))
        yaw = float(rng.uniform(-math.pi, math.pi))
        c, s = math.cos(yaw), math.sin(yaw)
        step = 0.030 + float(rng.uniform(0.0, 0.003))
        for k in _attempts(world, count, int(rng.integers(1, 4))):
            pose = Pose2D(x + k * step * c, y + k * step * s, yaw + math.radians(rng.normal(0, 2)))
            _try_add(world, str(rng.choice(SYMBOLS)), pose)
    return world


def occluding_cards(world: World, rng: np.random.Generator, count: int) -> list[Box]:
    """Thin dark cards held 12 mm above ``count`` blocks, each over half or more of the
    glyph: a stand-in for a fingertip or a sheet of paper."""
    chosen = rng.choice(sorted(world.blocks), size=min(count, len(world)), replace=False)
    cards: list[Box] = []
    for block_id in chosen.tolist():
        block = world.block(block_id)
        right, up = block.axes()
        side = float(rng.choice([-1.0, 1.0]))
        along = right if rng.random() < 0.5 else up
        shift = side * block.size * float(rng.uniform(0.35, 0.5))
        centre = np.array([block.x, block.y]) + along * shift
        cards.append(
            Box(
                centre=(float(centre[0]), float(centre[1]), block.top_z + 0.012),
                size=(block.size * 0.9, block.size * 0.9, 0.003),
                color=(60, 60, 70),
                yaw=block.yaw,
            )
        )
    return cards


def glyph_cover(
    calibration: Calibration, intrinsics: Intrinsics, world: World, cards: Sequence[Box]
) -> dict[int, float]:
    """Per block, the share of its glyph zone (the middle 60 % of its top, by side) that
    the cards hide in the image."""
    k = intrinsics
    hidden = np.zeros((k.height, k.width), np.uint8)
    for card in cards:
        c, s = math.cos(card.yaw), math.sin(card.yaw)
        hx, hy, hz = (v / 2 for v in card.size)
        corners = np.array(
            [
                [sx * hx, sy * hy, dz]
                for dz in (-hz, hz)
                for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))
            ]
        )
        rotated = corners @ np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
        uv, _ = calibration.base_to_pixel(rotated + np.array(card.centre), intrinsics)
        hull = cv2.convexHull(np.rint(uv).astype(np.int32))
        cv2.fillConvexPoly(hidden, hull, 1)
    cover: dict[int, float] = {}
    for block in world:
        zone = np.zeros_like(hidden)
        poly = top_face_polygon(calibration, intrinsics, block, shrink=0.6)
        cv2.fillConvexPoly(zone, np.rint(poly).astype(np.int32), 1)
        area = int(zone.sum())
        cover[block.id] = float((zone & hidden).sum()) / area if area else 0.0
    return cover


# --- frames ---------------------------------------------------------------------------------


def dropout_mask(
    rng: np.random.Generator, shape: tuple[int, int], fraction: float
) -> npt.NDArray[np.bool_]:
    """Blob-shaped holes over about ``fraction`` of the image (an IR-dark frame), as the
    simulator's :class:`~assistd.sim.scene_events.Dropout` makes them."""
    coarse = rng.standard_normal((6, 8)).astype(np.float32)
    smooth = cv2.resize(coarse, (shape[1], shape[0]), interpolation=cv2.INTER_CUBIC)
    mask: npt.NDArray[np.bool_] = smooth < float(np.quantile(smooth, fraction))
    return mask


def with_dropout(frame: Frame, rng: np.random.Generator, fraction: float) -> Frame:
    depth = frame.depth.copy()
    depth[dropout_mask(rng, depth.shape[:2], fraction)] = 0
    return replace(frame, depth=depth)


def scene_set(
    calibration: Calibration,
    *,
    seed: int = 0,
    expressions: int = 40,
    touching: int = 6,
    rotated: int = 6,
    clutter_scenes: int = 6,
    dropouts: int = 8,
    occluded: int = 4,
    noise: NoiseModel | None = None,
) -> list[Scene]:
    """The seeded scene set: ``sim40`` final states, then the hard cases, then dropouts,
    then scenes where cards hide some glyphs.

    Dropout scenes re-render earlier worlds with a new noise seed and remove 30–50 % of the
    depth in blobs, so whole blocks lose all of their depth.
    """
    rng = np.random.default_rng([seed, 5])
    renderer = Renderer(calibration, seed=seed, noise=noise)
    scenes: list[Scene] = []
    number = 0

    def add(name: str, kind: SceneKind, world: World) -> None:
        nonlocal number
        frame = renderer.render(world, frame_number=number)
        scenes.append(Scene(name, kind, world, frame))
        number += 1

    for sc in suite("sim40", calibration)[:expressions]:
        add(sc.id, "expression", sc.final_world())
    for i in range(touching):
        gap = (0.0, 0.6) if i % 2 == 0 else (2.0, 3.0)
        add(f"touching-{i}", "touching", touching_row(calibration, rng, gap))
    for i in range(rotated):
        add(f"rotated-{i}", "rotated", rotated_blocks(calibration, rng))
    for i in range(clutter_scenes):
        add(f"clutter-{i}", "clutter", clutter(calibration, rng, count=12 + i % 4))
    sources = [s for s in scenes if s.kind != "expression"] + scenes[:expressions]
    for i in range(dropouts):
        base = sources[(i * 5) % len(sources)]
        fraction = float(rng.uniform(0.3, 0.5))
        frame = with_dropout(renderer.render(base.world, frame_number=number), rng, fraction)
        number += 1
        scenes.append(Scene(f"dropout-{i}-{base.name}", "dropout", base.world, frame, fraction))
    for i in range(occluded):
        world = rotated_blocks(calibration, rng) if i % 2 else clutter(calibration, rng, 12)
        cards = occluding_cards(world, rng, 3)
        frame = renderer.render(world, cards, frame_number=number)
        number += 1
        cover = glyph_cover(calibration, frame.intrinsics, world, cards)
        hidden = frozenset(b for b, f in cover.items() if f >= 0.25)
        partly = frozenset(b for b, f in cover.items() if 0 < f < 0.25)
        scenes.append(Scene(f"occluded-{i}", "occluded", world, frame, 0.0, hidden, partly))
    return scenes


# --- ground truth ---------------------------------------------------------------------------


def block_labels(calibration: Calibration, intrinsics: Intrinsics, world: World) -> I32:
    """Label image: ``block.id + 1`` where the block is the visible surface, 0 elsewhere."""
    k = intrinsics
    labels = np.zeros((k.height, k.width), np.int32)
    cam_pos = calibration.camera_position
    blocks = sorted(
        world, key=lambda b: -float(np.linalg.norm(np.array([b.x, b.y, b.z]) - cam_pos))
    )
    for block in blocks:
        for face in _visible_faces(block, cam_pos):
            uv, z = calibration.base_to_pixel(face, intrinsics)
            if (z <= 0).any():
                continue
            pts = np.rint(uv * 16).astype(np.int32)
            cv2.fillConvexPoly(labels, pts, block.id + 1, cv2.LINE_8, 4)
    return labels


def _visible_faces(block: Block, cam_pos: npt.NDArray[np.float64]) -> list[npt.NDArray[np.float64]]:
    corners = block.corners()
    faces = [corners[4:]]  # the top; the camera is always above the blocks here
    right, up = block.axes()
    for i, (nx, ny) in enumerate((-up, right, up, -right)):
        normal = np.array([nx, ny, 0.0])
        if float(normal @ (cam_pos - corners[i])) > 0:
            j = (i + 1) % 4
            faces.append(corners[[i, j, j + 4, i + 4]])
    return faces


def top_face_polygon(
    calibration: Calibration, intrinsics: Intrinsics, block: Block, shrink: float = 1.0
) -> npt.NDArray[np.float64]:
    """The block's top face (scaled about its centre by ``shrink``) in pixels, 4×2."""
    top = block.corners()[4:]
    centre = top.mean(axis=0)
    uv, _ = calibration.base_to_pixel(centre + (top - centre) * shrink, intrinsics)
    return uv


# --- scores ---------------------------------------------------------------------------------


@dataclass
class SceneScore:
    name: str
    kind: str
    blocks: int
    detections: int
    matched: int
    ious: list[float] = field(default_factory=list)
    grasp_errors_m: list[float] = field(default_factory=list)
    """Per matched block: |grasp point − true top centre| in the base frame."""
    matches: dict[int, int] = field(default_factory=dict)
    """Object-map ID (or detection index) → block id."""


def match_masks(masks: Sequence[Mask], labels: I32) -> dict[int, tuple[int, float]]:
    """Detection index → (block id, IoU) for every pair with IoU ≥ :data:`IOU_MATCH`."""
    block_ids, block_areas = np.unique(labels, return_counts=True)
    areas = dict(zip(block_ids.tolist(), block_areas.tolist(), strict=True))
    out: dict[int, tuple[int, float]] = {}
    for index, mask in enumerate(masks):
        hits, counts = np.unique(labels[mask], return_counts=True)
        area = int(np.count_nonzero(mask))
        best: tuple[int, float] | None = None
        for label, inter in zip(hits.tolist(), counts.tolist(), strict=True):
            if label == 0:
                continue
            iou = inter / (area + areas[label] - inter)
            if iou >= IOU_MATCH and (best is None or iou > best[1]):
                best = (label - 1, iou)
        if best is not None:
            out[index] = best
    return out


def score_map(scene: Scene, object_map: ObjectMap, calibration: Calibration) -> SceneScore:
    """Recall, precision, mask IoU and grasp error of one parse against the scene's world."""
    labels = block_labels(calibration, scene.frame.intrinsics, scene.world)
    visible = set((np.unique(labels[labels > 0]) - 1).tolist())
    ids = object_map.ids()
    matched = match_masks([object_map[i].mask for i in ids], labels)
    score = SceneScore(scene.name, scene.kind, len(visible), len(ids), len(matched))
    for index, (block_id, iou) in matched.items():
        obj = object_map[ids[index]]
        block = scene.world.block(block_id)
        grasp_base = calibration.camera_to_base(np.asarray(obj.grasp.point_cam))
        score.ious.append(iou)
        score.grasp_errors_m.append(float(np.linalg.norm(grasp_base - block.top_centre())))
        score.matches[obj.id] = block_id
    return score


@dataclass(frozen=True)
class Summary:
    scenes: int
    blocks: int
    detections: int
    matched: int
    recall: float
    precision: float
    mean_iou: float
    grasp_error_mm_mean: float
    grasp_error_mm_p95: float
    grasp_error_mm_max: float


def summarise(scores: Iterable[SceneScore]) -> Summary:
    rows = list(scores)
    blocks = sum(s.blocks for s in rows)
    detections = sum(s.detections for s in rows)
    matched = sum(s.matched for s in rows)
    ious = [v for s in rows for v in s.ious]
    errors_mm = np.array([v * 1000 for s in rows for v in s.grasp_errors_m], dtype=np.float64)
    empty = errors_mm.size == 0
    return Summary(
        scenes=len(rows),
        blocks=blocks,
        detections=detections,
        matched=matched,
        recall=matched / blocks if blocks else 1.0,
        precision=matched / detections if detections else 1.0,
        mean_iou=float(np.mean(ious)) if ious else 0.0,
        grasp_error_mm_mean=math.nan if empty else float(errors_mm.mean()),
        grasp_error_mm_p95=math.nan if empty else float(np.percentile(errors_mm, 95)),
        grasp_error_mm_max=math.nan if empty else float(errors_mm.max()),
    )
