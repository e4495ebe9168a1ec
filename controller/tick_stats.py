# Whole-run statistics in fixed memory: a log-spaced histogram (count, min, max, mean, percentiles), a ring of events.
"""LogHistogram: what a run of any length reports, in a few tens of KiB.

The bins are log-spaced in ``|value|`` from ``smallest`` to ``largest``,
each ``(1 + resolution) ** 2`` times as wide as the one before, on either
sign, plus one bin for ``|value| < smallest``. A bin stands for its
geometric middle, clamped to the exact minimum and maximum seen, so every
value in ``[smallest, largest)`` is stood for within ``resolution`` of
itself (relative), and one below ``smallest`` within ``smallest``
(absolute). A percentile interpolates between the stand-ins of the two
order statistics around its rank, as ``numpy.percentile`` (linear) does
between the values themselves; so its error is at most
``resolution * ((1 - f) |x_k| + f |x_k+1|) + smallest`` (``x_k``,
``x_k+1``: those order statistics, ``f``: the fraction between them), that
is ``resolution * |p| + smallest`` when the values have one sign. Count,
minimum, maximum and mean are exact (the mean up to float rounding).
"""

from __future__ import annotations

import math
from collections import deque
from typing import Iterator

import numpy as np

#: The relative resolution (0.5 %) of the report's percentiles.
RELATIVE_RESOLUTION = 0.005
#: The events of one kind a run keeps (lost fingers' switches, regrasps): the last ones, the older counted.
EVENTS_KEPT = 1_000


class EventRing:
    """The last ``size`` events of a run, oldest first, and how many older
    ones were dropped: a run's faults never grow its memory."""

    def __init__(self, size: int = EVENTS_KEPT):
        self.items: deque = deque(maxlen=size)
        self.dropped = 0

    def append(self, item) -> None:
        if len(self.items) == self.items.maxlen:
            self.dropped += 1
        self.items.append(item)

    def __iter__(self) -> Iterator:
        return iter(self.items)

    def __len__(self) -> int:
        return len(self.items)


class LogHistogram:
    """Streaming statistics of real numbers (any unit; ``smallest`` and
    ``largest`` in that unit bound the range resolved relatively)."""

    def __init__(self, smallest: float, largest: float, resolution: float = RELATIVE_RESOLUTION):
        if not 0 < smallest < largest or not 0 < resolution < 1:
            raise ValueError(f"need 0 < smallest < largest and 0 < resolution < 1, got {smallest}, {largest}, "
                             f"{resolution}")
        self.smallest, self.resolution = smallest, resolution
        self._log_ratio = 2 * math.log1p(resolution)  # each bin (1 + resolution)^2 times the one before
        self._bins = math.ceil(math.log(largest / smallest) / self._log_ratio)
        self.counts = np.zeros(2 * self._bins + 1, np.int64)  # negative (largest first), zero, positive
        self._tally = memoryview(self.counts)  # the same counts: "+= 1" through it costs half the array's
        self.count = 0
        self.total = 0.0
        self.min = math.inf
        self.max = -math.inf

    def add(self, value: float) -> None:
        """One finite value (ValueError for NaN or infinity)."""
        if not math.isfinite(value):
            raise ValueError(f"LogHistogram: values must be finite, got {value}")
        self.count += 1
        self.total += value
        if value < self.min:
            self.min = value
        if value > self.max:
            self.max = value
        self._tally[self._index(value)] += 1

    @property
    def mean(self) -> float | None:
        return self.total / self.count if self.count else None

    def percentile(self, q: float) -> float | None:
        """The ``q``-th percentile (0..100), numpy's linear method within the
        module's bound; None for no values."""
        if not self.count:
            return None
        rank = (self.count - 1) * q / 100
        below = math.floor(rank)
        low = self._order_statistic(below)
        high = self._order_statistic(min(below + 1, self.count - 1))
        return low + (rank - below) * (high - low)

    def _index(self, value: float) -> int:
        magnitude = abs(value)
        if magnitude < self.smallest:
            return self._bins
        offset = min(int(math.log(magnitude / self.smallest) / self._log_ratio), self._bins - 1)
        return self._bins + 1 + offset if value > 0 else self._bins - 1 - offset

    def _order_statistic(self, rank: int) -> float:
        """The stand-in of the ``rank``-th smallest value (0-based); the ends exact."""
        if rank == 0:
            return self.min
        if rank == self.count - 1:
            return self.max
        index = int(np.searchsorted(np.cumsum(self.counts), rank, side="right"))
        if index == self._bins:
            middle = 0.0
        else:
            offset = abs(index - self._bins) - 1
            middle = math.copysign(self.smallest * math.exp((offset + 0.5) * self._log_ratio), index - self._bins)
        return min(max(middle, self.min), self.max)


#: The latency groups of a tick (µs), whole and by stage: jitter is the
#: wake-up (due to start), receive is start to the last frame in (or the
#: window's end), tick is start to the last setpoint sent; the stages split
#: that into sync (drain, heartbeat, geometry requests, SYNC sent), wait
#: (SYNC to the last frame in), compute and send (setpoints and status).
LATENCY_GROUPS = ("jitter", "receive", "compute", "tick", "sync", "wait", "send")
#: Latencies (s) resolved relatively from 1 ns to 1000 s; below 1 ns within 1 ns.
LATENCY_RANGE_S = (1e-9, 1e3)
#: The report's latency percentiles: key -> q (0..100).
PERCENTILES = {"p50": 50, "p99": 99, "p999": 99.9}


class TickLatencies:
    """The LATENCY_GROUPS of every tick of a run, each in a LogHistogram (s),
    and the first tick's compute (s)."""

    def __init__(self):
        self.groups = {name: LogHistogram(*LATENCY_RANGE_S) for name in LATENCY_GROUPS}
        self.first_compute: float | None = None

    def add(self, record) -> None:
        """A TickRecord's stage times (s on the loop's clock)."""
        r = record
        values = (r.started - r.due, r.received - r.started, r.computed - r.received, r.sent - r.started,
                  r.synced - r.started, r.received - r.synced, r.sent - r.computed)
        for histogram, value in zip(self.groups.values(), values):
            histogram.add(value)
        if self.first_compute is None:
            self.first_compute = r.computed - r.received

    def summary(self) -> dict:
        """JSON-ready (µs): PERCENTILES and max per group (None for no tick),
        and ``first_tick_compute``."""
        def micro(value: float | None) -> float | None:
            return None if value is None else value * 1e6

        groups = {name: {key: micro(histogram.percentile(q)) for key, q in PERCENTILES.items()}
                  | {"max": micro(histogram.max if histogram.count else None)}
                  for name, histogram in self.groups.items()}
        return groups | {"first_tick_compute": micro(self.first_compute)}
