"""The result of grounding: a plan bound to checked base-frame targets, or why it cannot be.

Apart from the grounder because the executor and verification read grounded plans and never
ground one. The rules that produce them: ``docs/grounding.md``.
"""

from __future__ import annotations

from dataclasses import dataclass

from assistd.errors import AssistdError
from assistd.execution.motion_plan import Step
from assistd.execution.table_frame import TableObject
from assistd.types import Plan, Relation


class GroundingError(AssistdError):
    """A plan cannot be turned into safe targets; ``reason`` says which action and why."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


@dataclass(frozen=True, slots=True)
class PickTarget:
    action_index: int
    object_id: int
    x_mm: float
    y_mm: float
    yaw_deg: float
    """The gripper's yaw (rz of the downward TCP): its jaws close along this direction."""
    opening_mm: float
    steps: tuple[Step, ...]

    def __str__(self) -> str:
        return (
            f"pick {self.object_id} at ({self.x_mm:.1f}, {self.y_mm:.1f}) mm, yaw "
            f"{self.yaw_deg:.1f}°, opening {self.opening_mm:.1f} mm"
        )


@dataclass(frozen=True, slots=True)
class PlaceTarget:
    action_index: int
    object_id: int
    """The held object."""
    reference_id: int
    relation: Relation
    offset_scale: float
    x_mm: float
    y_mm: float
    yaw_deg: float
    opening_mm: float
    direction: tuple[float, float]
    """Unit table direction of the relation at the reference (base xy)."""
    distance_mm: float
    """Reference centre → target centre."""
    steps: tuple[Step, ...]

    def __str__(self) -> str:
        return (
            f"place {self.object_id} {self.relation} of {self.reference_id} "
            f"(×{self.offset_scale:g}, {self.distance_mm:.1f} mm) at "
            f"({self.x_mm:.1f}, {self.y_mm:.1f}) mm, yaw {self.yaw_deg:.1f}°"
        )


Target = PickTarget | PlaceTarget


@dataclass(frozen=True)
class GroundedPlan:
    """A plan with every action bound to checked base-frame targets."""

    plan: Plan
    targets: tuple[Target, ...]
    objects: dict[int, TableObject]
    """The object map located on the table, before the plan (by ID)."""
    final: dict[int, TableObject]
    """Where every object should be once the plan ran (moved ones at their targets)."""

    @property
    def acts(self) -> bool:
        return bool(self.targets)

    @property
    def moved(self) -> set[int]:
        return {t.object_id for t in self.targets}

    def pairs(self) -> list[tuple[PickTarget, PlaceTarget]]:
        picks = [t for t in self.targets if isinstance(t, PickTarget)]
        places = [t for t in self.targets if isinstance(t, PlaceTarget)]
        return list(zip(picks, places, strict=True))

    def __str__(self) -> str:
        return "; ".join(str(t) for t in self.targets) or "wait"
