# The report of a run in fixed memory: whole-run figures from the aggregates, series of the last ticks only.
import math

import numpy as np
import pytest

from controller.config import ControllerConfig
from controller.report import tick_series
from controller.tick_stats import LATENCY_GROUPS, PERCENTILES, RELATIVE_RESOLUTION
from tests.controller.test_controller_bus import observed_setpoints, run_hand
from tests.controller.test_tick_stats import ROUNDING


def _stage_times(records) -> dict:
    """Each latency group's values (s) of TickRecords, by the definitions of controller.tick_stats."""
    values = np.array([(r.started - r.due, r.received - r.started, r.computed - r.received, r.sent - r.started,
                        r.synced - r.started, r.received - r.synced, r.sent - r.computed) for r in records])
    return {name: values[:, column] for column, name in enumerate(LATENCY_GROUPS)}


def _within(values_s: np.ndarray, q: float, reported_us: float) -> bool:
    """``reported_us`` is numpy's linear percentile of ``values_s`` within the LogHistogram bound (1 ns floor)."""
    ordered = np.sort(values_s)
    rank = (len(ordered) - 1) * q / 100
    below = math.floor(rank)
    fraction = rank - below
    spread = (1 - fraction) * abs(ordered[below]) + fraction * abs(ordered[min(below + 1, len(ordered) - 1)])
    bound = (RELATIVE_RESOLUTION + ROUNDING) * spread + 1e-9
    return abs(reported_us * 1e-6 - np.percentile(values_s, q)) <= bound


def test_the_report_s_latencies_are_numpy_s_of_every_tick_within_the_resolution():
    report, session, _, _ = run_hand(120)
    records = list(session.loop.records)
    assert len(records) == report["ticks"] == 120 and report["series_from_tick"] == 0  # the ring holds them all
    assert report["percentile_resolution"] == RELATIVE_RESOLUTION
    for name, values in _stage_times(records).items():
        reported = report["latency_us"][name]
        assert reported["max"] == pytest.approx(values.max() * 1e6, rel=1e-12), name
        for key, q in PERCENTILES.items():
            assert _within(values, q, reported[key]), (name, key, reported[key], np.percentile(values, q) * 1e6)
    assert report["latency_us"]["first_tick_compute"] == pytest.approx(
        (records[0].computed - records[0].received) * 1e6, rel=1e-12)


def test_the_series_hold_the_last_ticks_and_the_report_counts_every_tick():
    """Tick indices are the schedule's (a skipped cycle skips its index)."""
    report, session, _, frames = run_hand(120, ControllerConfig(series_ticks=40))
    series = tick_series(session)
    assert report["ticks"] == 120 and report["series_ticks"] == series["series_ticks"] == 40
    assert series["tick"] == [record.tick for record in session.loop.records] == sorted(set(series["tick"]))
    assert report["series_from_tick"] == series["series_from_tick"] == series["tick"][0] >= 80
    assert len(series["cost"]) == len(series["response_us"]) == 40
    assert len(series["setpoint_tick"]) == len(series["normal_setpoints_n"]) == 40
    assert series["setpoint_tick"][-1] <= series["tick"][-1]
    # the whole run's figures: every setpoint an outside observer saw, every tick's latencies and iterations
    assert report["setpoints"]["count"] == len(observed_setpoints(frames)) > 40 * len(report["fingers"])
    assert all(histogram.count == 120 for histogram in session.loop.latencies.groups.values())
    assert sum(report["iterations_histogram"].values()) == 120


def test_series_ticks_must_be_positive():
    with pytest.raises(ValueError, match="series_ticks must be >= 1, got 0"):
        ControllerConfig(series_ticks=0)
