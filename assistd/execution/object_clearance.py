"""Grounding's clearance checks: open fingers and a placed footprint against the other objects.

Each keeps ``safety.object_clearance_mm`` from every other object on the table; the fingers
only from objects taller than the jaws' height (lower ones pass under them). Apart from the
grounder, which decides where to pick and place, because this geometry only says whether
that is clear. The rules: ``docs/grounding.md``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from assistd.execution.grounded_plan import GroundingError
from assistd.execution.table_frame import Footprint, TableObject, clearance_mm


@dataclass(frozen=True)
class ObjectClearance:
    """The clearance checks for one gripper's fingers and one required clearance."""

    finger_size_mm: tuple[float, float]
    """A finger's footprint: thickness along the closing axis, width across it."""
    object_clearance_mm: float

    def _fingers(self, x: float, y: float, yaw: float, opening: float) -> list[Footprint]:
        thick, wide = self.finger_size_mm
        c, s = math.cos(yaw), math.sin(yaw)
        half = opening / 2 + thick / 2
        return [
            Footprint(x + sign * half * c, y + sign * half * s, yaw, thick, wide)
            for sign in (-1.0, 1.0)
        ]

    def nearest(
        self,
        x: float,
        y: float,
        yaw: float,
        opening: float,
        others: Sequence[TableObject],
        jaw_mm: float,
    ) -> tuple[float, int]:
        """The smallest clearance between the open fingers and any object they reach down
        to (taller than the jaws' height ``jaw_mm``), and that object's id; (inf, -1) when
        there is none."""
        return min(
            (
                (clearance_mm(finger.corners(), other.footprint.corners()), other.id)
                for finger in self._fingers(x, y, yaw, opening)
                for other in others
                if other.height_mm > jaw_mm  # lower objects pass under the fingers
            ),
            default=(math.inf, -1),
        )

    def describe(self, nearest: tuple[float, int]) -> str:
        """What is too close about a :meth:`nearest` answer."""
        gap, other = nearest
        if gap < 0:
            return f"a finger would overlap object {other} by {-gap:.1f} mm"
        return (
            f"a finger would pass {gap:.1f} mm from object {other} (at least "
            f"{self.object_clearance_mm:g} mm needed, safety.object_clearance_mm)"
        )

    def check_free(self, what: str, footprint: Footprint, table: dict[int, TableObject]) -> None:
        need = self.object_clearance_mm
        for other in table.values():
            gap = clearance_mm(footprint.corners(), other.footprint.corners())
            if gap < need:
                how = f"overlaps it by {-gap:.1f} mm" if gap < 0 else f"is {gap:.1f} mm from it"
                raise GroundingError(
                    f"{what}: the target ({footprint.x:.1f}, {footprint.y:.1f}) mm is not clear "
                    f"of object {other.id}: the placed footprint {how} (at least {need:g} mm "
                    "needed, safety.object_clearance_mm)"
                )
