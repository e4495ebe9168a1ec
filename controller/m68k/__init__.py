# The fixed-point tick of (17) as MC68040 machine code, run every tick on an emulated CPU (Musashi, through machine68k).
"""``--arith m68k``: the K iterations of a tick run as compiled C
(:file:`tick.c`, built by ``scripts/build-m68k`` into the committed
:file:`tick.bin`) on an emulated 68040, which counts their cycles. The
words, counters and statuses are those of :mod:`controller.fixedpoint`
(bit-identical, tested); the cycles give the hand computer's time at a clock.
"""

from .machine import M68kTick, TickResult

__all__ = ["M68kTick", "TickResult"]
