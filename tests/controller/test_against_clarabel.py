# The optima against an independent solver: the same SDP in cvxpy, solved by Clarabel.
import numpy as np
import pytest

from controller.bench.reference import reference_solve
from controller.optim import solve
from controller.optim.flows import FLOWS
from controller.optim.random_grasp import random_grasp
from controller.optim.solve import METHODS
from tests.controller.closure_grasps import closure_suite

SEEDS = range(50)
CLOSURE_SUITE = closure_suite()


def _grasp(seed):
    rng = np.random.default_rng(10_000 + seed)
    return random_grasp(rng, int(rng.integers(3, 9)), scalar_weights=seed % 5 == 0)


@pytest.mark.parametrize("method", ["dikin", "newton"])
@pytest.mark.parametrize("cost", ["phi", "psi"])
def test_paper_optimum_matches_clarabel(paper, cost, method):
    reference = reference_solve(paper, cost)
    result = solve(paper, cost, method)
    assert abs(result.cost - reference.cost) <= 1e-9 * abs(reference.cost)
    # Clarabel's log_det goes through exponential cones and lands about 1e-5 N off
    assert np.max(np.abs(result.forces - reference.forces)) <= 5e-5


@pytest.mark.parametrize("seed", SEEDS)
def test_random_grasp_optima_match_clarabel(seed):
    problem = _grasp(seed)
    for cost in ("phi", "psi"):
        reference = reference_solve(problem, cost)
        for method in ("dikin", "newton", "rec17") if seed % 10 == 0 else ("dikin", "newton"):
            result = solve(problem, cost, method)
            assert result.converged, (cost, method, result.stopping_reason)
            assert abs(result.cost - reference.cost) <= 1e-5 * abs(reference.cost), (cost, method)


@pytest.mark.filterwarnings("ignore:Solution may be inaccurate:UserWarning")
@pytest.mark.parametrize("seed, problem", CLOSURE_SUITE, ids=[str(seed) for seed, _ in CLOSURE_SUITE])
def test_force_closure_suite_every_method_converges_to_clarabel(seed, problem):
    """Issue 33's suite (4 or 5 contacts, mu 0.3-0.9, force closure): every
    method and cost converges (exit 0) at Clarabel's cost to 1e-5 relative."""
    for cost in ("phi", "psi"):
        reference = reference_solve(problem, cost)
        for method in METHODS:
            if method in FLOWS and FLOWS[method][0] != cost:
                continue
            result = solve(problem, cost, method)
            assert result.converged, (cost, method, result.stopping_reason)
            assert abs(result.cost - reference.cost) <= 1e-5 * abs(reference.cost), (cost, method)
