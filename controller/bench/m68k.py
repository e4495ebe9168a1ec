# `bench m68k`: the tick kernel on the emulated MC68040: cycles per iteration and per tick, and what fits 5 ms at 25 MHz.
"""The 68040 benchmark.

* cycles per iteration of (17) at N = 2, 4, 6 and 8 contacts (random
  grasps, fixed seeds), and on the paper example (N = 4): the median over
  the first STEPS steps from phase I's point, K = 1 per call, on both
  clocks: Musashi's count and the MC68040 User's Manual's times with the
  instruction-cache model (:class:`~controller.m68k.um_clock.UMClock`, an
  instruction hook: also the instructions executed and the cache misses);
* cycles per tick at K = 1, 2 and 4 on the paper example, and the time at
  25 MHz;
* the iterations that fit the paper's 5 ms at 25 MHz;
* bit identity with the Python fixed-point path on every step of every case
  (words, carry and counters), and the wall time per iteration of the
  emulation, the numpy fixed-point reference and the numba kernel, measured
  here.

Musashi's caveat holds for every cycle figure: its 68040 timings are those
it uses for the 68020, an emulator's count, not a measurement on silicon.
"""

from __future__ import annotations

import json
import math
import time
from collections import Counter
from typing import Callable

import numpy as np

from hand_protocol.progress import STEP_EVERY_S, Progress

from ..fixedpoint import CompiledFixedPointRecursion, FixedPointRecursion, parse_q_format
from ..m68k import M68kTick
from ..m68k.summary import CYCLE_CAVEAT, UM_CAVEAT
from ..m68k.um_clock import MISS_CYCLES
from ..optim import load_grasp, starting_point
from ..optim.costs import make_cost
from ..optim.projection import AffineSet
from ..optim.random_grasp import random_grasp
from ..optim.recursion import ProjectedGradientRecursion
from ..tick_budget import PAPER_OPTIMIZATION_S
from .output import save_report
from .solver import PAPER_GRASP

CONTACT_COUNTS = (2, 4, 6, 8)
GRASPS_PER_COUNT = 3
STEPS = 12
TICK_ITERATIONS = (1, 2, 4)
CPU_HZ = 25e6


def _recursions(problem, q):
    """The numpy reference, the compiled recursion and the 68040 tick of one grasp, and its start words."""
    affine = AffineSet(problem)
    projector = ProjectedGradientRecursion(make_cost("phi", problem), affine, "reduced").projector
    reference = FixedPointRecursion(problem, projector, q)
    words = reference.rebalance(q.from_float(starting_point(problem, affine)))
    return reference, CompiledFixedPointRecursion.of(reference), M68kTick(reference), words


def _um_step(machine: M68kTick, clock, words, carry, wrench) -> dict:
    """One step priced by the User's Manual (the clock's cache warm from the
    steps before): clocks, instructions, cache misses, and the instructions
    the table has no time for (by name)."""
    clock.reset()
    machine.tick(words, carry, wrench, 1, clock)
    return {"um_cycles": clock.cycles, "instructions": clock.instructions, "icache_misses": clock.misses,
            "unpriced": dict(clock.unknown)}


def measure_case(problem, q, steps: int = STEPS) -> dict:
    """``steps`` steps one per call on the 68040 beside the reference and the
    compiled kernel: cycles, instructions, operation counts, wall times, and
    whether every word, carry and counter agreed."""
    reference, compiled, machine, words = _recursions(problem, q)
    carry = np.zeros_like(words)
    clock = machine.computer.um_clock()
    cycles, um_steps, wall, reference_wall, compiled_wall = [], [], [], [], []
    operations = {"multiplies": 0, "divides": 0, "adds": 0}
    identical = True
    for _ in range(steps):
        um_steps.append(_um_step(machine, clock, words, carry, reference.wrench))
        begin = time.perf_counter()
        result = machine.tick(words, carry, reference.wrench, 1)
        wall.append(time.perf_counter() - begin)
        before = reference.alu.flags.snapshot()
        begin = time.perf_counter()
        step = reference.step(words, carry)
        reference_wall.append(time.perf_counter() - begin)
        counts = reference.alu.flags.since(before)
        begin = time.perf_counter()
        compiled.step(words, carry)
        compiled_wall.append(time.perf_counter() - begin)
        identical &= (result.done == 1 and np.array_equal(result.forces, step.forces)
                      and np.array_equal(result.carry, step.carry)
                      and result.counts.tolist() == list(vars(counts).values()))
        for name in operations:
            operations[name] += getattr(counts, name)
        cycles.append(result.cycles)
        words, carry = step.forces, step.carry
    return {"cycles": float(np.median(cycles)),
            **{key: float(np.median([step[key] for step in um_steps]))
               for key in ("um_cycles", "instructions", "icache_misses")},
            "unpriced": dict(sum((Counter(step["unpriced"]) for step in um_steps), Counter())),
            "operations": {name: count / steps for name, count in operations.items()},
            "wall_s": float(np.median(wall)), "reference_wall_s": float(np.median(reference_wall)),
            "compiled_wall_s": float(np.median(compiled_wall)), "identical": bool(identical), "steps": steps}


