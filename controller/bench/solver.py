# `bench solver`: solve times and iterations per method against cvxpy + Clarabel in the same run.
"""Solver benchmark.

For the paper example (from the paper's start point) and for random grasps
with N = 2, 4, 8, 16 contacts (fixed seeds, phase I start): iterations and
wall time per solve for every method and cost (median and p90 over the
runs), and cvxpy + Clarabel on the same problems (total and solver-only
time). Then the time of one warm-started (17) iteration, literal against
reduced, and the memory of each projector. Prints a table, writes JSON.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from ..optim import load_grasp, solve
from ..optim.flows import FLOWS
from ..optim.random_grasp import random_grasp
from ..optim.recursion import ProjectedGradientRecursion
from ..results.scaling import time_iteration
from .reference import reference_solve

PAPER_GRASP = Path(__file__).resolve().parent.parent / "grasps" / "paper_example.json"
CONTACT_COUNTS = (2, 4, 8, 16)
PAIRS = [("rec17", "phi"), ("rec17", "psi"), ("dikin", "phi"), ("dikin", "psi")] + [
    (name, cost) for name, (cost, _) in FLOWS.items()]
#: Targets of the issue: one warm (17) iteration at N = 4, and a Dikin solve
#: of the paper example against Clarabel's solver-only time.
ITERATION_TARGET_S = 20e-6
DIKIN_TO_CLARABEL_TARGET = 0.1


def _summary(values: list[float]) -> dict[str, float]:
    return {"median": float(np.median(values)), "p90": float(np.percentile(values, 90))}


def _progress(text: str) -> None:
    print(f"\r{text:<72}", end="", file=sys.stderr, flush=True)


def _cases(runs: int) -> list[tuple[str, list]]:
    paper = load_grasp(PAPER_GRASP)
    cases = [("paper", [paper] * runs)]
    for count in CONTACT_COUNTS:
        rng = np.random.default_rng(1000 + count)
        cases.append((f"random-N{count}", [random_grasp(rng, count) for _ in range(runs)]))
    return cases


def measure_case(label: str, problems: list) -> dict:
    """Iterations and wall time (median, p90) of every method and cost on
    ``problems``, and cvxpy + Clarabel's total and solver-only times."""
    case: dict = {"n_contacts": problems[0].n_contacts, "methods": {}, "clarabel": {}}
    for method, cost in PAIRS:
        iterations, times = [], []
        for index, problem in enumerate(problems):
            _progress(f"bench {label}: {method}/{cost} {index + 1}/{len(problems)}")
            start = time.perf_counter()
            result = solve(problem, cost, method)
            times.append(time.perf_counter() - start)
            iterations.append(result.iterations)
        case["methods"][f"{method}/{cost}"] = {"iterations": _summary(iterations), "time_s": _summary(times)}
    for cost in ("phi", "psi"):
        totals, solver = [], []
        for index, problem in enumerate(problems):
            _progress(f"bench {label}: clarabel/{cost} {index + 1}/{len(problems)}")
            reference = reference_solve(problem, cost)
            totals.append(reference.total_s)
            solver.append(reference.solver_s)
        case["clarabel"][cost] = {"total_s": _summary(totals), "solver_s": _summary(solver)}
    return case


def run_solver_bench(runs: int = 100, out: str = "bench_solver.json") -> int:
    """Run the benchmark, print its table and write the JSON report to ``out``."""
    report: dict = {"runs": runs, "cases": {}, "iteration": {}}
    for label, problems in _cases(runs):
        report["cases"][label] = measure_case(label, problems)
    for count in CONTACT_COUNTS:
        problem = random_grasp(np.random.default_rng(2000 + count), count)
        for form in ("reduced", "literal"):
            _progress(f"bench iteration N={count} {form}")
            report["iteration"][f"N{count}/{form}"] = time_iteration(problem, ProjectedGradientRecursion, form,
                                                                     2000 if count < 16 else 200)
    print(file=sys.stderr)
    report["targets"] = _targets(report)
    report["paper_step_counts"] = _paper_counts()
    Path(out).write_text(json.dumps(report, indent=2))
    _print_table(report)
    print(f"\nJSON report: {out}")
    return 0


