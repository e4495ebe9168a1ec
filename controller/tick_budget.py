# K from counted cycles: a grasp's fixed and per-iteration cycles on the emulated 68040, and the iterations that fit.
"""``--max-iter auto``: the iterations of (17) per tick, K, from the hand
computer's own count.

The hand computer is the emulated MC68040 whatever arithmetic the host
runs, so every arith takes K from it. Its budget per tick is
``period x cpu_hz x cpu_budget`` cycles (:attr:`ControllerConfig.cpu_budget_cycles`;
the rest of the period is its I/O). For each grasp the core may hold (the
held one and each sub-grasp, again after a regrasp) :func:`measure_grasp`
counts, on that grasp's kernel (:class:`controller.m68k.M68kTick`):

* the fixed cost: a tick of 0 iterations, i.e. whatever the tick runs
  besides the iterations (its I/O and every stage the kernel runs there);
* the cost per iteration: the worst, over TRIAL_STEPS steps from the
  grasp's start point, of a 1-iteration tick's cycles less the fixed cost.

A tick of K iterations costs the fixed part plus K steps, each step's
cycles depending on the data only through the line search's probes and the
step's halvings, both bounded loops. A tick continues from where the last
one left the iterate, at or near the start point (the offline optimum or
balanced measured forces), where the trial steps ran; there the steps take
the same paths, so the worst trial step bounds each step of such a tick and
``fixed + K x worst`` the tick. K is the largest K >= 1 with that within
the budget; K = 1 when even one iteration does not fit (said in the report
and at start-up).

Two kinds of tick: a steady one (the wrench unchanged) and one that first
retargets to a new wrench (the least shift onto it, the cone test, the
setpoints' wire integers and their check: one more call of the CPU). A
retarget whose least shift leaves the margin runs the squeeze too (in
closed form, :mod:`controller.fixedpoint.squeeze`: 2.5 to 3.1 times a
plain retarget's cycles on the paper example, lifts of 20 % to x4). The
retarget's cost is the worst of RETARGET_TRIALS retargets from the start
point to the wrench one wire step away in each signal, either way, and of
the retargets onto the wrench lifted by each of LIFTS (those that leave
the margin squeeze); a retarget tick runs K_r iterations, the largest K_r
>= 1 with ``retarget + fixed + K_r x worst`` within the budget, else none:
it sends the retarget's own setpoints (balanced, inside the cones by the
margin) and the iterations go on in the next steady tick.

Musashi's count, not silicon: see :data:`controller.m68k.summary.CYCLE_CAVEAT`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .grasp_model import GraspPlan, HeldGrasp
from .m68k.fpu_iterate import WRENCH_SCALES


#: The paper's optimization time on its 25 MHz MC68040 (s, Hz): 125 000 cycles.
PAPER_OPTIMIZATION_S = 5e-3
PAPER_CPU_HZ = 25e6
#: Trial steps per grasp (about 0.3 million cycles each at N = 4, a few ms of host time in all).
TRIAL_STEPS = 8
#: Trial retargets per grasp: one wire step (1 mN, 0.1 mN m) either way in each of the wrench's six signals.
RETARGET_TRIALS = 12
#: Trial lifts per grasp: the wrench times each (a load 20 % .. 4 times heavier), a step that may need the squeeze.
LIFTS = (1.2, 1.5, 2.0, 4.0)


@dataclass(frozen=True)
class GraspBudget:
    """One grasp's tick on the 68040: fixed_cycles (a tick of 0 iterations),
    cycles_per_iteration (the worst trial step beyond it), retarget_cycles
    (the worst trial retarget, a squeeze's when a lift needs one), budget_cycles (per tick), and
    the iterations of a steady tick, K, and of a retarget tick, K_r."""

    fixed_cycles: int
    cycles_per_iteration: int
    retarget_cycles: int
    budget_cycles: float

    @property
    def iterations(self) -> int:
        """K of a steady tick: the most that fit, at least 1."""
        return max(1, self._that_fit(self.fixed_cycles))

    @property
    def retarget_iterations(self) -> int:
        """K_r of a tick that retargets: the most that fit after the
        retarget, 0 when not even one does (the retarget's setpoints alone)."""
        return max(0, self._that_fit(self.retarget_cycles + self.fixed_cycles))

    def _that_fit(self, before: int) -> int:
        """The iterations that fit the budget after ``before`` cycles (may be negative)."""
        return math.floor((self.budget_cycles - before) / max(1, self.cycles_per_iteration))

    @property
    def fits(self) -> bool:
        """Whether a steady tick of K iterations fits the budget (False: not even one does, K = 1)."""
        return self.fixed_cycles + self.iterations * self.cycles_per_iteration <= self.budget_cycles

    @property
    def retarget_tick_cycles(self) -> int:
        """A retarget tick's cycles: the retarget and, for K_r >= 1, the tick of K_r iterations."""
        iterations = self.retarget_iterations
        return self.retarget_cycles + (self.fixed_cycles + iterations * self.cycles_per_iteration if iterations else 0)

    @property
    def retarget_fits(self) -> bool:
        """Whether a retarget tick (the worst trial retarget and K_r iterations) fits the budget."""
        return self.retarget_tick_cycles <= self.budget_cycles

    def summary(self) -> dict:
        """JSON-ready: the figures, K and K_r, and whether each kind of tick fits."""
        return {"fixed_cycles": self.fixed_cycles, "cycles_per_iteration": self.cycles_per_iteration,
                "budget_cycles": self.budget_cycles, "iterations": self.iterations, "fits": self.fits,
                "retarget": {"retarget_cycles": self.retarget_cycles, "iterations": self.retarget_iterations,
                             "tick_cycles": self.retarget_tick_cycles, "fits": self.retarget_fits}}


def measure_grasp(plan: GraspPlan, forces: np.ndarray, budget_cycles: float,
                  trial_steps: int = TRIAL_STEPS) -> GraspBudget:
    """``plan``'s tick on the emulated 68040 from ``forces`` (N, 3) N, strictly
    inside its cones (they balance the wrench ``-W c`` they make): the fixed
    cost, the worst of ``trial_steps`` steps and of the trial
    retargets (:func:`trial_wires`), against ``budget_cycles``."""
    forces = np.asarray(forces, float).reshape(-1, 3)
    wrench = -(plan.grasp_matrix @ forces.ravel())
    cpu = HeldGrasp(plan.on_cpu(), forces, wrench).state  # an M68kIterate, or an M68kFpuIterate for m68k-fpu
    fixed, worst = cpu.trial_cycles(trial_steps)
    return GraspBudget(fixed, worst, worst_retarget(cpu, wrench), budget_cycles)


def trial_wires(wrench: np.ndarray) -> np.ndarray:
    """The trial retargets' wrenches as wire integers (R, 6): ``wrench`` (6,) N,
    N m moved by one wire step (RETARGET_TRIALS), then lifted by each of LIFTS."""
    wire = np.round(np.asarray(wrench) / WRENCH_SCALES).astype(int)
    steps = np.vstack([np.eye(6, dtype=int), -np.eye(6, dtype=int)])[:RETARGET_TRIALS]
    lifted = [np.round(lift * np.asarray(wrench) / WRENCH_SCALES).astype(int) for lift in LIFTS]
    return np.clip(np.vstack([wire + steps, *lifted]), -32768, 32767)


def worst_retarget(cpu, wrench: np.ndarray) -> int:
    """The most cycles of the trial retargets (:func:`trial_wires`) of ``cpu``
    (an M68kIterate or M68kFpuIterate) from its iterate onto ``wrench`` (6,) N, N m."""
    return cpu.retarget_trial_cycles(wrench, trial_wires(wrench))


def measure_grasps(plans: dict[frozenset, GraspPlan], forces: dict[int, np.ndarray],
                   budget_cycles: float) -> dict[frozenset, GraspBudget]:
    """:func:`measure_grasp` for every plan (lost nodes -> plan), each from
    ``forces`` (node -> (3,) N) of its fingers: a sub-grasp starts from the
    full grasp's forces without the lost fingers', which then hold theirs."""
    return {lost: measure_grasp(plan, np.array([forces[node] for node in plan.nodes]), budget_cycles)
            for lost, plan in plans.items()}


def budgets_summary(budgets: dict[frozenset, GraspBudget]) -> dict:
    """JSON-ready, by grasp: "all" for the full one, else "without 1+2"."""
    return {("all" if not lost else "without " + "+".join(map(str, sorted(lost)))): budget.summary()
            for lost, budget in sorted(budgets.items(), key=lambda item: (len(item[0]), sorted(item[0])))}


def iterations_in_paper_time(cycles_per_iteration: float) -> int:
    """Iterations of (17) in the paper's 5 ms at 25 MHz (125 000 cycles) at ``cycles_per_iteration``."""
    return math.floor(PAPER_OPTIMIZATION_S * PAPER_CPU_HZ / cycles_per_iteration)


def not_fitting(budgets: dict[frozenset, GraspBudget]) -> str | None:
    """The one line for grasps whose tick does not fit even one iteration (None: every one fits)."""
    over = {name: entry for name, entry in budgets_summary(budgets).items() if not entry["fits"]}
    if not over:
        return None
    entry = next(iter(over.values()))
    return (f"K = 1 does not fit the 68040's budget of {entry['budget_cycles']:.0f} cycles per tick on grasp "
            f"{', '.join(over)}: one iteration takes {entry['fixed_cycles'] + entry['cycles_per_iteration']} cycles "
            f"with the fixed cost (raise --cpu-hz or --cpu-budget, or lower --tick-hz)")


def retarget_note(budgets: dict[frozenset, GraspBudget]) -> str | None:
    """The one line for grasps whose retarget tick fits no iteration (None: each fits one or more)."""
    none = {name: entry for name, entry in budgets_summary(budgets).items() if not entry["retarget"]["iterations"]}
    if not none:
        return None
    entry = next(iter(none.values()))
    return (f"a tick that retargets to a new wrench runs 0 iterations on grasp {', '.join(none)}: the retarget takes "
            f"{entry['retarget']['retarget_cycles']} cycles and one iteration "
            f"{entry['fixed_cycles'] + entry['cycles_per_iteration']} of the budget of {entry['budget_cycles']:.0f}, "
            f"so it sends the retarget's setpoints and the next steady tick iterates")
