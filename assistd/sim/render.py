"""A pinhole RGB-D renderer of the simulated tabletop, seen by a D435i-like camera.

It renders BGR colour and aligned z-depth (uint16 mm, scale 0.001) from the calibrated
camera-to-base pose, as a RealSense pipeline with depth aligned to colour would deliver them:
the static table once, then per frame the blocks and extra :mod:`~assistd.sim.primitives`,
convex faces filled in a shared z-buffer, then the :mod:`~assistd.sim.sensor_noise`. How and
why it is fast, and the imperfections modelled: docs/simulator.md. Over 400 lines because
:class:`Renderer` is one rasteriser whose methods share its camera state and z-buffer target.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import astuple, dataclass
from typing import Any, cast

import cv2
import numpy as np
import numpy.typing as npt

from assistd.geometry.calibration import D435I_COLOR_640X480, Calibration
from assistd.sim.faces import box_faces, cylinder_faces, newell_normal
from assistd.sim.primitives import BGR, Box, Polygon, Primitive, Sphere, TexturedQuad
from assistd.sim.sensor_noise import NoiseModel, SensorNoise
from assistd.sim.table_texture import table_colour
from assistd.sim.typefaces import BlockPrint, print_top
from assistd.sim.world import Block, World
from assistd.types import Frame, Intrinsics

FloatArray = npt.NDArray[np.float64]
F32 = npt.NDArray[np.float32]
U8 = npt.NDArray[np.uint8]

DEPTH_SCALE = 0.001
NEAR_M = 0.02
"""Geometry closer than this to the optical centre is clipped away."""
_EXTRAPOLATE_M = 0.005
"""How far beyond its vertices' depths a face's outline pixels may lie (see _depth_test)."""
_SPARSE_MIN_PX = 400
"""A face's box of more pixels than this, under a quarter covered, is z-tested pixel by pixel."""

_LIGHT_BASE = np.array([0.35, 0.25, 1.0]) / np.linalg.norm([0.35, 0.25, 1.0])
"""Direction towards the (ceiling) light, base frame: above, slightly from the person's side."""
_AMBIENT, _DIFFUSE = 0.45, 0.55


# --- glyphs ---------------------------------------------------------------------------------

_TEXTURE_PX = 64


def glyph_texture(
    symbol: str, face: BGR, size: int = _TEXTURE_PX, block_print: BlockPrint | None = None
) -> npt.NDArray[np.uint8]:
    """The printed top face of a block: the symbol upright, reading left→right, in a real
    font (``block_print``, default :class:`~assistd.sim.typefaces.BlockPrint`); see
    :func:`assistd.sim.typefaces.print_top`."""
    return print_top(symbol, face, block_print, size)


def _warp(
    texture: npt.NDArray[Any], corners: F32, local: FloatArray, size: tuple[int, int]
) -> npt.NDArray[Any]:
    """``texture`` mapped by the homography that takes its ``corners`` to ``local`` (pixels in
    an image of ``size``, width × height)."""
    homography = cv2.getPerspectiveTransform(corners, local.astype(np.float32))
    return cv2.warpPerspective(
        texture, homography, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )


# --- the renderer ---------------------------------------------------------------------------


@dataclass(slots=True)
class _Target:
    color: npt.NDArray[np.uint8]
    zbuf: F32
    row_lo: int
    row_hi: int
    col_lo: int
    col_hi: int

    @classmethod
    def of(cls, color: U8, zbuf: F32) -> _Target:
        """A target on these images, nothing drawn yet (an empty row and column range)."""
        h, w = zbuf.shape
        return cls(color, zbuf, h, 0, w, 0)

    def touch(self, x0: int, y0: int, x1: int, y1: int) -> None:
        """A face or sphere was rasterised in this box: the sensor's noise band (rows) and a
        layer's extent grow to hold it, whether or not its pixels won the z-test."""
        self.row_lo, self.row_hi = min(self.row_lo, y0), max(self.row_hi, y1)
        self.col_lo, self.col_hi = min(self.col_lo, x0), max(self.col_hi, x1)

    def copy(self) -> _Target:
        return _Target(
            self.color.copy(), self.zbuf.copy(), self.row_lo, self.row_hi, self.col_lo, self.col_hi
        )

    def composite(self, layer: _Target) -> None:
        """Lay ``layer`` (drawn alone on an empty z-buffer) over this target: exactly what
        drawing its primitives here would give, since every write is a strict z-test."""
        x0, y0, x1, y1 = layer.col_lo, layer.row_lo, layer.col_hi, layer.row_hi
        if x0 >= x1 or y0 >= y1:
            return
        zroi = self.zbuf[y0:y1, x0:x1]
        nearer = (layer.zbuf[y0:y1, x0:x1] < zroi).view(np.uint8)
        cv2.copyTo(layer.zbuf[y0:y1, x0:x1], nearer, zroi)
        cv2.copyTo(layer.color[y0:y1, x0:x1], nearer, self.color[y0:y1, x0:x1])
        self.touch(x0, y0, x1, y1)


