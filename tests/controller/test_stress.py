# The optimizer at the edges: seeded hard grasps against Clarabel, units that do not matter, the stress grasp files of issue 20.
"""Stress tests of :mod:`controller.optim` (issue 20).

The cases come from :mod:`tests.controller.stress_grasps` (one seed). For
every case: phase I returns a strictly feasible point exactly when one
exists; Dikin converges on every feasible one, with every iterate balanced
to 1e-12 relative and strictly inside the cones, and its cost no higher
than at Clarabel's optimum once that is balanced (next to the edge
Clarabel's point can leave the cones when balanced, or Clarabel fails:
there the check is skipped). rec17 and the flows, on every other
case with capped steps, either converge to Dikin's cost or say why not.
The files in ``tests/data/grasps/stress`` are the failures the issue reported.
"""

from __future__ import annotations

import json
import time
from dataclasses import replace

import numpy as np
import pytest

from controller.bench.reference import reference_solve
from controller.cli import main
from controller.optim import InfeasibleGraspError, cone, load_grasp, solve
from controller.optim.costs import make_cost
from controller.optim.projection import AffineSet
from controller.optim.result import CONVERGED_REASONS, STOP_REASONS
from controller.optim.solve import DEFAULT_TOLERANCE, starting_point
from tests.conftest import STRESS_FILES, TEST_GRASPS
from tests.controller.stress_grasps import edge_cases, stress_cases

#: A NaN direction (the root of a rounded negative |V|_P^2) or an overflow is a failure here;
#: cvxpy's note that Clarabel's answer may be inaccurate is expected next to the edge.
pytestmark = [pytest.mark.filterwarnings("error::RuntimeWarning"),
              pytest.mark.filterwarnings("ignore:Solution may be inaccurate:UserWarning")]

CASES = stress_cases()
FEASIBLE = [case for case in CASES if case.feasible]
#: Relative balance of every iterate: |W c + f_ext| / (|f_ext| + |W| |c|).
BALANCE_TOLERANCE = 1e-12
#: How much higher than at Clarabel's (balanced) point our cost may be, relative (measured: below 1e-14).
CLARABEL_TOLERANCE = 1e-9
#: Capped steps for the slow methods: enough to converge on the easy cases.
CAPPED_STEPS = {"rec17": 500, "flow14": 150, "flow15": 150, "flow16": 150}
PAIRS = [("rec17", "phi"), ("rec17", "psi"), ("flow14", "phi"), ("flow15", "phi"), ("flow16", "psi")]


def relative_balance(problem, forces: np.ndarray) -> float:
    """|W c + f_ext| relative to the size of the terms that cancel in it."""
    residual = np.linalg.norm(problem.grasp_matrix @ forces.ravel() + problem.external_wrench)
    size = np.linalg.norm(problem.external_wrench) + np.linalg.norm(problem.grasp_matrix, 2) * np.linalg.norm(forces)
    return float(residual / size)


def check_iterates(problem, result) -> None:
    """Every iterate strictly feasible and balanced; a result that says it
    converged reached its tolerance, one that did not says why."""
    for record in result.history:
        assert cone.is_strictly_feasible(record.forces, problem.mu)
        assert relative_balance(problem, record.forces) <= BALANCE_TOLERANCE
    assert result.stopping_reason in STOP_REASONS
    assert result.converged == (result.stopping_reason in CONVERGED_REASONS)


def clarabel_cost(problem, cost: str) -> float | None:
    """Our cost at Clarabel's optimum moved onto the affine set (Clarabel
    balances the wrench only to its own tolerance, 1e-9 to 1e-4 relative
    next to the edge, so its reported cost can undercut any balanced
    point), or None when Clarabel fails or its moved point leaves the cones."""
    try:
        forces = reference_solve(problem, cost).forces
    except Exception:  # cvxpy's SolverError, or an inaccurate status next to the edge
        return None
    value = make_cost(cost, problem).value(AffineSet(problem).project(forces.reshape(-1, 3)))
    return value if np.isfinite(value) else None


@pytest.mark.parametrize("case", CASES, ids=[f"{case.family}-{case.name}" for case in CASES])
def test_phase_one_finds_a_point_exactly_when_one_exists(case):
    problem = case.problem
    if not case.feasible:
        with pytest.raises(InfeasibleGraspError):
            starting_point(problem, AffineSet(problem))
        return
    forces = starting_point(problem, AffineSet(problem))
    assert cone.is_strictly_feasible(forces, problem.mu)
    assert relative_balance(problem, forces) <= BALANCE_TOLERANCE


@pytest.mark.parametrize("case", edge_cases((1e-10, -1e-10)), ids=lambda case: case.name)
def test_phase_one_down_to_margins_of_1e_10(case):
    problem = case.problem
    if case.feasible:
        assert cone.is_strictly_feasible(starting_point(problem, AffineSet(problem)), problem.mu)
    else:
        with pytest.raises(InfeasibleGraspError):
            starting_point(problem, AffineSet(problem))


@pytest.mark.parametrize("cost", ["phi", "psi"])
@pytest.mark.parametrize("case", FEASIBLE, ids=[f"{case.family}-{case.name}" for case in FEASIBLE])
def test_dikin_converges_on_every_feasible_case(case, cost):
    result = solve(case.problem, cost, "dikin")
    assert result.converged, (result.stopping_reason, result.iterations, result.history[-1].stationarity)
    check_iterates(case.problem, result)
    costs = [record.cost for record in result.history]
    assert all(later <= earlier for earlier, later in zip(costs, costs[1:]))
    reference = clarabel_cost(case.problem, cost)
    if reference is not None:
        assert result.cost - reference <= CLARABEL_TOLERANCE * abs(reference)


