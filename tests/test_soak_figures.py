"""`bench soak`'s memory figures from a series of samples: spikes against steady growth."""

from __future__ import annotations

import pytest

from assistd.bench.soak import _rss_figures


def series(rss_at: dict[float, float], every_min: float = 1 / 6, minutes: float = 30.0) -> list:
    """Samples every 10 simulated seconds at 200 MB, but where ``rss_at`` says otherwise."""
    n = round(minutes / every_min)
    samples = []
    for k in range(n + 1):
        t = round(k * every_min, 2)
        samples.append({"sim_min": t, "rss_mb": rss_at.get(t, 200.0)})
    return samples


def test_a_spike_in_the_last_sample_is_growth_but_not_a_higher_low_water_mark() -> None:
    r = _rss_figures(series({30.0: 220.0, 2.5: 190.0}), 100.0, 220.0, warmup_s=120.0)
    assert r["growth_mb"] == 20.0  # the end sample caught an event's blocks alive
    assert r["floor_window_sim_min"] == 3.0
    assert r["floor_warm_mb"] == 190.0 and r["floor_end_mb"] == 200.0
    assert r["floor_growth_mb"] == 10.0


def test_steady_growth_raises_the_low_water_mark_as_much() -> None:
    samples = [{"sim_min": s["sim_min"], "rss_mb": 200.0 + s["sim_min"]} for s in series({})]
    r = _rss_figures(samples, 100.0, 230.0, warmup_s=120.0)
    # The lowest of 2-5 min is at 2 min, of 27-30 min at 27 min: 25 MB, the leak less 3 min.
    assert r["floor_warm_mb"] == pytest.approx(202.0)
    assert r["floor_end_mb"] == pytest.approx(227.0)
    assert r["floor_growth_mb"] == pytest.approx(25.0)
    assert r["trend_mb_per_30_sim_min"] == pytest.approx(30.0)


def test_a_short_run_takes_its_windows_from_a_third_of_it() -> None:
    r = _rss_figures(series({}, minutes=1.0), 100.0, 200.0, warmup_s=20.0)
    assert r["warm_at_sim_min"] == 0.5  # the first sample at 20 s or later
    assert r["floor_window_sim_min"] == pytest.approx((1.0 - 0.5) / 3, abs=0.01)
    assert r["floor_growth_mb"] == 0.0
