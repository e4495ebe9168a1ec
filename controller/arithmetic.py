# The held grasp's iterate in float or in fixed point: one tick's iterations, retargeting, the safe squeeze.
"""Two arithmetics behind :class:`controller.grasp_model.HeldGrasp`.

``FloatIterate`` runs (17) in float64 (:mod:`controller.optim`).
``FixedIterate`` runs it in Q-format integers
(:mod:`controller.fixedpoint`): the wrench arrives as the wire's integers,
the shift to a new wrench, the cone tests, the squeeze and the iterations
are integer operations, and the setpoints leave as wire integers (1 mN).
Floats appear only in set-up (once per grasp) and in the views that the
float64 setpoint check and the reports read.

Retargeting is the same in both: the least shift that balances the new
wrench, and if that leaves the margin, the smallest multiple of an internal
force (``W e = 0``, e strictly inside every cone) that restores it, on an
integer grid (2**-16 of e in float, the Q format's resolution in fixed
point): in float found by doubling and bisection (:func:`smallest_passing`);
in fixed point in closed form per contact (:mod:`controller.fixedpoint.squeeze`),
the search its fallback.

On a :class:`CompiledRecursion`, ``FloatIterate``'s retarget (shift and
squeeze search) and squeeze run compiled (:class:`CompiledRetarget`, the
same numbers to the bit; this numpy code is their reference), and the
plan's setpoint check is compiled too (:mod:`controller.safety`): their
kernels are compiled or loaded when the iterate is made, never in a tick.
"""

from __future__ import annotations

from typing import Callable, NoReturn

import numpy as np

from hand_protocol import ForceSetpoint, WrenchForce, WrenchTorque, wire_scales

from .fixedpoint import CompiledFixedPointRecursion, FixedPointRecursion, QFormat
from .fixedpoint.squeeze import SqueezeRoots, bisected
from .fixedpoint.wire import WireWords
from .optim import InfeasibleGraspError, cone
from .optim.compiled import CompiledRecursion, CompiledRetarget, warm_up_setpoint_check
from .optim.costs import Cost
from .optim.projection import AffineSet
from .optim.recursion import ProjectedGradientRecursion

ARITHMETICS = ("float", "fixed", "m68k", "m68k-fpu")
#: The float squeeze grid: multiples of 2**-16 of the internal force (mean
#: normal 1 N); the fixed one is the Q format's resolution.
SQUEEZE_BITS = 16
#: The largest squeeze searched, in grid steps (2**36 * 2**-16 = 1e6 N).
SQUEEZE_LIMIT = 1 << 36
#: The retargets' refusals (the fixed one refuses more: the Q format's range).
NO_INTERNAL_FORCE = "the new wrench leaves the cones and the grasp has no internal force"
UNBOUNDED_SQUEEZE = "the new wrench needs an unbounded squeeze (over 1e6 N)"


