# `bench solver`: solve times and iterations per method against cvxpy + Clarabel in the same run.
"""Solver benchmark.

For the paper example (from the paper's start point) and for random grasps
with N = 2, 4, 8, 16 contacts (fixed seeds, phase I start): iterations and
wall time per solve for every method and cost (median and p90 over the
runs), and cvxpy + Clarabel on the same problems (total and solver-only
time); (17), Dikin and Newton once with the compiled kernels and once
with the numpy reference. Then the time of one warm-started (17) iteration, literal
against reduced, compiled next to numpy, and the memory of each projector;
the kernels' first-run compile time and their cached load time, each in a
fresh process, and ``solve --json``'s ``time_s`` in a fresh process. Every
ratio is against a baseline measured in the same run. Prints a table,
writes JSON.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable

import numpy as np

from hand_protocol.progress import STEP_EVERY_S, Progress

from ..optim import load_grasp
from ..optim.solve import prepare
from ..optim.flows import FLOWS
from ..optim.compiled import CompiledRecursion, resolve_kernel, warm_up_solver
from ..optim.costs import make_cost
from ..optim.iteration import iterate
from ..optim.projection import AffineSet
from ..optim.random_grasp import random_grasp
from ..optim.recursion import ProjectedGradientRecursion
from ..optim.solve import starting_point
from ..results.scaling import WARM_ITERATIONS, time_iteration
from .output import save_report
from .reference import reference_solve, reference_solve_cones

PAPER_GRASP = Path(__file__).resolve().parent.parent / "grasps" / "paper_example.json"
CONTACT_COUNTS = (2, 4, 8, 16)
PAIRS = [("rec17", "phi"), ("rec17", "psi"), ("dikin", "phi"), ("dikin", "psi"), ("newton", "phi"),
         ("newton", "psi")] + [
    (name, cost) for name, (cost, _) in FLOWS.items()]
#: Targets of the issue: one warm (17) iteration at N = 4, and Dikin's and
#: Newton's solves of the paper example against the strongest Clarabel
#: peer's solver-only time.
ITERATION_TARGET_S = 5e-6
SOLVE_TO_CLARABEL_TARGET = 0.1
#: The methods that the kernel choice changes (the flows run the numpy code either way).
COMPILED_METHODS = ("rec17", "dikin", "newton")
#: Fresh processes per start-up figure (cached load, first solve); one for a smoke run of few runs (under
#: SMOKE_RUNS, which also times each iteration form 20 times only).
FRESH_RUNS = 3
SMOKE_RUNS = 10
#: Compiles (or loads) every kernel in a fresh process and prints the times, s.
_LOAD_SCRIPT = """import json, time
start = time.perf_counter()
from controller.optim.compiled import warm_up_solver
from controller.fixedpoint.compiled import warm_up_fixed
imported = time.perf_counter()
warm_up_solver()
warm_up_fixed()
print(json.dumps({"import_s": imported - start, "kernels_s": time.perf_counter() - imported}))
"""


def _summary(values: list[float]) -> dict[str, float]:
    return {"median": float(np.median(values)), "p90": float(np.percentile(values, 90))}


def _cases(runs: int) -> list[tuple[str, list]]:
    paper = load_grasp(PAPER_GRASP)
    cases = [("paper", [paper] * runs)]
    for count in CONTACT_COUNTS:
        rng = np.random.default_rng(1000 + count)
        cases.append((f"random-N{count}", [random_grasp(rng, count) for _ in range(runs)]))
    return cases


def measure_case(label: str, problems: list, baseline: str | None = None, *,
                 progress: Callable[[str], None]) -> dict:
    """Iterations and wall time (median, p90) of every method and cost on
    ``problems`` with the default kernel, and cvxpy + Clarabel's total and
    solver-only times. ``baseline``: a second kernel ("numpy") whose times
    (of the methods it changes) are added as ``<kernel>_time_s``;
    ``progress``: told each solve (a :meth:`Progress.step`)."""
    kernel = resolve_kernel(None)
    warm_up_solver()
    case: dict = {"n_contacts": problems[0].n_contacts, "kernel": kernel, "methods": {}, "clarabel": {}}
    for method, cost in PAIRS:
        entry: dict = {}
        for run_kernel in [kernel] + ([baseline] if baseline and method in COMPILED_METHODS else []):
            iterations, times, iterating = [], [], []
            for index, problem in enumerate(problems):
                progress(f"bench {label}: {method}/{cost} {run_kernel} {index + 1}/{len(problems)}")
                start = time.perf_counter()
                prepared = prepare(problem, cost, method, kernel=run_kernel)  # what solve() does, in two parts
                middle = time.perf_counter()
                result = prepared.run()
                end = time.perf_counter()
                times.append(end - start)
                iterating.append(end - middle)
                iterations.append(result.iterations)
            if run_kernel == kernel:
                entry.update({"iterations": _summary(iterations), "time_s": _summary(times),
                              "iterate_s": _summary(iterating)})
            else:
                entry[f"{run_kernel}_time_s"] = _summary(times)
        case["methods"][f"{method}/{cost}"] = entry
    for cost in ("phi", "psi"):
        totals, solver = [], []
        for index, problem in enumerate(problems):
            progress(f"bench {label}: clarabel/{cost} {index + 1}/{len(problems)}")
            reference = reference_solve(problem, cost)
            totals.append(reference.total_s)
            solver.append(reference.solver_s)
        case["clarabel"][cost] = {"total_s": _summary(totals), "solver_s": _summary(solver)}
    totals, solver = [], []
    for index, problem in enumerate(problems):
        progress(f"bench {label}: clarabel/psi on cones {index + 1}/{len(problems)}")
        reference = reference_solve_cones(problem)
        totals.append(reference.total_s)
        solver.append(reference.solver_s)
    case["clarabel"]["psi_cones"] = {"total_s": _summary(totals), "solver_s": _summary(solver)}
    return case


def run_solver_bench(runs: int = 100, out: str | None = None) -> int:
    """Run the benchmark, print its table and write the JSON report to ``out`` (None: no file)."""
    report: dict = {"runs": runs, "cases": {}, "iteration": {}}
    progress = Progress(STEP_EVERY_S)
    for label, problems in _cases(runs):
        report["cases"][label] = measure_case(label, problems, baseline="numpy", progress=progress.step)
    for count in CONTACT_COUNTS:
        problem = random_grasp(np.random.default_rng(2000 + count), count)
        for form in ("reduced", "literal"):
            progress.step(f"bench iteration N={count} {form}")
            repeats = (2000 if count < 16 else 200) if runs >= SMOKE_RUNS else 20  # a smoke run: the report's shape
            entry = time_iteration(problem, ProjectedGradientRecursion, form, repeats)
            entry["compiled_iteration_s"] = time_compiled_iteration(problem, form, 10 * repeats)
            report["iteration"][f"N{count}/{form}"] = entry
    progress.show("bench start-up: compile, cached load, first solve (fresh processes)")
    report["startup"] = measure_startup(FRESH_RUNS if runs >= SMOKE_RUNS else 1)
    progress.end()
    report["targets"] = _targets(report)
    report["paper_step_counts"] = _paper_counts()
    _print_table(report)
    save_report(report, out)
    return 0


def time_compiled_iteration(problem, form: str, repeats: int) -> float:
    """Median wall time (s) of one compiled (17) iteration on Phi, from the
    warm point of :func:`time_iteration` (WARM_ITERATIONS reduced steps from
    the start: the same point for both kernels)."""
    cost = make_cost("phi", problem)
    affine = AffineSet(problem)
    compiled = CompiledRecursion(cost, affine, form)
    reference = ProjectedGradientRecursion(cost, affine, "reduced")
    warm = iterate(reference.step, cost, affine, starting_point(problem, affine), tolerance=0.0,
                   max_iterations=WARM_ITERATIONS, method="warm-up").forces.reshape(-1, 3)
    candidate = np.empty_like(warm)
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        compiled.advance(warm, candidate)
        samples.append(time.perf_counter() - start)
    return float(np.median(samples))


def _fresh(arguments: list[str], cache: str) -> str:
    """stdout of ``python arguments`` in a fresh process with numba's cache in ``cache``."""
    environment = dict(os.environ, NUMBA_CACHE_DIR=cache)
    return subprocess.run([sys.executable, *arguments], capture_output=True, text=True, check=True,
                          env=environment).stdout


