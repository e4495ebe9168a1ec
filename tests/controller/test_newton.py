# Projected Newton (issue 13): its Hessian, its Cholesky, few iterations on the paper example, the optima, descent.
import numpy as np
import pytest

from controller.bench.reference import reference_solve
from controller.optim import cone, load_grasp, newton, solve
from controller.optim.compiled import KERNELS
from controller.optim.costs import make_cost
from controller.optim.metric import constrained_gradient
from controller.optim.newton import NewtonRecursion, cholesky_solve, cost_hessian
from controller.optim.projection import AffineSet
from controller.optim.random_grasp import random_grasp
from controller.optim.scaling import scaling_for
from controller.optim.solve import starting_point
from tests.conftest import TEST_GRASPS

COSTS = ["phi", "psi"]


def _normalised(problem, cost):
    """The cost, affine set and start point that solve() iterates on."""
    normalised = scaling_for(problem, cost).normalise(problem)
    affine = AffineSet(normalised)
    return make_cost(cost, normalised), affine, starting_point(normalised, affine)


@pytest.mark.parametrize("cost", COSTS)
def test_hessian_matches_finite_differences_of_the_gradient(paper, cost):
    """H_i[:, k] against central differences of the force gradient (step 1e-6 N)."""
    rng = np.random.default_rng(3)
    for problem in [paper] + [random_grasp(rng, count) for count in (2, 5, 9)]:
        objective, _, forces = _normalised(problem, cost)
        hessian = cost_hessian(objective, forces)
        differences = np.empty_like(hessian)
        for k in range(3):
            step = np.zeros_like(forces)
            step[:, k] = 1e-6
            differences[:, :, k] = (objective.force_gradient(forces + step)
                                    - objective.force_gradient(forces - step)) / 2e-6
        assert np.max(np.abs(differences - hessian)) <= 1e-7 * np.max(np.abs(hessian))
        assert np.all(np.linalg.eigvalsh(hessian) > 0)  # both costs are strictly convex inside the cones


def test_cholesky_solve_solves_and_refuses_an_indefinite_matrix():
    rng = np.random.default_rng(5)
    for k in (1, 3, 8, 20):
        factor = rng.normal(size=(k, k))
        matrix = factor @ factor.T + 0.1 * np.eye(k)
        rhs = rng.normal(size=k)
        assert np.allclose(cholesky_solve(matrix, rhs), np.linalg.solve(matrix, rhs), rtol=1e-10, atol=1e-12)
    assert cholesky_solve(np.diag([1.0, -1.0, 2.0]), np.ones(3)) is None
    assert cholesky_solve(np.array([[1.0, 2.0], [2.0, 1.0]]), np.ones(2)) is None


def test_psi_newton_direction_is_minus_the_constrained_riemannian_gradient(paper):
    """Psi's Hessian is the metric (8): Newton's direction is -V of (13)."""
    objective, affine, forces = _normalised(paper, "psi")
    direction, is_newton = NewtonRecursion(objective, affine).direction(forces, objective.force_gradient(forces))
    gradient = constrained_gradient(objective, affine, forces).gradient
    assert is_newton
    assert np.max(np.abs(direction + gradient)) <= 1e-10 * np.max(np.abs(gradient))


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("cost", COSTS)
def test_reaches_1e_6_in_at_most_7_iterations_on_the_paper_example(paper, cost, kernel):
    """The issue's target, from the paper's start point (the paper's Dikin: 3-7)."""
    result = solve(paper, cost, "newton", tolerance=1e-6, kernel=kernel)
    assert result.converged and result.stopping_reason == "converged"
    assert result.iterations <= 7
    assert result.history[-1].stationarity <= 1e-6
    assert np.allclose(result.history[0].forces.ravel(), paper.initial_forces, atol=1e-4)


