"""The named scenario suites of the number-block task, and the endless stream of a scene.

``sim40`` (20 solvable + 20 unsolvable, all four operators, single- and multi-digit and
negative results, like the paper's evaluation set; some with two blocks moved in the last
interaction, distractors on the table or an expression off its row), ``smoke`` (4 quick
ones) and ``demo`` (the paper's 2+3=5 case study, and one to wait on);
:func:`scenario_stream` cycles a suite for a scene that goes on. Everything is reproducible
from the seeds.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import numpy as np

from assistd.geometry.calibration import Calibration, load_default
from assistd.sim.scenario import OPERATOR_NAMES, Kind, Pattern, Scenario, Unsolvable
from assistd.sim.scenario_generator import fixed_scenario, generate

SUITES = ("sim40", "smoke", "demo")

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


def _richer(i: int) -> dict[str, Any]:
    """The richer-scene features of case ``i`` (alike in both halves): the last operand and
    ``=`` in one interaction, 1–3 distractors on the table, an expression off its row."""
    return {
        "together": i % 6 == 1,  # an operand_equals case (i % 3 == 1)
        "props": (i // 4) % 3 + 1 if i % 4 == 2 else 0,
        "aligned": i % 5 != 3,
    }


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
                **_richer(i),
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
                **_richer(i),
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
    paper = fixed_scenario(cal, "demo", "2+3=", "5", ["5", "7", "1", "8"], "operand_equals", seed=1)
    wait = fixed_scenario(cal, "demo-wait", "4-6=", "-2", ["2", "3", "9"], "equals", seed=2)
    return [paper, wait]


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


def scenario_stream(
    name: str, seed: int = 0, calibration: Calibration | None = None
) -> Iterator[Scenario]:
    """Scenarios for a scene that goes on: ``name`` first, then its suite forever.

    ``name`` is a scenario id (``demo``, ``sim40-07-sub-solvable``), or a suite name
    (``sim40``, ``smoke``), in which case the seed also picks the first scenario. The suite,
    the one ``name`` is or whose prefix it has (``sim40`` otherwise), is cycled in seeded
    random order, never the same scenario twice in a row.
    """
    cal = calibration or load_default()
    prefix = name.split("-", 1)[0]
    suite_name = name if name in SUITES else prefix if prefix in SUITES else "sim40"
    members = suite(suite_name, cal)
    last: str | None = None
    if not (name in SUITES and all(sc.id != name for sc in members)):
        first = get_scenario(name, cal)
        yield first
        last = first.id
    rng = np.random.default_rng([seed, 74])
    while True:
        order = [members[int(i)] for i in rng.permutation(len(members))]
        if len(order) > 1 and order[0].id == last:
            order = order[1:] + order[:1]
        yield from order
        last = order[-1].id
