# Every algorithm of the paper on its own example: the printed optima, literal = reduced, feasibility.
import numpy as np
import pytest

from controller.optim import MethodError, cone, solve
from controller.optim.compiled import KERNELS

PAIRS = [("rec17", "phi"), ("rec17", "psi"), ("dikin", "phi"), ("dikin", "psi"), ("newton", "phi"),
         ("newton", "psi"), ("flow14", "phi"), ("flow15", "phi"), ("flow16", "psi")]


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("method,cost", PAIRS)
def test_reaches_the_papers_optimum_from_the_papers_start(paper, paper_data, method, cost, kernel):
    expected = paper_data["expected"]
    result = solve(paper, cost, method, kernel=kernel)
    assert result.converged, result.stopping_reason
    optimum = np.array(expected[f"{cost}_optimum"])
    assert np.max(np.abs(result.forces - optimum)) <= expected["abs_tolerance"]
    assert np.allclose(result.history[0].forces.ravel(), paper.initial_forces, atol=1e-4)


@pytest.mark.parametrize("kernel", KERNELS)
@pytest.mark.parametrize("method,cost", PAIRS)
def test_every_iterate_is_feasible_and_balances_the_wrench(paper, method, cost, kernel):
    result = solve(paper, cost, method, kernel=kernel)
    for record in result.history:
        assert cone.is_strictly_feasible(record.forces, paper.mu)
        assert np.max(np.abs(paper.grasp_matrix @ record.forces.ravel() + paper.external_wrench)) < 1e-9
    if not method.startswith("flow"):
        costs = [record.cost for record in result.history]
        assert all(later <= earlier for earlier, later in zip(costs, costs[1:]))


@pytest.mark.parametrize("method,cost,tolerance", [("rec17", "phi", 1e-9), ("rec17", "psi", 1e-9),
                                                    ("dikin", "phi", 1e-7), ("dikin", "psi", 1e-7)])
def test_literal_and_reduced_forms_give_the_same_iterates(paper, method, cost, tolerance):
    """Same iterates to ``tolerance`` relative to the largest force (5.7 N).

    The two projectors differ only by rounding (1e-16), but near the optimum
    the exact line search amplifies it: the step direction shrinks with the
    gradient while the rounding does not. For (17) the gap grows to about
    6e-10 N over 86 iterations; Dikin's unit-normalised steps make alpha,
    and so the gap, more sensitive still (about 1.3e-7 N at the last of
    Phi's 20 steps, where alpha is 6e-8).
    """
    literal = solve(paper, cost, method, form="literal")
    reduced = solve(paper, cost, method, form="reduced")
    assert literal.iterations == reduced.iterations
    scale = np.max(np.abs(reduced.forces))
    for a, b in zip(literal.history, reduced.history):
        assert np.max(np.abs(a.forces - b.forces)) <= tolerance * scale


def test_dikin_takes_unit_steps_first_and_converges_fast(paper):
    """Figure 4: alpha = 1 while that lowers the cost, then a line search."""
    result = solve(paper, "psi", "dikin")
    alphas = [record.alpha for record in result.history[1:]]
    assert alphas[0] == 1.0 and all(0 < alpha <= 1 for alpha in alphas)
    assert 3 <= result.iterations <= 7  # the paper: 3-7 steps


@pytest.mark.parametrize("method,cost", [("flow14", "psi"), ("flow15", "psi"), ("flow16", "phi")])
def test_flows_refuse_the_other_cost(paper, method, cost):
    with pytest.raises(MethodError, match=method):
        solve(paper, cost, method)


def test_unknown_method_and_cost(paper):
    with pytest.raises(MethodError):
        solve(paper, "phi", "simplex")
    with pytest.raises(MethodError):
        solve(paper, "chi", "dikin")


def test_iteration_cap_stops_with_a_feasible_point(paper):
    result = solve(paper, "phi", "rec17", max_iterations=3)
    assert result.iterations == 3 and result.stopping_reason == "max_iterations" and not result.converged
    assert cone.is_strictly_feasible(result.forces.reshape(-1, 3), paper.mu)