@dataclass(slots=True)
class _Cached:
    """The last drawing of one part of a frame, and what it was drawn from."""

    key: Any
    target: _Target


def simulated_intrinsics(calibration: Calibration, intrinsics: Intrinsics | None) -> Intrinsics:
    """The simulated camera's model: the one asked for, else the calibration's, else a D435i's
    colour stream at 640×480 (a render process must answer the same as its renderer).

    The renderer draws an ideal pinhole camera, so any distortion is dropped: its frames then
    say what they are."""
    return (intrinsics or calibration.intrinsics or D435I_COLOR_640X480).undistorted()


class RendererBase:
    """What a simulated camera is built from — calibration, camera model, noise and seed —
    resolved alike for :class:`Renderer` and
    :class:`~assistd.sim.render_process.RenderProcess` (a render process must answer the
    same as its renderer); :meth:`_start` then builds the rest."""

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
        self._start()

    def _start(self) -> None:
        """Build what renders with these settings (called once, by ``__init__``)."""
        raise NotImplementedError


class Renderer(RendererBase):
    """Renders a :class:`~assistd.sim.world.World` (plus primitives) as a :class:`Frame`."""

    def _start(self) -> None:
        calibration, k = self.calibration, self.intrinsics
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
        self._world_cache: _Cached | None = None
        self._layer_cache: dict[int, _Cached] = {}
        self._sensor = SensorNoise(self.noise, self.seed, k.width, k.height, k.fx)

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
        colour = table_colour(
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
        layers: Sequence[Sequence[Primitive]] = (),
    ) -> Frame:
        """Render one aligned RGB-D frame; the same inputs give the same frame.

        ``primitives`` are drawn after the world, then each of ``layers`` (the arm, a marker):
        the same frame as one list, but a layer, like the world, unchanged since the last
        frame is laid over from its last drawing instead of drawn again."""
        rng = np.random.default_rng([self.seed, 3, frame_number])
        target = self._world_layer(world).copy()
        for prim in primitives:
            self._primitive(target, prim)
        for i, layer in enumerate(layers):
            target.composite(self._layer(i, layer))
        color = self._sensor.finish_color(target.color, rng, gain)
        depth = self._sensor.finish_depth(target.zbuf, target.row_lo, target.row_hi, rng)
        return Frame(
            color=color,
            depth=depth,
            depth_scale=DEPTH_SCALE,
            intrinsics=self.intrinsics,
            timestamp=timestamp,
            frame_number=frame_number,
        )

    # --- cached parts -------------------------------------------------------------------

    def _world_layer(self, world: World) -> _Target:
        """The table with the world's blocks and props drawn (reused while they stand still)."""
        blocks = sorted(world.blocks.values(), key=lambda b: b.id)
        key = (world.table_z, world.block_print, world.props, [astuple(b) for b in blocks])
        if self._world_cache is None or self._world_cache.key != key:
            target = _Target.of(self._table_color.copy(), self._table_depth.copy())
            for block in blocks:
                self._block_shadow(target, block, world.table_z)
            for block in blocks:
                self._block(target, block, world.block_print)
            for prop in world.props:
                for prim in prop.primitives(world.table_z):
                    self._primitive(target, prim)
            self._world_cache = _Cached(key, target)
        return self._world_cache.target

    def _layer(self, index: int, primitives: Sequence[Primitive]) -> _Target:
        """``primitives`` drawn alone on an empty z-buffer; layer ``index``'s last drawing
        while they are the same primitives."""
        key = tuple(primitives)
        cached = self._layer_cache.get(index)
        if cached is not None and cached.key == key:
            return cached.target
        if cached is None:
            target = _Target.of(
                np.empty((self._h, self._w, 3), np.uint8),
                np.full((self._h, self._w), np.inf, np.float32),
            )
        else:
            # Redrawn on the last drawing's images: only its box holds depths to clear, and a
            # colour counts only where a depth was written with it (see _Target.composite).
            target = cached.target
            target.zbuf[target.row_lo : target.row_hi, target.col_lo : target.col_hi] = np.inf
            target = _Target.of(target.color, target.zbuf)
        for prim in primitives:
            self._primitive(target, prim)
        self._layer_cache[index] = _Cached(key, target)
        return target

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
        vignette = self._vignette_at(cam[4:].mean(axis=0))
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
            normal = newell_normal(verts)
            if float(normal @ (self._cam_pos - verts[0])) < 0:
                normal = -normal  # two-sided: light the side the camera sees
            faces = [(verts, normal)]
        else:
            faces = box_faces(prim) if isinstance(prim, Box) else cylinder_faces(prim)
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
        target.touch(x0, y0, x1, y1)  # as a face does, seen or not: layers stay exact
        rows, cols = np.nonzero(vis)
        if not len(rows):
            return
        t = t[rows, cols]  # shaded only where seen
        nx = (t * rx[0, cols] - c[0]) / r
        ny = (t * ry[rows, 0] - c[1]) / r
        nz = (t - c[2]) / r
        lc = self._light_cam
        shade = _AMBIENT + _DIFFUSE * np.maximum(0.0, nx * lc[0] + ny * lc[1] + nz * lc[2])
        colour = np.clip(shade[:, None] * np.asarray(sphere.color, np.float64), 0, 255)
        zroi[rows, cols] = t.astype(np.float32)
        target.color[y0:y1, x0:x1][rows, cols] = colour.astype(np.uint8)

    def _textured_quad(self, target: _Target, quad: TexturedQuad) -> None:
        verts = np.asarray(quad.corners, dtype=np.float64)
        front = -newell_normal(verts)  # TL, TR, BR, BL run clockwise seen from the front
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
        vis = self._depth_test(target, local, (x0, y0, x1, y1), normal, d, cam[:, 2])
        src = np.array(
            [[-0.5, -0.5], [w - 0.5, -0.5], [w - 0.5, h - 0.5], [-0.5, h - 0.5]], np.float32
        )
        warped = _warp(texture, src, local, (x1 - x0, y1 - y0))
        vignette = self._vignette_at(cam.mean(axis=0))
        shade = (_AMBIENT + _DIFFUSE * max(0.0, float(front @ _LIGHT_BASE))) * vignette
        warped = cv2.convertScaleAbs(warped, alpha=shade)
        cv2.copyTo(warped, vis.view(np.uint8), target.color[y0:y1, x0:x1])
        target.touch(x0, y0, x1, y1)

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
        vis = self._depth_test(target, local, (x0, y0, x1, y1), normal, d, cam[:, 2])
        croi = target.color[y0:y1, x0:x1]
        if texture is None:
            _fill(croi, vis, colour)
        else:
            n = texture.shape[0]
            warped = _warp(texture, self._tex_src[n], local, (x1 - x0, y1 - y0))
            if texture_gain != 1.0:
                warped = cv2.convertScaleAbs(warped, alpha=texture_gain)
            cv2.copyTo(warped, vis.view(np.uint8), croi)
        target.touch(x0, y0, x1, y1)

    def _depth_test(
        self,
        target: _Target,
        local: FloatArray,
        roi: tuple[int, int, int, int],
        normal: FloatArray,
        d: float,
        vertex_z: FloatArray,
    ) -> npt.NDArray[np.bool_]:
        """Z-test the convex polygon ``local`` (pixels from the corner of ``roi``) on the plane
        n·X = d: write its depth where it is in front, and return those pixels.

        The plane's depth is kept within a few millimetres of its vertices' (``vertex_z``): the
        rasterised outline takes pixels whose rays miss the polygon, and for a face seen nearly
        edge-on the plane there lies far in front of it (a block's side gave pixels 90 mm
        nearer than the block, whose stereo shadow then cut a hole in its neighbour's top)."""
        x0, y0, x1, y1 = roi
        mask = np.zeros((y1 - y0, x1 - x0), np.uint8)
        cv2.fillConvexPoly(mask, np.rint(local * 16).astype(np.int32), 1, cv2.LINE_8, 4)
        if mask.size > _SPARSE_MIN_PX and 4 * cv2.countNonZero(mask) < mask.size:
            return self._depth_test_sparse(target, mask, roi, normal, d, vertex_z)
        z = _plane_depth(self._rx[x0:x1][None, :], self._ry[y0:y1][:, None], normal, d, vertex_z)
        zroi = target.zbuf[y0:y1, x0:x1]
        vis = mask.view(np.bool_)
        vis &= z < zroi
        vis &= z > NEAR_M
        cv2.copyTo(z, vis.view(np.uint8), zroi)
        return vis

    def _depth_test_sparse(
        self,
        target: _Target,
        mask: U8,
        roi: tuple[int, int, int, int],
        normal: FloatArray,
        d: float,
        vertex_z: FloatArray,
    ) -> npt.NDArray[np.bool_]:
        """:meth:`_depth_test` on the polygon's own pixels only, for a thin face whose box is
        mostly empty (an arm link seen along a diagonal): the same float32 arithmetic per
        pixel, so the same depths and the same pixels."""
        x0, y0, x1, y1 = roi
        ys, xs = np.nonzero(mask)
        z = _plane_depth(self._rx[x0 + xs], self._ry[y0 + ys], normal, d, vertex_z)
        zroi = target.zbuf[y0:y1, x0:x1]
        seen = (z < zroi[ys, xs]) & (z > NEAR_M)
        ys, xs = ys[seen], xs[seen]
        zroi[ys, xs] = z[seen]
        vis = np.zeros(mask.shape, np.bool_)
        vis[ys, xs] = True
        return vis

    def _vignette_at(self, point: FloatArray) -> float:
        """The lens vignette's brightness at the pixel of a camera-frame point."""
        u = min(max(int(point[0] / point[2] * self._fx + self._ppx), 0), self._w - 1)
        v = min(max(int(point[1] / point[2] * self._fy + self._ppy), 0), self._h - 1)
        return float(self._vignette[v, u])


