# `bench arith`: the tick recursion in float64 against fixed point: time, operation counts, a modelled target, quality.
"""Arithmetic benchmark.

For the paper example and random grasps of N = 2, 4, 8 contacts (fixed
seeds), both paths of the reduced (17) on Phi from the same start point:

* quality: the largest force difference (N) of each path's result to the
  float optimum (rec17 to 1e-9), and the iterations each needs to come
  within QUALITY_N of it; the fixed path's iterations until it stops;
* per iteration: wall time on this machine (median over the timed steps;
  the fixed path is an emulation, so its wall time says nothing about a
  target), the fixed path's multiplies, divides and adds (counted by its
  ALU) and their modelled time on each target of
  :mod:`controller.fixedpoint.targets` (the MC68040 is not modelled: the
  emulated one counts its cycles, ``bench m68k``);
* both paths' wall time with the compiled kernels next to the numpy
  reference's, in the same run: the compiled fixed path takes the same
  steps from the same words (checked: the same final words and counters).
"""

from __future__ import annotations

import time

import numpy as np

from hand_protocol.progress import STEP_EVERY_S, Progress

from ..fixedpoint import CompiledFixedPointRecursion, FixedPointRecursion, parse_q_format
from ..fixedpoint.targets import TARGETS
from ..optim import solve, starting_point
from ..optim.compiled import CompiledRecursion
from ..optim.costs import make_cost
from ..optim.projection import AffineSet
from ..optim.random_grasp import random_grasp
from ..optim.recursion import ProjectedGradientRecursion
from ..optim.solve import DEFAULT_TOLERANCE
from .output import save_report
from .solver import PAPER_GRASP

QUALITY_N = 1e-3
MAX_FIXED_ITERATIONS = 3000
CONTACT_COUNTS = (2, 4, 8)


def _first_within(history_forces, optimum: np.ndarray, tolerance: float) -> int | None:
    for index, forces in enumerate(history_forces):
        if np.max(np.abs(np.ravel(forces) - optimum)) <= tolerance:
            return index
    return None


def run_fixed(problem, q, start: np.ndarray, max_iterations: int = MAX_FIXED_ITERATIONS) -> dict:
    """The fixed path (the numpy reference) from ``start`` (N, 3) in N until
    it stops: the iterates (float views), per-step wall times (s), operation
    counts, the reason, and the recursion with its start words."""
    affine = AffineSet(problem)
    projector = ProjectedGradientRecursion(make_cost("phi", problem), affine, "reduced").projector
    fixed = FixedPointRecursion(problem, projector, q)
    return _run_steps(fixed, fixed.rebalance(q.from_float(start)), max_iterations)


def _run_steps(fixed: FixedPointRecursion, words: np.ndarray, max_iterations: int) -> dict:
    """Steps of ``fixed`` from balanced ``words`` (N, 3) until one is not a step."""
    q, start_words = fixed.q, words
    iterates, times, status, carry = [q.to_float(words)], [], "max_iterations", None
    before = fixed.alu.flags.snapshot()
    for _ in range(max_iterations):
        begin = time.perf_counter()
        step = fixed.step(words, carry)
        times.append(time.perf_counter() - begin)
        if step.status != "step":
            status = step.status
            break
        words, carry = step.forces, step.carry
        iterates.append(q.to_float(words))
    counts = fixed.alu.flags.since(before)
    return {"iterates": iterates, "times": times, "status": status, "counts": counts, "words": words,
            "recursion": fixed, "start_words": start_words}


def run_compiled_fixed(reference: dict) -> dict:
    """The compiled fixed path (:meth:`CompiledFixedPointRecursion.of` the
    reference's recursion) over the same steps from the same words; "same":
    whether it ended on the reference's words with its counts."""
    compiled = CompiledFixedPointRecursion.of(reference["recursion"])
    run = _run_steps(compiled, reference["start_words"], len(reference["times"]))
    run["same"] = (np.array_equal(run["words"], reference["words"]) and run["status"] == reference["status"]
                   and vars(run["counts"]) == vars(reference["counts"]))
    return run


