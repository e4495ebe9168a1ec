# The report's m68k section: the emulated 68040's cycles per tick and per iteration, and its overruns at its clock.
"""From the (cycles, iterations) of every tick that ran the kernel, kept in
fixed memory: percentiles from log-spaced histograms (within
:data:`controller.tick_stats.RELATIVE_RESOLUTION`), the maximum and the
overruns exact."""

from __future__ import annotations

from collections import Counter

from ..tick_stats import LogHistogram
from .iterate import STAGES

#: Musashi's own caveat, stated wherever its counts are reported.
CYCLE_CAVEAT = ("Musashi's 68040 cycle counts approximate the real chip's (it times most instructions as a 68020): "
                "an emulator's count, not a measurement on silicon")
#: Cycle counts resolved relatively from 1 to 1e15 cycles.
CYCLE_RANGE = (1.0, 1e15)


class TargetCycles:
    """The emulated cycles of every tick run on the 68040 (arith m68k).
    cpu_hz: the emulated clock, Hz; budget_s: the tick's compute budget, s.
    An emulated overrun is a tick whose cycles exceed ``budget_s * cpu_hz``.
    Also the calls of each stage that ran on the CPU (``stage_calls``), and
    the setpoint checks of the CPU that the host's float64 check judged
    otherwise (``check_disagreements`` of ``checks``)."""

    def __init__(self, cpu_hz: float, budget_s: float):
        self.cpu_hz = cpu_hz
        self.budget_cycles = budget_s * cpu_hz
        self.per_tick = LogHistogram(*CYCLE_RANGE)
        self.per_iteration = LogHistogram(*CYCLE_RANGE)
        self.overruns = 0
        self.stage_calls: Counter = Counter()
        self.checks = 0
        self.check_disagreements = 0

    def add(self, cycles: int, iterations: int, iteration_cycles: int | None = None) -> None:
        """One tick's emulated cycles (all its CPU calls), the iterations it
        ran and the cycles of the call that ran them (default: ``cycles``)."""
        self.per_tick.add(cycles)
        if iterations:
            self.per_iteration.add((cycles if iteration_cycles is None else iteration_cycles) / iterations)
        self.overruns += cycles > self.budget_cycles

    def add_calls(self, calls: list[tuple[tuple[str, ...], int | None]], iterations: int) -> None:
        """One tick's CPU calls (:meth:`M68kIterate.take_calls`): the stages
        of those that ran counted; the tick's cycles counted unless a call
        faulted (the reference then ran part of it) or none ran."""
        for stages, cycles in calls:
            if cycles is not None:
                self.stage_calls.update(stages)
        if calls and all(cycles is not None for _, cycles in calls):
            iterating = [cycles for stages, cycles in calls if "iterate" in stages]
            self.add(sum(cycles for _, cycles in calls), iterations if iterating else 0, sum(iterating))

    def add_check(self, cpu_passed: bool, host_passed: bool) -> None:
        """One setpoint check by both: the CPU's integer and the host's float64 verdict."""
        self.checks += 1
        self.check_disagreements += cpu_passed != host_passed


def m68k_summary(cycles: TargetCycles) -> dict:
    """JSON-ready: cycles per tick (p50, p99, max), per iteration (median),
    the median tick's emulated time (ms), the emulated overruns, the stages
    that ran on the CPU (in the tick's order) with their calls, and the
    setpoint checks with the CPU's and the host's disagreements."""
    per_tick = cycles.per_tick
    median = per_tick.percentile(50)
    return {"cpu_hz": cycles.cpu_hz, "ticks": per_tick.count,
            "cycles_per_tick": None if not per_tick.count else {
                "p50": median, "p99": per_tick.percentile(99), "max": per_tick.max},
            "cycles_per_iteration": cycles.per_iteration.percentile(50),
            "tick_ms_p50": None if median is None else median / cycles.cpu_hz * 1e3,
            "budget_cycles": cycles.budget_cycles, "emulated_overruns": cycles.overruns,
            "stages": [stage for stage in STAGES if cycles.stage_calls[stage]],
            "stage_calls": {stage: cycles.stage_calls[stage] for stage in STAGES},
            "checks": cycles.checks, "check_disagreements": cycles.check_disagreements,
            "caveat": CYCLE_CAVEAT}
