# Modelled time of a fixed-point iteration on an FPU-less target, from operation counts and assumed cycle costs.
"""Target processors as cycle costs per integer operation.

No primary timing source could be retrieved here, so every figure is an
assumption, stated in the report next to the results. The MC68040, the
paper's hand computer, is not modelled: the emulated one
(:mod:`controller.m68k`) counts its cycles.

* Cortex-M4 at 168 MHz (a finger or hand board): SMULL 32x32->64 1 cycle,
  a 64/32 divide in software about 40 cycles (the hardware UDIV is 32/32),
  add 1 cycle.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class TargetCpu:
    """clock_hz: Hz; *_cycles: cycles per operation."""

    name: str
    clock_hz: float
    multiply_cycles: float
    divide_cycles: float
    add_cycles: float

    def fixed_time_s(self, multiplies: float, divides: float, adds: float) -> float:
        """Modelled time (s) of integer operations."""
        cycles = multiplies * self.multiply_cycles + divides * self.divide_cycles + adds * self.add_cycles
        return cycles / self.clock_hz


CORTEX_M4 = TargetCpu("Cortex-M4 168 MHz", 168e6, 1, 40, 1)
TARGETS = (CORTEX_M4,)