def _case(label: str, problem, q, max_iterations: int) -> dict:
    cost = make_cost("phi", problem)
    affine = AffineSet(problem)
    start = starting_point(problem, affine)
    reference = solve(problem, "phi", "rec17", tolerance=1e-9, start=start.ravel())
    floating = solve(problem, "phi", "rec17", start=start.ravel())
    recursion = ProjectedGradientRecursion(cost, affine, "reduced")
    compiled_recursion = CompiledRecursion(cost, affine, "reduced")
    float_times, compiled_float_times = [], []
    for record in floating.history[1:11]:
        begin = time.perf_counter()
        gradient = cost.euclidean_gradient(record.forces)
        recursion.step(record.forces, gradient, cost.force_gradient(record.forces))
        float_times.append(time.perf_counter() - begin)
        forces = np.ascontiguousarray(record.forces)
        begin = time.perf_counter()
        compiled_recursion.advance(forces, np.empty_like(forces))
        compiled_float_times.append(time.perf_counter() - begin)
    fixed = run_fixed(problem, q, start, max_iterations)
    compiled = run_compiled_fixed(fixed)
    steps = max(1, len(fixed["times"]))
    counts = {"multiplies": fixed["counts"].multiplies / steps, "divides": fixed["counts"].divides / steps,
              "adds": fixed["counts"].adds / steps}
    n = problem.n_contacts
    return {
        "n_contacts": n,
        "float": {"iterations_to_tolerance": floating.iterations,
                  "iterations_within_quality": _first_within([r.forces for r in floating.history], reference.forces,
                                                             QUALITY_N),
                  "error_n": float(np.max(np.abs(floating.forces - reference.forces))),
                  "iteration_s": float(np.median(float_times)),
                  "compiled_iteration_s": float(np.median(compiled_float_times))},
        "fixed": {"iterations_until_stop": len(fixed["iterates"]) - 1, "stop": fixed["status"],
                  "iterations_within_quality": _first_within(fixed["iterates"], reference.forces, QUALITY_N),
                  "error_n": float(np.max(np.abs(fixed["iterates"][-1].ravel() - reference.forces))),
                  "iteration_s": float(np.median(fixed["times"])),
                  "compiled_iteration_s": float(np.median(compiled["times"])), "compiled_same_path": compiled["same"],
                  "operations": counts,
                  "overflows": fixed["counts"].overflows, "underflows": fixed["counts"].underflows,
                  "modelled_s": {cpu.name: cpu.fixed_time_s(**counts) for cpu in TARGETS}},
    }


def run_arith_bench(q_format: str = "Q16.16", out: str | None = None,
                    max_iterations: int = MAX_FIXED_ITERATIONS) -> int:
    """Run the cases (the fixed path for at most ``max_iterations``), print
    the table and write the JSON report to ``out`` (None: no file)."""
    from ..optim import load_grasp

    q = parse_q_format(q_format)
    cases = [("paper", load_grasp(PAPER_GRASP))] + [
        (f"random-N{n}", random_grasp(np.random.default_rng(3000 + n), n)) for n in CONTACT_COUNTS]
    report = {"q_format": str(q), "quality_n": QUALITY_N, "max_fixed_iterations": max_iterations, "targets": [vars(cpu) for cpu in TARGETS], "cases": {}}
    progress = Progress(STEP_EVERY_S)
    try:
        for label, problem in cases:
            progress.show(f"bench arith: {label}")  # each case takes seconds: every one is shown
            report["cases"][label] = _case(label, problem, q, max_iterations)
    finally:  # end the line, also before the caller's error line
        progress.end()
    _print_table(report)
    save_report(report, out)
    return 0


def _print_table(report: dict) -> None:
    names = [cpu["name"] for cpu in report["targets"]]
    short = [name.split()[0] for name in names]
    print(f"fixed point {report['q_format']} against float64, reduced (17) on Phi; quality = within "
          f"{report['quality_n']:g} N of the float optimum")
    print(f"{'case':<11} {'path':<6} {'iters':>6} {'to 1e-3':>7} {'error N':>9} {'µs/iter':>8} {'compiled':>8} "
          f"{'numpy/':>7} {'mul':>6} {'div':>5} {'add':>6} " + " ".join(f"{name:>12}" for name in short))
    for label, case in report["cases"].items():
        for path in ("float", "fixed"):
            entry = case[path]
            iterations = entry.get("iterations_to_tolerance", entry.get("iterations_until_stop"))
            within = entry["iterations_within_quality"]
            if "operations" in entry:  # the fixed path's, counted by its ALU
                ops = entry["operations"]
                counted = (f"{ops['multiplies']:>6.0f} {ops['divides']:>5.0f} {ops['adds']:>6.0f} "
                           + " ".join(f"{entry['modelled_s'][name] * 1e6:>9.0f} µs" for name in names))
            else:
                counted = f"{'-':>6} {'-':>5} {'-':>6} " + " ".join(f"{'-':>12}" for _ in names)
            print(f"{label:<11} {path:<6} {iterations:>6} {within if within is not None else '-':>7} "
                  f"{entry['error_n']:>9.1e} {entry['iteration_s'] * 1e6:>8.0f} "
                  f"{entry['compiled_iteration_s'] * 1e6:>8.1f} {entry['iteration_s'] / entry['compiled_iteration_s']:>6.0f}x "
                  + counted)
    same = all(case["fixed"]["compiled_same_path"] for case in report["cases"].values())
    print(f"µs/iter: the numpy reference; compiled: the numba kernels, same run "
          f"({'the same words and counts as the reference in every case' if same else 'A PATH DIFFERS'})")
    print(f"float iterations: to stationarity {DEFAULT_TOLERANCE:g}; fixed: until it stops (at most "
          f"{report['max_fixed_iterations']}). Operations: the fixed ALU's count; modelled times per iteration on "
          f"{', '.join(names)} use the cycle costs in controller/fixedpoint/targets.py (assumed, not measured); the "
          "MC68040's are counted on the emulated one (bench m68k)")
