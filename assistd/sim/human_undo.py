"""The scripted person who undoes an assist: the robot's blocks go back to the tray.

After the robot completes an expression (the demo's "2+3=" gets its "5"), a person who did not
want that help takes the block away again. :func:`undo_robot_placements` scripts it as a
reaction of the scene (:meth:`~assistd.sim.scene.SimScene.perform`): every candidate block
that now rests in the work area — the scenario never has the person move one there, so the
arm did — is carried back to where it stood in the tray when the scenario began, in reading
order. The monitor sees an ordinary interaction; what the daemon makes of it is its own affair
(:mod:`assistd.session.assist_memory`).
"""

from __future__ import annotations

from assistd.sim.human import Move
from assistd.sim.scenario import Scenario
from assistd.sim.scene import SimScene
from assistd.sim.world import World


def undo_moves(scenario: Scenario, world: World) -> list[Move]:
    """Moves that take every block the robot put in the work area back to its tray place."""
    trays = {b.id: b.pose for b in scenario.blocks if b.role == "candidate"}
    moved_by_person = {a.block_id for a in scenario.actions}
    placed = [
        b
        for b in world.reading_order(world.blocks_in("work_area"))
        if b.id in trays and b.id not in moved_by_person
    ]
    return [Move(b.id, trays[b.id], chained=i > 0) for i, b in enumerate(placed)]


def undo_robot_placements(scene: SimScene, *, lead_in_s: float = 0.5) -> list[int]:
    """Script the undo now (see the module docstring); the ids of the blocks taken back
    (empty, and nothing scripted, when the robot placed none)."""
    with scene.lock:
        moves = undo_moves(scene.scenario, scene.world)
        if moves:
            scene.perform(moves, lead_in_s=lead_in_s)
    return [m.block_id for m in moves]
