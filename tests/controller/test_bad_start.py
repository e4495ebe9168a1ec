# Initial forces far above phase I's point in cost are pulled in first, for every method (issue 33).
"""A grasp file's ``initial_forces`` at 1e6 times Clarabel's optimum: the
solve first moves them along the line towards phase I's point
(:func:`controller.optim.solve.start_with_origin`), says so (``start:
"pulled_in"``, in ``solve --json`` too), and every method then converges
within its default iterations to Clarabel's cost. Starts near the
optimum are taken as given."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from controller.bench.reference import reference_solve
from controller.cli import main
from controller.optim import cone, solve
from controller.optim.projection import AffineSet
from controller.optim.solve import PULL_IN_FACTOR

pytestmark = pytest.mark.filterwarnings("ignore:Solution may be inaccurate:UserWarning")

#: Each cost's methods.
PAIRS = [("phi", method) for method in ("flow14", "flow15", "rec17", "dikin", "newton")] + \
        [("psi", method) for method in ("flow16", "rec17", "dikin", "newton")]
#: Agreement with Clarabel's cost, relative (measured: 1.2e-11 Phi, 1.4e-10 Psi).
CLARABEL_TOLERANCE = 1e-8


@pytest.fixture(scope="module")
def optima(paper_path):
    from controller.optim import load_grasp

    paper = load_grasp(paper_path)
    return paper, {cost: reference_solve(paper, cost) for cost in ("phi", "psi")}


@pytest.mark.parametrize("cost, method", PAIRS)
def test_a_start_1e6_times_the_optimum_is_pulled_in_and_converges(optima, cost, method):
    """From 1e6 times Clarabel's forces: "pulled_in", the first iterate
    strictly feasible and balanced, converged within the default
    iterations (rec17 ran 20 000 to its cap before, 9.4e6 against 27.9)."""
    paper, references = optima
    reference = references[cost]
    problem = dataclasses.replace(paper, initial_forces=1e6 * reference.forces)
    result = solve(problem, cost, method)
    assert result.start == "pulled_in"
    first = result.history[0].forces
    assert cone.is_strictly_feasible(first, paper.mu)
    assert np.linalg.norm(paper.grasp_matrix @ first.ravel() + paper.external_wrench) <= 1e-9
    assert result.converged, result.stopping_reason
    assert abs(result.cost - reference.cost) <= CLARABEL_TOLERANCE * abs(reference.cost)


@pytest.mark.parametrize("cost", ["phi", "psi"])
def test_a_start_near_the_optimum_is_taken_as_given(optima, cost):
    """Twice the optimum's forces (moved onto the affine set) cost far less
    than PULL_IN_FACTOR times phase I's: the solve starts there, as given."""
    paper, references = optima
    problem = dataclasses.replace(paper, initial_forces=2 * references[cost].forces)
    result = solve(problem, cost, "rec17")
    assert result.start == "given" and result.converged
    given = AffineSet(paper).project(2 * references[cost].forces.reshape(-1, 3))  # (2 c* balances twice the wrench)
    assert np.allclose(result.history[0].forces, given, rtol=1e-9, atol=1e-12)
    assert result.history[0].cost < PULL_IN_FACTOR * abs(result.cost)


def test_without_initial_forces_the_start_is_phase_one(optima):
    assert solve(dataclasses.replace(optima[0], initial_forces=None), "phi", "dikin").start == "phase_one"


@pytest.mark.parametrize("cost", ["phi", "psi"])
def test_solve_json_says_pulled_in(optima, cost, paper_data, tmp_path, capsys):
    """Through the command line, rec17 at its defaults: exit 0, converged, start "pulled_in"."""
    data = dict(paper_data, initial_forces=[float(value) for value in 1e6 * optima[1][cost].forces])
    path = tmp_path / "far_start.json"
    path.write_text(json.dumps(data))
    assert main(["solve", str(path), "--cost", cost, "--method", "rec17", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["start"] == "pulled_in" and report["converged"]