def smallest_passing(passes: Callable[[int], bool], limit: int = SQUEEZE_LIMIT) -> int | None:
    """The least integer j >= 1 with ``passes(j)`` (monotone), by doubling
    then bisection; None when none up to ``limit`` passes."""
    high = 1
    while not passes(high):
        high *= 2
        if high > limit:
            return None
    return bisected(passes, high // 2, high)


def margin_word(q: QFormat, margin: float) -> int:
    """The cone margin (N) as a raw word of ``q``, rounded up."""
    return int(np.ceil(margin * q.one))


def _past_margin(steps: int, one: int) -> int:
    """A little past the least squeeze (grid steps, ``one`` of them per N),
    so that the iterate is well inside: twice it, or it plus 1 N."""
    return min(2 * steps, steps + one)


class FloatIterate:
    """The iterate (N, 3) in N and (17) in float64; a :class:`CompiledRecursion`
    steps it in place (its own array, no allocation per iteration), and then
    retargets and squeezes it compiled too (:class:`CompiledRetarget`; the
    squeezed setpoints are its buffer, overwritten by the next squeeze)."""

    #: No integer check of the setpoints on an emulated CPU (M68kIterate's, :mod:`controller.m68k`).
    verdicts = None

    def __init__(self, cost: Cost, affine: AffineSet, recursion: ProjectedGradientRecursion,
                 forces: np.ndarray, internal_force: np.ndarray | None, margin: float):
        self.cost, self.affine, self.recursion = cost, affine, recursion
        self.compiled = isinstance(recursion, CompiledRecursion)
        self.forces = np.array(forces, float, order="C") if self.compiled else forces
        self.internal_force = internal_force
        self.margin = margin
        self.overflow_steps = 0
        self.q_format = None
        self.retargeting: CompiledRetarget | None = None
        if self.compiled:
            warm_up_setpoint_check()  # the plan's setpoint check runs compiled too (:mod:`controller.safety`)
            if CompiledRetarget.available():
                self.retargeting = CompiledRetarget(affine, cost.mu, internal_force, margin, SQUEEZE_BITS,
                                                    SQUEEZE_LIMIT)

    def flags(self) -> dict[str, int] | None:
        """No fixed-point counters in float."""
        return None

    def iterate(self) -> None:
        if self.compiled:
            self.recursion.advance(self.forces, self.forces)
            return
        gradient = self.cost.euclidean_gradient(self.forces)
        self.forces, _, _ = self.recursion.step(self.forces, gradient, cone.force_gradient(gradient, self.cost.mu))

    def retarget(self, old_wrench: np.ndarray, new_wrench: np.ndarray, wire) -> None:
        if self.retargeting is not None:
            if self.retargeting.retarget(self.forces, old_wrench, new_wrench) == CompiledRetarget.NONE:
                self._refuse_retarget()
            return
        moved = self.forces + self.affine.shift(old_wrench, new_wrench)
        if not self._inside(moved):
            if self.internal_force is None:
                raise InfeasibleGraspError(NO_INTERNAL_FORCE)
            unit = self.internal_force / (1 << SQUEEZE_BITS)
            steps = smallest_passing(lambda j: self._inside(moved + j * unit))
            if steps is None:
                raise InfeasibleGraspError(UNBOUNDED_SQUEEZE)
            moved = moved + _past_margin(steps, 1 << SQUEEZE_BITS) * unit
        self.forces = moved

    def _refuse_retarget(self) -> NoReturn:
        """The compiled retarget found no squeeze: the reference's error."""
        raise InfeasibleGraspError(NO_INTERNAL_FORCE if self.internal_force is None else UNBOUNDED_SQUEEZE)

    def squeezed(self, normal_force: float) -> np.ndarray:
        if self.internal_force is None:
            return self.forces
        if self.retargeting is not None:
            return self.retargeting.squeezed(self.forces, normal_force)
        return self.forces + normal_force * self.internal_force

    def setpoints(self) -> np.ndarray:
        return self.forces

    def _inside(self, forces: np.ndarray) -> bool:
        return bool(np.all(cone.cone_margin(forces, self.cost.mu) > self.margin))


class FixedIterate:
    """The iterate in Q words and (17) in integers (:class:`FixedPointRecursion`)."""

    #: No integer check of the setpoints on an emulated CPU (M68kIterate's, :mod:`controller.m68k`).
    verdicts = None

    def __init__(self, recursion: FixedPointRecursion, forces: np.ndarray, wrench_wire,
                 internal_force: np.ndarray | None, margin: float):
        q: QFormat = recursion.q
        self.recursion = recursion
        self.q = q
        self.wrench_words = WireWords(q, wire_scales(WrenchForce) + wire_scales(WrenchTorque))
        self.setpoint_words = WireWords(q, wire_scales(ForceSetpoint))
        self.setpoint_scales = np.array([float(scale) for scale in wire_scales(ForceSetpoint)])
        self.words = q.from_float(forces)
        self.internal = None if internal_force is None else q.from_float(internal_force)
        self.margin = margin_word(q, margin)
        recursion.step_margin = self.margin  # the steps keep the setpoints' margin too
        self.overflow_steps = 0
        self.q_format = str(q)
        if isinstance(recursion, CompiledFixedPointRecursion):
            warm_up_setpoint_check()  # the plan's setpoint check runs compiled (:mod:`controller.safety`)
        if wrench_wire is not None:
            overflows = recursion.alu.flags.overflows
            recursion.set_wrench(self.wrench_words.to_words(wrench_wire))
            self.words = recursion.rebalance(self.words)
            self._refuse_if_saturated(overflows)
        self.carry = np.zeros_like(self.words)  # the iterate's bits below the word
        #: The closed-form least squeeze (:mod:`controller.fixedpoint.squeeze`), the searches it left to
        #: smallest_passing, and the last retarget's squeeze (grid steps; 0: none).
        self.roots = None if self.internal is None else SqueezeRoots(recursion, self.internal, self.margin)
        self.squeeze_searches = 0
        self.squeeze_steps = 0

    @property
    def forces(self) -> np.ndarray:
        """Float view (N) for reports."""
        return self.q.to_float(self.words)

    def flags(self) -> dict[str, int]:
        """The ALU's counters: operations, overflows, underflows, zero divides, probe overflows."""
        return dict(vars(self.recursion.alu.flags))

    def iterate(self) -> None:
        step = self.recursion.step(self.words, self.carry)
        if step.status == "overflow":
            self.overflow_steps += 1
        self.words, self.carry = step.forces, step.carry

    def retarget(self, old_wrench: np.ndarray, new_wrench: np.ndarray, wire) -> None:
        if wire is None:
            raise InfeasibleGraspError("fixed-point retarget needs the wrench's wire integers")
        recursion, alu = self.recursion, self.recursion.alu
        previous, overflows = recursion.wrench, alu.flags.overflows

        def squeeze_passes(steps: int) -> bool:
            trial = alu.add(moved, alu.mul(steps, self.internal))
            self._refuse_if_saturated(overflows)  # more squeeze would saturate too: none fits
            return recursion.inside(trial, self.margin)

        recursion.set_wrench(self.wrench_words.to_words(wire))
        self.squeeze_steps = 0
        try:
            moved = recursion.rebalance(self.words)
            self._refuse_if_saturated(overflows)
            if not recursion.inside(moved, self.margin):
                if self.internal is None:
                    raise InfeasibleGraspError(NO_INTERNAL_FORCE)
                steps = self.roots.least(moved, squeeze_passes, lambda: self._refuse_if_saturated(overflows)) \
                    if self.roots.available else 0
                if steps == 0:  # no closed form here, or its check failed: the search
                    self.squeeze_searches += 1
                    steps = smallest_passing(squeeze_passes, limit=self.q.max_raw)
                if steps is None:
                    self._refuse("the squeeze the new wrench needs")
                moved = alu.add(moved, alu.mul(_past_margin(steps, self.q.one), self.internal))
                self._refuse_if_saturated(overflows)
                self.squeeze_steps = steps
        except InfeasibleGraspError:
            recursion.set_wrench(previous)  # state unchanged
            raise
        self.words, self.carry = moved, np.zeros_like(moved)

    def _refuse_if_saturated(self, overflows_before: int) -> None:
        """Raise when the ALU saturated since ``overflows_before``."""
        if self.recursion.alu.flags.overflows != overflows_before:
            self._refuse("the wrench (a result saturated)")

    def _refuse(self, what: str) -> NoReturn:
        """Refuse a wrench the Q format cannot hold, counted as a refused step."""
        self.overflow_steps += 1
        raise InfeasibleGraspError(f"{what} is out of {self.q_format}'s range")

    def squeezed(self, normal_force: float) -> np.ndarray:
        if self.internal is None:
            return self.setpoints()
        alu = self.recursion.alu
        extra = alu.mul(self.squeeze_word(normal_force), self.internal)
        return self._setpoints_of(alu.add(self.words, extra))

    def squeeze_word(self, normal_force: float) -> int:
        """The squeeze ``normal_force`` (N) as a raw word (set-up's rounding of a configured constant)."""
        return int(round(normal_force * self.q.one))

    def setpoints(self) -> np.ndarray:
        """The wire integers of the iterate, as the N values they stand for."""
        return self._setpoints_of(self.words)

    def _setpoints_of(self, words: np.ndarray) -> np.ndarray:
        return self.setpoint_words.to_wire(words) * self.setpoint_scales
