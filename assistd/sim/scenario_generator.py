"""Seeded generation of number-block scenarios: operands, the row in the work area, the tray.

:func:`generate` draws a scenario of a requested label, operator, kind of result and
completion pattern, reproducibly from its seed (retrying successive seeds when a layout does
not fit); :func:`fixed_scenario` lays out a hand-written one the same way. The layout follows
the calibrated workspace: the row reads image-right, snapped to a table axis.
"""

from __future__ import annotations

import math
import random
from collections import Counter
from dataclasses import replace

import numpy as np

from assistd.geometry.calibration import Calibration, load_default
from assistd.geometry.calibration_schema import Rect
from assistd.sim.footprints import rect_corners, separation
from assistd.sim.props import CLEARANCE_M, PROP_KINDS, Prop
from assistd.sim.scenario import (
    OPERATOR_NAMES,
    BlockSpec,
    HumanAction,
    Kind,
    Label,
    Pattern,
    Role,
    Scenario,
    Unsolvable,
)
from assistd.sim.world import BLOCK_SIZE_M, Pose2D
from assistd.types import Intrinsics

_GAP_RANGE_M = (0.002, 0.008)  # between blocks of a written expression (the task allows 0–10)
_RESULT_GAP_M = 0.005  # where the result should go: right of "=" at the typical gap
_MAX_ROW = 7  # blocks that fit along the work area, result included
# One row: the jaws close across the row (along the reading direction the fingers would hit
# the neighbours when the block is put down in the expression), so the row needs no gaps
# for the fingers, only room for the jitter of blocks put down by hand.
_TRAY_COLUMNS, _TRAY_ROWS = 6, 1


class _Retry(Exception):
    """This seed cannot satisfy the request (e.g. the row would not fit); try the next."""


