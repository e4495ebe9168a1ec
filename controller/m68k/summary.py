# The report's m68k section: the emulated 68040's cycles per tick and per iteration, and its overruns at its clock.
"""From the (cycles, iterations) of every tick that ran the kernel."""

from __future__ import annotations

import numpy as np

#: Musashi's own caveat, stated wherever its counts are reported.
CYCLE_CAVEAT = ("Musashi's 68040 cycle counts approximate the real chip's (it times most instructions as a 68020): "
                "an emulator's count, not a measurement on silicon")


def m68k_summary(samples: list[tuple[int, int]], cpu_hz: float, budget_s: float) -> dict:
    """cpu_hz: the emulated clock, Hz; budget_s: the tick's compute budget, s.
    An emulated overrun is a tick whose cycles exceed ``budget_s * cpu_hz``."""
    cycles = np.array([sample[0] for sample in samples], float)
    per_iteration = np.array([sample[0] / sample[1] for sample in samples if sample[1]], float)
    budget = budget_s * cpu_hz

    def quantiles(values: np.ndarray) -> dict | None:
        if values.size == 0:
            return None
        return {"p50": float(np.percentile(values, 50)), "p99": float(np.percentile(values, 99)),
                "max": float(values.max())}

    return {"cpu_hz": cpu_hz, "ticks": int(cycles.size), "cycles_per_tick": quantiles(cycles),
            "cycles_per_iteration": None if per_iteration.size == 0 else float(np.median(per_iteration)),
            "tick_ms_p50": None if cycles.size == 0 else float(np.median(cycles)) / cpu_hz * 1e3,
            "budget_cycles": budget, "emulated_overruns": int(np.count_nonzero(cycles > budget)),
            "caveat": CYCLE_CAVEAT}