def _targets(report: dict) -> dict:
    paper = report["cases"]["paper"]
    dikin = paper["methods"]["dikin/phi"]["time_s"]["median"]
    clarabel = paper["clarabel"]["phi"]["solver_s"]["median"]
    iteration = report["iteration"]["N4/reduced"]["iteration_s"]
    return {
        "rec17_iteration_N4_s": iteration, "rec17_iteration_target_s": ITERATION_TARGET_S,
        "rec17_iteration_met": iteration < ITERATION_TARGET_S,
        "dikin_over_clarabel_solver": dikin / clarabel,
        "dikin_over_clarabel_target": DIKIN_TO_CLARABEL_TARGET,
        "dikin_over_clarabel_met": dikin / clarabel < DIKIN_TO_CLARABEL_TARGET,
    }


def _paper_counts() -> dict[str, str]:
    """The paper's step counts per method, from the example's ``expected``."""
    expected = json.loads(PAPER_GRASP.read_text())["expected"]
    flows = expected["paper_flow_integration_steps"]
    counts = {f"{name}/{cost}": str(flows[f"flow_{name[4:]}"]) for name, (cost, _) in FLOWS.items()}
    counts.update({"dikin/phi": expected["paper_dikin_steps"], "dikin/psi": expected["paper_dikin_steps"]})
    return counts


def _print_table(report: dict) -> None:
    paper_counts = _paper_counts()
    print(f"{'case':<12} {'method':<13} {'iter med':>8} {'iter p90':>8} {'paper':>6} {'ms med':>9} "
          f"{'ms p90':>9} {'/clarabel':>9}")
    for label, case in report["cases"].items():
        for name, entry in case["methods"].items():
            reference = case["clarabel"][name.split("/")[1]]["solver_s"]["median"]
            paper = paper_counts.get(name, "") if label == "paper" else ""
            print(f"{label:<12} {name:<13} {entry['iterations']['median']:>8.0f} "
                  f"{entry['iterations']['p90']:>8.0f} {paper:>6} {entry['time_s']['median'] * 1e3:>9.3f} "
                  f"{entry['time_s']['p90'] * 1e3:>9.3f} {entry['time_s']['median'] / reference:>9.2f}")
        for cost, entry in case["clarabel"].items():
            print(f"{label:<12} {'clarabel/' + cost:<13} {'':>8} {'':>8} {'':>6} "
                  f"{entry['total_s']['median'] * 1e3:>9.3f} {entry['total_s']['p90'] * 1e3:>9.3f} "
                  f"{'solver':>6} {entry['solver_s']['median'] * 1e3:.3f} ms")
    print(f"\n{'(17) iteration':<16} {'µs median':>10} {'projector':>12} {'build ms':>9}")
    for key, entry in report["iteration"].items():
        print(f"{key:<16} {entry['iteration_s'] * 1e6:>10.1f} {entry['projector_bytes'] / 1024:>10.1f} KiB"
              f" {entry['build_s'] * 1e3:>9.2f}")
    targets = report["targets"]
    print(f"\ntarget: warm (17) iteration at N=4 < {ITERATION_TARGET_S * 1e6:.0f} µs: "
          f"{targets['rec17_iteration_N4_s'] * 1e6:.1f} µs "
          f"({'met' if targets['rec17_iteration_met'] else 'NOT met'})")
    print(f"target: Dikin solve (paper) / Clarabel solver-only < {DIKIN_TO_CLARABEL_TARGET}: "
          f"{targets['dikin_over_clarabel_solver']:.3f} "
          f"({'met' if targets['dikin_over_clarabel_met'] else 'NOT met'})")
