# Modelled time of an iteration on FPU-less and FPU targets, from operation counts and assumed cycle costs.
"""Target processors as cycle costs per operation.

No primary timing sources could be retrieved here, so every figure is an
assumption, stated in the report next to the results:

* MC68040 at 25 MHz (the paper's hand computer; the EC/LC variants have no
  FPU): integer 32x32->64 multiply 20 cycles, 64/32 divide 44 cycles,
  add, compare or shift 1 cycle; a float64 operation on the FPU variant
  at the 3.5 MFLOPS sustained figure the controller already assumes
  (25e6 / 3.5e6 = 7.1 cycles).
* Cortex-M4 at 168 MHz (a finger or hand board): SMULL 32x32->64 1 cycle,
  a 64/32 divide in software about 40 cycles (the hardware UDIV is 32/32),
  add 1 cycle; float64 in software (the M4F's FPU is single precision)
  about 60 cycles per operation.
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
    float_cycles: float

    def fixed_time_s(self, multiplies: float, divides: float, adds: float) -> float:
        """Modelled time (s) of integer operations."""
        cycles = multiplies * self.multiply_cycles + divides * self.divide_cycles + adds * self.add_cycles
        return cycles / self.clock_hz

    def float_time_s(self, flops: float) -> float:
        """Modelled time (s) of float64 operations."""
        return flops * self.float_cycles / self.clock_hz


MC68040 = TargetCpu("MC68040 25 MHz", 25e6, 20, 44, 1, 25e6 / 3.5e6)
CORTEX_M4 = TargetCpu("Cortex-M4 168 MHz", 168e6, 1, 40, 1, 60)
TARGETS = (MC68040, CORTEX_M4)
