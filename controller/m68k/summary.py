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
#: The second clock's caveat (controller.m68k.um_clock).
UM_CAVEAT = ("UM cycles price each executed instruction by the MC68040 User's Manual's cache-hit times plus a "
             "modelled instruction cache: an estimate from the manual, not a measurement on silicon")
#: Cycle counts resolved relatively from 1 to 1e15 cycles.
CYCLE_RANGE = (1.0, 1e15)


class TargetCycles:
    """The emulated cycles of every tick run on the 68040 (arith m68k).
    cpu_hz: the emulated clock, Hz; budget_s: the tick's compute budget, s.
    An emulated overrun is a tick whose cycles exceed ``budget_s * cpu_hz``
    (Musashi's count). With the second clock (``--cycle-model um``) each
    tick's User's Manual cycles and instruction-cache misses are kept too.
    Also the calls of each stage that ran on the CPU (``stage_calls``), and
    the setpoint checks of the CPU that the host's float64 check judged
    otherwise (``check_disagreements`` of ``checks``)."""

    def __init__(self, cpu_hz: float, budget_s: float):
        self.cpu_hz = cpu_hz
        self.budget_cycles = budget_s * cpu_hz
        self.per_tick = LogHistogram(*CYCLE_RANGE)
        self.per_iteration = LogHistogram(*CYCLE_RANGE)
        self.um_per_tick = LogHistogram(*CYCLE_RANGE)
        self.um_misses = 0
        self.um_unpriced = 0
        self.overruns = 0
        self.retarget_ticks = 0  # ticks with a call of the retarget, and those of them over the budget
        self.retarget_overruns = 0
        self.retarget_squeezes = 0  # ticks whose retarget needed the squeeze
        self.stage_calls: Counter = Counter()
        self.checks = 0
        self.check_disagreements = 0

    def add(self, cycles: int, iterations: int, iteration_cycles: int | None = None,
            um: tuple[int, int, int] | None = None) -> None:
        """One tick's emulated cycles (Musashi's, all its CPU calls), the
        iterations it ran and the cycles of the call that ran them (default:
        ``cycles``); um: its User's Manual (cycles, instruction-cache misses,
        instructions without a time), None when not priced."""
        self.per_tick.add(cycles)
        if um is not None:
            self.um_per_tick.add(um[0])
            self.um_misses += um[1]
            self.um_unpriced += um[2]
        if iterations:
            self.per_iteration.add((cycles if iteration_cycles is None else iteration_cycles) / iterations)
        self.overruns += cycles > self.budget_cycles

    def add_calls(self, calls: list[tuple[tuple[str, ...], int | None]], iterations: int) -> None:
        """One tick's CPU calls (:meth:`M68kIterate.take_calls`): the stages
        of those that ran counted; the tick's cycles counted unless a call
        faulted (the reference then ran part of it) or none ran."""
        for stages, cycles, _ in calls:
            if cycles is not None:
                self.stage_calls.update(stages)
        if calls and all(cycles is not None for _, cycles, _ in calls):
            iterating = [cycles for stages, cycles, _ in calls if "iterate" in stages]
            priced = [um for _, _, um in calls]
            um = None if None in priced else tuple(int(sum(column)) for column in zip(*priced))
            cycles = sum(cycles for _, cycles, _ in calls)
            self.add(cycles, iterations if iterating else 0, sum(iterating), um)
            if any("retarget" in stages for stages, _, _ in calls):
                self.retarget_ticks += 1
                self.retarget_overruns += cycles > self.budget_cycles
                self.retarget_squeezes += any({"retarget", "squeeze"} <= set(stages) for stages, _, _ in calls)

    def add_check(self, cpu_passed: bool, host_passed: bool) -> None:
        """One setpoint check by both: the CPU's integer and the host's float64 verdict."""
        self.checks += 1
        self.check_disagreements += cpu_passed != host_passed


def _percentiles(histogram: LogHistogram) -> dict | None:
    """p50, p99 and max, or None for no sample."""
    if not histogram.count:
        return None
    return {"p50": histogram.percentile(50), "p99": histogram.percentile(99), "max": histogram.max}


def m68k_summary(cycles: TargetCycles) -> dict:
    """JSON-ready: cycles per tick (p50, p99, max; Musashi's and, when
    priced, the User's Manual's with the instruction-cache misses), per
    iteration (median), the median tick's emulated time (ms), the emulated
    overruns (and the ticks that retargeted, with their overruns and those whose retarget squeezed), the stages that ran on the CPU (in the tick's order) with their
    calls, and the setpoint checks with the CPU's and the host's disagreements."""
    per_tick = cycles.per_tick
    median = per_tick.percentile(50)
    return {"cpu_hz": cycles.cpu_hz, "ticks": per_tick.count,
            "cycles_per_tick": _percentiles(per_tick),
            "um_cycles_per_tick": _percentiles(cycles.um_per_tick),
            "um_icache_misses_per_tick_mean": (cycles.um_misses / cycles.um_per_tick.count
                                               if cycles.um_per_tick.count else None),
            "um_unpriced_instructions": cycles.um_unpriced,
            "cycles_per_iteration": cycles.per_iteration.percentile(50),
            "tick_ms_p50": None if median is None else median / cycles.cpu_hz * 1e3,
            "budget_cycles": cycles.budget_cycles, "emulated_overruns": cycles.overruns,
            "retarget_ticks": cycles.retarget_ticks, "retarget_overruns": cycles.retarget_overruns,
            "retarget_squeezes": cycles.retarget_squeezes,
            "stages": [stage for stage in STAGES if cycles.stage_calls[stage]],
            "stage_calls": {stage: cycles.stage_calls[stage] for stage in STAGES},
            "checks": cycles.checks, "check_disagreements": cycles.check_disagreements,
            "caveat": CYCLE_CAVEAT, "um_caveat": UM_CAVEAT}
