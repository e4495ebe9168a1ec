# FixedPointRecursion with its step run by the compiled int64 kernel, buffers allocated once per grasp.
"""``kernel="compiled"`` for the fixed-point tick: :class:`CompiledFixedPointRecursion`
is a :class:`FixedPointRecursion` whose :meth:`step`, :meth:`rebalance` and
:meth:`inside` run :mod:`kernels`, with the ALU's counters carried in and
out, so the words, the status and every counter are those of the reference."""

from __future__ import annotations

import numpy as np

from ..optim import GraspProblem
from ..optim.jit import warm_up
from . import kernels
from .alu import ArithmeticFlags, FixedALU
from .qformat import QFormat
from .recursion import FixedPointRecursion, FixedStep

FLAG_NAMES = tuple(vars(ArithmeticFlags()))


def _words(array: np.ndarray) -> np.ndarray:
    """``array`` as the kernel takes it: C-contiguous int64 (no copy when it is)."""
    if array.dtype == np.int64 and array.flags.c_contiguous:
        return array
    return np.ascontiguousarray(array, np.int64)


class CompiledFixedPointRecursion(FixedPointRecursion):
    """The fixed-point recursion of one grasp, its step compiled."""

    def __init__(self, problem: GraspProblem, projector: np.ndarray, q: QFormat, alu: FixedALU | None = None):
        super().__init__(problem, projector, q, alu)
        self._prepare()

    @classmethod
    def of(cls, reference: FixedPointRecursion) -> "CompiledFixedPointRecursion":
        """The compiled step on ``reference``'s set-up (its constants and wrench, a fresh ALU)."""
        compiled = cls.__new__(cls)
        compiled.__dict__.update(vars(reference))
        compiled.alu = FixedALU(reference.q)
        compiled._prepare()
        return compiled

    def _prepare(self) -> None:
        """The kernel's buffers, once per grasp, and the kernel compiled or loaded."""
        n, q = self.mu.shape[0], self.q
        self._q = np.array([q.fraction_bits, q.min_raw, q.max_raw], np.int64)
        self._counts = np.zeros(len(FLAG_NAMES), np.int64)
        self._exact = np.zeros(3 * n, np.int64)
        self._scalars = np.zeros((kernels.SCALARS, n), np.int64)
        self._vectors = np.zeros((kernels.VECTORS, n, 3), np.int64)
        self._residual = np.zeros(6, np.int64)
        self._outputs = [(np.zeros((n, 3), np.int64), np.zeros((n, 3), np.int64)) for _ in range(2)]
        self._next = 0
        self._zero_carry = np.zeros((n, 3), np.int64)
        self._constants = (self.mu, self.mu_bits, self.weight_gradient, self.adjugate_forms, self.adjugate_bits,
                           self.projector_upper, self.projector_diagonal, self.projector_bits, *self.metric)
        probe = np.zeros((n, 3), np.int64)
        probe[:, 0] = q.one
        saved = self.alu.flags.snapshot()
        warm_up([(kernels.step, self._arguments(probe, self._zero_carry, *self._outputs[0])),
                 (kernels.rebalance, self._rebalance_arguments(probe, np.empty_like(probe))),
                 (kernels.inside, (probe, self.mu, self.mu_bits, 0, self._q, self._counts))])
        self.alu.flags = saved

    def _load_counts(self) -> np.ndarray:
        counts = self._counts
        counts[:] = tuple(vars(self.alu.flags).values())
        return counts

    def _store_counts(self) -> None:
        vars(self.alu.flags).update(zip(FLAG_NAMES, self._counts.tolist()))

    def _rebalance_arguments(self, forces, out) -> tuple:
        return (forces, *self.grasp_matrix, *self.shift, self.wrench, self._q, self._counts, self._residual, out)

    def rebalance(self, forces: np.ndarray) -> np.ndarray:
        """``c + S (W c + f_ext)`` as the reference's, compiled: a new array (N, 3)."""
        self._load_counts()
        out = np.empty((self.mu.shape[0], 3), np.int64)
        kernels.rebalance(*self._rebalance_arguments(_words(forces), out))
        self._store_counts()
        return out

    def inside(self, forces: np.ndarray, margin: int = 0) -> bool:
        """The exact cone test with ``margin`` (raw word) as the reference's, compiled."""
        self._load_counts()
        result = kernels.inside(_words(forces), self.mu, self.mu_bits, int(margin), self._q, self._counts)
        self._store_counts()
        return bool(result)

    def _arguments(self, forces, carry, out_forces, out_carry) -> tuple:
        return (forces, carry, *self._constants, int(self.step_margin), self._q, self._counts, self._exact,
                self._scalars, self._vectors, out_forces, out_carry)

    def step(self, forces: np.ndarray, carry: np.ndarray | None = None) -> FixedStep:
        """One step of (17) as the reference's (same words, status and counters).
        The words and carry of a "step" are this recursion's two alternating
        buffers: valid until the step after the next one."""
        carry = self._zero_carry if carry is None else carry
        self._load_counts()
        out_forces, out_carry = self._outputs[self._next]
        if out_forces is forces or out_carry is carry:  # never write over the caller's words
            self._next ^= 1
            out_forces, out_carry = self._outputs[self._next]
        status = kernels.step(*self._arguments(_words(forces), _words(carry), out_forces, out_carry))
        self._store_counts()
        if status == kernels.STEP:
            self._next ^= 1
            return FixedStep(out_forces, "step", out_carry)
        return FixedStep(forces, kernels.STATUS[status], carry)


def warm_up_fixed() -> None:
    """Compile (or load from the cache) the fixed-point kernel, on a small grasp."""
    from ..optim.costs import make_cost
    from ..optim.projection import AffineSet
    from ..optim.random_grasp import random_grasp
    from ..optim.recursion import ProjectedGradientRecursion
    from .qformat import parse_q_format

    problem = random_grasp(np.random.default_rng(0), 3)
    projector = ProjectedGradientRecursion(make_cost("phi", problem), AffineSet(problem), "reduced").projector
    CompiledFixedPointRecursion(problem, projector, parse_q_format("Q16.16"))
