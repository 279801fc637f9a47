"""The simulated tabletop: a table plane, number blocks, a candidate tray, a work area and
still props (:mod:`assistd.sim.props`).

Metric in the robot base frame (x, y on the table, z up; metres, radians). Blocks carry the
internal ASCII symbols of ``0-9 + - × ÷ =`` (:data:`DISPLAY` maps them to print), a block's
``yaw`` is the direction its symbol reads, and the arm emulator grasps, carries and drops
blocks through the ``gripper_*`` hooks. The conventions in full: docs/simulator.md. Over 400
lines because :class:`World` is one class: its arm hooks (grasp, carry, push, settle) act on
the same blocks and held state as the rest of it.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field, replace

import numpy as np
import numpy.typing as npt

from assistd.geometry.calibration import Calibration
from assistd.geometry.calibration_schema import Rect
from assistd.sim.footprints import rect_corners, separation
from assistd.sim.props import Prop
from assistd.sim.typefaces import BlockPrint
from assistd.symbols import DISPLAY as DISPLAY
from assistd.symbols import GLYPHS
from assistd.symbols import OPERATORS as OPERATORS
from assistd.symbols import SYMBOLS as SYMBOLS

FloatArray = npt.NDArray[np.float64]


BLOCK_SIZE_M = 0.030
BLOCK_HEIGHT_M = 0.030
BLOCK_COLOR: tuple[int, int, int] = (196, 222, 234)
"""Cream (BGR), like unpainted number blocks."""


def display(symbol: str) -> str:
    """The printed form of an internal symbol (``"*"`` → ``"×"``)."""
    return DISPLAY[symbol]


def from_display(text: str) -> str:
    """Internal symbols from a printed or typed string (``"7×8=56"`` → ``"7*8=56"``)."""
    return "".join(GLYPHS.get(ch, ch) for ch in text)


@dataclass(frozen=True, slots=True)
class Pose2D:
    """A pose on the table: position (metres) and yaw (radians), base frame."""

    x: float
    y: float
    yaw: float = 0.0


@dataclass(slots=True)
class Block:
    """One cube (or square prism) with a symbol printed on its top face."""

    id: int
    symbol: str
    x: float
    y: float
    yaw: float
    z: float
    """Height of the bottom face in the base frame (the table's z unless lifted)."""
    size: float = BLOCK_SIZE_M
    """Edge of the square footprint, metres."""
    height: float = BLOCK_HEIGHT_M
    color: tuple[int, int, int] = BLOCK_COLOR

    @property
    def pose(self) -> Pose2D:
        return Pose2D(self.x, self.y, self.yaw)

    @property
    def top_z(self) -> float:
        return self.z + self.height

    def top_centre(self) -> tuple[float, float, float]:
        return (self.x, self.y, self.top_z)

    def axes(self) -> tuple[FloatArray, FloatArray]:
        """Unit vectors (base xy) of the symbol's reading direction and of its up."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return np.array([c, s]), np.array([-s, c])

    def footprint(self, grow: float = 0.0) -> FloatArray:
        """The 4 footprint corners (4×2, counter-clockwise from above), grown by ``grow``."""
        return rect_corners(self.x, self.y, self.yaw, self.size + 2 * grow, self.size + 2 * grow)

    def corners(self) -> FloatArray:
        """8×3: the bottom face's corners then the top face's, each counter-clockwise."""
        foot = self.footprint()
        bottom = np.column_stack((foot, np.full(4, self.z)))
        top = np.column_stack((foot, np.full(4, self.top_z)))
        return np.vstack((bottom, top))


@dataclass(frozen=True, slots=True)
class Physics:
    """How the world answers the arm. Defaults follow a myCobot adaptive gripper."""

    grasp_xy_tolerance_m: float = 0.010
    """The tool point must be this close to a block's vertical axis to grasp it."""
    grasp_depth_range_m: tuple[float, float] = (0.002, 0.025)
    """Accepted depth of the tool point below the block's top when the gripper closes."""
    placement_noise_m: float = 0.0015
    """σ of the released block's position (per axis) around the tool point."""
    placement_yaw_noise_rad: float = math.radians(2.0)
    push_neighbours: bool = True
    """Fingers or a carried block lowered into a neighbour push it (False: pass through)."""
    finger_size_m: tuple[float, float] = (0.008, 0.016)
    """Finger footprint: thickness along the closing axis, width across it."""
    finger_clearance_m: float = 0.004
    """Gap between an open finger and the block it is about to grasp."""


@dataclass(slots=True)
class _Held:
    block_id: int
    offset: FloatArray
    """Block centre-bottom minus tool point, base frame."""
    yaw_offset: float


@dataclass
class World:
    """The table, its regions and its blocks; mutable, copied with :meth:`copy`."""

    table_z: float
    regions: Mapping[str, Rect]
    reading_dir: tuple[float, float] = (0.0, -1.0)
    """Table direction that reads left→right in the camera image (image-right)."""
    physics: Physics = field(default_factory=Physics)
    seed: int = 0
    blocks: dict[int, Block] = field(default_factory=dict)
    block_print: BlockPrint = field(default_factory=BlockPrint)
    """How every block's symbol is printed (see :mod:`assistd.sim.typefaces`)."""
    props: tuple[Prop, ...] = ()
    """Still objects on the table that are not blocks (a pen, a card, a cup): drawn by the
    renderer, untouched by the person and the arm."""
    slips: int = 0
    """Grasps still to slip (a scripted fault): the gripper closes on the block, which slides
    out of it, so the gripper ends closed on nothing and the block stays where it stood."""
    _held: _Held | None = field(default=None, repr=False)
    _slipped: int | None = field(default=None, repr=False)
    """The block that slipped out of the closing jaws (:attr:`slips`): the jaws pass it by,
    without pushing it, until they have left it (lifted above it, or moved off it)."""
    _rng: np.random.Generator = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self._rng = np.random.default_rng(self.seed)

    @classmethod
    def from_calibration(
        cls, calibration: Calibration, physics: Physics | None = None, seed: int = 0
    ) -> World:
        """A world on the calibrated table, reading direction taken from the camera's view."""
        regions = {
            "work_area": calibration.workspace.regions.work_area,
            "candidate_tray": calibration.workspace.regions.candidate_tray,
        }
        right, _ = calibration.image_axes_on_table(regions["work_area"].centre)
        return cls(
            table_z=calibration.table_z,
            regions=regions,
            reading_dir=(float(right[0]), float(right[1])),
            physics=physics or Physics(),
            seed=seed,
        )

    # --- editing ------------------------------------------------------------------------

    def add_block(
        self,
        symbol: str,
        pose: Pose2D,
        *,
        block_id: int | None = None,
        size: float = BLOCK_SIZE_M,
        height: float = BLOCK_HEIGHT_M,
        color: tuple[int, int, int] = BLOCK_COLOR,
    ) -> Block:
        if symbol not in SYMBOLS:
            raise ValueError(f"unknown symbol {symbol!r}; expected one of {' '.join(SYMBOLS)}")
        if not (size > 0 and height > 0):
            raise ValueError("block size and height must be positive")
        new_id = block_id if block_id is not None else max(self.blocks, default=-1) + 1
        if new_id in self.blocks:
            raise ValueError(f"block id {new_id} already exists")
        block = Block(new_id, symbol, pose.x, pose.y, pose.yaw, self.table_z, size, height, color)
        self.blocks[new_id] = block
        return block

    def move_block(self, block_id: int, pose: Pose2D) -> Block:
        """Put a block down at ``pose`` on the table (teleport: no pushing, no noise)."""
        block = self.blocks[block_id]
        if self._held is not None and self._held.block_id == block_id:
            self._held = None
        block.x, block.y, block.yaw, block.z = pose.x, pose.y, pose.yaw, self.table_z
        return block

    def copy(self) -> World:
        return copy.deepcopy(self)

    # --- ground truth -------------------------------------------------------------------

    def __iter__(self) -> Iterator[Block]:
        return iter(self.blocks.values())

    def __len__(self) -> int:
        return len(self.blocks)

    def block(self, block_id: int) -> Block:
        return self.blocks[block_id]

    @property
    def held_block(self) -> int | None:
        return None if self._held is None else self._held.block_id

    def region(self, name: str) -> Rect:
        return self.regions[name]

    def blocks_in(self, region: str) -> list[Block]:
        """Blocks resting on the table with their centre inside the named region."""
        rect = self.regions[region]
        return [b for b in self.blocks.values() if self._on_table(b) and rect.contains(b.x, b.y)]

    def reading_order(self, blocks: Iterable[Block]) -> list[Block]:
        """Blocks sorted left→right as the camera reads them."""
        rx, ry = self.reading_dir
        return sorted(blocks, key=lambda b: b.x * rx + b.y * ry)

    def read(self, region: str = "work_area") -> str:
        """The symbols in a region in reading order (internal ASCII), e.g. ``"2+3="``."""
        return "".join(b.symbol for b in self.reading_order(self.blocks_in(region)))

    def block_under(self, x: float, y: float) -> Block | None:
        """The topmost block whose footprint contains (x, y)."""
        hits = [b for b in self.blocks.values() if _inside_rect(b, x, y, 0.0)]
        return max(hits, key=lambda b: b.top_z, default=None)

    def overlapping(self, tolerance: float = 1e-4) -> list[tuple[int, int]]:
        """Pairs of resting blocks whose footprints interpenetrate (by more than ``tolerance``)."""
        rest = [b for b in self.blocks.values() if self._on_table(b)]
        pairs = []
        for i, a in enumerate(rest):
            for b in rest[i + 1 :]:
                mtv = separation(a.footprint(), b.footprint())
                if mtv is not None and float(np.linalg.norm(mtv)) > tolerance:
                    pairs.append((a.id, b.id))
        return pairs

    def _on_table(self, block: Block) -> bool:
        return abs(block.z - self.table_z) < 1e-6

    # --- arm hooks ----------------------------------------------------------------------

    def gripper_close(self, tool: tuple[float, float, float], yaw: float = 0.0) -> int | None:
        """The gripper closed with its tool point at ``tool``; returns the grasped block's id.

        Grasps the block whose vertical axis is within ``grasp_xy_tolerance_m`` of the tool
        point and whose top is ``grasp_depth_range_m`` above it; None if it closed on nothing.
        ``yaw`` is the gripper's closing axis; the block keeps its own yaw relative to it.
        """
        if self._held is not None:
            return self._held.block_id
        lo, hi = self.physics.grasp_depth_range_m
        tx, ty, tz = tool
        best: tuple[float, Block] | None = None
        for block in self.blocks.values():
            dist = math.hypot(block.x - tx, block.y - ty)
            depth = block.top_z - tz
            if (
                dist <= self.physics.grasp_xy_tolerance_m
                and lo <= depth <= hi
                and (best is None or dist < best[0])
            ):
                best = (dist, block)
        if best is None:
            return None
        if self._slipped is not None or self.slips > 0:
            # Closing is reported again while the jaws travel: the block has slid out by then.
            if self._slipped is None:
                self.slips -= 1
                self._slipped = best[1].id
            return None
        block = best[1]
        offset = np.array([block.x - tx, block.y - ty, block.z - tz])
        self._held = _Held(block.id, offset, block.yaw - yaw)
        return block.id

    def gripper_moved(
        self,
        tool: tuple[float, float, float],
        yaw: float = 0.0,
        opening_m: float | None = None,
    ) -> list[int]:
        """The tool point is now at ``tool``: a held block follows; returns ids pushed.

        With ``push_neighbours``, a carried block or (when ``opening_m`` is given) an open
        finger that reaches below a neighbour's top while overlapping its footprint pushes
        that neighbour out along the shortest way — the paper's "unintended collision".
        """
        obstacles: list[tuple[FloatArray, float]] = []  # (footprint, bottom z)
        self._leave_slipped(tool)
        exclude: set[int] = set() if self._slipped is None else {self._slipped}
        if self._held is not None:
            block = self.blocks[self._held.block_id]
            block.x = tool[0] + float(self._held.offset[0])
            block.y = tool[1] + float(self._held.offset[1])
            block.z = tool[2] + float(self._held.offset[2])
            block.yaw = yaw + self._held.yaw_offset
            obstacles.append((block.footprint(), block.z))
            exclude.add(block.id)
        if opening_m is not None:
            obstacles.extend((f, tool[2]) for f in self._fingers(tool, yaw, opening_m))
        if not self.physics.push_neighbours:
            return []
        pushed: list[int] = []
        for foot, bottom in obstacles:
            pushed.extend(self._push_out(foot, bottom, exclude))
        return sorted(set(pushed))

    def _leave_slipped(self, tool: tuple[float, float, float]) -> None:
        if self._slipped is None:
            return
        block = self.blocks[self._slipped]
        if tool[2] > block.top_z or math.hypot(block.x - tool[0], block.y - tool[1]) > block.size:
            self._slipped = None

    def gripper_open(self, tool: tuple[float, float, float], yaw: float = 0.0) -> int | None:
        """Release: the held block drops onto the table below with placement noise.

        Returns the released id (None if nothing was held). A dropped block never ends up
        interpenetrating another: the neighbour is pushed (``push_neighbours``) or the
        dropped block settles beside it.
        """
        if self._held is None:
            return None
        held, self._held = self._held, None
        block = self.blocks[held.block_id]
        noise = self._rng.normal(0.0, 1.0, 3)
        block.x = tool[0] + float(held.offset[0]) + self.physics.placement_noise_m * noise[0]
        block.y = tool[1] + float(held.offset[1]) + self.physics.placement_noise_m * noise[1]
        block.yaw = yaw + held.yaw_offset + self.physics.placement_yaw_noise_rad * noise[2]
        block.z = self.table_z
        if self.physics.push_neighbours:
            self._push_out(block.footprint(), block.z, {block.id})
        else:
            self._settle(block)
        return block.id

    def _fingers(
        self, tool: tuple[float, float, float], yaw: float, opening_m: float
    ) -> list[FloatArray]:
        thick, wide = self.physics.finger_size_m
        c, s = math.cos(yaw), math.sin(yaw)
        half = opening_m / 2 + thick / 2
        return [
            rect_corners(tool[0] + sign * half * c, tool[1] + sign * half * s, yaw, thick, wide)
            for sign in (-1.0, 1.0)
        ]

    def _push_out(self, foot: FloatArray, bottom: float, exclude: set[int]) -> list[int]:
        """Push every block that ``foot`` (reaching down to ``bottom``) overlaps; cascade."""
        pushed: list[int] = []
        queue: list[tuple[FloatArray, float, set[int]]] = [(foot, bottom, set(exclude))]
        for _ in range(8):  # a short cascade: a pushed block may push the next one
            if not queue:
                break
            next_queue: list[tuple[FloatArray, float, set[int]]] = []
            for shape, z_bottom, skip in queue:
                for block in self.blocks.values():
                    if block.id in skip or block.top_z <= z_bottom + 1e-6:
                        continue
                    if self._held is not None and block.id == self._held.block_id:
                        continue
                    mtv = separation(block.footprint(), shape)
                    if mtv is None:
                        continue
                    block.x += float(mtv[0]) * 1.001
                    block.y += float(mtv[1]) * 1.001
                    pushed.append(block.id)
                    next_queue.append((block.footprint(), block.z, skip | {block.id}))
            queue = next_queue
        return pushed

    def _settle(self, block: Block) -> None:
        """Move a dropped block off its neighbours: shortest way out, else the nearest free spot."""
        for _ in range(4):
            hits = [o for o in self._resting_others(block) if _overlaps(block, o)]
            if not hits:
                return
            mtv = separation(block.footprint(), hits[0].footprint())
            if mtv is not None:
                block.x += float(mtv[0]) * 1.001
                block.y += float(mtv[1]) * 1.001
        # Wedged between blocks: take the nearest spot on rings around where it fell.
        x0, y0 = block.x, block.y
        for radius in np.arange(0.002, 0.08, 0.002):
            for angle in np.linspace(0, 2 * np.pi, 24, endpoint=False):
                block.x = x0 + float(radius * np.cos(angle))
                block.y = y0 + float(radius * np.sin(angle))
                if not any(_overlaps(block, o) for o in self._resting_others(block)):
                    return
        block.x, block.y = x0, y0  # pragma: no cover - a table covered in blocks

    def _resting_others(self, block: Block) -> list[Block]:
        return [o for o in self.blocks.values() if o.id != block.id and self._on_table(o)]

    def with_physics(self, **changes: object) -> World:
        """A copy with some physics options changed (``placement_noise_m=0.0``…)."""
        world = self.copy()
        world.physics = replace(world.physics, **changes)  # type: ignore[arg-type]
        return world


def _inside_rect(block: Block, x: float, y: float, margin: float) -> bool:
    right, up = block.axes()
    d = np.array([x - block.x, y - block.y])
    half = block.size / 2 + margin
    return abs(float(d @ right)) <= half and abs(float(d @ up)) <= half


def _overlaps(a: Block, b: Block) -> bool:
    if math.hypot(a.x - b.x, a.y - b.y) > (a.size + b.size) * 0.7072:
        return False  # circumscribed circles apart: the cheap common case
    return separation(a.footprint(), b.footprint()) is not None
