"""Outcome verification: does a fresh observation show what the plan meant to do?

After the robot phase the scene is observed again and parsed into a new object map (its IDs
are new). Its objects are matched to the pre-execution map: an object the plan did not move
to the post object nearest where it was (within ``match_radius_mm``); one the plan moved to
the post object nearest its grounded target, else nearest where it was picked (within
``search_radius_mm``); a known symbol must agree. Then the relations the plan implies are
checked (the paper's "Local Post-Processing"):

* every placed object lies in the stated direction from its reference — the angle between
  the image-relative direction at the reference and reference → object is at most
  ``arm.verify_angle_tolerance_deg`` — at the grounded distance within
  ``arm.verify_distance_tolerance_mm``;
* every object the plan did not move is still found, and moved at most
  ``arm.verify_moved_tolerance_mm``;
* every picked object, and every reference, is found again.

Failure labels (``Outcome.failure``), the paper's taxonomy where it applies:

``Pick``      unintended manipulation: an object that should have stayed fixed moved or is gone
``Place``     a placed object is not in the stated relation to its reference
``Lost``      a picked object or a reference is not found again
``Grasp``     execution: the gripper closed on nothing
``Arm``       execution: the arm did not answer or do what it was told (serial, firmware)
``Safety``    execution: a pose was refused by the safety limits
``Occupied``  execution: a person stayed in the workspace
``Grounding`` a retry could not be grounded on the refreshed map
``Observation`` the refreshed observation could not be made

When several apply, the first of: the execution error, Lost, Pick, Place. Only ``Place`` and
``Grasp`` without any Pick or Lost are *recoverable* — picking the object again from where it
is and placing it again can fix them, nothing can undo a knocked neighbour — and
:meth:`Verdict.redo` says which pick-and-place pairs a retry must repeat.
"""

from __future__ import annotations

import math
from collections.abc import Collection
from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from assistd.config import ArmConfig
from assistd.execution.executor import ExecutionReport
from assistd.execution.grounded_plan import GroundedPlan, PickTarget, PlaceTarget
from assistd.execution.table_frame import TableGeometry, TableObject
from assistd.types import ObjectMap, Outcome

Label = Literal[
    "Pick", "Place", "Lost", "Grasp", "Arm", "Safety", "Occupied", "Grounding", "Observation"
]
_EXECUTION_LABEL: dict[str, Label] = {
    "grasp": "Grasp",
    "arm": "Arm",
    "safety": "Safety",
    "occupied": "Occupied",
}
RECOVERABLE: frozenset[str] = frozenset({"Place", "Grasp"})


@dataclass(frozen=True, slots=True)
class VerifySettings:
    angle_tolerance_deg: float = 25.0
    distance_tolerance_mm: float = 10.0
    moved_tolerance_mm: float = 6.0
    match_radius_mm: float = 25.0
    """How far an object the plan did not move may have gone and still be recognised."""
    search_radius_mm: float = 120.0
    """How far from its target (or its pick point) a moved object is looked for."""

    @classmethod
    def from_config(cls, arm: ArmConfig) -> VerifySettings:
        return cls(
            angle_tolerance_deg=arm.verify_angle_tolerance_deg,
            distance_tolerance_mm=arm.verify_distance_tolerance_mm,
            moved_tolerance_mm=arm.verify_moved_tolerance_mm,
        )


@dataclass(frozen=True, slots=True)
class Check:
    label: Label | None
    """None when the check passed."""
    detail: str
    objects: tuple[int, ...]
    """Pre-execution IDs the check is about."""


