# The fixed-point iterate with the whole tick on the emulated MC68040: iterations, retarget, squeeze, check.
"""``--arith m68k``: :class:`M68kIterate` is a
:class:`~controller.arithmetic.FixedIterate` (the same words, carry, ALU
counters and refusals) whose stages run as machine code on the grasp's
:class:`~controller.m68k.machine.M68kTick`: each tick's K iterations of
(17), the retarget to a new wrench (shift, cone test, and the squeeze it
needs, in closed form: :mod:`controller.fixedpoint.squeeze`), the squeeze
of the safe grip, and after each of them the setpoints' wire
integers and their integer check (:mod:`controller.fixedpoint.check`,
``verdicts``: the codes of the setpoints last handed out, None when the
host computed them). Every sum of the 32-bit kernel is exact in 64 bits, so
nothing is handed back to the host. A call in which the emulated CPU faults
(:class:`M68kFault`, a defect, never an input) runs on the reference,
counted in ``cpu_faults`` with the last message: the loop goes on. The CPU
calls since the last :meth:`M68kIterate.take_calls` are kept for the tick's
cycle count."""

from __future__ import annotations

import numpy as np

from ..arithmetic import NO_INTERNAL_FORCE, FixedIterate
from ..fixedpoint.recursion import FixedPointRecursion
from ..optim import InfeasibleGraspError
from .machine import M68kFault, M68kTick

FLAG_NAMES = ("multiplies", "divides", "adds", "overflows", "underflows", "zero_divides", "probe_overflows")
#: The stages that can run on the CPU, in the tick's order (the report's ``m68k.stages``).
STAGES = ("iterate", "retarget", "squeeze", "check")
#: One CPU call: the stages it ran, its Musashi cycles (None: it faulted), and its User's Manual
#: (cycles, instruction-cache misses, unpriced instructions) when the second clock priced it.
Call = tuple[tuple[str, ...], "int | None", "tuple[int, int, int] | None"]


class CpuCalls:
    """What an iterate on the emulated 68040 keeps of its calls of ``machine``
    (an :class:`M68kTick` or an :class:`~controller.m68k.fpu_machine.M68kFpuTick`):
    those since the last :meth:`take_calls`, the cycles of the last tick
    (``last_cycles``, None after a fault) and the faults."""

    def _keep_calls(self, machine) -> None:
        self.machine = machine
        self.cpu_faults = 0
        self.last_fault: str | None = None
        self.last_cycles: int | None = 0
        self._calls: list[Call] = []

    def take_calls(self) -> list[Call]:
        """The CPU calls since the last take, each (its stages, its cycles or
        None after a fault, its User's Manual figures or None); cleared."""
        calls, self._calls = self._calls, []
        return calls

    def _faulted(self, error: M68kFault, stages: tuple[str, ...]) -> None:
        """A call's CPU fault: counted; the grasp's constants are loaded again next call."""
        self.cpu_faults += 1
        self.last_fault = str(error)
        self.machine.computer.loaded = None
        self._calls.append((stages, None, None))