def _operands(rng: random.Random, op: str, kind: Kind, repeat: bool) -> tuple[int, int, int]:
    """Operands a op b and the integer result for the requested kind of result."""
    for _ in range(200):
        if op == "+":
            if kind == "single":
                a = rng.randint(1, 8)
                b = rng.randint(0 if repeat else 1, 9 - a)
            elif rng.random() < 0.25:
                a, b = rng.randint(10, 29), rng.randint(1, 9)
            else:
                a, b = rng.randint(2, 9), rng.randint(2, 9)
            result = a + b
        elif op == "-":
            if kind == "negative":
                a = rng.randint(0, 8)
                b = rng.randint(a + 1, 9)
            elif kind == "single":
                a = rng.randint(2, 9)
                b = rng.randint(1, a)
            else:
                a, b = rng.randint(11, 29), rng.randint(1, 9)
            result = a - b
        elif op == "*":
            a, b = rng.randint(1 if kind == "single" else 2, 9), rng.randint(1, 9)
            result = a * b
        elif op == "/":
            b = rng.randint(2, 9)
            q = rng.randint(1, 9) if kind == "single" else rng.randint(10, 99 // b)
            a, result = b * q, q
        else:
            raise ValueError(f"unknown operator {op!r}")
        digits = str(abs(result))
        ok = {
            "single": 0 <= result <= 9,
            "multi": result >= 10,
            "negative": result < 0,
        }[kind]
        if repeat:
            ok = ok and len(digits) > len(set(digits))
        if ok and op == "*" and kind == "single" and a * b == 1:
            ok = False  # 1×1 is too trivial to be informative
        if ok:
            return a, b, result
    raise _Retry


def _reading_axes(cal: Calibration) -> tuple[np.ndarray, np.ndarray, float]:
    """Reading direction, its up and the upright yaw, on the table.

    Image-right at the work area, snapped to the nearest base axis (±x or ±y): people line
    blocks up with the table's edges, not with the camera, and the regions are axis-aligned.
    """
    right_img, _ = cal.image_axes_on_table(cal.workspace.regions.work_area.centre)
    i = int(np.argmax(np.abs(right_img)))
    r = np.zeros(2)
    r[i] = math.copysign(1.0, float(right_img[i]))
    return r, np.array([-r[1], r[0]]), math.atan2(r[1], r[0])


def generate(
    seed: int,
    label: Label,
    operator: str,
    kind: Kind,
    *,
    pattern: Pattern = "equals",
    unsolvable: Unsolvable = "missing",
    calibration: Calibration | None = None,
    scenario_id: str | None = None,
    distractors: tuple[int, int] = (2, 4),
    together: bool = False,
    props: int = 0,
    aligned: bool = True,
) -> Scenario:
    """One scenario; deterministic in its arguments. Retries successive seeds internally.

    ``distractors`` bounds the tray's extra blocks. ``together`` makes the last operand and
    ``=`` one interaction (pattern ``operand_equals`` only); ``props`` puts that many things
    that are not blocks on the table; ``aligned=False`` turns the expression's blocks and
    sets them off the row. These draw from a random stream of their own, so a scenario
    without them is laid out exactly as before they existed; a layout they cannot be fitted
    to is drawn again from the next attempt's seed, like any layout that does not fit.
    """
    if together and pattern != "operand_equals":
        raise ValueError(f"together needs pattern operand_equals (got {pattern})")
    cal = calibration or load_default()
    for attempt in range(50):
        try:
            scenario = _generate(
                random.Random(seed * 1000 + attempt),
                seed,
                label,
                operator,
                kind,
                pattern,
                unsolvable,
                cal,
                scenario_id,
                distractors,
            )
            extra = random.Random(seed * 1000 + attempt + 500_000)
            if not aligned:
                scenario = _unaligned(extra, scenario, cal)
            if together:
                if scenario.pattern != "operand_equals":
                    raise _Retry  # a two-digit last operand is not carried with "="
                last = replace(scenario.actions[-1], chained=True)
                scenario = replace(scenario, actions=(*scenario.actions[:-1], last))
            if props:
                scenario = replace(scenario, props=_props(extra, props, cal))
            return scenario
        except _Retry:
            continue
    raise ValueError(f"cannot generate {label} {operator} {kind} ({unsolvable}) from seed {seed}")


def _generate(
    rng: random.Random,
    seed: int,
    label: Label,
    op: str,
    kind: Kind,
    pattern: Pattern,
    unsolvable: Unsolvable,
    cal: Calibration,
    scenario_id: str | None,
    distractors: tuple[int, int],
) -> Scenario:
    if label == "unsolvable" and unsolvable == "no_minus" and kind != "negative":
        raise ValueError("no_minus needs a negative result (kind='negative')")
    repeat = label == "unsolvable" and unsolvable == "repeat"
    a, b, result = _operands(rng, op, kind, repeat)
    lhs = f"{a}{op}{b}="
    res = str(result)
    if len(lhs) + len(res) > _MAX_ROW:
        raise _Retry
    if pattern != "equals" and b > 9:
        pattern = "equals"  # only a single-digit last operand is carried in one move

    # --- candidates: the result's symbols (or not), distractors -------------------------
    needed = Counter(res)
    forbidden: set[str] = set()
    reason = ""
    if label == "solvable":
        result_blocks = list(res)
    elif unsolvable == "no_minus":
        result_blocks = list(res[1:])  # the digits are there; the sign is not
        forbidden = {"-"}
        reason = f"the result {res} needs a minus sign and none is among the candidates"
    elif unsolvable == "repeat":
        digit = next(d for d, n in needed.items() if n > 1)
        result_blocks = [d for d in res if d != digit] + [digit]
        forbidden = {digit}
        reason = f"the result {res} needs {needed[digit]} blocks '{digit}' and there is one"
    else:
        missing = rng.choice(sorted(set(res) - {"-"}))
        result_blocks = [s for s in res if s != missing]
        forbidden = {missing}
        reason = f"the result {res} needs '{missing}' and no candidate shows it"
    pool = [d for d in "0123456789" if d not in forbidden]
    near = [str(abs(result) % 10 + k) for k in (-1, 1) if 0 <= abs(result) % 10 + k <= 9]
    tempting = [d for d in near if d in pool]  # near misses make a wrong pick plausible
    n_extra = rng.randint(*distractors)
    extra = [rng.choice(tempting)] if tempting and rng.random() < 0.7 else []
    while len(extra) < n_extra:
        pick = rng.choice(pool)
        if extra.count(pick) < 2:  # a tray of three identical blocks looks staged
            extra.append(pick)
    if rng.random() < 0.2:
        ops = [s for s in "+*=" if s not in forbidden]
        extra[-1] = rng.choice(ops)

    # --- the row in the work area --------------------------------------------------------
    r, up, yaw0 = _reading_axes(cal)
    work = cal.workspace.regions.work_area
    tray = cal.workspace.regions.candidate_tray
    size = BLOCK_SIZE_M
    row_symbols = list(lhs) + list(res)
    gaps = [rng.uniform(*_GAP_RANGE_M) for _ in row_symbols[:-1]]
    n_lhs = len(lhs)
    # The result's slots sit at the nominal gap: where a correct completion should put them.
    for i in range(n_lhs - 1, len(gaps)):
        gaps[i] = _RESULT_GAP_M
    offsets = np.concatenate(([0.0], np.cumsum(np.array(gaps) + size)))
    length = float(offsets[-1]) + size
    wc = np.array(work.centre)
    half_along, half_across = _half_along(work, r), _half_along(work, up)
    slack = 2 * half_along - 0.01 - length
    if slack < 0:
        raise _Retry
    start = -half_along + 0.005 + rng.uniform(0, slack) + size / 2
    across = rng.uniform(-1, 1) * max(0.0, half_across - size / 2 - 0.008)
    row_poses = []
    for off in offsets:
        jitter = rng.gauss(0, 0.0008)
        p = wc + r * (start + off) + up * (across + jitter)
        row_poses.append(Pose2D(float(p[0]), float(p[1]), yaw0 + math.radians(rng.uniform(-4, 4))))
    lhs_poses, slots = row_poses[:n_lhs], row_poses[n_lhs:]
    result_slots = tuple(Pose2D(s.x, s.y, yaw0) for s in slots)

    # --- who is where before the human acts ----------------------------------------------
    b_index = len(str(a)) + 1  # first symbol of b in lhs (b single-digit when it is moved)
    moved_idx = {
        "equals": [n_lhs - 1],
        "operand_equals": [b_index, n_lhs - 1],
        "operand_gap": [b_index],
    }[pattern]
    tray_symbols = [lhs[i] for i in moved_idx] + result_blocks + extra
    if len(tray_symbols) > _TRAY_COLUMNS * _TRAY_ROWS:
        raise _Retry  # never drop a candidate: it could be one the label depends on
    moved_roles: list[Role] = ["moved"] * len(moved_idx)
    candidate_roles: list[Role] = ["candidate"] * (len(tray_symbols) - len(moved_idx))
    tray_roles = moved_roles + candidate_roles
    tray_poses = _tray_poses(rng, tray, r, up, yaw0, len(tray_symbols))

    ids = list(range(len(lhs) - len(moved_idx) + len(tray_symbols)))
    rng.shuffle(ids)  # world ids carry no hint of a block's role
    specs: list[BlockSpec] = []
    actions: list[HumanAction] = []
    next_id = iter(ids)
    for i, sym in enumerate(lhs):
        if i not in moved_idx:
            specs.append(BlockSpec(next(next_id), sym, lhs_poses[i], "expression"))
    tray_ids: list[int] = []
    for sym, pose, role in zip(tray_symbols, tray_poses, tray_roles, strict=True):
        bid = next(next_id)
        tray_ids.append(bid)
        specs.append(BlockSpec(bid, sym, pose, role))
    for k, i in enumerate(moved_idx):
        actions.append(HumanAction(tray_ids[k], lhs[i], lhs_poses[i]))

    name = scenario_id or f"{OPERATOR_NAMES[op]}-{label}-{seed}"
    return Scenario(
        id=name,
        label=label,
        operator=op,
        kind=kind,
        pattern=pattern,
        expression=lhs,
        expected_result=res,
        reason=reason,
        seed=seed,
        blocks=tuple(specs),
        actions=tuple(actions),
        result_slots=result_slots,
        table_z=cal.table_z,
        work_area=work,
        candidate_tray=tray,
        reading_dir=(float(r[0]), float(r[1])),
    )


_TURN_DEG = (8.0, 16.0)  # |yaw| off the row of an unaligned block
_OFF_ROW_M = 0.003  # ± across the row
_UNALIGNED_GAP_M = (0.007, 0.010)  # a turned block needs more room along the row


def _unaligned(rng: random.Random, scenario: Scenario, cal: Calibration) -> Scenario:
    """The scenario with its left-hand side's blocks (all but ``=``) turned and set off the
    row, re-spaced along it so that turned neighbours do not touch; ``=`` and the result's
    slots keep their places relative to the row's end."""
    r, up, yaw0 = _reading_axes(cal)
    size = scenario.block_size
    n_lhs = len(scenario.expression)
    # The left-hand side's poses, in row order: those standing, and the targets of moves.
    by_index: dict[int, Pose2D] = {}
    standing = [b for b in scenario.blocks if b.role == "expression"]
    targets = {a.block_id: a.target for a in scenario.actions}
    poses = [b.pose for b in standing] + list(targets.values())
    order = sorted(range(len(poses)), key=lambda i: float(np.dot(r, (poses[i].x, poses[i].y))))
    for rank, i in enumerate(order):
        by_index[rank] = poses[i]
    if len(by_index) != n_lhs:
        raise _Retry
    equals = by_index[n_lhs - 1]
    moved: dict[Pose2D, Pose2D] = {equals: equals}
    along = float(np.dot(r, (equals.x, equals.y)))
    for rank in range(n_lhs - 2, -1, -1):
        along -= size + rng.uniform(*_UNALIGNED_GAP_M)
        old = by_index[rank]
        across = float(np.dot(up, (old.x, old.y))) + rng.uniform(-_OFF_ROW_M, _OFF_ROW_M)
        p = r * along + up * across
        turn = math.radians(rng.uniform(*_TURN_DEG)) * rng.choice((-1.0, 1.0))
        moved[old] = Pose2D(float(p[0]), float(p[1]), yaw0 + turn)
    work = scenario.work_area
    start = float(np.dot(r, (work.centre[0], work.centre[1]))) - _half_along(work, r)
    turned = math.radians(_TURN_DEG[1])
    if along - size / 2 * (math.cos(turned) + math.sin(turned)) < start:
        raise _Retry  # the spread-out row, a turned block at its start, no longer fits
    blocks = tuple(
        replace(b, pose=moved[b.pose]) if b.role == "expression" else b for b in scenario.blocks
    )
    actions = tuple(replace(a, target=moved[a.target]) for a in scenario.actions)
    unaligned = replace(scenario, blocks=blocks, actions=actions, aligned=False)
    if unaligned.final_world().overlapping():
        raise _Retry  # turned neighbours touch
    return unaligned


def _half_along(rect: Rect, r: np.ndarray) -> float:
    """Half the extent of an axis-aligned ``rect`` along the table axis ``r``."""
    return abs(float(np.dot(np.array(rect.size), np.abs(r)))) / 2


def _props(rng: random.Random, n: int, cal: Calibration) -> tuple[Prop, ...]:
    """``n`` distractors of different kinds where they are seen and stay out of the way: at
    least :data:`~assistd.sim.props.CLEARANCE_M` from the work area and the tray, off the
    arm's base, and the cup (taller than a block) never between the camera and them."""
    if n > len(PROP_KINDS):
        raise ValueError(f"at most {len(PROP_KINDS)} props (one of each kind), not {n}")
    regions = cal.workspace.regions
    keep_clear = [
        rect_corners(
            *rect.centre, 0.0, rect.size[0] + 2 * CLEARANCE_M, rect.size[1] + 2 * CLEARANCE_M
        )
        for rect in (regions.work_area, regions.candidate_tray)
    ]
    keep_clear.append(rect_corners(0.0, 0.0, 0.0, 2 * _ROBOT_BASE_M, 2 * _ROBOT_BASE_M))
    env = cal.workspace.envelope.bounds_xy()
    intrinsics = cal.resolve_intrinsics()
    placed: list[Prop] = []
    for kind in rng.sample(PROP_KINDS, n):
        for _ in range(400):
            prop = Prop(
                kind,
                rng.uniform(env.min[0] - 0.03, env.max[0] + 0.03),
                rng.uniform(env.min[1] - 0.03, env.max[1] + 0.03),
                rng.uniform(0.0, math.pi),
                _PROP_COLOURS[kind][rng.randrange(len(_PROP_COLOURS[kind]))],
            )
            foot = np.array(prop.footprint())
            if any(separation(foot, area) is not None for area in keep_clear):
                continue
            if any(separation(foot, np.array(p.footprint())) is not None for p in placed):
                continue
            if kind == "cup" and _in_front_of(prop, regions.work_area, regions.candidate_tray):
                continue
            if not _in_view(cal, intrinsics, foot, prop.height):
                continue
            placed.append(prop)
            break
        else:
            raise _Retry
    return tuple(placed)


_ROBOT_BASE_M = 0.10
"""Half the side of the square around the arm's base (the base frame's origin) kept clear."""

_PROP_COLOURS: dict[str, tuple[tuple[int, int, int], ...]] = {
    "pen": ((150, 70, 30), (40, 40, 170), (40, 120, 40)),
    "card": ((225, 225, 225), (200, 160, 90), (120, 200, 230)),
    "cup": ((60, 60, 190), (230, 230, 230), (150, 110, 40)),
}


def _in_front_of(prop: Prop, *rects: Rect) -> bool:
    """Whether a tall prop stands nearer the robot (and so the camera) than the far edge of
    a region beside it: it would hide that region's blocks."""
    for rect in rects:
        beside = rect.min[1] - 0.06 <= prop.y <= rect.max[1] + 0.06
        if beside and prop.x < rect.max[0] + CLEARANCE_M:
            return True
    return False


def _in_view(cal: Calibration, intrinsics: Intrinsics, foot: np.ndarray, height: float) -> bool:
    """Whether the footprint, at the table and at ``height``, projects 20 px inside the image."""
    pts = np.array([(x, y, cal.table_z + z) for x, y in foot for z in (0.0, height)])
    uv, depth = cal.base_to_pixel(pts, intrinsics)
    inside = (uv >= 20).all(axis=1) & (uv[:, 0] <= intrinsics.width - 20)
    return bool((inside & (uv[:, 1] <= intrinsics.height - 20) & (depth > 0)).all())


def _tray_poses(
    rng: random.Random, tray: Rect, r: np.ndarray, up: np.ndarray, yaw0: float, n: int
) -> list[Pose2D]:
    """Random slots of a grid in the tray, jittered like blocks put down by hand."""
    centre = np.array(tray.centre)
    along = abs(float(np.dot(np.array(tray.size), np.abs(r))))
    across = abs(float(np.dot(np.array(tray.size), np.abs(up))))
    pitch_a = along / _TRAY_COLUMNS
    pitch_c = across / _TRAY_ROWS
    slots = [(i, j) for i in range(_TRAY_COLUMNS) for j in range(_TRAY_ROWS)]
    chosen = rng.sample(slots, n)
    poses = []
    for i, j in chosen:
        p = (
            centre
            + r * ((i - (_TRAY_COLUMNS - 1) / 2) * pitch_a + rng.uniform(-0.003, 0.003))
            + up * ((j - (_TRAY_ROWS - 1) / 2) * pitch_c + rng.uniform(-0.0025, 0.0025))
        )
        poses.append(Pose2D(float(p[0]), float(p[1]), yaw0 + math.radians(rng.uniform(-6, 6))))
    return poses


def fixed_scenario(
    cal: Calibration,
    sid: str,
    lhs: str,
    res: str,
    candidates: list[str],
    pattern: Pattern,
    seed: int,
) -> Scenario:
    """A hand-written scenario: the generator's layout with a given expression and tray."""
    rng = random.Random(seed)
    r, up, yaw0 = _reading_axes(cal)
    work = cal.workspace.regions.work_area
    tray = cal.workspace.regions.candidate_tray
    size = BLOCK_SIZE_M
    n_row = len(lhs) + len(res)
    centre = np.array(work.centre)
    gaps = [0.004] * (n_row - 1)
    offsets = np.concatenate(([0.0], np.cumsum(np.array(gaps) + size)))
    offsets -= offsets[-1] / 2
    poses = [
        Pose2D(
            float(centre[0] + r[0] * off),
            float(centre[1] + r[1] * off),
            yaw0 + math.radians(rng.uniform(-3, 3)),
        )
        for off in offsets
    ]
    b_index = lhs.index(next(s for s in lhs[1:] if s in "+-*/")) + 1
    moved_idx = {
        "equals": [len(lhs) - 1],
        "operand_equals": [b_index, len(lhs) - 1],
        "operand_gap": [b_index],
    }[pattern]
    tray_syms = [lhs[i] for i in moved_idx] + candidates
    tray_poses = _tray_poses(rng, tray, r, up, yaw0, len(tray_syms))
    specs = [
        BlockSpec(i, lhs[i], poses[i], "expression") for i in range(len(lhs)) if i not in moved_idx
    ]
    ids = iter(range(len(specs), len(specs) + len(tray_syms)))
    actions = []
    for k, (sym, pose) in enumerate(zip(tray_syms, tray_poses, strict=True)):
        bid = next(ids)
        specs.append(BlockSpec(bid, sym, pose, "moved" if k < len(moved_idx) else "candidate"))
        if k < len(moved_idx):
            actions.append(HumanAction(bid, sym, poses[moved_idx[k]]))
    needed = Counter(res)
    have = Counter(candidates)
    solvable = all(have[s] >= n for s, n in needed.items())
    return Scenario(
        id=sid,
        label="solvable" if solvable else "unsolvable",
        operator=next(s for s in lhs[1:] if s in "+-*/"),
        kind="negative" if res.startswith("-") else ("multi" if len(res) > 1 else "single"),
        pattern=pattern,
        expression=lhs,
        expected_result=res,
        reason="" if solvable else f"the candidates {candidates} cannot spell {res}",
        seed=seed,
        blocks=tuple(specs),
        actions=tuple(actions),
        result_slots=tuple(Pose2D(p.x, p.y, yaw0) for p in poses[len(lhs) :]),
        table_z=cal.table_z,
        work_area=work,
        candidate_tray=tray,
        reading_dir=(float(r[0]), float(r[1])),
    )