def measure_startup(fresh_runs: int = FRESH_RUNS) -> dict:
    """The kernels' compile time in a fresh process with an empty cache, their
    load time from that cache in the next fresh processes (median of
    ``fresh_runs``; both after the import, s), and ``solve --json``'s ``time_s``
    for dikin and newton on the paper example in fresh processes, compiled and numpy."""
    with tempfile.TemporaryDirectory(prefix="numba-cache-") as cache:
        compile_run = json.loads(_fresh(["-c", _LOAD_SCRIPT], cache))
        loads = [json.loads(_fresh(["-c", _LOAD_SCRIPT], cache)) for _ in range(fresh_runs)]
        solves: dict = {}
        for method in ("dikin", "newton"):
            for cost in ("phi", "psi"):
                for kernel in ("compiled", "numpy"):
                    times = [json.loads(_fresh(["-m", "controller", "solve", str(PAPER_GRASP), "--json", "--cost",
                                                cost, "--method", method, "--kernel", kernel], cache))["time_s"]
                             for _ in range(fresh_runs)]
                    solves[f"{method}/{cost}/{kernel}"] = float(np.median(times))
    return {"compile_s": compile_run["kernels_s"], "cached_load_s": float(np.median([r["kernels_s"] for r in loads])),
            "import_s": float(np.median([r["import_s"] for r in loads])), "fresh_solve_time_s": solves}


#: The strongest Clarabel peer per cost: Phi has only the SDP form; Psi
#: also the second-order + exponential-cone form, faster than its SDP.
STRONGEST_PEER = {"phi": "phi", "psi": "psi_cones"}


