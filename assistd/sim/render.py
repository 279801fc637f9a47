"""A pinhole RGB-D renderer of the simulated tabletop, seen by a D435i-like camera.

The camera sits at the calibrated camera-to-base pose (the same files the real robot uses) and
renders BGR colour and aligned z-depth (uint16 millimetres, depth scale 0.001), as a RealSense
pipeline with depth aligned to colour would deliver them.

Speed. The table's colour (wood, tray mat, tape marks, lighting) and depth are computed once;
a frame copies them and rasterises only what sits on the table: every face is a convex planar
polygon filled with ``cv2.fillConvexPoly`` inside its own bounding box, with per-pixel depth
from the face's plane (exact under a pinhole camera) and a z-buffer test; block tops are
textured with ``cv2.warpPerspective`` of a pre-drawn glyph, printed in the world's
:class:`~assistd.sim.typefaces.BlockPrint` (a real font; cached per symbol, colour and print).
Noise comes from banks drawn once and windowed at a random offset per frame, so no full-frame
random numbers are drawn per frame.

Imperfections, after a D435i at 0.5–0.7 m (see :class:`NoiseModel`): Gaussian colour noise,
a per-frame exposure gain, slight optical blur; depth noise σ = s·z²/(f·B) from the stereo
geometry, 1 mm quantisation, missing depth in the stereo occlusion band left of foreground
objects, dropout along depth edges, sparse and blob-shaped holes, and no depth below the
minimum range.

Extra geometry (the scripted hand and forearm, the arm) is passed to :meth:`Renderer.render` as
:class:`Box`, :class:`Cylinder`, :class:`Sphere` and :class:`Polygon` primitives in the base
frame; they share the z-buffer with the table and the blocks.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TypeVar, cast

import cv2
import numpy as np
import numpy.typing as npt

from assistd.geometry.calibration import D435I_COLOR_640X480, Calibration, Rect
from assistd.sim.typefaces import BlockPrint, print_top
from assistd.sim.world import Block, World
from assistd.types import Frame, Intrinsics

FloatArray = npt.NDArray[np.float64]
F32 = npt.NDArray[np.float32]
BGR = tuple[int, int, int]
U8 = npt.NDArray[np.uint8]
_G = TypeVar("_G", bound=np.generic)

DEPTH_SCALE = 0.001
NEAR_M = 0.02
"""Geometry closer than this to the optical centre is clipped away."""

_LIGHT_BASE = np.array([0.35, 0.25, 1.0]) / np.linalg.norm([0.35, 0.25, 1.0])
"""Direction towards the (ceiling) light, base frame: above, slightly from the person's side."""
_AMBIENT, _DIFFUSE = 0.45, 0.55


# --- noise ----------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class NoiseModel:
    """The camera's imperfections; :meth:`none` gives a perfect camera (for geometry tests)."""

    color_sigma: float = 2.0
    """σ of additive colour noise, digital numbers (8-bit)."""
    gain: float = 1.0
    """Default exposure gain (a frame's ``gain`` argument overrides it)."""
    gain_jitter: float = 0.0
    """σ of a random per-frame gain change (auto-exposure flicker), e.g. 0.01."""
    blur_sigma: float = 0.6
    """Optical blur of the colour image, pixels (0 disables)."""
    depth_subpixel: float = 0.08
    """Stereo matching error, pixels RMS (Intel quotes ~0.08 for textured scenes)."""
    depth_focal_px: float = 385.0
    """Depth imager focal length at 640×480."""
    stereo_baseline_m: float = 0.050
    """D435i infrared baseline."""
    min_range_m: float = 0.20
    occlusion_shadows: bool = True
    edge_dropout: float = 0.3
    """Probability that a pixel on a depth discontinuity has no depth."""
    sparse_holes: float = 0.002
    """Fraction of pixels with no depth, scattered."""
    blobs_per_frame: float = 1.0
    """Mean number of small hole blobs (IR-dark or specular spots) per frame."""

    @classmethod
    def none(cls) -> NoiseModel:
        return cls(
            color_sigma=0.0,
            blur_sigma=0.0,
            depth_subpixel=0.0,
            min_range_m=0.0,
            occlusion_shadows=False,
            edge_dropout=0.0,
            sparse_holes=0.0,
            blobs_per_frame=0.0,
        )

    def depth_sigma(self, z: npt.ArrayLike) -> FloatArray:
        """σ of the depth error (metres) at z-depth ``z`` (metres): s·z²/(f·B)."""
        zz = np.asarray(z, dtype=np.float64)
        result: FloatArray = (
            self.depth_subpixel * zz * zz / (self.depth_focal_px * self.stereo_baseline_m)
        )
        return result


# --- primitives -----------------------------------------------------------------------------

Vec3 = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class Box:
    """An oriented box, base frame. ``rotation`` (3×3, columns = box axes) wins over ``yaw``."""

    centre: Vec3
    size: Vec3
    color: BGR
    yaw: float = 0.0
    rotation: tuple[Vec3, Vec3, Vec3] | None = None


