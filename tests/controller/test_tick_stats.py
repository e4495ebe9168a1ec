# LogHistogram against numpy on seeded random data: percentiles within the documented bound, the rest exact.
import math

import numpy as np
import pytest

from controller.tick_stats import RELATIVE_RESOLUTION, LogHistogram

QS = (0, 0.1, 1, 10, 25, 50, 75, 90, 99, 99.9, 100)
#: float rounding at a bin's edge: far below the resolution
ROUNDING = 1e-12


def _filled(values: np.ndarray, smallest: float, largest: float) -> LogHistogram:
    histogram = LogHistogram(smallest, largest)
    for value in values:
        histogram.add(float(value))
    return histogram


def _bound(values: np.ndarray, q: float, smallest: float) -> float:
    """The module's bound: r ((1 - f) |x_k| + f |x_k+1|) + smallest, around numpy's linear rank."""
    ordered = np.sort(values)
    rank = (len(ordered) - 1) * q / 100
    below = math.floor(rank)
    fraction = rank - below
    above = min(below + 1, len(ordered) - 1)
    spread = (1 - fraction) * abs(ordered[below]) + fraction * abs(ordered[above])
    return (RELATIVE_RESOLUTION + ROUNDING) * spread + smallest


@pytest.mark.parametrize("name,values", [
    ("lognormal latencies, s", np.random.default_rng(1).lognormal(math.log(300e-6), 0.8, 20_000)),
    ("uniform, s", np.random.default_rng(2).uniform(1e-6, 4e-3, 5_000)),
    ("few values", np.random.default_rng(3).exponential(1e-3, 7)),
    ("mixed signs with zeros", np.concatenate([np.random.default_rng(4).normal(0.0, 2e-5, 3_000), np.zeros(50)])),
    ("cycles", np.random.default_rng(5).integers(250_000, 320_000, 4_000).astype(float)),
])
def test_percentiles_are_within_the_documented_bound_of_numpy(name, values):
    smallest, largest = (1e-9, 1e3) if name != "cycles" else (1.0, 1e15)
    histogram = _filled(values, smallest, largest)
    for q in QS:
        assert abs(histogram.percentile(q) - np.percentile(values, q)) <= _bound(values, q, smallest), (name, q)


def test_the_bound_is_reached_not_just_respected():
    """Values spread over many bins: the error is of the order of the
    resolution (so the histogram does not hide an exact sort)."""
    values = np.random.default_rng(6).lognormal(0.0, 1.0, 10_000)
    histogram = _filled(values, 1e-9, 1e3)
    errors = [abs(histogram.percentile(q) / np.percentile(values, q) - 1) for q in range(1, 100)]
    assert RELATIVE_RESOLUTION / 20 < max(errors) <= RELATIVE_RESOLUTION + ROUNDING


def test_count_min_max_mean_are_exact():
    values = np.random.default_rng(7).normal(1e-3, 1e-4, 1_000)
    histogram = _filled(values, 1e-9, 1e3)
    assert histogram.count == len(values)
    assert (histogram.min, histogram.max) == (values.min(), values.max())
    assert histogram.mean == pytest.approx(values.mean(), rel=1e-12)
    assert (histogram.percentile(0), histogram.percentile(100)) == (values.min(), values.max())


def test_constant_values_give_that_value_at_every_percentile():
    histogram = _filled(np.full(100, 2.5e-4), 1e-9, 1e3)
    assert {histogram.percentile(q) for q in QS} == {2.5e-4}


def test_memory_is_fixed_by_the_range_and_resolution_not_the_count():
    histogram = LogHistogram(1e-9, 1e3)
    size = histogram.counts.nbytes
    for value in np.random.default_rng(8).lognormal(-8.0, 2.0, 50_000):
        histogram.add(float(value))
    assert histogram.counts.nbytes == size < 64 * 1024
    assert histogram.counts.sum() == 50_000


def test_values_outside_the_range_stay_within_min_and_max():
    histogram = _filled(np.array([5e3, 6e3, 7e3]), 1e-9, 1e3)  # beyond largest: one clipped bin
    assert histogram.percentile(50) == pytest.approx(6e3, rel=0.2) and 5e3 <= histogram.percentile(50) <= 7e3


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_a_value_that_is_not_finite_is_refused(value):
    with pytest.raises(ValueError, match=f"must be finite, got {value}"):
        LogHistogram(1e-9, 1.0).add(value)


def test_empty_and_bad_ranges():
    assert LogHistogram(1e-9, 1.0).percentile(50) is None and LogHistogram(1e-9, 1.0).mean is None
    with pytest.raises(ValueError, match="smallest < largest"):
        LogHistogram(1.0, 1e-9)


def test_the_m68k_cycles_summary_is_numpy_s_within_the_bound_with_exact_overruns():
    from controller.m68k.summary import TargetCycles, m68k_summary

    rng = np.random.default_rng(9)
    cycles = rng.integers(200_000, 700_000, 3_000)
    iterations = rng.integers(0, 4, 3_000)  # a tick of 0 iterations has no cycles per iteration
    target = TargetCycles(cpu_hz=25e6, budget_s=0.02)
    for tick_cycles, tick_iterations in zip(cycles, iterations):
        target.add(int(tick_cycles), int(tick_iterations))
    summary = m68k_summary(target)
    assert summary["ticks"] == 3_000 and summary["cycles_per_tick"]["max"] == cycles.max()
    assert summary["emulated_overruns"] == np.count_nonzero(cycles > 0.02 * 25e6) > 0
    for key, q in (("p50", 50), ("p99", 99)):
        assert abs(summary["cycles_per_tick"][key] - np.percentile(cycles, q)) <= _bound(cycles, q, 1.0)
    per_iteration = cycles[iterations > 0] / iterations[iterations > 0]
    assert abs(summary["cycles_per_iteration"] - np.median(per_iteration)) <= _bound(per_iteration, 50, 1.0)
    assert summary["tick_ms_p50"] == pytest.approx(summary["cycles_per_tick"]["p50"] / 25e6 * 1e3, rel=1e-12)