@pytest.mark.parametrize("cost", COSTS)
def test_converges_quadratically_with_full_steps_at_the_end(paper, cost):
    """The last two steps: stationarity s_{k+1} <= 10 s_k^2 (or at the
    resolution of double precision, 10 eps, which 10 s_k^2 may undercut)
    and alpha within 10 % of 1."""
    history = solve(paper, cost, "newton", tolerance=1e-12).history
    for before, after in zip(history[-3:-1], history[-2:]):
        assert after.stationarity <= max(10 * before.stationarity ** 2, 10 * np.finfo(float).eps)
        assert abs(after.alpha - 1) <= 0.1


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("cost", COSTS)
def test_every_iterate_is_strictly_feasible_balanced_and_the_cost_never_increases(paper, cost, kernel):
    rng = np.random.default_rng(11)
    for problem in [paper] + [random_grasp(rng, count) for count in (2, 4, 8, 16)]:
        result = solve(problem, cost, "newton", kernel=kernel)
        assert result.converged, result.stopping_reason
        for record in result.history:
            assert cone.is_strictly_feasible(record.forces, problem.mu)
            residual = problem.grasp_matrix @ record.forces.ravel() + problem.external_wrench
            assert np.max(np.abs(residual)) <= 1e-9 * max(1.0, np.max(np.abs(problem.external_wrench)))
        costs = [record.cost for record in result.history]
        assert all(later <= earlier for earlier, later in zip(costs, costs[1:]))
        assert all(record.alpha > 0 for record in result.history[1:])


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("cost", COSTS)
def test_reaches_the_papers_printed_optimum_and_clarabels(paper, paper_data, cost, kernel):
    expected = paper_data["expected"]
    result = solve(paper, cost, "newton", kernel=kernel)
    assert np.max(np.abs(result.forces - np.array(expected[f"{cost}_optimum"]))) <= expected["abs_tolerance"]
    reference = reference_solve(paper, cost)
    assert abs(result.cost - reference.cost) <= 1e-9 * abs(reference.cost)
    assert np.max(np.abs(result.forces - reference.forces)) <= 5e-5  # Clarabel's own accuracy (psi)
    dikin = solve(paper, cost, "dikin", kernel=kernel)
    assert np.max(np.abs(result.forces - dikin.forces)) <= 1e-6
    assert result.iterations < dikin.iterations or cost == "psi"  # Phi: quadratic against (25)'s linear rate


def test_fallback_takes_the_projected_gradient_and_still_descends(paper, monkeypatch):
    """Cholesky refused (as for a Z' H Z not positive definite to working
    precision): the step is -Z Z' g with the exact line search."""
    objective, affine, forces = _normalised(paper, "phi")
    monkeypatch.setattr(newton, "cholesky_solve", lambda matrix, rhs: None)
    recursion = NewtonRecursion(objective, affine)
    gradient = objective.force_gradient(forces)
    direction, is_newton = recursion.direction(forces, gradient)
    basis = affine.null_basis
    assert not is_newton
    assert np.allclose(direction.ravel(), -basis @ (basis.T @ gradient.ravel()), rtol=1e-12, atol=1e-14)
    new_forces, alpha, change = recursion.step(forces, objective.euclidean_gradient(forces), gradient)
    assert alpha > 0 and change < 0 and cone.is_strictly_feasible(new_forces, objective.mu)
    assert np.isclose(objective.value(new_forces) - objective.value(forces), change, rtol=1e-9)


def test_newton_runs_the_reduced_form_only(paper):
    for kernel in KERNELS:
        with pytest.raises(ValueError, match="reduced"):
            solve(paper, "phi", "newton", form="literal", kernel=kernel)


@pytest.mark.parametrize("cost", COSTS)
def test_ill_conditioned_weights_converge_inside_the_dikin_ellipsoid(cost):
    """flow_slow.json (weights of condition 1e4): with the line search
    unbounded, Newton on Psi jumped next to a cone's edge and ran 500 steps
    0.6 % above the optimum; bounded to the unit Dikin ellipsoid it
    converges, to Dikin's cost (1e-10 relative), on both kernels."""
    problem = load_grasp(TEST_GRASPS / "stress" / "flow_slow.json")
    dikin = solve(problem, cost, "dikin")
    for kernel in KERNELS:
        result = solve(problem, cost, "newton", kernel=kernel)
        assert result.converged, (kernel, result.stopping_reason)
        assert abs(result.cost - dikin.cost) <= 1e-10 * abs(dikin.cost)