@dataclass(frozen=True, slots=True)
class Cylinder:
    """A cylinder between two end points (rendered as a ``sides``-gon prism with caps)."""

    p0: Vec3
    p1: Vec3
    radius: float
    color: BGR
    sides: int = 14


@dataclass(frozen=True, slots=True)
class Sphere:
    """A sphere, shaded per pixel (fingertips, knuckles, joints)."""

    centre: Vec3
    radius: float
    color: BGR


@dataclass(frozen=True, slots=True)
class Polygon:
    """A planar convex polygon, visible from both sides (a palm, a sheet)."""

    vertices: tuple[Vec3, ...]
    color: BGR


@dataclass(frozen=True, slots=True, eq=False)
class TexturedQuad:
    """A planar quadrilateral with an image on its front (a printed marker, a label).

    ``corners`` are the texture's top-left, top-right, bottom-right and bottom-left corners
    in the base frame; the front is the side from which they run clockwise (the texture reads
    upright). It is mapped by the exact plane-to-image homography (``cv2.warpPerspective``,
    area-downsampled first so its edges are anti-aliased), with per-pixel depth from its plane;
    seen from behind it is a plain ``back_color`` plate (None: invisible from behind).
    """

    corners: tuple[Vec3, Vec3, Vec3, Vec3]
    texture: npt.NDArray[np.uint8]
    """H×W×3 BGR or H×W grey, uint8, unlit (shading is applied per face)."""
    back_color: BGR | None = (96, 96, 96)


Primitive = Box | Cylinder | Sphere | Polygon | TexturedQuad


# --- glyphs ---------------------------------------------------------------------------------

_TEXTURE_PX = 64


def glyph_texture(
    symbol: str, face: BGR, size: int = _TEXTURE_PX, block_print: BlockPrint | None = None
) -> npt.NDArray[np.uint8]:
    """The printed top face of a block: the symbol upright, reading left→right, in a real
    font (``block_print``, default :class:`~assistd.sim.typefaces.BlockPrint`); see
    :func:`assistd.sim.typefaces.print_top`."""
    return print_top(symbol, face, block_print, size)


# --- the table ------------------------------------------------------------------------------


def _smooth_noise(
    rng: np.random.Generator,
    x: F32,
    y: F32,
    cell: tuple[float, float],
    extent: tuple[float, float, float, float],
) -> F32:
    """Band-limited noise in table coordinates: a random grid sampled with cubic interpolation."""
    x0, x1, y0, y1 = extent
    nx = int((x1 - x0) / cell[0]) + 4
    ny = int((y1 - y0) / cell[1]) + 4
    grid = rng.standard_normal((ny, nx)).astype(np.float32)
    map_x = ((x - x0) / cell[0] + 1).astype(np.float32)
    map_y = ((y - y0) / cell[1] + 1).astype(np.float32)
    return cast(F32, cv2.remap(grid, map_x, map_y, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT))


