# The report's m68k section: the emulated 68040's cycles per tick and per iteration, and its overruns at its clock.
"""From the (cycles, iterations) of every tick that ran the kernel, kept in
fixed memory: percentiles from log-spaced histograms (within
:data:`controller.tick_stats.RELATIVE_RESOLUTION`), the maximum and the
overruns exact."""

from __future__ import annotations

from ..tick_stats import LogHistogram

#: Musashi's own caveat, stated wherever its counts are reported.
CYCLE_CAVEAT = ("Musashi's 68040 cycle counts approximate the real chip's (it times most instructions as a 68020): "
                "an emulator's count, not a measurement on silicon")
#: Cycle counts resolved relatively from 1 to 1e15 cycles.
CYCLE_RANGE = (1.0, 1e15)


class TargetCycles:
    """The emulated cycles of every tick run on the 68040 (arith m68k).
    cpu_hz: the emulated clock, Hz; budget_s: the tick's compute budget, s.
    An emulated overrun is a tick whose cycles exceed ``budget_s * cpu_hz``."""

    def __init__(self, cpu_hz: float, budget_s: float):
        self.cpu_hz = cpu_hz
        self.budget_cycles = budget_s * cpu_hz
        self.per_tick = LogHistogram(*CYCLE_RANGE)
        self.per_iteration = LogHistogram(*CYCLE_RANGE)
        self.overruns = 0

    def add(self, cycles: int, iterations: int) -> None:
        """One tick's emulated cycles and the iterations it ran."""
        self.per_tick.add(cycles)
        if iterations:
            self.per_iteration.add(cycles / iterations)
        self.overruns += cycles > self.budget_cycles


def m68k_summary(cycles: TargetCycles) -> dict:
    """JSON-ready: cycles per tick (p50, p99, max), per iteration (median),
    the median tick's emulated time (ms) and the emulated overruns."""
    per_tick = cycles.per_tick
    median = per_tick.percentile(50)
    return {"cpu_hz": cycles.cpu_hz, "ticks": per_tick.count,
            "cycles_per_tick": None if not per_tick.count else {
                "p50": median, "p99": per_tick.percentile(99), "max": per_tick.max},
            "cycles_per_iteration": cycles.per_iteration.percentile(50),
            "tick_ms_p50": None if median is None else median / cycles.cpu_hz * 1e3,
            "budget_cycles": cycles.budget_cycles, "emulated_overruns": cycles.overruns,
            "caveat": CYCLE_CAVEAT}
