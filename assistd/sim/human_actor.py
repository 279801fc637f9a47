"""Playing a planned timeline into a world, frame by frame, as simulated time advances.

While a block is in hand the actor writes its lifted pose into the world each frame; at
release it puts it down at the planned place, once. Past actions are never re-applied, so
other code (the arm) may change the world between frames; a block that is no longer where the
plan expected it when the hand closes is not grabbed (the hand closes on air).
"""

from __future__ import annotations

import math

from assistd.sim.human_geometry import PINCH_BELOW_TOP_M
from assistd.sim.human_timeline import HandState, HumanTimeline
from assistd.sim.world import Block, World

_MISS_TOLERANCE_M = 0.02
"""A block further than this from where the plan expected it is not grabbed."""


def _carried_pose(state: HandState, block: Block) -> tuple[float, float, float, float]:
    """(x, y, z, yaw) of a block pinched at ``state``'s grip."""
    assert state.pose is not None
    gx, gy, gz = state.pose.grip
    return gx, gy, gz + PINCH_BELOW_TOP_M - block.height, state.block_yaw


class HumanActor:
    """Applies a timeline's effect on the world, incrementally, as time advances."""

    def __init__(self, timeline: HumanTimeline) -> None:
        self.timeline = timeline
        self._t = -math.inf
        self._grasped: set[int] = set()
        self._done: set[int] = set()
        self.missed: list[int] = []
        """Indices of moves whose block was not where expected (the hand closed on air)."""

    def advance(self, world: World, t: float) -> HandState:
        """Bring ``world`` to time ``t`` (never backwards) and return the hand's state."""
        if t < self._t:
            raise ValueError(f"the human cannot go back in time ({t} < {self._t})")
        self._t = t
        for a in self.timeline.actions:
            if a.kind != "move" or a.index in self._done or a.grasp_t is None or t < a.grasp_t:
                continue
            assert a.block_id is not None and a.placed is not None and a.pick is not None
            block = world.blocks.get(a.block_id)
            if a.index not in self._grasped:
                self._grasped.add(a.index)
                if block is None or math.hypot(block.x - a.pick.x, block.y - a.pick.y) > (
                    _MISS_TOLERANCE_M
                ):
                    self.missed.append(a.index)
                    self._done.add(a.index)
                    continue
            if block is None:
                self._done.add(a.index)
                continue
            assert a.release_t is not None
            if t >= a.release_t:
                world.move_block(a.block_id, a.placed)
                self._done.add(a.index)
        state = self.timeline.state(t)
        if state.carrying is not None and state.action not in self._done:
            block = world.blocks.get(state.carrying)
            if block is not None:
                block.x, block.y, block.z, block.yaw = _carried_pose(state, block)
        return state