@dataclass
class Verdict:
    """The verification of one observation against a grounded plan."""

    checks: list[Check]
    matches: dict[int, int]
    """Pre-execution ID → ID in the refreshed map, for every object found again."""
    post: dict[int, TableObject]
    """The refreshed map, located on the table."""
    failed_pairs: list[int] = field(default_factory=list)
    """Indices into ``GroundedPlan.pairs()`` whose object is not where the plan put it."""
    execution: Label | None = None
    execution_detail: str = ""

    @property
    def failures(self) -> list[Check]:
        return [c for c in self.checks if c.label is not None]

    @property
    def verified(self) -> bool:
        return self.execution is None and not self.failures

    @property
    def failure(self) -> Label | None:
        if self.execution is not None:
            return self.execution
        labels = {c.label for c in self.failures}
        order: tuple[Label, ...] = ("Lost", "Pick", "Place")
        return next((label for label in order if label in labels), None)

    @property
    def recoverable(self) -> bool:
        labels = {c.label for c in self.failures}
        return (
            self.failure in RECOVERABLE
            and "Pick" not in labels
            and "Lost" not in labels
            and bool(self.failed_pairs)
        )

    @property
    def detail(self) -> str:
        parts = [self.execution_detail] if self.execution_detail else []
        parts += [c.detail for c in self.failures]
        return "; ".join(parts) if parts else "every relation holds"

    def redo(self, grounded: GroundedPlan) -> list[int]:
        """The pairs a retry repeats: the failed ones, and later ones whose reference is an
        object a repeated pair moves again."""
        again: list[int] = []
        moved_again: set[int] = set()
        for i, (pick, place) in enumerate(grounded.pairs()):
            if i in self.failed_pairs or place.reference_id in moved_again:
                again.append(i)
                moved_again.add(pick.object_id)
        return again

    def outcome(self, attempts: int, extra: str = "") -> Outcome:
        detail = self.detail + (f"; {extra}" if extra else "")
        return Outcome(
            verified=self.verified, attempts=attempts, failure=self.failure, detail=detail
        )


