# The held grasp's fixed-point iterate with each tick's K iterations run on the emulated MC68040.
"""``--arith m68k``: :class:`M68kIterate` is a
:class:`~controller.arithmetic.FixedIterate` (the same words, carry, ALU
counters, retarget and squeeze in integers) whose tick, the K iterations of
(17) and the setpoints' wire integers, runs as machine code on the grasp's
:class:`~controller.m68k.machine.M68kTick`. A tick in which the emulated CPU
faults (:class:`M68kFault`, a defect, never an input) runs on the reference
too, counted in ``cpu_faults`` with the last message: the loop goes on."""

from __future__ import annotations

import numpy as np

from ..arithmetic import FixedIterate
from ..fixedpoint.recursion import FixedPointRecursion
from .machine import M68kFault, M68kTick

FLAG_NAMES = ("multiplies", "divides", "adds", "overflows", "underflows", "zero_divides", "probe_overflows")


class M68kIterate(FixedIterate):
    """The iterate in Q words, each tick's iterations on ``machine``."""

    def __init__(self, recursion: FixedPointRecursion, machine: M68kTick, forces: np.ndarray, wrench_wire,
                 internal_force: np.ndarray | None, margin: float):
        super().__init__(recursion, forces, wrench_wire, internal_force, margin)
        self.machine = machine
        self.cpu_faults = 0
        self.last_fault: str | None = None
        self.last_cycles = 0
        self._wire: np.ndarray | None = None  # the kernel's wire integers of the current words

    def iterate_tick(self, iterations: int) -> int:
        """``iterations`` steps of (17) on the 68040 (its cycles in
        ``last_cycles``, None after a CPU fault); returns the steps done (all of them)."""
        try:
            result = self.machine.tick(self.words, self.carry, self.recursion.wrench, iterations)
        except M68kFault as error:
            self.cpu_faults += 1
            self.last_fault = str(error)
            self.machine.computer.loaded = None  # load the grasp's constants again next tick
            self.last_cycles, self._wire = None, None
            for _ in range(iterations):
                self.iterate()
            return iterations
        flags = self.recursion.alu.flags
        for name, count in zip(FLAG_NAMES, result.counts.tolist()):
            setattr(flags, name, getattr(flags, name) + count)
        self.overflow_steps += result.overflow_steps
        self.words, self.carry = result.forces, result.carry
        self.last_cycles = result.cycles
        self._wire = result.wire
        return iterations

    def cycles_per_step(self) -> int:
        """Emulated cycles of one step from the current iterate (a trial: the iterate and counters stay)."""
        return self.machine.tick(self.words, self.carry, self.recursion.wrench, 1).cycles

    def retarget(self, old_wrench: np.ndarray, new_wrench: np.ndarray, wire) -> None:
        super().retarget(old_wrench, new_wrench, wire)
        self._wire = None

    def setpoints(self) -> np.ndarray:
        """The kernel's wire integers of the iterate (after a retarget, before
        the next tick: the reference's), as the N values they stand for."""
        if self._wire is None:
            return super().setpoints()
        return self._wire * self.setpoint_scales
