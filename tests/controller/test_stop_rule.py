# The stop rule of (17) at its rounding floor: optima it cannot improve are converged, points above it stalled.
"""rec17's line search sees descent through the slope of the force gradient
along its computed direction, which is known only to the rounding of the
projection (``recursion.ProjectedGradientRecursion.at_rounding_floor``).
A failed step at that floor is "rounding_floor" (converged); above it,
"stalled". Checked on the seeded force-closure suite of issue 33
(:mod:`tests.controller.closure_grasps`) against Clarabel and against an
independent Newton iteration written here, on the stress grasps, and on
points that are not optima."""

from __future__ import annotations

import json

import numpy as np
import pytest

from controller.bench.reference import reference_solve
from controller.cli import main
from controller.optim import solve
from controller.optim.costs import make_cost
from controller.optim.iteration import iterate
from controller.optim.projection import AffineSet
from controller.optim.solve import prepare
from tests.conftest import STRESS_FILES
from tests.controller.closure_grasps import closure_suite
from tests.controller.stress_grasps import stress_cases

pytestmark = pytest.mark.filterwarnings("ignore:Solution may be inaccurate:UserWarning")

SUITE = closure_suite()
#: Below any floor of (17): every run ends at a failed step (or at its step cap).
BELOW_ANY_FLOOR = 1e-15
#: Steps of (17) within which it reaches its floor on the suite's first grasps (measured: at most 6 926).
FLOOR_STEPS = 8000
#: The blocks of (3) of the two tangential unit forces.
_TANGENTIAL = [np.array([[0.0, 0, 1], [0, 0, 0], [1, 0, 0]]), np.array([[0.0, 0, 0], [0, 0, 1], [0, 1, 0]])]


def _units(mu: float) -> list[np.ndarray]:
    """The blocks E_k of (3) of a unit normal and unit tangential forces: P_i = sum_k c_ik E_k."""
    return [mu * np.eye(3), *_TANGENTIAL]


def _derivatives(problem, cost: str, forces: np.ndarray):
    """Cost, gradient (3N,) and Hessian (3N, 3N) in the forces, from the
    blocks P_i of (3) written out here (no optimizer code)."""
    n = problem.n_contacts
    value, gradient, hessian = 0.0, np.zeros(3 * n), np.zeros((3 * n, 3 * n))
    for i in range(n):
        units = _units(problem.mu[i])
        block = sum(force * unit for force, unit in zip(forces[3 * i:3 * i + 3], units))
        inverse = np.linalg.inv(block)
        wp, wi = problem.wp[i], problem.wi[i]
        if cost == "phi":
            value += np.trace(wp @ block) + np.trace(wi @ inverse)
            outer = inverse @ wi @ inverse
            for k, ek in enumerate(units):
                gradient[3 * i + k] = np.trace((wp - outer) @ ek)
                for m, em in enumerate(units):
                    hessian[3 * i + k, 3 * i + m] = 2 * np.trace(outer @ ek @ inverse @ em)
        else:
            value += np.trace(wp @ block) - np.linalg.slogdet(block)[1]
            for k, ek in enumerate(units):
                gradient[3 * i + k] = np.trace((wp - inverse) @ ek)
                for m, em in enumerate(units):
                    hessian[3 * i + k, 3 * i + m] = np.trace(inverse @ ek @ inverse @ em)
    return value, gradient, hessian


def newton_polish(problem, cost: str, forces: np.ndarray, steps: int = 6):
    """Full Newton steps on the cost restricted to ``forces + Z y`` (Z an
    orthonormal basis of W's null space, from numpy's SVD), from forces
    (3N,) close to the optimum. Returns (forces, cost, Newton decrements
    of the steps taken: sqrt of the cost's predicted decrease times 2)."""
    _, singular, right = np.linalg.svd(problem.grasp_matrix)
    null = right[int(np.sum(singular > 1e-10 * singular[0])):].T
    decrements = []
    for _ in range(steps):
        _, gradient, hessian = _derivatives(problem, cost, forces)
        reduced_gradient = null.T @ gradient
        step = -np.linalg.solve(null.T @ hessian @ null, reduced_gradient)
        decrements.append(float(np.sqrt(max(-reduced_gradient @ step, 0.0))))
        forces = forces + null @ step
    return forces, _derivatives(problem, cost, forces)[0], decrements


def _rec17_below_any_floor(problem, cost: str, kernel: str | None = None, steps: int = FLOOR_STEPS):
    return solve(problem, cost, "rec17", tolerance=BELOW_ANY_FLOOR, max_iterations=steps, time_limit=None,
                 kernel=kernel)