@pytest.mark.parametrize("method,cost", PAIRS)
@pytest.mark.parametrize("case", FEASIBLE[::2], ids=[f"{case.family}-{case.name}" for case in FEASIBLE[::2]])
def test_rec17_and_the_flows_converge_or_say_why_not(case, method, cost):
    result = solve(case.problem, cost, method, max_iterations=CAPPED_STEPS[method])
    check_iterates(case.problem, result)
    if result.converged:
        assert abs(result.cost - solve(case.problem, cost, "dikin").cost) <= 1e-6 * abs(result.cost)
    else:  # an honest stop: the tolerance was not reached
        assert result.history[-1].stationarity > DEFAULT_TOLERANCE


@pytest.mark.parametrize("cost", ["phi", "psi"])
@pytest.mark.parametrize("scale", [1e-4, 1e3])
def test_a_wrench_in_other_units_is_the_same_problem(paper, cost, scale):
    """The paper's grasp with its wrench times k and Wi times k^2 (Phi), or
    Wp over k (Psi), and its lengths times 10: the optimum is the paper's
    times k, and the iterates are the same up to rounding."""
    grasp = paper.grasp_matrix * np.repeat([1.0, 10.0], 3)[:, None]
    wrench = paper.external_wrench * np.repeat([1.0, 10.0], 3) * scale
    weights = {"wi": paper.wi * scale ** 2} if cost == "phi" else {"wp": paper.wp / scale}
    other = replace(paper, grasp_matrix=grasp, external_wrench=wrench, initial_forces=paper.initial_forces * scale,
                    contacts=None, **weights)
    reference, result = solve(paper, cost, "dikin"), solve(other, cost, "dikin")
    assert result.converged and result.iterations == reference.iterations
    assert np.max(np.abs(result.forces / scale - reference.forces)) <= 1e-9 * np.max(np.abs(reference.forces))
    for ours, theirs in zip(result.history, reference.history):
        assert ours.stationarity == pytest.approx(theirs.stationarity, rel=1e-6, abs=1e-12)


@pytest.mark.parametrize("path", STRESS_FILES, ids=lambda path: path.stem)
@pytest.mark.parametrize("cost", ["phi", "psi"])
def test_stress_grasp_file_dikin_converges_and_balances(path, cost, capsys):
    """Each file's note names a failure; Dikin now converges on every one
    (exit 0) with an exact balance and a cost no higher than the others'."""
    assert main(["solve", str(path), "--cost", cost, "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["converged"] and report["stop_reason"] == "converged" and report["min_cone_margin"] > 0
    problem = load_grasp(path)
    forces = np.array(report["forces"])
    assert relative_balance(problem, forces) <= BALANCE_TOLERANCE
    flow = solve(problem, cost, "flow15" if cost == "phi" else "flow16", max_iterations=300)
    assert report["cost"] <= flow.cost + 1e-9 * abs(flow.cost)
    assert report["cost"] == pytest.approx(make_cost(cost, problem).value(forces.reshape(-1, 3)), rel=1e-12)


@pytest.mark.parametrize("path", STRESS_FILES, ids=lambda path: path.stem)
def test_stress_grasp_file_every_method_returns_honestly(path, capsys):
    """No crash, exit 0 exactly when converged (1 otherwise, with the JSON),
    every iterate balanced, in bounded time."""
    problem = load_grasp(path)
    for method, cost in PAIRS:
        begin = time.perf_counter()
        code = main(["solve", str(path), "--cost", cost, "--method", method, "--json",
                     "--max-iter", str(CAPPED_STEPS[method])])
        report = json.loads(capsys.readouterr().out)
        assert code == (0 if report["converged"] else 1), (method, cost, report["stop_reason"])
        assert report["stop_reason"] in STOP_REASONS
        assert relative_balance(problem, np.array(report["forces"])) <= BALANCE_TOLERANCE
        assert time.perf_counter() - begin < 30


def test_rec17_stops_at_its_cap_and_exits_1(capsys):
    """rec17 on ill-conditioned weights (the file's note: 20 000 iterations,
    cost 38% off, exit 0): it still cannot converge, and now says so."""
    path = TEST_GRASPS / "stress" / "rec17_maxiter_spd.json"
    assert main(["solve", str(path), "--cost", "psi", "--method", "rec17", "--max-iter", "1000", "--json"]) == 1
    report = json.loads(capsys.readouterr().out)
    assert not report["converged"] and report["stop_reason"] == "max_iterations" and report["iterations"] == 1000


def test_flows_on_ill_conditioned_weights_end_in_seconds():
    """flow_slow.json (the note: flow15 and flow16 over 45 s): every flow at
    its defaults, well inside the 30 s of the issue."""
    problem = load_grasp(TEST_GRASPS / "stress" / "flow_slow.json")
    for method, cost in PAIRS[2:]:
        begin = time.perf_counter()
        result = solve(problem, cost, method)
        assert time.perf_counter() - begin < 30 and result.converged, (method, result.stopping_reason)