def tick_cycles(problem, q, iterations: int, ticks: int = 5) -> float:
    """Median emulated cycles of a tick of ``iterations`` steps, over ``ticks`` ticks from phase I's point."""
    reference, _, machine, words = _recursions(problem, q)
    carry, cycles = np.zeros_like(words), []
    for _ in range(ticks):
        result = machine.tick(words, carry, reference.wrench, iterations)
        words, carry = result.forces, result.carry
        cycles.append(result.cycles)
    return float(np.median(cycles))


def measure_m68k(q_format: str, progress: Callable[[str], None]) -> tuple[dict, dict]:
    """Every case measured: (the summary, the cases by label). ``progress``:
    told each case's label (a :meth:`Progress.step`)."""
    q = parse_q_format(q_format)
    paper = load_grasp(PAPER_GRASP)
    cases = {"paper": (paper, 4)}
    for n in CONTACT_COUNTS:
        for index in range(GRASPS_PER_COUNT):
            cases[f"random-N{n}-{index}"] = (random_grasp(np.random.default_rng(5000 + 10 * n + index), n), n)
    measured = {}
    for label, (problem, _) in cases.items():
        progress(label)
        measured[label] = measure_case(problem, q)
    ticks = {iterations: tick_cycles(paper, q, iterations) for iterations in TICK_ITERATIONS}
    return _summary(q, cases, measured, ticks), measured


def run_m68k_bench(q_format: str = "Q16.16", out: str | None = None, as_json: bool = False) -> int:
    """Measure, write the JSON report to ``out`` (None: no file) and print the table (or, with ``as_json``, the
    summary object). Exit status 1 if a step differed from the Python fixed point or ran an instruction the
    User's Manual table does not price."""
    progress = Progress(STEP_EVERY_S)
    try:
        report, measured = measure_m68k(q_format, lambda label: progress.step(f"bench m68k: {label}"))
    finally:
        progress.end()
    if as_json:
        print(json.dumps(report))
    else:
        _print_table(report)
    save_report(report | {"cases": measured}, out, announce=not as_json)
    return 0 if report["identical_to_fixed"] and not report["um_unpriced_instructions"] else 1


def _summary(q, cases: dict, measured: dict, ticks: dict) -> dict:
    per_count = {}
    for n in CONTACT_COUNTS:
        labels = [label for label, (_, count) in cases.items() if count == n and label != "paper"]
        per_count[n] = {key: float(np.median([measured[label][key] for label in labels]))
                        for key in ("cycles", "um_cycles", "instructions", "icache_misses", "wall_s",
                                    "reference_wall_s", "compiled_wall_s")}
        per_count[n]["operations"] = {name: float(np.median([measured[label]["operations"][name] for label in labels]))
                                      for name in ("multiplies", "divides", "adds")}
    paper = measured["paper"]
    seconds = paper["cycles"] / CPU_HZ
    return {
        "q_format": str(q), "cpu_hz": CPU_HZ, "cases": len(measured),
        "identical_to_fixed": all(case["identical"] for case in measured.values()),
        "um_unpriced_instructions": dict(sum((Counter(case["unpriced"]) for case in measured.values()), Counter())),
        "cycles_per_iteration": {str(n): per_count[n]["cycles"] for n in CONTACT_COUNTS} | {"paper": paper["cycles"]},
        "um_cycles_per_iteration": ({str(n): per_count[n]["um_cycles"] for n in CONTACT_COUNTS}
                                    | {"paper": paper["um_cycles"]}),
        "icache_misses_per_iteration": ({str(n): per_count[n]["icache_misses"] for n in CONTACT_COUNTS}
                                        | {"paper": paper["icache_misses"]}),
        "um_icache_miss_cycles": MISS_CYCLES,
        "instructions_per_iteration": {str(n): per_count[n]["instructions"] for n in CONTACT_COUNTS},
        "paper": {"cycles_per_iteration": paper["cycles"], "um_cycles_per_iteration": paper["um_cycles"],
                  "icache_misses_per_iteration": paper["icache_misses"],
                  "instructions_per_iteration": paper["instructions"],
                  "ms_per_iteration_at_25mhz": seconds * 1e3,
                  "iterations_in_5_ms": math.floor(PAPER_OPTIMIZATION_S / seconds),
                  "um_ms_per_iteration_at_25mhz": paper["um_cycles"] / CPU_HZ * 1e3,
                  "um_iterations_in_5_ms": math.floor(PAPER_OPTIMIZATION_S * CPU_HZ / paper["um_cycles"]),
                  "operations": paper["operations"]},
        "tick_cycles": {str(k): cycles for k, cycles in ticks.items()},
        "tick_ms_at_25mhz": {str(k): cycles / CPU_HZ * 1e3 for k, cycles in ticks.items()},
        "ticks": [{"iterations": k, "cycles": cycles, "ms_at_25mhz": cycles / CPU_HZ * 1e3} for k, cycles in ticks.items()],
        "paper_optimization_s": PAPER_OPTIMIZATION_S,
        "operations_per_iteration": {str(n): per_count[n]["operations"] for n in CONTACT_COUNTS},
        "wall_us_per_iteration": {str(n): {"m68k_emulated": per_count[n]["wall_s"] * 1e6,
                                           "fixed_numpy": per_count[n]["reference_wall_s"] * 1e6,
                                           "fixed_compiled": per_count[n]["compiled_wall_s"] * 1e6}
                                  for n in CONTACT_COUNTS},
        "caveat": CYCLE_CAVEAT, "um_caveat": UM_CAVEAT,
    }