@pytest.mark.parametrize("cost", ["phi", "psi"])
@pytest.mark.parametrize("index", range(8))
def test_rec17_below_any_floor_ends_at_a_confirmed_optimum(index, cost):
    """Asked for 1e-15, (17) ends at its floor or at its cap, never "stalled":
    where it stops at the floor, the independent Newton iteration confirms
    its own optimum (last decrement at rounding) and finds the cost no lower
    by more than 1e-12 relative (measured: 3.6e-16); Clarabel agrees to 1e-9."""
    problem = SUITE[index][1]
    result = _rec17_below_any_floor(problem, cost)
    assert result.stopping_reason in ("rounding_floor", "max_iterations"), result.stopping_reason
    assert result.converged == (result.stopping_reason == "rounding_floor")
    if result.converged:
        _, polished, decrements = newton_polish(problem, cost, result.forces)
        assert decrements[-1] <= 1e-12 * np.sqrt(abs(polished)), decrements
        assert result.cost - polished <= 1e-12 * abs(polished)
        assert abs(result.cost - reference_solve(problem, cost).cost) <= 1e-9 * abs(polished)


def test_the_suite_reaches_the_floor():
    """The floor is reached within the cap on most of these grasps (measured: 11 of 16)."""
    reasons = [_rec17_below_any_floor(problem, cost).stopping_reason for _, problem in SUITE[:8]
               for cost in ("phi", "psi")]
    assert reasons.count("rounding_floor") >= 8, reasons


@pytest.mark.parametrize("index", range(0, 31, 3))
def test_rec17_on_the_stress_grasps_never_stalls_below_any_floor(index):
    """On the stress cases (every third feasible one) asked for 1e-15 with
    3000 steps: at the floor or at the cap, never "stalled"; at the floor
    the cost is no higher than Clarabel's balanced optimum (+1e-9 relative)
    and, where the Newton iteration confirms its own optimum, than its."""
    case = [case for case in stress_cases() if case.feasible][index]
    for cost in ("phi", "psi"):
        result = _rec17_below_any_floor(case.problem, cost, steps=3000)
        assert result.stopping_reason in ("converged", "rounding_floor", "max_iterations"), (cost, result.stopping_reason)
        if result.stopping_reason != "rounding_floor":
            continue
        forces = AffineSet(case.problem).project(reference_solve(case.problem, cost).forces.reshape(-1, 3))
        clarabel = make_cost(cost, case.problem).value(forces)
        if np.isfinite(clarabel):
            assert result.cost <= clarabel + 1e-9 * abs(clarabel), cost
        with np.errstate(all="ignore"):
            try:
                _, polished, decrements = newton_polish(case.problem, cost, result.forces)
            except np.linalg.LinAlgError:  # next to the edge the plain Newton iteration can break down
                continue
        if np.isfinite(polished) and decrements[-1] <= 1e-10 * np.sqrt(abs(polished)):
            assert result.cost - polished <= 1e-9 * abs(polished), cost


@pytest.mark.parametrize("cost", ["phi", "psi"])
def test_the_compiled_and_numpy_loops_make_the_same_stop_decision(cost):
    """Both kernels end the same runs at the same step for the same reason."""
    for _, problem in SUITE[2:4]:
        compiled = _rec17_below_any_floor(problem, cost, "compiled", steps=1000)
        reference = _rec17_below_any_floor(problem, cost, "numpy", steps=1000)
        assert (compiled.stopping_reason, compiled.iterations) == (reference.stopping_reason, reference.iterations)
        assert compiled.converged == reference.converged


@pytest.mark.parametrize("cost", ["phi", "psi"])
def test_a_step_that_fails_above_the_floor_is_stalled(cost):
    """A step map that never moves, from the start point (far from the
    optimum): "stalled", not converged; the floor test refuses the start
    and an iterate cut short, and accepts the Newton-polished optimum."""
    problem = SUITE[0][1]
    prepared = prepare(problem, cost, "rec17", kernel="numpy")
    recursion, start = prepared.algorithm, prepared.initial
    result = iterate(lambda forces, gradient, force_gradient: (forces, 0.0, 0.0), prepared.objective,
                     prepared.affine, start, tolerance=1e-8, max_iterations=100, method="rec17",
                     at_rounding_floor=recursion.at_rounding_floor)
    assert result.stopping_reason == "stalled" and not result.converged and result.iterations == 0
    assert not recursion.at_rounding_floor(start)
    short = solve(problem, cost, "rec17", max_iterations=20)
    assert short.stopping_reason == "max_iterations" and not short.converged
    assert not recursion.at_rounding_floor(short.forces.reshape(-1, 3) / prepared.scaling.force)
    optimum = newton_polish(problem, cost, solve(problem, cost, "newton").forces)[0]
    assert recursion.at_rounding_floor(optimum.reshape(-1, 3) / prepared.scaling.force)


def test_the_stress_files_exit_0_exactly_when_converged(capsys):
    """Through the command line, rec17 on every stress grasp file: exit 0
    exactly when the JSON says converged, and converged whenever the stop
    reason is rounding_floor."""
    assert STRESS_FILES
    for path in STRESS_FILES:
        for cost in ("phi", "psi"):
            code = main(["solve", str(path), "--cost", cost, "--method", "rec17", "--json", "--max-iter", "2000",
                         "--tol", "1e-15"])
            report = json.loads(capsys.readouterr().out)
            assert code == (0 if report["converged"] else 1)
            assert report["stop_reason"] != "stalled", (path.stem, cost)
            if report["stop_reason"] == "rounding_floor":
                assert report["converged"]
