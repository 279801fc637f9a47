"""The event-work thread: each event's heavy calls run on it, in order, in the caller's context.

Why one thread: glibc gives every allocating thread a heap of its own and keeps each heap's
peak (assistd/worker_thread.py). The loop test spies on the real stages of a closed loop on the
simulator; nothing is mocked.
"""

from __future__ import annotations

import asyncio
import contextvars
import os
import threading
from pathlib import Path

import pytest

import assistd.loop.session_sink
from assistd.execution.grounding import Grounder
from assistd.loop.pipeline import Pipeline
from assistd.perception.parser import Parser
from assistd.worker_thread import event_work, event_worker
from tests.loop_helpers import SOLVABLE_FIRST, run_loop, write_loop_config

EVENT_ID: contextvars.ContextVar[str] = contextvars.ContextVar("event_id", default="")


async def test_calls_run_in_order_on_one_thread_with_the_callers_context() -> None:
    EVENT_ID.set("ev0007")
    seen: list[tuple[int, str, str]] = []

    def job(n: int) -> int:
        seen.append((n, threading.current_thread().name, EVENT_ID.get()))
        return n * n

    results = await asyncio.gather(*(event_work(job, n) for n in range(5)))
    assert results == [0, 1, 4, 9, 16]
    assert seen == [(n, "assistd-event-work", "ev0007") for n in range(5)]


async def test_a_failing_call_raises_in_the_caller_and_the_thread_goes_on() -> None:
    def fail() -> None:
        raise ValueError("bad mask")

    with pytest.raises(ValueError, match="bad mask"):
        await event_work(fail)
    assert await event_work(lambda: "still here") == "still here"


@pytest.mark.skipif(not hasattr(os, "fork"), reason="fork is POSIX")
def test_a_forked_child_starts_a_thread_of_its_own() -> None:
    parent = event_worker()
    pid = os.fork()
    if pid == 0:  # the child: the parent's thread was not copied, a new one must serve
        try:
            child = event_worker()
            ok = child is not parent and child.submit(lambda: 42).result(timeout=5) == 42
        finally:
            os._exit(0 if ok else 1)
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0
    assert event_worker() is parent


def test_an_events_parse_grounding_and_files_run_on_the_event_thread(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    threads: dict[str, set[str]] = {"parse": set(), "ground": set(), "files": set()}

    def spy(what: str, call):  # type: ignore[no-untyped-def]
        def recorded(*args, **kwargs):  # type: ignore[no-untyped-def]
            threads[what].add(threading.current_thread().name)
            return call(*args, **kwargs)

        return recorded

    monkeypatch.setattr(Parser, "parse", spy("parse", Parser.parse))
    monkeypatch.setattr(Grounder, "ground", spy("ground", Grounder.ground))
    write = assistd.loop.session_sink.write_event_dir
    monkeypatch.setattr(assistd.loop.session_sink, "write_event_dir", spy("files", write))
    config = write_loop_config(tmp_path, scenario=SOLVABLE_FIRST)
    pipeline: Pipeline
    pipeline, code = asyncio.run(run_loop(config, tmp_path / "s", max_events=1))
    assert code == 0, pipeline.supervisor.failure
    assert [d.status.value for d in pipeline.decisions] == ["executed"]
    assert threads == {name: {"assistd-event-work"} for name in threads}, threads
