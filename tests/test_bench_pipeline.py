"""``assistd bench pipeline`` and ``bench soak``, run briefly on the simulator: the figures are
there and hang together. The speed targets are the benchmarks' to measure, not a test's."""

from __future__ import annotations

from pathlib import Path

import pytest

from assistd.bench.loop_probes import Histogram
from assistd.bench.pipeline import bench_pipeline, calls_per_decision_point
from assistd.bench.sim_loop import sim_loop_config
from assistd.bench.soak import bench_soak


def test_the_histogram_gives_nearest_rank_quantiles() -> None:
    h = Histogram(resolution_s=0.001, limit_s=1.0)
    assert h.quantile(0.5) is None
    for ms in range(1, 101):  # 1 … 100 ms
        h.add(ms / 1000 - 0.0005)
    h.add(5.0)  # beyond the last bin: counted there, and kept as the maximum
    assert h.n == 101
    assert h.quantile(0.5) == pytest.approx(0.051)
    assert h.quantile(0.99) == pytest.approx(0.100)
    assert h.summary_ms()["max_ms"] == 5000.0


@pytest.mark.slow
@pytest.mark.timeout(300)
async def test_bench_pipeline_times_each_decision_to_the_first_arm_command(
    tmp_path: Path,
) -> None:
    # The demo: the person moves the "3" (nothing to complete: wait), then the "=" (the robot
    # places the "5"), as in test_closed_loop.
    r = await bench_pipeline(events=2, speed=4.0, scenario="demo", trials=0, out=tmp_path)
    assert r["exit_code"] == 0 and r["stop_reason"] == "--max-events 2 reached"
    assert r["by_status"] == {"waited": 1, "executed": 1}
    overhead, stages = r["local_overhead_ms"], r["overhead_stages_ms"]
    assert overhead["n"] == 1 and overhead["p50"] > 0
    # The stages partition the overhead: snapshot → controller → … → first command.
    assert all(s["n"] == 1 and s["p50"] >= 0 for s in stages.values())
    assert sum(s["p50"] for s in stages.values()) == pytest.approx(overhead["p50"], abs=0.5)
    assert r["decision_without_arm_ms"]["n"] == 1
    lag = r["loop_lag"]
    assert lag["samples"] > 100 and 0 <= lag["p50_ms"] <= lag["p99_ms"] <= lag["max_ms"]
    assert 0 < r["loop_lag_deciding"]["samples"] < lag["samples"]
    # Two JPEGs (I⁻, marked I⁺) and the ID list per decision, read back from the session.
    assert r["payload_bytes"]["n"] == 2 and r["payload_bytes"]["p50"] > 10_000
    assert r["event_dir_bytes"]["p50"] > r["payload_bytes"]["p50"]
    assert r["planner_calls_per_decision"] == {1: 2} and r["one_planner_call_per_decision"]
    assert r["i_plus_parsed_ahead"]["hits"] >= 1  # I+ parsed while the monitor waited
    assert (tmp_path / "session" / "events" / "ev0002" / "execution.json").is_file()
    assert "calls_per_decision_point" not in r


@pytest.mark.slow
@pytest.mark.timeout(300)
async def test_planner_calls_per_decision_point_proposed_against_always_on(
    tmp_path: Path,
) -> None:
    config = sim_loop_config(scenario="demo", speed=20.0)
    r = await calls_per_decision_point(config, "demo", 1, 0, tmp_path)
    proposed, always_on = r["proposed"], r["always_on"]
    assert proposed["trials"] == always_on["trials"] == 1
    assert proposed["calls_each"] == [1]
    assert 1 <= always_on["calls_each"][0] <= 3  # the paper's cap
    # Always-on sends its clips: more bytes per decision point than I⁻ and I⁺.
    assert always_on["payload_bytes"]["mean"] > proposed["payload_bytes"]["mean"] > 10_000


@pytest.mark.slow
@pytest.mark.timeout(300)
async def test_bench_soak_runs_for_simulated_minutes_and_reports_memory(tmp_path: Path) -> None:
    r = await bench_soak(minutes=1.0, sample_every_s=10.0, warmup_s=20.0, out=tmp_path)
    assert r["exit_code"] == 0 and r["stop_reason"] == "soak: 1 simulated minutes"
    assert 1.0 <= r["simulated_min"] < 1.2
    assert r["wall_min"] > 0 and r["real_time_factor"] > 0
    assert r["decisions"] >= 1 and r["frames"] >= 1800
    rss = r["rss"]
    assert len(rss["samples"]) >= 5
    assert rss["samples"][-1]["sim_min"] >= 1.0
    assert all(s["rss_mb"] > 0 for s in rss["samples"])
    assert rss["warm_at_sim_min"] >= 20 / 60 and rss["trend_mb_per_30_sim_min"] is not None
    assert rss["growth_mb"] == pytest.approx(rss["end_mb"] - rss["warm_mb"], abs=0.05)
    assert rss["warm_at_sim_min"] < rss["half_way_at_sim_min"] < rss["samples"][-1]["sim_min"]
    assert rss["growth_second_half_mb"] == pytest.approx(
        rss["end_mb"] - rss["half_way_mb"], abs=0.05
    )
    assert rss["floor_warm_mb"] <= rss["warm_mb"] and rss["floor_end_mb"] <= rss["end_mb"]
    assert rss["floor_growth_mb"] == pytest.approx(
        rss["floor_end_mb"] - rss["floor_warm_mb"], abs=0.05
    )
    # Everything the pipeline started has ended.
    assert r["tasks_alive_after"] == r["tasks_alive_before"] and r["tasks_left"] == []
    assert r["threads_after"] == r["threads_before"]
    assert r["loop_lag"]["samples"] > 100
