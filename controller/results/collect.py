# Runs everything the report shows and returns it as one JSON-ready dict.
"""The report's runs, in the order they are printed.

Every figure in the report comes from these runs on this machine: the
paper example's solves and flows, solve times against cvxpy + Clarabel in
the same process, the tick loop (empty loop and demo) at 250 Hz and 1 kHz,
the LP comparison along a rotating wrench, the scaling of one iteration
with N (wall time of the compiled kernels, cycles on the emulated 68040),
and the bus-load budget.
"""

from __future__ import annotations

import os
import platform
from dataclasses import asdict, dataclass
from typing import Callable

from hand_protocol.progress import STEP_EVERY_S, Progress

from ..bench.loop import PROFILES, measure_loops
from ..bench.solver import measure_case
from ..optim import grasp_from_dict
from .bus_load_sweep import bus_load_sweep
from .lp_comparison import DEFAULT_AXIS, compare_along_trajectory
from .paper_runs import paper_example, paper_runs
from .scaling import CONTACT_COUNTS, scaling

#: The tick-loop profiles of a report: 250 Hz on classic CAN, 1 kHz on CAN FD.
LOOP_PROFILES = PROFILES[:2]
#: The finger bus of the tick-loop runs: lift (ramp), hold, shake (2 Hz sine), a finger dropout.
LOOP_SCENARIO = "lift_hold_shake"


@dataclass(frozen=True)
class ReportOptions:
    """runs: solves per method for the timing table; loop_duration_s: s of
    tick loop per rate; points: wrench trajectory points; max_fingers:
    largest N of the scaling runs; repeats: timed iterations per scaling
    point."""

    runs: int = 20
    loop_duration_s: float = 5.0
    points: int = 241
    max_fingers: int = 16
    repeats: int = 200
    axis: tuple[float, float, float] = DEFAULT_AXIS

    def command(self, out: str) -> str:
        """The command line that reproduces a report with these options."""
        return (f"python -m controller report --out {out} --runs {self.runs} --duration {self.loop_duration_s:g} "
                f"--points {self.points} --max-fingers {self.max_fingers} --repeats {self.repeats}")


def collect(options: ReportOptions) -> dict:
    """Run everything; the result is what summary.json holds."""
    progress = Progress(STEP_EVERY_S)
    progress.show("report: paper example: Figures 2-4 and flows")
    paper = paper_runs()
    problem = grasp_from_dict(paper_example(), "paper_example")
    solver = measure_case("paper", [problem] * options.runs, progress=progress.step)
    progress.end()  # measure_loops writes a line per stage
    loops, series = measure_loops(options.loop_duration_s, LOOP_PROFILES, LOOP_SCENARIO)

    def step(text: str) -> None:
        progress.step(f"report: {text}")

    comparison = compare_along_trajectory(problem, options.points, options.axis, step)
    counts = tuple(count for count in CONTACT_COUNTS if count <= options.max_fingers)
    scaled = scaling(counts, options.repeats, step)
    m68k = _m68k_figures(step)
    progress.end()
    machine = {"cpus": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version()}
    return {"options": asdict(options), "machine": machine, "loop_scenario": LOOP_SCENARIO, "paper": paper, "solver": solver, "loops": loops, "loop_series": series,
            "lp_comparison": comparison, "scaling": scaled, "bus_load": bus_load_sweep(), "m68k": m68k}


def _m68k_figures(progress: Callable[[str], None]) -> dict:
    """``bench m68k``'s summary; ``progress`` told each case."""
    from ..bench.m68k import measure_m68k

    return measure_m68k("Q16.16", lambda label: progress(f"emulated MC68040: {label}"))[0]

