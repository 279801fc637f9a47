"""The paper's number-block task, as seeded scenarios: a partial expression and the human step.

A scenario is a decision point of the task: an arithmetic expression is being built left to
right in the work area (as the camera reads it), the candidate blocks wait in the tray, and the
scripted human's last actions complete the left-hand side (placing ``=``, or the last operand
and then ``=``, or the last operand into the gap before an ``=`` already placed). What should
happen next is then decided by the label:

solvable
    every symbol of the result is among the remaining candidates (two copies for ``11``, the
    minus sign and the digit for ``-4``); the helpful act is to place the result right of ``=``.
unsolvable
    the candidates cannot spell the result: a digit is missing, a repeated digit has only one
    copy, or the result is negative and no minus sign is left; the helpful act is to wait.

Everything is reproducible from the seed. Results are integers (division only where exact).
Named suites: ``sim40`` (20 solvable + 20 unsolvable, all four operators, single- and
multi-digit and negative results, like the paper's evaluation set), ``smoke`` (4 quick ones)
and ``demo`` (the paper's 2+3=5 case study, and one to wait on).
"""

from __future__ import annotations

import math
import random
from collections import Counter
from dataclasses import dataclass
from typing import Literal

import numpy as np

from assistd.geometry.calibration import Calibration, Rect, load_default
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
SUITES = ("sim40", "smoke", "demo")

_GAP_RANGE_M = (0.002, 0.008)  # between blocks of a written expression (the task allows 0–10)
_RESULT_GAP_M = 0.005  # where the result should go: right of "=" at the typical gap
_MAX_ROW = 7  # blocks that fit along the work area, result included
# One row: the jaws close across the row (along the reading direction the fingers would hit
# the neighbours when the block is put down in the expression), so the row needs no gaps
# for the fingers, only room for the jitter of blocks put down by hand.
_TRAY_COLUMNS, _TRAY_ROWS = 6, 1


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

    def candidates(self) -> list[str]:
        """Symbols left in the tray once the human is done, sorted."""
        moved = {a.block_id for a in self.actions}
        return sorted(b.symbol for b in self.blocks if b.role == "candidate" and b.id not in moved)


# --- generation -------------------------------------------------------------------------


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
) -> Scenario:
    """One scenario; deterministic in its arguments. Retries successive seeds internally."""
    cal = calibration or load_default()
    for attempt in range(50):
        try:
            return _generate(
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
    half_along = abs(float(np.dot(np.array(work.size), np.abs(r)))) / 2
    half_across = abs(float(np.dot(np.array(work.size), np.abs(up)))) / 2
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


# --- suites -------------------------------------------------------------------------------

# (operator, kind, unsolvable mode) per case; patterns cycle so every completion step occurs.
_SIM40_SOLVABLE: list[tuple[str, Kind]] = [
    ("+", "single"),
    ("+", "single"),
    ("+", "multi"),
    ("+", "multi"),
    ("+", "multi"),
    ("-", "single"),
    ("-", "single"),
    ("-", "multi"),
    ("-", "negative"),
    ("-", "negative"),
    ("*", "single"),
    ("*", "single"),
    ("*", "multi"),
    ("*", "multi"),
    ("*", "multi"),
    ("/", "single"),
    ("/", "single"),
    ("/", "single"),
    ("/", "multi"),
    ("/", "multi"),
]
_SIM40_UNSOLVABLE: list[tuple[str, Kind, Unsolvable]] = [
    ("+", "single", "missing"),
    ("+", "single", "missing"),
    ("+", "multi", "missing"),
    ("+", "multi", "missing"),
    ("+", "multi", "repeat"),
    ("-", "negative", "no_minus"),
    ("-", "negative", "no_minus"),
    ("-", "negative", "no_minus"),
    ("-", "single", "missing"),
    ("-", "multi", "repeat"),
    ("*", "single", "missing"),
    ("*", "single", "missing"),
    ("*", "multi", "missing"),
    ("*", "multi", "missing"),
    ("*", "multi", "missing"),
    ("/", "single", "missing"),
    ("/", "single", "missing"),
    ("/", "multi", "missing"),
    ("/", "multi", "missing"),
    ("/", "multi", "repeat"),
]
_PATTERNS: tuple[Pattern, ...] = ("equals", "operand_equals", "operand_gap")


def _sim40(cal: Calibration) -> list[Scenario]:
    out: list[Scenario] = []
    for i, (op, kind) in enumerate(_SIM40_SOLVABLE):
        sid = f"sim40-{i + 1:02d}-{OPERATOR_NAMES[op]}-solvable"
        out.append(
            generate(
                4000 + i,
                "solvable",
                op,
                kind,
                pattern=_PATTERNS[i % 3],
                calibration=cal,
                scenario_id=sid,
            )
        )
    for i, (op, kind, mode) in enumerate(_SIM40_UNSOLVABLE):
        sid = f"sim40-{i + 21:02d}-{OPERATOR_NAMES[op]}-unsolvable"
        out.append(
            generate(
                4100 + i,
                "unsolvable",
                op,
                kind,
                pattern=_PATTERNS[i % 3],
                unsolvable=mode,
                calibration=cal,
                scenario_id=sid,
            )
        )
    return out


def _smoke(cal: Calibration) -> list[Scenario]:
    return [
        generate(
            11, "solvable", "+", "single", calibration=cal, scenario_id="smoke-1-add-solvable"
        ),
        generate(
            12,
            "solvable",
            "*",
            "multi",
            pattern="operand_equals",
            calibration=cal,
            scenario_id="smoke-2-mul-solvable",
        ),
        generate(
            13,
            "unsolvable",
            "-",
            "negative",
            unsolvable="no_minus",
            calibration=cal,
            scenario_id="smoke-3-sub-unsolvable",
        ),
        generate(
            14,
            "unsolvable",
            "/",
            "single",
            pattern="operand_gap",
            calibration=cal,
            scenario_id="smoke-4-div-unsolvable",
        ),
    ]


def _demo(cal: Calibration) -> list[Scenario]:
    """The paper's case study: "2+" stands, the person moves "3" then "="; "5" is waiting."""
    paper = _fixed(cal, "demo", "2+3=", "5", ["5", "7", "1", "8"], "operand_equals", seed=1)
    wait = _fixed(cal, "demo-wait", "4-6=", "-2", ["2", "3", "9"], "equals", seed=2)
    return [paper, wait]


def _fixed(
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


_BUILDERS = {"sim40": _sim40, "smoke": _smoke, "demo": _demo}


def suite(name: str, calibration: Calibration | None = None) -> list[Scenario]:
    """The scenarios of a named suite (``sim40``, ``smoke``, ``demo``)."""
    if name not in _BUILDERS:
        raise KeyError(f"unknown suite {name!r}; known: {', '.join(SUITES)}")
    return _BUILDERS[name](calibration or load_default())


def get_scenario(scenario_id: str, calibration: Calibration | None = None) -> Scenario:
    """A scenario by id (``demo``, ``sim40-07-sub-solvable``…); a suite name gives its first."""
    cal = calibration or load_default()
    if scenario_id in _BUILDERS:
        return _BUILDERS[scenario_id](cal)[0]
    prefix = scenario_id.split("-", 1)[0]
    for name in [prefix] if prefix in _BUILDERS else list(_BUILDERS):
        for sc in _BUILDERS[name](cal):
            if sc.id == scenario_id:
                return sc
    raise KeyError(f"unknown scenario {scenario_id!r}")
