# The paper's numerical examples rerun: Figures 2-4 (recursions) and the three flows, with the paper's counts.
"""Runs behind the paper's Figures 2 to 4 and its flow step counts.

Figure 2 is recursion (17) on Phi, Figure 3 the Dikin recursion (25) on
Phi, Figure 4 the Dikin recursion (26) on Psi, all from the example's start
point; each records per iteration the normal forces c_i1 (N), the cost and
the step size alpha. The flows (14), (15) (Phi) and (16) (Psi) record the
cost per accepted integration step.

Two iteration counts per method: to the solver's stop (relative
stationarity at most ``DEFAULT_TOLERANCE``, docs/optimizer.md) and to the
paper's printed optimum (every entry within
the example's ``abs_tolerance``, 2e-4 N, of ``phi_optimum`` or
``psi_optimum``); the paper states 46, 27, 40 integration steps for the
flows and 3-7 steps for the Dikin recursions. Beyond the paper, projected
Newton (:mod:`optim.newton`) on both costs, with its iterations to
stationarity 1e-6 (issue 13's target: at most 7).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..optim import grasp_from_dict, solve
from ..optim.solve import DEFAULT_TOLERANCE

PAPER_GRASP = Path(__file__).resolve().parent.parent / "grasps" / "paper_example.json"
#: (figure, method, cost) of the paper's Figures 2 to 4.
FIGURES = (("2", "rec17", "phi"), ("3", "dikin", "phi"), ("4", "dikin", "psi"))
#: (equation, method, cost) of the flows.
FLOW_RUNS = (("14", "flow14", "phi"), ("15", "flow15", "phi"), ("16", "flow16", "psi"))
#: Beyond the paper (issue 13): projected Newton on both costs, and the stationarity it must reach in at most
#: NEWTON_TARGET_ITERATIONS iterations.
NEWTON_COSTS = ("phi", "psi")
NEWTON_TARGET_STATIONARITY = 1e-6
NEWTON_TARGET_ITERATIONS = 7


def paper_example() -> dict:
    """The paper example's JSON (the copy shipped with the controller)."""
    return json.loads(PAPER_GRASP.read_text())


def iterations_to_printed_optimum(history, optimum: np.ndarray, tolerance: float) -> int | None:
    """The first iteration whose forces are within ``tolerance`` (N) of
    ``optimum`` (3N,) in every entry, or None if none is."""
    for index, record in enumerate(history):
        if np.max(np.abs(record.forces.ravel() - optimum)) <= tolerance:
            return index
    return None


def _run(problem, method: str, cost: str, expected: dict) -> dict:
    result = solve(problem, cost, method)
    optimum = np.array(expected[f"{cost}_optimum"])
    return {
        "method": method, "cost": cost,
        "normal_forces_n": [record.normal_forces.tolist() for record in result.history],
        "cost_values": [record.cost for record in result.history],
        "alpha": [record.alpha for record in result.history],
        "iterations": result.iterations, "converged": result.converged,
        "iterations_to_printed_optimum": iterations_to_printed_optimum(result.history, optimum,
                                                                       expected["abs_tolerance"]),
        "final_cost": result.cost,
        "largest_error_to_printed_n": float(np.max(np.abs(result.forces - optimum))),
    }


def _iterations_to_stationarity(problem, cost: str, tolerance: float) -> int | None:
    """Newton's iterations from the example's start to relative stationarity
    ``tolerance`` (the solver's own stop test), None if it stops short."""
    result = solve(problem, cost, "newton", tolerance=tolerance)
    return result.iterations if result.converged else None


def paper_runs() -> dict:
    """Figures 2 to 4, the flows and Newton on the paper example (JSON-ready)."""
    data = paper_example()
    problem = grasp_from_dict(data, "paper_example")
    expected = data["expected"]
    figures = {figure: _run(problem, method, cost, expected) for figure, method, cost in FIGURES}
    flows = {}
    for equation, method, cost in FLOW_RUNS:
        flows[equation] = _run(problem, method, cost, expected)
        flows[equation]["paper_steps"] = expected["paper_flow_integration_steps"][f"flow_{equation}"]
    newton = {}
    for cost in NEWTON_COSTS:
        newton[cost] = _run(problem, "newton", cost, expected)
        newton[cost]["iterations_to_target_stationarity"] = _iterations_to_stationarity(
            problem, cost, NEWTON_TARGET_STATIONARITY)
    return {"figures": figures, "flows": flows, "newton": newton,
            "newton_target": {"stationarity": NEWTON_TARGET_STATIONARITY, "iterations": NEWTON_TARGET_ITERATIONS},
            "paper_dikin_steps": expected["paper_dikin_steps"],
            "tolerance_n": expected["abs_tolerance"], "stop_tolerance": DEFAULT_TOLERANCE}
