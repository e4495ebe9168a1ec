# Fixed-point arithmetic for the tick recursion (17): Q formats, a counting integer ALU, the recursion.
"""Integer-only implementation of the per-tick recursion, as an FPU-less
hand computer (MC68EC040, 68LC040, Cortex-M0/M3) would run it."""

from .alu import FixedALU
from .compiled import CompiledFixedPointRecursion
from .qformat import QFormat, parse_q_format
from .recursion import FixedPointRecursion

__all__ = ["CompiledFixedPointRecursion", "FixedALU", "FixedPointRecursion", "QFormat", "parse_q_format"]