def _table_colour(
    px: F32, py: F32, valid: npt.NDArray[np.bool_], regions: dict[str, Rect], seed: int
) -> F32:
    """Wood planks running along base x, a felt tray mat and tape corners (float BGR 0–255)."""
    if not valid.any():  # the camera sees no table at all
        return np.full((*px.shape, 3), 40.0, np.float32)
    rng = np.random.default_rng([seed, 1])
    x = np.where(valid, px, 0).astype(np.float32)
    y = np.where(valid, py, 0).astype(np.float32)
    # Noise grids only over the visible part of the table (fine grids get large otherwise).
    extent = (
        float(x[valid].min()) - 0.05,
        float(x[valid].max()) + 0.05,
        float(y[valid].min()) - 0.05,
        float(y[valid].max()) + 0.05,
    )
    warp = _smooth_noise(rng, x, y, (0.05, 0.02), extent)
    fibre = _smooth_noise(rng, x, y, (0.012, 0.0006), extent)
    blotch = _smooth_noise(rng, x, y, (0.03, 0.03), extent)
    plank_w = 0.14
    plank = np.floor((y + 0.07) / plank_w)
    plank_offset = (np.sin(plank * 12.9898) * 43758.5453) % 1.0  # per-plank pseudo-random
    grain = np.sin(2 * np.pi * (y + 0.004 * warp + plank_offset * 0.01) / 0.0042)
    rings = np.sin(2 * np.pi * (y + 0.02 * warp + plank_offset * 0.05) / 0.031)
    tone = 1.0 + 0.035 * grain + 0.06 * rings + 0.04 * fibre + 0.03 * blotch
    tone *= 0.92 + 0.16 * plank_offset
    seam = np.abs(((y + 0.07) % plank_w) - plank_w / 2) > plank_w / 2 - 0.0012
    tone = np.where(seam, tone * 0.6, tone)
    wood = np.array([68.0, 112.0, 158.0], np.float32)
    colour = tone[..., None].astype(np.float32) * wood

    felt_noise = _smooth_noise(rng, x, y, (0.0008, 0.0008), extent)
    tray = regions["candidate_tray"]
    margin = 0.010
    in_mat = (
        (x > tray.min[0] - margin)
        & (x < tray.max[0] + margin)
        & (y > tray.min[1] - margin)
        & (y < tray.max[1] + margin)
    )
    inner = 0.004
    in_rim = in_mat & ~(
        (x > tray.min[0] - margin + inner)
        & (x < tray.max[0] + margin - inner)
        & (y > tray.min[1] - margin + inner)
        & (y < tray.max[1] + margin - inner)
    )
    felt = np.array([104.0, 88.0, 76.0], np.float32)
    felt_px = felt * (1.0 + 0.05 * felt_noise[..., None])
    colour = np.where(in_mat[..., None], felt_px, colour)
    colour = np.where(in_rim[..., None], felt_px * 0.7, colour)

    # Masking-tape L-marks just outside the work area's corners.
    work = regions["work_area"]
    tape = np.zeros_like(in_mat)
    w, arm, off = 0.008, 0.035, 0.006
    for cx, sx in ((work.min[0] - off, 1), (work.max[0] + off, -1)):
        for cy, sy in ((work.min[1] - off, 1), (work.max[1] + off, -1)):
            ax0, ax1 = sorted((cx - sx * w / 2, cx + sx * arm))
            ay0, ay1 = sorted((cy - sy * w / 2, cy + sy * w / 2))
            tape |= (x > ax0) & (x < ax1) & (y > ay0) & (y < ay1)
            bx0, bx1 = sorted((cx - sx * w / 2, cx + sx * w / 2))
            by0, by1 = sorted((cy - sy * w / 2, cy + sy * arm))
            tape |= (x > bx0) & (x < bx1) & (y > by0) & (y < by1)
    tape_px = np.array([150.0, 208.0, 226.0], np.float32) * (1 + 0.03 * fibre[..., None])
    colour = np.where(tape[..., None], tape_px, colour)

    # A ceiling light above the work area: brighter there, falling off towards the edges.
    cx, cy = work.centre
    r2 = (x - (cx + 0.05)) ** 2 + (y - cy) ** 2
    light = 0.78 + 0.3 * np.exp(-r2 / (2 * 0.3**2))
    colour *= light[..., None]
    colour[~valid] = (40.0, 40.0, 40.0)
    return colour.astype(np.float32)


# --- the renderer ---------------------------------------------------------------------------


@dataclass(slots=True)
class _Target:
    color: npt.NDArray[np.uint8]
    zbuf: F32
    row_lo: int
    row_hi: int


def simulated_intrinsics(calibration: Calibration, intrinsics: Intrinsics | None) -> Intrinsics:
    """The simulated camera's model: the one asked for, else the calibration's, else a D435i's
    colour stream at 640×480 (a render process must answer the same as its renderer).

    The renderer draws an ideal pinhole camera, so any distortion is dropped: its frames then
    say what they are."""
    return (intrinsics or calibration.intrinsics or D435I_COLOR_640X480).undistorted()


