"""What a scenario of the number-block task is: its blocks, the human's actions and the label.

A :class:`Scenario` is one decision point: a partial expression in the work area, candidate
blocks in the tray, the scripted human's completing moves, and whether the result can be
spelled from the candidates (``solvable``) or the helpful act is to wait (``unsolvable``).
Made by :mod:`assistd.sim.scenario_generator`; named ones are in :mod:`assistd.sim.scenarios`.
The task and the labels in full: docs/simulator.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from assistd.geometry.calibration_schema import Rect
from assistd.sim.props import Prop
from assistd.sim.typefaces import BlockPrint, choose_print
from assistd.sim.world import BLOCK_HEIGHT_M, BLOCK_SIZE_M, Pose2D, World

Label = Literal["solvable", "unsolvable"]
Kind = Literal["single", "multi", "negative"]
"""The result: one digit, several digits, or negative."""
Pattern = Literal["equals", "operand_equals", "operand_gap"]
"""The human's completing step: place ``=``; place the last operand then ``=``; place the
last operand into the gap before an ``=`` already there."""
Unsolvable = Literal["missing", "repeat", "no_minus"]
Role = Literal["expression", "moved", "candidate"]

OPERATOR_NAMES = {"+": "add", "-": "sub", "*": "mul", "/": "div"}


@dataclass(frozen=True, slots=True)
class BlockSpec:
    """One block of the initial world."""

    id: int
    symbol: str
    pose: Pose2D
    role: Role
    """Ground truth for tests: part of the standing expression, moved by the human, or a
    candidate left in the tray."""


@dataclass(frozen=True, slots=True)
class HumanAction:
    """Move block ``block_id`` (showing ``symbol``) to ``target`` on the table."""

    block_id: int
    symbol: str
    target: Pose2D
    kind: Literal["move"] = "move"
    chained: bool = False
    """Part of the same interaction as the action before: the hand goes from that block
    straight to this one, without leaving the camera's view (the case study's "3" then
    "=")."""


@dataclass(frozen=True)
class Scenario:
    id: str
    label: Label
    operator: str
    kind: Kind
    pattern: Pattern
    expression: str
    """The left-hand side after the human's actions, internal ASCII, e.g. ``"7*8="``."""
    expected_result: str
    """The correct result as blocks would spell it (``"56"``, ``"-4"``), solvable or not."""
    reason: str
    """Why the scene is unsolvable (empty when solvable)."""
    seed: int
    blocks: tuple[BlockSpec, ...]
    actions: tuple[HumanAction, ...]
    result_slots: tuple[Pose2D, ...]
    """Where the result's blocks belong: right of ``=`` in reading order."""
    table_z: float
    work_area: Rect
    candidate_tray: Rect
    reading_dir: tuple[float, float]
    block_size: float = BLOCK_SIZE_M
    block_height: float = BLOCK_HEIGHT_M
    props: tuple[Prop, ...] = ()
    """Distractors: objects on the table that are not blocks."""
    aligned: bool = True
    """False: the expression's blocks stand off the row and turned, as put down in a hurry."""

    @property
    def solvable(self) -> bool:
        return self.label == "solvable"

    def block_print(self, typeface: str | None = None) -> BlockPrint:
        """How this scenario's blocks are printed: chosen from its own seed (one print per
        scenario, whatever the scene's seed); ``typeface`` forces the face."""
        return choose_print(self.seed, typeface)

    def initial_world(self, seed: int | None = None, *, typeface: str | None = None) -> World:
        """A fresh world in the scenario's starting state (placement noise seeded by ``seed``),
        printed in :meth:`block_print` (``typeface`` forces the face)."""
        world = World(
            table_z=self.table_z,
            regions={"work_area": self.work_area, "candidate_tray": self.candidate_tray},
            reading_dir=self.reading_dir,
            seed=self.seed if seed is None else seed,
            block_print=self.block_print(typeface),
            props=self.props,
        )
        for spec in self.blocks:
            world.add_block(
                spec.symbol,
                spec.pose,
                block_id=spec.id,
                size=self.block_size,
                height=self.block_height,
            )
        return world

    def final_world(self, seed: int | None = None, *, typeface: str | None = None) -> World:
        """The world after the human's actions (blocks put down exactly at the targets)."""
        world = self.initial_world(seed, typeface=typeface)
        for action in self.actions:
            world.move_block(action.block_id, action.target)
        return world

    def last_interaction(self) -> tuple[HumanAction, ...]:
        """The actions of the person's last interaction: the last one and those chained to it."""
        start = len(self.actions) - 1
        while start > 0 and self.actions[start].chained:
            start -= 1
        return self.actions[max(start, 0) :]

    def richer(self) -> list[str]:
        """What makes the scene richer than a single move on a tidy table, in words."""
        out = ["two blocks in one go"] if len(self.last_interaction()) > 1 else []
        out += [f"a {prop.kind}" for prop in self.props]
        if not self.aligned:
            out.append("off the row")
        return out

    def candidates(self) -> list[str]:
        """Symbols left in the tray once the human is done, sorted."""
        moved = {a.block_id for a in self.actions}
        return sorted(b.symbol for b in self.blocks if b.role == "candidate" and b.id not in moved)