def _targets(report: dict) -> dict:
    """The issue's targets, measured: one warm (17) iteration at N = 4, and
    Dikin's and Newton's solves of the paper example over the strongest
    Clarabel peer's solver-only time, whole (``solve``: set-up and
    iterations) and the iterations alone."""
    paper = report["cases"]["paper"]
    iteration = report["iteration"]["N4/reduced"]["compiled_iteration_s"]
    targets: dict = {"rec17_iteration_N4_s": iteration, "rec17_iteration_target_s": ITERATION_TARGET_S,
                     "rec17_iteration_met": iteration < ITERATION_TARGET_S,
                     "solve_over_clarabel_target": SOLVE_TO_CLARABEL_TARGET, "solves": {}}
    fresh = report["startup"]["fresh_solve_time_s"]
    for method in ("dikin", "newton"):
        for cost in ("phi", "psi"):
            entry = paper["methods"][f"{method}/{cost}"]
            peer = STRONGEST_PEER[cost]
            clarabel = paper["clarabel"][peer]["solver_s"]["median"]
            whole, alone = entry["time_s"]["median"] / clarabel, entry["iterate_s"]["median"] / clarabel
            targets["solves"][f"{method}/{cost}"] = {
                "peer": f"clarabel/{peer}", "solve_ratio": whole, "iterate_ratio": alone,
                "fresh_solve_ratio": fresh[f"{method}/{cost}/compiled"] / clarabel,
                "met": whole <= SOLVE_TO_CLARABEL_TARGET}
    return targets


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
          f"{'ms p90':>9} {'/clarabel':>9} {'numpy ms':>9} {'/clarabel':>9} {'numpy/':>7}")
    for label, case in report["cases"].items():
        for name, entry in case["methods"].items():
            reference = case["clarabel"][name.split("/")[1]]["solver_s"]["median"]
            paper = paper_counts.get(name, "") if label == "paper" else ""
            baseline = entry.get("numpy_time_s", {}).get("median")
            numpy_cells = (f" {baseline * 1e3:>9.3f} {baseline / reference:>9.2f} "
                           f"{baseline / entry['time_s']['median']:>6.1f}x" if baseline else "")
            print(f"{label:<12} {name:<13} {entry['iterations']['median']:>8.0f} "
                  f"{entry['iterations']['p90']:>8.0f} {paper:>6} {entry['time_s']['median'] * 1e3:>9.3f} "
                  f"{entry['time_s']['p90'] * 1e3:>9.3f} {entry['time_s']['median'] / reference:>9.2f}"
                  + numpy_cells)
        for cost, entry in case["clarabel"].items():
            print(f"{label:<12} {'clarabel/' + cost:<13} {'':>8} {'':>8} {'':>6} "
                  f"{entry['total_s']['median'] * 1e3:>9.3f} {entry['total_s']['p90'] * 1e3:>9.3f} "
                  f"{'solver':>6} {entry['solver_s']['median'] * 1e3:.3f} ms")
    print(f"(times: {report['cases']['paper']['kernel']} kernels; numpy: the reference in the same run; "
          "the flows run numpy either way)")
    print(f"\n{'(17) iteration':<16} {'compiled µs':>11} {'numpy µs':>9} {'numpy/':>7} {'projector':>12} "
          f"{'build ms':>9}")
    for key, entry in report["iteration"].items():
        print(f"{key:<16} {entry['compiled_iteration_s'] * 1e6:>11.2f} {entry['iteration_s'] * 1e6:>9.1f} "
              f"{entry['iteration_s'] / entry['compiled_iteration_s']:>6.1f}x "
              f"{entry['projector_bytes'] / 1024:>10.1f} KiB {entry['build_s'] * 1e3:>9.2f}")
    startup = report["startup"]
    print(f"\nkernels, fresh process: first-run compile {startup['compile_s']:.2f} s, cached load "
          f"{startup['cached_load_s'] * 1e3:.0f} ms (after an import of {startup['import_s'] * 1e3:.0f} ms)")
    print("solve --json time_s in a fresh process (paper example): " + ", ".join(
        f"{key} {value * 1e3:.2f} ms" for key, value in startup["fresh_solve_time_s"].items()))
    targets = report["targets"]
    print(f"\ntarget: warm (17) iteration at N=4 < {ITERATION_TARGET_S * 1e6:.0f} µs, compiled: "
          f"{targets['rec17_iteration_N4_s'] * 1e6:.1f} µs "
          f"({'met' if targets['rec17_iteration_met'] else 'NOT met'})")
    for name, entry in targets["solves"].items():
        print(f"target: {name} solve (paper) / {entry['peer']} solver-only <= {SOLVE_TO_CLARABEL_TARGET}: "
              f"{entry['solve_ratio']:.3f} ({'met' if entry['met'] else 'NOT met'}); iterations alone "
              f"{entry['iterate_ratio']:.3f}; fresh-process solve --json {entry['fresh_solve_ratio']:.3f}")