class Renderer:
    """Renders a :class:`~assistd.sim.world.World` (plus primitives) as a :class:`Frame`."""

    def __init__(
        self,
        calibration: Calibration,
        *,
        seed: int = 0,
        noise: NoiseModel | None = None,
        intrinsics: Intrinsics | None = None,
    ) -> None:
        self.calibration = calibration
        self.intrinsics = simulated_intrinsics(calibration, intrinsics)
        self.noise = noise if noise is not None else NoiseModel()
        self.seed = seed
        k = self.intrinsics
        self._w, self._h = k.width, k.height
        self._rx = ((np.arange(k.width) - k.ppx) / k.fx).astype(np.float32)
        self._ry = ((np.arange(k.height) - k.ppy) / k.fy).astype(np.float32)
        self._r_cb = calibration.T_camera_base[:3, :3]
        self._t_cb = calibration.T_camera_base[:3, 3]
        self._cam_pos = calibration.camera_position
        self._light_cam = self._r_cb @ _LIGHT_BASE
        self._fx, self._fy, self._ppx, self._ppy = k.fx, k.fy, k.ppx, k.ppy
        self._textures: dict[tuple[str, BGR, BlockPrint], npt.NDArray[np.uint8]] = {}
        n = _TEXTURE_PX
        self._tex_src = {
            n: np.array(
                [[-0.5, -0.5], [n - 0.5, -0.5], [n - 0.5, n - 0.5], [-0.5, n - 0.5]], np.float32
            )
        }
        self._build_static()
        self._build_noise_banks()

    # --- static parts -------------------------------------------------------------------

    def _build_static(self) -> None:
        cal = self.calibration
        uu, vv = np.meshgrid(np.arange(self._w), np.arange(self._h))
        points = cal.pixel_to_table(uu, vv, intrinsics=self.intrinsics)
        valid = np.isfinite(points[..., 0])
        depth = np.full((self._h, self._w), np.inf, np.float32)
        cam = cal.base_to_camera(np.where(valid[..., None], points, 0.0))
        depth[valid] = cam[..., 2][valid].astype(np.float32)
        self._table_depth = depth
        regions = {
            "work_area": cal.workspace.regions.work_area,
            "candidate_tray": cal.workspace.regions.candidate_tray,
        }
        colour = _table_colour(
            points[..., 0].astype(np.float32),
            points[..., 1].astype(np.float32),
            valid,
            regions,
            self.seed,
        )
        # Lens vignetting, baked into the table; blocks get the value at their centre.
        k = self.intrinsics
        r2 = ((uu - k.ppx) / k.width) ** 2 + ((vv - k.ppy) / k.height) ** 2
        self._vignette = (1.0 - 0.35 * r2).astype(np.float32)
        colour *= self._vignette[..., None]
        self._table_color = np.clip(colour, 0, 255).astype(np.uint8)

    def _build_noise_banks(self) -> None:
        rng = np.random.default_rng([self.seed, 2])
        pad = 64
        self._pad = pad
        shape = (self._h + pad, self._w + pad)
        self._color_bank = np.rint(
            rng.standard_normal((*shape, 3)) * self.noise.color_sigma
        ).astype(np.int16)
        nm = self.noise
        sigma_per_z2 = nm.depth_subpixel / (nm.depth_focal_px * nm.stereo_baseline_m)
        self._depth_bank = (rng.standard_normal(shape) * sigma_per_z2).astype(np.float32)
        self._uniform_bank = rng.integers(0, 65536, shape, dtype=np.uint16)

    def _window(self, bank: npt.NDArray[_G], rng: np.random.Generator) -> npt.NDArray[_G]:
        """A frame-sized view of a noise bank at a random offset (no copy, no new draws)."""
        dy, dx = (int(v) for v in rng.integers(0, self._pad, 2))
        return bank[dy : dy + self._h, dx : dx + self._w]

    def table_color(self) -> npt.NDArray[np.uint8]:
        """The noise-free static background (a copy)."""
        return cast(U8, self._table_color.copy())

    def table_depth_m(self) -> F32:
        """The noise-free z-depth of the bare table, metres (inf where the ray misses it)."""
        return cast(F32, self._table_depth.copy())

    # --- one frame ----------------------------------------------------------------------

    def render(
        self,
        world: World,
        primitives: Sequence[Primitive] = (),
        *,
        frame_number: int = 0,
        timestamp: float = 0.0,
        gain: float | None = None,
    ) -> Frame:
        """Render one aligned RGB-D frame; the same inputs give the same frame."""
        rng = np.random.default_rng([self.seed, 3, frame_number])
        target = _Target(self._table_color.copy(), self._table_depth.copy(), self._h, 0)
        blocks = sorted(world.blocks.values(), key=lambda b: b.id)
        for block in blocks:
            self._block_shadow(target, block, world.table_z)
        for block in blocks:
            self._block(target, block, world.block_print)
        for prim in primitives:
            self._primitive(target, prim)
        color = self._finish_color(target.color, rng, gain)
        depth = self._finish_depth(target, rng)
        return Frame(
            color=color,
            depth=depth,
            depth_scale=DEPTH_SCALE,
            intrinsics=self.intrinsics,
            timestamp=timestamp,
            frame_number=frame_number,
        )

    # --- blocks -------------------------------------------------------------------------

    def _texture(self, symbol: str, face: BGR, block_print: BlockPrint) -> npt.NDArray[np.uint8]:
        key = (symbol, face, block_print)
        if key not in self._textures:
            shade = _AMBIENT + _DIFFUSE * float(_LIGHT_BASE[2])
            b, g, r = (min(255, int(v * shade)) for v in face)
            self._textures[key] = print_top(symbol, (b, g, r), block_print, _TEXTURE_PX)
        return self._textures[key]

    def _block(self, target: _Target, block: Block, block_print: BlockPrint) -> None:
        corners = block.corners()
        cam = corners @ self._r_cb.T + self._t_cb
        # Brightness of the lens vignette at the block (baked into the table per pixel).
        top_cam = cam[4:].mean(axis=0)
        u = min(max(int(top_cam[0] / top_cam[2] * self._fx + self._ppx), 0), self._w - 1)
        v = min(max(int(top_cam[1] / top_cam[2] * self._fy + self._ppy), 0), self._h - 1)
        vignette = float(self._vignette[v, u])
        up_n = np.array([0.0, 0.0, 1.0])
        if float(up_n @ (self._cam_pos - corners[4])) > 0:
            texture = self._texture(block.symbol, block.color, block_print)
            top = cam[[7, 6, 5, 4]]  # texture TL, TR, BR, BL = footprint corners 3, 2, 1, 0
            colour = self._face_colour(block.color, up_n, vignette)
            self._face(target, top, self._r_cb @ up_n, colour, texture, vignette)
        right, up = block.axes()
        for i, (nx, ny) in enumerate((-up, right, up, -right)):
            normal = np.array([nx, ny, 0.0])
            if float(normal @ (self._cam_pos - corners[i])) <= 0:
                continue  # back face
            j = (i + 1) % 4
            colour = self._face_colour(block.color, normal, vignette)
            self._face(target, cam[[i, j, j + 4, i + 4]], self._r_cb @ normal, colour)

    def _block_shadow(self, target: _Target, block: Block, table_z: float) -> None:
        """A soft contact shadow on the table, cast along the light (fainter when lifted)."""
        lift = block.z - table_z
        strength = 0.38 * math.exp(-max(lift, 0.0) / 0.08)
        if strength < 0.02:
            return
        corners = block.corners()
        heights = corners[:, 2] - table_z
        flat = corners.copy()
        flat[:, :2] -= np.outer(heights / _LIGHT_BASE[2], _LIGHT_BASE[:2])
        flat[:, 2] = table_z
        uv, z = self._project(flat @ self._r_cb.T + self._t_cb)
        if (z <= NEAR_M).any():
            return
        hull = cv2.convexHull(uv.astype(np.float32)).reshape(-1, 2)
        blur = 3
        x0, y0 = (np.floor(hull.min(axis=0)) - 2 * blur).astype(int)
        x1, y1 = (np.ceil(hull.max(axis=0)) + 2 * blur + 1).astype(int)
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, self._w), min(y1, self._h)
        if x0 >= x1 or y0 >= y1:
            return
        mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
        pts = np.rint((hull - (x0, y0)) * 16).astype(np.int32)
        cv2.fillConvexPoly(mask, pts, 255, cv2.LINE_AA, 4)
        soft = cv2.GaussianBlur(mask, (0, 0), blur / 2).astype(np.float32)
        factor = 1.0 - (strength / 255.0) * soft
        roi = target.color[y0:y1, x0:x1]
        roi[:] = (roi * factor[..., None]).astype(np.uint8)

    def _face_colour(self, colour: BGR, normal: FloatArray, vignette: float = 1.0) -> BGR:
        shade = (_AMBIENT + _DIFFUSE * max(0.0, float(normal @ _LIGHT_BASE))) * vignette
        b, g, r = (min(255, int(c * shade)) for c in colour)
        return (b, g, r)

    # --- primitives ---------------------------------------------------------------------

    def _primitive(self, target: _Target, prim: Primitive) -> None:
        if isinstance(prim, TexturedQuad):
            self._textured_quad(target, prim)
            return
        if isinstance(prim, Sphere):
            self._sphere(target, prim)
            return
        if isinstance(prim, Polygon):
            verts = np.asarray(prim.vertices, dtype=np.float64)
            normal = _newell(verts)
            if float(normal @ (self._cam_pos - verts[0])) < 0:
                normal = -normal  # two-sided: light the side the camera sees
            faces = [(verts, normal)]
        else:
            faces = _box_faces(prim) if isinstance(prim, Box) else _cylinder_faces(prim)
        for verts, normal in faces:
            if float(normal @ (self._cam_pos - verts[0])) <= 0:
                continue  # back face
            colour = self._face_colour(prim.color, normal)
            self._face(target, verts @ self._r_cb.T + self._t_cb, self._r_cb @ normal, colour)

    def _sphere(self, target: _Target, sphere: Sphere) -> None:
        c = self._r_cb @ np.asarray(sphere.centre, dtype=np.float64) + self._t_cb
        r = sphere.radius
        if c[2] - r <= NEAR_M:
            return
        box = np.array(
            [[c[0] + sx * r, c[1] + sy * r, c[2] - r] for sx in (-1, 1) for sy in (-1, 1)]
        )
        box = np.vstack((box, box + np.array([0.0, 0.0, 2 * r])))
        uv, _ = self._project(box)
        x0, y0, x1, y1 = self._roi(uv)
        if x0 >= x1 or y0 >= y1:
            return
        rx = self._rx[x0:x1][None, :].astype(np.float64)
        ry = self._ry[y0:y1][:, None].astype(np.float64)
        a = rx * rx + ry * ry + 1.0
        b = -2.0 * (rx * c[0] + ry * c[1] + c[2])
        disc = b * b - 4.0 * a * (float(c @ c) - r * r)
        hit = disc >= 0
        t = (-b - np.sqrt(np.where(hit, disc, 0.0))) / (2.0 * a)
        zroi = target.zbuf[y0:y1, x0:x1]
        vis = hit & (t > NEAR_M) & (t < zroi)
        if not vis.any():
            return
        nx = (t * rx - c[0]) / r
        ny = (t * ry - c[1]) / r
        nz = (t - c[2]) / r
        lc = self._light_cam
        shade = _AMBIENT + _DIFFUSE * np.maximum(0.0, nx * lc[0] + ny * lc[1] + nz * lc[2])
        colour = np.clip(shade[..., None] * np.asarray(sphere.color, np.float64), 0, 255)
        zroi[vis] = t[vis].astype(np.float32)
        target.color[y0:y1, x0:x1][vis] = colour[vis].astype(np.uint8)
        target.row_lo, target.row_hi = min(target.row_lo, y0), max(target.row_hi, y1)

    def _textured_quad(self, target: _Target, quad: TexturedQuad) -> None:
        verts = np.asarray(quad.corners, dtype=np.float64)
        front = -_newell(verts)  # TL, TR, BR, BL run clockwise seen from the front
        cam = verts @ self._r_cb.T + self._t_cb
        if float(front @ (self._cam_pos - verts[0])) <= 0:
            if quad.back_color is not None:
                colour = self._face_colour(quad.back_color, -front)
                self._face(target, cam, self._r_cb @ -front, colour)
            return
        if float(cam[:, 2].min()) < NEAR_M:
            return  # the homography needs all four corners in front of the camera
        uv, _ = self._project(cam)
        x0, y0, x1, y1 = self._roi(uv)
        if x0 >= x1 or y0 >= y1:
            return
        texture = quad.texture if quad.texture.ndim == 3 else cv2.merge([quad.texture] * 3)
        # Area-downsample to about one texel per pixel: sampling a much finer texture at pixel
        # centres would alias its edges (a marker's corners would snap to whole pixels).
        side_px = float(np.linalg.norm(uv - np.roll(uv, -1, axis=0), axis=1).max())
        h, w = texture.shape[:2]
        scale = min(1.0, 1.2 * side_px / max(h, w))
        if scale < 1.0:
            size = (max(round(w * scale), 2), max(round(h * scale), 2))
            texture = cv2.resize(texture, size, interpolation=cv2.INTER_AREA)
            h, w = texture.shape[:2]
        normal = self._r_cb @ front
        d = float(normal @ cam[0])
        if abs(d) < 1e-9:
            return
        local = uv - (x0, y0)
        mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
        cv2.fillConvexPoly(mask, np.rint(local * 16).astype(np.int32), 1, cv2.LINE_8, 4)
        denom = self._rx[x0:x1][None, :] * np.float32(normal[0])
        denom = denom + self._ry[y0:y1][:, None] * np.float32(normal[1])
        denom += np.float32(normal[2])
        with np.errstate(divide="ignore", invalid="ignore"):
            z = np.float32(d) / denom
        zroi = target.zbuf[y0:y1, x0:x1]
        vis = mask.view(np.bool_)
        vis &= z < zroi
        vis &= z > NEAR_M
        np.copyto(zroi, z, where=vis)
        src = np.array(
            [[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]], np.float32
        )
        homography = cv2.getPerspectiveTransform(src, local.astype(np.float32))
        warped = cv2.warpPerspective(
            texture,
            homography,
            (x1 - x0, y1 - y0),
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_REPLICATE,
        )
        centre = cam.mean(axis=0)
        u = min(max(int(centre[0] / centre[2] * self._fx + self._ppx), 0), self._w - 1)
        v = min(max(int(centre[1] / centre[2] * self._fy + self._ppy), 0), self._h - 1)
        shade = (_AMBIENT + _DIFFUSE * max(0.0, float(front @ _LIGHT_BASE))) * float(
            self._vignette[v, u]
        )
        warped = cv2.convertScaleAbs(warped, alpha=shade)
        np.copyto(target.color[y0:y1, x0:x1], warped, where=vis[..., None])
        target.row_lo, target.row_hi = min(target.row_lo, y0), max(target.row_hi, y1)

    # --- rasterisation ------------------------------------------------------------------

    def _project(self, cam: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Camera-frame points → pixels (the camera model's own projection) and z."""
        return self.intrinsics.project_points(cam), cam[:, 2]

    def _roi(self, uv: FloatArray) -> tuple[int, int, int, int]:
        lo = uv.min(axis=0)
        hi = uv.max(axis=0)
        return (
            max(math.floor(lo[0]), 0),
            max(math.floor(lo[1]), 0),
            min(math.ceil(hi[0]) + 1, self._w),
            min(math.ceil(hi[1]) + 1, self._h),
        )

    def _face(
        self,
        target: _Target,
        cam: FloatArray,
        normal: FloatArray,
        colour: BGR,
        texture: npt.NDArray[np.uint8] | None = None,
        texture_gain: float = 1.0,
    ) -> None:
        """Fill one convex planar polygon (camera-frame vertices, unit normal) with z-test.

        With ``texture``, the 4 vertices are its TL, TR, BR, BL corners and it is mapped by
        the exact plane-to-image homography.
        """
        if float(cam[:, 2].min()) < NEAR_M:
            cam = _clip_near(cam)
            texture = None  # the homography needs the 4 original corners
            if len(cam) < 3:
                return
        uv, _ = self._project(cam)
        x0, y0, x1, y1 = self._roi(uv)
        if x0 >= x1 or y0 >= y1:
            return
        d = float(normal @ cam[0])
        if abs(d) < 1e-9:
            return  # the plane passes through the optical centre: seen edge-on
        local = uv - (x0, y0)
        mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
        cv2.fillConvexPoly(mask, np.rint(local * 16).astype(np.int32), 1, cv2.LINE_8, 4)
        # z-depth of the plane n·X = d along the ray (rx, ry, 1): z = d / (n·r).
        denom = self._rx[x0:x1][None, :] * np.float32(normal[0])
        denom = denom + self._ry[y0:y1][:, None] * np.float32(normal[1])
        denom += np.float32(normal[2])
        with np.errstate(divide="ignore", invalid="ignore"):
            z = np.float32(d) / denom
        zroi = target.zbuf[y0:y1, x0:x1]
        vis = mask.view(np.bool_)
        vis &= z < zroi
        vis &= z > NEAR_M
        np.copyto(zroi, z, where=vis)
        croi = target.color[y0:y1, x0:x1]
        if texture is None:
            np.copyto(croi, np.array(colour, np.uint8), where=vis[..., None])
        else:
            n = texture.shape[0]
            homography = cv2.getPerspectiveTransform(self._tex_src[n], local.astype(np.float32))
            warped = cv2.warpPerspective(
                texture,
                homography,
                (x1 - x0, y1 - y0),
                flags=cv2.INTER_LINEAR,
                borderMode=cv2.BORDER_REPLICATE,
            )
            if texture_gain != 1.0:
                warped = cv2.convertScaleAbs(warped, alpha=texture_gain)
            np.copyto(croi, warped, where=vis[..., None])
        target.row_lo, target.row_hi = min(target.row_lo, y0), max(target.row_hi, y1)

    # --- sensor effects -----------------------------------------------------------------

    def _finish_color(
        self, color: npt.NDArray[np.uint8], rng: np.random.Generator, gain: float | None
    ) -> npt.NDArray[np.uint8]:
        nm = self.noise
        if nm.blur_sigma > 0:
            color = cast(U8, cv2.GaussianBlur(color, (3, 3), nm.blur_sigma))
        g = nm.gain if gain is None else gain
        if nm.gain_jitter > 0:
            g *= 1.0 + nm.gain_jitter * float(rng.standard_normal())
        if nm.color_sigma > 0:
            noise = self._window(self._color_bank, rng)
            return cast(U8, cv2.addWeighted(color, g, noise, 1.0, 0.0, dtype=cv2.CV_8U))
        if g != 1.0:
            return cast(U8, cv2.convertScaleAbs(color, alpha=g))
        return color

    def _finish_depth(self, target: _Target, rng: np.random.Generator) -> npt.NDArray[np.uint16]:
        nm = self.noise
        z = target.zbuf
        # inf (nothing hit) becomes 60 m, never a valid reading, so the arithmetic stays finite.
        zc = np.minimum(z, np.float32(60.0))
        invalid = zc >= np.float32(59.0)
        if nm.min_range_m > 0:
            invalid |= zc < np.float32(nm.min_range_m)
        # Millimetres: 1000·z + σ(z)·N with σ = s·z²/(f·B); the bank is pre-scaled by s/(f·B).
        if nm.depth_subpixel > 0:
            mm = zc * zc
            mm *= self._window(self._depth_bank, rng)
            mm += zc
        else:
            mm = zc.copy()
        mm *= np.float32(1000.0)
        mm += np.float32(0.5)
        np.maximum(mm, np.float32(0.0), out=mm)
        depth = mm.astype(np.uint16)
        lo, hi = max(target.row_lo - 1, 0), min(target.row_hi + 1, self._h)
        if hi > lo and (nm.occlusion_shadows or nm.edge_dropout > 0):
            # Geometry, not noise, decides where stereo fails: use the noise-free depth.
            band = zc[lo:hi]
            disparity = np.float32(self._fx * nm.stereo_baseline_m) / band
            if nm.occlusion_shadows:
                invalid[lo:hi] |= _occluded(disparity)
            if nm.edge_dropout > 0:
                edge = np.zeros(band.shape, np.uint8)
                edge[:, 1:] |= np.abs(np.diff(disparity, axis=1)) > 0.4
                edge[1:, :] |= np.abs(np.diff(disparity, axis=0)) > 0.4
                edge = cv2.dilate(edge, np.ones((2, 2), np.uint8))
                u = self._window(self._uniform_bank, rng)[lo:hi]
                invalid[lo:hi] |= edge.view(np.bool_) & (u < int(nm.edge_dropout * 65536))
        if nm.sparse_holes > 0:
            invalid |= self._window(self._uniform_bank, rng) < int(nm.sparse_holes * 65536)
        if nm.blobs_per_frame > 0:
            blob_mask = invalid.view(np.uint8)
            for _ in range(int(rng.poisson(nm.blobs_per_frame))):
                centre = (int(rng.integers(0, self._w)), int(rng.integers(0, self._h)))
                axes = (int(rng.integers(2, 7)), int(rng.integers(2, 5)))
                angle = float(rng.uniform(0, 180))
                cv2.ellipse(blob_mask, centre, axes, angle, 0, 360, 1, -1)
        np.copyto(depth, np.uint16(0), where=invalid)
        return cast(npt.NDArray[np.uint16], depth)


# --- geometry helpers -----------------------------------------------------------------------


def _newell(verts: FloatArray) -> FloatArray:
    """Unit normal of a planar polygon, right-handed in the vertex order."""
    nxt = np.roll(verts, -1, axis=0)
    n = np.array(
        [
            np.sum((verts[:, 1] - nxt[:, 1]) * (verts[:, 2] + nxt[:, 2])),
            np.sum((verts[:, 2] - nxt[:, 2]) * (verts[:, 0] + nxt[:, 0])),
            np.sum((verts[:, 0] - nxt[:, 0]) * (verts[:, 1] + nxt[:, 1])),
        ]
    )
    norm = float(np.linalg.norm(n))
    return n / norm if norm > 0 else n


def _clip_near(cam: FloatArray) -> FloatArray:
    """Sutherland–Hodgman clip of a polygon to z ≥ NEAR_M (camera frame)."""
    out: list[FloatArray] = []
    n = len(cam)
    for i in range(n):
        a, b = cam[i], cam[(i + 1) % n]
        a_in, b_in = a[2] >= NEAR_M, b[2] >= NEAR_M
        if a_in:
            out.append(a)
        if a_in != b_in:
            t = (NEAR_M - a[2]) / (b[2] - a[2])
            out.append(a + t * (b - a))
    return np.array(out) if out else np.zeros((0, 3))


def _occluded(disparity: F32) -> npt.NDArray[np.bool_]:
    """Pixels the right infrared imager cannot see: the band left of a nearer surface.

    A pixel x is hidden when some pixel x+k (k ≥ 1) has disparity ≥ d(x) + k. The maximum of
    d(x+k) − k over k = 1..64 is built by doubling in 6 whole-image steps instead of a scan.
    """
    h, w = disparity.shape
    reach = np.full((h, w), -np.inf, np.float32)
    reach[:, :-1] = disparity[:, 1:] - 1.0  # k = 1
    span = 1
    while span < 64:
        shifted = np.full((h, w), -np.inf, np.float32)
        shifted[:, :-span] = reach[:, span:] - np.float32(span)
        np.maximum(reach, shifted, out=reach)
        span *= 2
    hidden: npt.NDArray[np.bool_] = (reach > disparity + 0.3) & (disparity > 0)
    return hidden


Face = tuple[FloatArray, FloatArray]
"""Vertices (N×3, base frame) and the outward unit normal."""


def _box_faces(box: Box) -> list[Face]:
    if box.rotation is not None:
        axes = np.asarray(box.rotation, dtype=np.float64)
    else:
        c, s = math.cos(box.yaw), math.sin(box.yaw)
        axes = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    half = np.asarray(box.size, dtype=np.float64) / 2
    signs = np.array([[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)])
    corners = np.asarray(box.centre) + (signs * half) @ axes.T
    # Corner index bits: 4 = +x, 2 = +y, 1 = +z (in the box's own axes).
    quads = [
        ((0, 1, 3, 2), -axes[:, 0]),
        ((4, 5, 7, 6), axes[:, 0]),
        ((0, 1, 5, 4), -axes[:, 1]),
        ((2, 3, 7, 6), axes[:, 1]),
        ((0, 2, 6, 4), -axes[:, 2]),
        ((1, 3, 7, 5), axes[:, 2]),
    ]
    return [(corners[list(q)], n) for q, n in quads]


def _cylinder_faces(cyl: Cylinder) -> list[Face]:
    p0, p1 = np.asarray(cyl.p0, dtype=np.float64), np.asarray(cyl.p1, dtype=np.float64)
    axis = p1 - p0
    length = float(np.linalg.norm(axis))
    if length < 1e-9:
        return []
    axis /= length
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(axis, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    n = max(cyl.sides, 3)
    theta = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = cyl.radius * (np.outer(np.cos(theta), e1) + np.outer(np.sin(theta), e2))
    mid = theta + np.pi / n
    radial = np.outer(np.cos(mid), e1) + np.outer(np.sin(mid), e2)
    bottom, top = p0 + ring, p1 + ring
    faces: list[Face] = [
        (np.array([bottom[i], bottom[(i + 1) % n], top[(i + 1) % n], top[i]]), radial[i])
        for i in range(n)
    ]
    faces.append((bottom, -axis))
    faces.append((top, axis))
    return faces