def _print_table(report: dict) -> None:
    print(f"the tick kernel (controller/m68k/tick.c, gcc -m68040 -O2) on an emulated MC68040, {report['q_format']}; "
          f"{report['cases']} cases, every step {'bit-identical' if report['identical_to_fixed'] else 'NOT identical'} "
          "to the Python fixed point")
    print(f"{'N':>5} {'cycles/iter':>12} {'UM cycles':>10} {'I-misses':>9} {'instr/iter':>11} {'ms @25MHz':>10} "
          f"{'mul':>6} {'div':>5} {'add':>6} {'emulated µs':>12} {'numpy µs':>9} {'numba µs':>9}")
    for n in CONTACT_COUNTS:
        key = str(n)
        wall, ops = report["wall_us_per_iteration"][key], report["operations_per_iteration"][key]
        print(f"{n:>5} {report['cycles_per_iteration'][key]:>12.0f} {report['um_cycles_per_iteration'][key]:>10.0f} "
              f"{report['icache_misses_per_iteration'][key]:>9.0f} {report['instructions_per_iteration'][key]:>11.0f} "
              f"{report['cycles_per_iteration'][key] / report['cpu_hz'] * 1e3:>10.2f} {ops['multiplies']:>6.0f} "
              f"{ops['divides']:>5.0f} {ops['adds']:>6.0f} {wall['m68k_emulated']:>12.0f} {wall['fixed_numpy']:>9.0f} "
              f"{wall['fixed_compiled']:>9.1f}")
    paper = report["paper"]
    ops = paper["operations"]
    print(f"{'paper':>5} {paper['cycles_per_iteration']:>12.0f} {paper['um_cycles_per_iteration']:>10.0f} "
          f"{paper['icache_misses_per_iteration']:>9.0f} {paper['instructions_per_iteration']:>11.0f} "
          f"{paper['ms_per_iteration_at_25mhz']:>10.2f} {ops['multiplies']:>6.0f} {ops['divides']:>5.0f} "
          f"{ops['adds']:>6.0f}")
    print("N: the median of 3 random grasps; every figure per iteration, the median of the first 12 steps from "
          "phase I's point; emulated µs, numpy µs and numba µs: wall time on this machine, same run")
    print("ticks on the paper example: " + ", ".join(
        f"K = {k}: {report['tick_cycles'][k]:.0f} cycles ({report['tick_ms_at_25mhz'][k]:.2f} ms)"
        for k in report["tick_cycles"]))
    print(f"the paper's 5 ms at 25 MHz holds {paper['iterations_in_5_ms']} iteration(s) of this kernel")
    print(f"cycles/iter: Musashi's count; UM cycles: the MC68040 User's Manual's times plus "
          f"{report['um_icache_miss_cycles']} cycles per instruction-cache miss (I-misses)")
    print(f"caveat: {report['caveat']}; {report['um_caveat']}")