class Verifier:
    """Checks refreshed object maps against grounded plans (see the module docstring)."""

    def __init__(self, geometry: TableGeometry, settings: VerifySettings | None = None) -> None:
        self.geometry = geometry
        self.settings = settings or VerifySettings()

    def verify(
        self,
        grounded: GroundedPlan,
        post_map: ObjectMap,
        report: ExecutionReport | None = None,
        *,
        pairs: Collection[int] | None = None,
        unfinished: Collection[int] | None = None,
    ) -> Verdict:
        """Match ``post_map`` to the plan's pre-execution map and check the relations.

        ``pairs`` (indices into ``grounded.pairs()``, default all) are the pairs executed so
        far: the objects of the others are matched (they should still be where they were)
        but not judged. ``unfinished`` are executed pairs whose primitives did not all
        complete; by default those of ``report``, when it is the report of ``grounded``."""
        post = {i: self.geometry.locate(o) for i, o in post_map.objects.items()}
        all_pairs = grounded.pairs()
        checked = set(range(len(all_pairs))) if pairs is None else set(pairs)
        waiting = {pick.object_id for i, (pick, _) in enumerate(all_pairs) if i not in checked}
        matches = self._match(grounded, post, waiting)
        verdict = Verdict([], matches, post)
        if report is not None and not report.ok:
            verdict.execution = _EXECUTION_LABEL.get(report.kind or "", "Arm")
            verdict.execution_detail = f"execution: {report.error}"
        if unfinished is None:
            done = {t.action_index for t in report.completed} if report is not None else None
            unfinished = (
                set()
                if done is None
                else {i for i, (_, place) in enumerate(all_pairs) if place.action_index not in done}
            )
        for i, (pick, place) in enumerate(all_pairs):
            if i not in checked:
                continue
            check = self._relation(pick, place, matches, post)
            if i in unfinished:
                # Not (fully) executed: it has to be repeated whatever the scene shows now.
                verdict.failed_pairs.append(i)
                if check.label == "Place":
                    continue  # the execution error already says why
            elif check.label is not None:
                verdict.failed_pairs.append(i)
            verdict.checks.append(check)
        moved = grounded.moved
        for pre_id, obj in grounded.objects.items():
            if pre_id not in moved:
                verdict.checks.append(self._fixed(obj, matches, post))
        return verdict

    # --- matching -----------------------------------------------------------------------

    def _match(
        self, grounded: GroundedPlan, post: dict[int, TableObject], waiting: set[int]
    ) -> dict[int, int]:
        s = self.settings
        moved = grounded.moved - waiting  # objects still waiting for their pick stay put
        pairs: list[tuple[float, int, int]] = []
        for pre_id, pre in grounded.objects.items():
            expected = grounded.final[pre_id].xy if pre_id in moved else pre.xy
            radius = s.search_radius_mm if pre_id in moved else s.match_radius_mm
            for post_id, obj in post.items():
                if not _same_symbol(pre, obj):
                    continue
                d = math.dist(expected, obj.xy)
                if d <= radius:
                    pairs.append((d, pre_id, post_id))
        matches = _greedy(pairs, {})
        # A moved object that is nowhere near its target may still be where it was picked.
        second: list[tuple[float, int, int]] = []
        for pre_id in moved - matches.keys():
            pre = grounded.objects[pre_id]
            for post_id, obj in post.items():
                d = math.dist(pre.xy, obj.xy)
                if _same_symbol(pre, obj) and d <= s.search_radius_mm:
                    second.append((d, pre_id, post_id))
        return _greedy(second, matches)

    # --- checks -------------------------------------------------------------------------

    def _relation(
        self,
        pick: PickTarget,
        place: PlaceTarget,
        matches: dict[int, int],
        post: dict[int, TableObject],
    ) -> Check:
        s = self.settings
        ids = (place.object_id, place.reference_id)
        what = f"{place.object_id} {place.relation} of {place.reference_id}"
        missing = [i for i in ids if i not in matches]
        if missing:
            names = " and ".join(
                f"{'placed object' if i == place.object_id else 'reference'} {i}" for i in missing
            )
            return Check("Lost", f"{what}: {names} not found again", ids)
        obj, ref = post[matches[place.object_id]], post[matches[place.reference_id]]
        v = np.subtract(obj.xy, ref.xy)
        distance = float(np.linalg.norm(v))
        u = self.geometry.relation_direction(place.relation, ref.xy)
        cos = float(v @ u) / max(distance, 1e-9)
        angle = math.degrees(math.acos(max(-1.0, min(1.0, cos))))
        error = distance - place.distance_mm
        measured = f"{distance:.1f} mm at {angle:.1f}° (grounded {place.distance_mm:.1f} mm)"
        if angle > s.angle_tolerance_deg or abs(error) > s.distance_tolerance_mm:
            limits = f"tolerance {s.angle_tolerance_deg:g}° / ±{s.distance_tolerance_mm:g} mm"
            return Check("Place", f"{what}: {measured}, outside the {limits}", ids)
        return Check(None, f"{what}: {measured}", ids)

    def _fixed(
        self, pre: TableObject, matches: dict[int, int], post: dict[int, TableObject]
    ) -> Check:
        tolerance = self.settings.moved_tolerance_mm
        if pre.id not in matches:
            return Check(
                "Pick", f"object {pre.id} should have stayed and is no longer found", (pre.id,)
            )
        moved = math.dist(pre.xy, post[matches[pre.id]].xy)
        if moved > tolerance:
            return Check(
                "Pick",
                f"object {pre.id} should have stayed and moved {moved:.1f} mm "
                f"(tolerance {tolerance:g} mm)",
                (pre.id,),
            )
        return Check(None, f"object {pre.id} stayed ({moved:.1f} mm)", (pre.id,))


def _same_symbol(a: TableObject, b: TableObject) -> bool:
    """Symbols rule out a match only when both are known."""
    return a.symbol is None or b.symbol is None or a.symbol == b.symbol


def _greedy(pairs: list[tuple[float, int, int]], taken: dict[int, int]) -> dict[int, int]:
    """Nearest pairs first, each object at most once (maps are small: no Hungarian needed)."""
    matches = dict(taken)
    used = set(matches.values())
    for _, pre_id, post_id in sorted(pairs):
        if pre_id not in matches and post_id not in used:
            matches[pre_id] = post_id
            used.add(post_id)
    return matches
