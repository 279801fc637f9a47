"""Shared fixtures. Every coroutine test fails if it leaves asyncio tasks running, and the
session fails if a test leaves a new file or folder in the checkout.

The simulator's fixtures (``cal``, ``parser``, ``sim40``, ``shared_rig``) are module-scoped, as
each module had them: a module gets its own, built the first time one of its tests asks. They
import what they build when they build it, so that a test that needs none loads none of it.
"""

from __future__ import annotations

import asyncio
import subprocess
from collections.abc import AsyncIterator, Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

if TYPE_CHECKING:
    from assistd.bench.execution import SimRig
    from assistd.geometry.calibration import Calibration
    from assistd.perception.parser import Parser
    from assistd.sim.scenario import Scenario


@pytest.fixture
async def _no_leaked_tasks() -> AsyncIterator[None]:
    before = asyncio.all_tasks()
    yield
    leaked = [
        t for t in asyncio.all_tasks() - before if t is not asyncio.current_task() and not t.done()
    ]
    for task in leaked:
        task.cancel()
    assert not leaked, f"test leaked running tasks: {[t.get_name() for t in leaked]}"


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if isinstance(item, pytest.Function) and asyncio.iscoroutinefunction(item.obj):
            item.fixturenames.append("_no_leaked_tasks")


CHECKOUT = Path(__file__).resolve().parents[1]
_NOT_CHECKED = frozenset(
    {".venv", "build", "__pycache__", ".pytest_cache", ".mypy_cache", ".ruff_cache", ".hypothesis"}
)
"""Paths with one of these parts (and ``*.egg-info``) are environments, builds and caches."""


def _untracked_in_checkout() -> set[str] | None:
    """Untracked and ignored paths of the checkout, as git lists them (None: git unusable)."""
    try:
        done = subprocess.run(
            [
                *("git", "-C", str(CHECKOUT), "status", "--porcelain", "--ignored", "-z"),
                *("--untracked-files=all", "--", ".", ":(exclude).venv"),
            ],
            capture_output=True,
            text=True,
            timeout=60,
            check=True,
        )
    except (OSError, subprocess.SubprocessError):
        return None  # no git, or not a checkout (an installed copy of the tests)
    paths: set[str] = set()
    for entry in done.stdout.split("\0"):
        if entry[:3] not in ("?? ", "!! "):
            continue  # tracked files (and rename sources): edits are not what is looked for
        path = entry[3:]
        if not any(_skipped(part) for part in path.split("/")):
            paths.add(path)
    # git lists no empty folder: a data_dir created and left empty shows at the top only.
    paths.update(f"{p.name}/" for p in CHECKOUT.iterdir() if p.is_dir() and not _skipped(p.name))
    return paths


def _skipped(name: str) -> bool:
    return name in _NOT_CHECKED or name.endswith(".egg-info")


@pytest.fixture(scope="session", autouse=True)
def _tests_write_only_to_temporary_folders() -> Iterator[None]:
    """Fails the session if a test left a new file in the checkout (tmp_path is the place)."""
    before = _untracked_in_checkout()
    yield
    if before is None:
        return
    after = _untracked_in_checkout()
    appeared = sorted((after or set()) - before)
    assert not appeared, (
        "tests wrote into the checkout (use tmp_path, or --session-dir / a copied config "
        f"with session.data_dir): {appeared[:20]}"
    )


@pytest.fixture(autouse=True)
def _no_key_from_the_developers_shell(monkeypatch: pytest.MonkeyPatch) -> None:
    """The model key comes from the environment first: a test sets it where it wants one."""
    for name in ("ASSISTD_VLM_API_KEY", "CREDENTIALS_DIRECTORY"):
        monkeypatch.delenv(name, raising=False)


# --- the simulator's fixtures ---------------------------------------------------------------


@pytest.fixture(scope="module")
def cal() -> Calibration:
    """The calibration shipped in ``calibration/`` (what the simulator renders with)."""
    from assistd.geometry.calibration import load_default

    return load_default()


@pytest.fixture(scope="module")
def parser(cal: Calibration) -> Parser:
    """The default parser (depth backend) on :func:`cal`."""
    from assistd.config import Config
    from assistd.perception.parser import Parser

    return Parser.from_config(Config(), cal)


@pytest.fixture(scope="module")
def sim40(cal: Calibration) -> list[Scenario]:
    """The 40 scenarios of the ``sim40`` suite."""
    from assistd.sim.scenarios import suite

    return suite("sim40", cal)


@pytest.fixture(scope="module")
def shared_rig() -> Iterator[SimRig]:
    """One connected sim arm and world for the module (pymycobot's constructor is slow); a
    test's own fixture resets it."""
    from assistd.bench.execution import SimRig

    rig = asyncio.run(SimRig.open(rate=50.0))
    yield rig
    asyncio.run(rig.close())
