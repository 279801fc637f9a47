"""Things on the table that are not blocks: a pen, a card, a cup (the scenes' distractors).

A :class:`Prop` stands still where the scenario puts it; the renderer draws it from
:meth:`Prop.primitives` into the same z-buffer as the blocks, so the parser sees it as the
camera would. Nothing moves a prop (the person and the arm work on blocks only), so scenes
keep them clear of the work area and the tray (:data:`CLEARANCE_M`). Sizes are everyday ones:
a marker pen lying down, an ID-1 card, a mug taller than the gripper can take.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

from assistd.sim.footprints import rect_corners
from assistd.sim.primitives import BGR, Box, Cylinder, Primitive

PropKind = Literal["pen", "card", "cup"]
PROP_KINDS: tuple[PropKind, ...] = ("pen", "card", "cup")

CLEARANCE_M = 0.02
"""Nearest a prop's footprint comes to the work area or the tray (the arm's fingers and
the person's hand work there)."""

_PEN_LENGTH_M, _PEN_RADIUS_M = 0.140, 0.0065  # a marker pen
_CARD_SIZE_M = (0.0856, 0.0540, 0.0008)  # ISO/IEC 7810 ID-1
_CUP_RADIUS_M, _CUP_HEIGHT_M, _CUP_WALL_M = 0.040, 0.095, 0.004


@dataclass(frozen=True, slots=True)
class Prop:
    """A still object on the table at (x, y), its long axis along ``yaw``; base frame."""

    kind: PropKind
    x: float
    y: float
    yaw: float = 0.0
    color: BGR = (150, 70, 30)

    @property
    def height(self) -> float:
        """Top above the table, metres."""
        return {"pen": 2 * _PEN_RADIUS_M, "card": _CARD_SIZE_M[2], "cup": _CUP_HEIGHT_M}[self.kind]

    def half_extent(self) -> tuple[float, float]:
        """Half the footprint along and across ``yaw``, metres."""
        if self.kind == "pen":
            return _PEN_LENGTH_M / 2, _PEN_RADIUS_M
        if self.kind == "card":
            return _CARD_SIZE_M[0] / 2, _CARD_SIZE_M[1] / 2
        return _CUP_RADIUS_M, _CUP_RADIUS_M

    def footprint(self) -> list[tuple[float, float]]:
        """The 4 corners of the footprint's bounding rectangle on the table."""
        along, across = self.half_extent()
        corners = rect_corners(self.x, self.y, self.yaw, 2 * along, 2 * across)
        return [(float(cx), float(cy)) for cx, cy in corners]

    def primitives(self, table_z: float) -> list[Primitive]:
        """What the renderer draws for the prop standing on a table at ``table_z``."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        if self.kind == "pen":
            half, r = _PEN_LENGTH_M / 2, _PEN_RADIUS_M
            z = table_z + r
            tip = 0.018  # the cap, darker than the barrel
            p0 = (self.x - c * half, self.y - s * half, z)
            p1 = (self.x + c * (half - tip), self.y + s * (half - tip), z)
            p2 = (self.x + c * half, self.y + s * half, z)
            dark = (self.color[0] // 2, self.color[1] // 2, self.color[2] // 2)
            return [Cylinder(p0, p1, r, self.color), Cylinder(p1, p2, r * 1.05, dark)]
        if self.kind == "card":
            w, h, t = _CARD_SIZE_M
            stripe = (self.x - s * h * 0.22, self.y + c * h * 0.22, table_z + t + 0.0002)
            return [
                Box((self.x, self.y, table_z + t / 2), (w, h, t), self.color, self.yaw),
                Box(stripe, (w, h * 0.18, 0.0003), (40, 40, 40), self.yaw),
            ]
        r, height = _CUP_RADIUS_M, _CUP_HEIGHT_M
        base = (self.x, self.y, table_z)
        top = (self.x, self.y, table_z + height)
        inside = (self.x, self.y, table_z + height + 0.0005)
        dark = (self.color[0] // 3, self.color[1] // 3, self.color[2] // 3)
        # A closed cylinder with a dark disc at its rim reads as a mug seen from above; the
        # depth camera sees its rim, not its inside, at this angle anyway.
        return [
            Cylinder(base, top, r, self.color, sides=24),
            Cylinder(top, inside, r - _CUP_WALL_M, dark, sides=24),
        ]
