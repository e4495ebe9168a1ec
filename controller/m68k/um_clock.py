# The second clock: every executed 68040 instruction priced by the User's Manual's table, plus an instruction cache.
""":class:`UMClock` prices a run of the emulated 68040 instruction by
instruction (an instruction hook: slow, so only on request): each
instruction's clocks from :mod:`controller.m68k.um_timing` (a branch's taken
or not taken, told by where the next instruction is), plus
:data:`MISS_CYCLES` for every instruction-cache line it misses in a model of
the 68040's instruction cache (:class:`InstructionCache`). Instructions the
table has no time for are counted by name in ``unknown`` and cost nothing:
a caller that needs a complete price checks that it stays empty.

This is an estimate from the manual's figures, not a measurement on silicon.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

from .um_timing import price

#: Clocks an instruction waits for a line its fetch misses: an assumption, not the manual's (section 10 prices
#: hits only). A 16-byte line is read as a burst of 4 longwords, 2-1-1-1 bus clocks with no wait state, plus one
#: wait state on the first transfer: 6; the pipeline's restart is not counted.
MISS_CYCLES = 6
#: The MC68040's instruction cache (UM section 4): 4 KiB, 4 ways, 64 sets of 16-byte lines.
LINE_BYTES = 16
SETS = 64
WAYS = 4


class InstructionCache:
    """A 4-way set-associative cache of 16-byte lines, 64 sets (UM section
    4: the set from address bits 9-4, the tag above). An allocating miss
    takes an invalid way first, else the way a 2-bit replacement counter
    shared by the cache points at, which then advances (the manual's
    pseudo-random replacement; its exact counter rule is an assumption)."""

    def __init__(self):
        self.ways = [[None] * WAYS for _ in range(SETS)]
        self.counter = 0

    def fetch(self, line: int) -> bool:
        """Look up line number ``line`` (address // 16); allocate it on a miss.
        Returns whether it missed."""
        ways = self.ways[line % SETS]
        if line in ways:
            return False
        if None in ways:
            ways[ways.index(None)] = line
        else:
            ways[self.counter] = line
            self.counter = (self.counter + 1) % WAYS
        return True

    def flush(self) -> None:
        """Invalidate every line (CINVA)."""
        self.ways = [[None] * WAYS for _ in range(SETS)]


@dataclass(frozen=True)
class _Decoded:
    """An instruction at one address: its length (bytes), its clocks
    sequential and taken, its cache lines, its name (None: not priced)."""

    length: int
    sequential: int
    taken: int
    lines: tuple[int, ...]
    name: str | None
    text: str


class UMClock:
    """Prices every instruction the CPU runs while installed (by
    :meth:`HandComputer.call <controller.m68k.machine.HandComputer.call>`'s
    ``clock``). ``cpu``, ``memory``: machine68k's; ``ignore``: addresses of
    the emulator's own traps (not the kernel's code). The counts add up
    until :meth:`reset`; the cache stays warm across calls (a tick's code
    stays cached until the next tick), :meth:`flush` empties it.
    miss_cycles: clocks per missed line."""

    def __init__(self, cpu, memory, ignore=(), miss_cycles: int = MISS_CYCLES):
        self.cpu, self.memory = cpu, memory
        self.ignore = frozenset(ignore)
        self.miss_cycles = miss_cycles
        self.cache = InstructionCache()
        self._decoded: dict[int, _Decoded] = {}
        self._pending: tuple[int, _Decoded] | None = None
        self.reset()

    def reset(self) -> None:
        """Zero the counts (cycles, instructions, misses, unknown); the cache stays."""
        self.cycles = 0
        self.instructions = 0
        self.misses = 0
        self.unknown: Counter = Counter()

    def flush(self) -> None:
        """Empty the instruction cache."""
        self.cache.flush()

    def _decode(self, pc: int) -> _Decoded:
        length, text = self.cpu.disassemble(pc)
        found = price(lambda offset: self.memory.r16(pc + offset))
        lines = tuple(range(pc // LINE_BYTES, (pc + length - 1) // LINE_BYTES + 1))
        if found is None:
            return _Decoded(length, 0, 0, lines, None, text)
        return _Decoded(length, found.sequential, found.taken, lines, found.name, text)

    def hook(self, pc: int) -> None:
        """machine68k's instruction hook: called before each instruction at ``pc``."""
        self._settle(pc)
        if pc in self.ignore:
            return
        decoded = self._decoded.get(pc)
        if decoded is None:
            decoded = self._decoded[pc] = self._decode(pc)
        self.instructions += 1
        for line in decoded.lines:
            if self.cache.fetch(line):
                self.misses += 1
                self.cycles += self.miss_cycles
        if decoded.name is None:
            self.unknown[decoded.text.split()[0]] += 1
        self._pending = (pc, decoded)

    def _settle(self, next_pc: int | None) -> None:
        """Charge the previous instruction, taken if ``next_pc`` is not the one after it."""
        if self._pending is None:
            return
        pc, decoded = self._pending
        self._pending = None
        taken = next_pc is not None and next_pc != pc + decoded.length
        self.cycles += decoded.taken if taken else decoded.sequential

    def finish(self) -> None:
        """End of a run: charge the last instruction (as falling through)."""
        self._settle(None)
