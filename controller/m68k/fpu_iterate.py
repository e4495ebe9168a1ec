# The float iterate with its tick on the emulated MC68040's FPU: iterations, retarget, squeeze, counted in cycles.
"""``--arith m68k-fpu``: :class:`M68kFpuIterate` is a
:class:`~controller.arithmetic.FloatIterate` on a
:class:`~controller.optim.compiled.CompiledRecursion` whose stages run as
double-precision machine code on the grasp's
:class:`~controller.m68k.fpu_machine.M68kFpuTick`: each tick's K iterations
of (17), the retarget to a new wrench (shift, cone test, squeeze search) and
the squeeze of the safe grip, the numbers those of
:mod:`controller.m68k.fpu_reference` to the bit. The setpoint check stays
the host's float64 one (``verdicts`` None), as for ``--arith float``. A call
in which the emulated CPU faults runs on the host's float tick, counted in
``cpu_faults``; the CPU calls are kept for the tick's cycle count as
:class:`~controller.m68k.iterate.M68kIterate`'s are."""

from __future__ import annotations

import numpy as np

from hand_protocol import WrenchForce, WrenchTorque, wire_scales

from ..arithmetic import FloatIterate
from ..optim.costs import Cost
from ..optim.projection import AffineSet
from ..optim.recursion import ProjectedGradientRecursion
from .fpu_machine import M68kFpuTick
from .iterate import CpuCalls
from .machine import M68kFault

#: The wrench's wire scales (N, N m per integer).
WRENCH_SCALES = np.array([float(scale) for scale in wire_scales(WrenchForce) + wire_scales(WrenchTorque)])


class M68kFpuIterate(CpuCalls, FloatIterate):
    """The iterate (N, 3) in N, each tick's stages on ``machine``."""

    def __init__(self, cost: Cost, affine: AffineSet, recursion: ProjectedGradientRecursion, machine: M68kFpuTick,
                 forces: np.ndarray, internal_force: np.ndarray | None, margin: float):
        super().__init__(cost, affine, recursion, forces, internal_force, margin)
        self._keep_calls(machine)

    def iterate_tick(self, iterations: int) -> int:
        """``iterations`` steps of (17) on the 68040's FPU (its cycles in ``last_cycles``, None after a
        CPU fault, when the host's float tick ran them); returns the steps done (all of them)."""
        if not iterations:
            self.last_cycles = 0
            return 0
        try:
            result = self.machine.tick(self.forces, iterations)
        except M68kFault as error:
            self._faulted(error, ("iterate",))
            self.last_cycles = None
            for _ in range(iterations):
                self.iterate()
            return iterations
        self.forces[:] = result.forces
        self.last_cycles = result.cycles
        self._calls.append((("iterate",), result.cycles, self.machine.last_um))
        return iterations

    def retarget(self, old_wrench: np.ndarray, new_wrench: np.ndarray, wire) -> None:
        """FloatIterate.retarget on the FPU (the same moves and refusals)."""
        try:
            result = self.machine.retarget(self.forces, old_wrench, new_wrench)
        except M68kFault as error:
            self._faulted(error, ("retarget",))
            super().retarget(old_wrench, new_wrench, wire)
            return
        self._calls.append((("retarget",), result.cycles, self.machine.last_um))
        if result.steps < 0:
            self._refuse_retarget()
        self.forces[:] = result.forces

    def squeezed(self, normal_force: float) -> np.ndarray:
        """FloatIterate.squeezed on the FPU."""
        if self.internal_force is None:
            return self.forces
        try:
            result = self.machine.squeeze(self.forces, normal_force)
        except M68kFault as error:
            self._faulted(error, ("squeeze",))
            return super().squeezed(normal_force)
        self._calls.append((("squeeze",), result.cycles, self.machine.last_um))
        return result.forces

    def trial_cycles(self, trial_steps: int) -> tuple[int, int]:
        """:mod:`controller.tick_budget`'s trials from the iterate (left as it is): the cycles of a
        tick of 0 iterations, and the most of ``trial_steps`` 1-iteration ticks beyond them."""
        fixed = self.machine.tick(self.forces, 0).cycles
        forces, worst = self.forces, 0
        for _ in range(trial_steps):
            result = self.machine.tick(forces, 1)
            worst = max(worst, result.cycles - fixed)
            forces = result.forces
        return fixed, worst

    def retarget_trial_cycles(self, wrench: np.ndarray, wires: np.ndarray) -> int:
        """The most cycles of retargets from the iterate (left as it is, balancing ``wrench`` (6,)
        N, N m) onto each wrench of wire integers in ``wires`` (R, 6)."""
        return max(self.machine.retarget(self.forces, wrench, wire * WRENCH_SCALES).cycles for wire in wires)