class M68kIterate(CpuCalls, FixedIterate):
    """The iterate in Q words, each tick's stages on ``machine``."""

    def __init__(self, recursion: FixedPointRecursion, machine: M68kTick, forces: np.ndarray, wrench_wire,
                 internal_force: np.ndarray | None, margin: float):
        super().__init__(recursion, forces, wrench_wire, internal_force, margin)
        self._keep_calls(machine)
        self.verdicts: np.ndarray | None = None
        self._wire: np.ndarray | None = None  # the kernel's wire integers of the current words
        self._codes: np.ndarray | None = None  # and their check codes

    def _faulted(self, error: M68kFault, stages: tuple[str, ...]) -> None:
        super()._faulted(error, stages)
        self._wire = self._codes = None

    def trial_cycles(self, trial_steps: int) -> tuple[int, int]:
        """:mod:`controller.tick_budget`'s trials from the iterate (left as it is): the cycles of a
        tick of 0 iterations, and the most of ``trial_steps`` 1-iteration ticks beyond them."""
        wrench = self.recursion.wrench
        fixed = self.machine.tick(self.words, self.carry, wrench, 0).cycles
        words, carry, worst = self.words, self.carry, 0
        for _ in range(trial_steps):
            result = self.machine.tick(words, carry, wrench, 1)
            worst = max(worst, result.cycles - fixed)
            words, carry = result.forces, result.carry
        return fixed, worst

    def retarget_trial_cycles(self, wrench: np.ndarray, wires: np.ndarray) -> int:
        """The most cycles of retargets from the iterate (left as it is, balancing ``wrench`` (6,)
        N, N m) onto each wrench of wire integers in ``wires`` (R, 6)."""
        return max(self.machine.retarget(self.words, tuple(int(v) for v in wire)).cycles for wire in wires)

    def _add_counts(self, counts: np.ndarray) -> None:
        flags = self.recursion.alu.flags
        for name, count in zip(FLAG_NAMES, counts.tolist()):
            setattr(flags, name, getattr(flags, name) + count)

    def iterate_tick(self, iterations: int) -> int:
        """``iterations`` steps of (17) on the 68040 (its cycles in
        ``last_cycles``, None after a CPU fault); returns the steps done (all
        of them). None asked: no call, the setpoints stay those of the last
        call (a retarget's)."""
        if not iterations:
            self.last_cycles = 0
            return 0
        try:
            result = self.machine.tick(self.words, self.carry, self.recursion.wrench, iterations)
        except M68kFault as error:
            self._faulted(error, ("iterate", "check"))
            self.last_cycles = None
            for _ in range(iterations):
                self.iterate()
            return iterations
        self._add_counts(result.counts)
        self.overflow_steps += result.overflow_steps
        self.words, self.carry = result.forces, result.carry
        self.last_cycles = result.cycles
        self._calls.append((("iterate", "check"), result.cycles, self.machine.last_um))
        self._wire, self._codes = result.wire, result.verdicts
        return iterations

    def retarget(self, old_wrench: np.ndarray, new_wrench: np.ndarray, wire) -> None:
        """FixedIterate.retarget on the 68040 (the same words, counters and refusals)."""
        if wire is None:
            super().retarget(old_wrench, new_wrench, wire)  # refused: it needs the wire integers
            return
        try:
            result = self.machine.retarget(self.words, wire)
        except M68kFault as error:
            self._faulted(error, ("retarget", "check"))
            super().retarget(old_wrench, new_wrench, wire)
            return
        self._add_counts(result.counts)
        self.squeeze_steps = 0
        if result.refusal == "taken":
            self.squeeze_steps = result.squeeze_steps
            stages = ("retarget", "squeeze", "check") if result.squeeze_steps else ("retarget", "check")
            self._calls.append((stages, result.cycles, self.machine.last_um))
            self.recursion.wrench = result.wrench
            self.words, self.carry = result.forces, np.zeros_like(result.forces)
            self._wire, self._codes = result.wire, result.verdicts
            return
        self._calls.append((("retarget",), result.cycles, self.machine.last_um))
        if result.refusal == "no_internal_force":
            raise InfeasibleGraspError(NO_INTERNAL_FORCE)
        self._refuse("the wrench (a result saturated)" if result.refusal == "saturated"
                     else "the squeeze the new wrench needs")

    def setpoints(self) -> np.ndarray:
        """The kernel's wire integers of the iterate (after a step or a
        retarget the reference ran: the reference's), as the N values they
        stand for; their check codes in ``verdicts``."""
        self.verdicts = self._codes
        if self._wire is None:
            return super().setpoints()
        return self._wire * self.setpoint_scales

    def squeezed(self, normal_force: float) -> np.ndarray:
        """FixedIterate.squeezed on the 68040, its check codes in ``verdicts``."""
        if self.internal is None:
            return self.setpoints()
        try:
            result = self.machine.squeeze(self.words, self.squeeze_word(normal_force))
        except M68kFault as error:
            self._faulted(error, ("squeeze", "check"))
            self.verdicts = None
            return super().squeezed(normal_force)
        self._add_counts(result.counts)
        self._calls.append((("squeeze", "check"), result.cycles, self.machine.last_um))
        self.verdicts = result.verdicts
        return result.wire * self.setpoint_scales