# --- helpers --------------------------------------------------------------------------------


def _plane_depth(rx: F32, ry: F32, normal: FloatArray, d: float, vertex_z: FloatArray) -> F32:
    """z-depth of the plane n·X = d along the rays (rx, ry, 1), z = d / (n·r), kept within
    :data:`_EXTRAPOLATE_M` of the face's vertices' depths (float32; ``rx`` and ``ry`` broadcast:
    a box's row and column, or one pair per pixel)."""
    denom = rx * np.float32(normal[0])
    denom = denom + ry * np.float32(normal[1])
    denom += np.float32(normal[2])
    with np.errstate(divide="ignore", invalid="ignore"):
        z: F32 = np.float32(d) / denom
    lo, hi = float(vertex_z.min()) - _EXTRAPOLATE_M, float(vertex_z.max()) + _EXTRAPOLATE_M
    np.clip(z, np.float32(lo), np.float32(hi), out=z)
    return z


def _fill(image: U8, where: npt.NDArray[np.bool_], colour: BGR) -> None:
    """``image[where] = colour`` in place, through OpenCV (numpy's masked, broadcast copy is
    an order of magnitude slower, and the arm fills some sixty faces a frame)."""
    solid = np.empty(image.shape, np.uint8)
    cv2.rectangle(solid, (0, 0), (image.shape[1], image.shape[0]), colour, -1)
    cv2.copyTo(solid, where.view(np.uint8), image)


# --- geometry helpers -----------------------------------------------------------------------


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
