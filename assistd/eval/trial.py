"""What one evaluation trial leaves behind: the facts its score is computed from.

A trial is one decision point of the paper's protocol. The runner fills a
:class:`TrialRecord` from three places: the decision the pipeline recorded, the object map the
planner saw (with the simulator's true symbol and region for every ID), and the simulator's
ground truth before and after the robot phase. Scoring (:mod:`assistd.eval.metrics`) is a pure
function of this record, so a results file can be re-scored without re-running anything.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from assistd.planning.base import Mode
from assistd.types import Action, DecisionStatus, marking_inferred_wait_codes

Region = Literal["work_area", "tray", "other"]


class TrialObject(BaseModel):
    """One ID of the object map the planner saw, with what the simulator knows about it."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    id: int
    true_symbol: str
    read_symbol: str | None = None
    """What assistd's symbol reader said (None: abstained, or no reader in the loop)."""
    region: Region


class TrialRecord(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)
    trial_id: str
    scenario_id: str
    mode: Mode
    planner: str
    solvable: bool
    expression: str
    """The work area's expression at the decision point, e.g. ``"2+3="``."""
    expected_result: str | None
    """The completion a correct assist places, e.g. ``"5"`` or ``"12"``; None when unsolvable."""
    objects: list[TrialObject] = Field(default_factory=list)
    status: DecisionStatus
    actions: list[Action] = Field(default_factory=list)
    """The validated plan's actions (empty for a rejection)."""
    goal: str | None = None
    reasoning: str | None = None
    """The plan's reasoning as the planner gave it (Identification is judged from it)."""
    wait_reason: str | None = None
    rejection_reason: str | None = None
    planner_calls: int = Field(default=0, ge=0)
    tokens_in: int = Field(default=0, ge=0)
    tokens_out: int = Field(default=0, ge=0)
    latency_s: float | None = None
    verified: bool | None = None
    verification_failure: str | None = None
    execution_error: str | None = None
    final_expression: str
    """The work area's expression after the robot phase (simulator truth)."""
    moved_fixed: list[int] = Field(default_factory=list)
    """IDs of work-area blocks the robot moved beyond tolerance (simulator truth)."""
    wait_code_inferred: bool = False
    """Recorded before waits had a code: the code was inferred from the wait's text on reading
    (:func:`assistd.types.infer_wait_code`), so the trial is re-scored as it was then."""

    @model_validator(mode="before")
    @classmethod
    def _legacy_waits(cls, data: object) -> object:
        return marking_inferred_wait_codes(data)
