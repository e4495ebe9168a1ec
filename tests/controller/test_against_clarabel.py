# The optima against an independent solver: the same SDP in cvxpy, solved by Clarabel.
import numpy as np
import pytest

from controller.bench.reference import reference_solve
from controller.optim import solve
from controller.optim.random_grasp import random_grasp

SEEDS = range(50)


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
