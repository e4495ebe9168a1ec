# The Psi peer on second-order and exponential cones against the SDP form and the optimizer.
import numpy as np
import pytest

from controller.bench.reference import reference_solve, reference_solve_cones
from controller.optim import solve
from controller.optim.random_grasp import random_grasp


def test_the_cone_form_finds_the_paper_optimum(paper):
    cones = reference_solve_cones(paper)
    sdp = reference_solve(paper, "psi")
    assert abs(cones.cost - sdp.cost) <= 1e-8 * abs(sdp.cost)
    result = solve(paper, "psi", "dikin")
    assert abs(result.cost - cones.cost) <= 1e-9 * abs(cones.cost)
    assert np.max(np.abs(result.forces - cones.forces)) <= 5e-5
    assert np.allclose(paper.grasp_matrix @ cones.forces, -paper.external_wrench, atol=1e-8)


@pytest.mark.parametrize("seed", range(5))
def test_the_cone_form_matches_the_optimizer_on_random_grasps(seed):
    rng = np.random.default_rng(30_000 + seed)
    problem = random_grasp(rng, int(rng.integers(2, 9)))
    cones = reference_solve_cones(problem)
    result = solve(problem, "psi", "dikin")
    assert result.converged
    assert abs(result.cost - cones.cost) <= 1e-6 * abs(cones.cost)
