# K from counted cycles: --max-iter auto against the emulated 68040's own count, measured apart in the test.
import dataclasses
import json
import math

import numpy as np
import pytest

from controller.cli import main
from controller.config import ControllerConfig
from controller.fixedpoint import FixedPointRecursion, parse_q_format
from controller.m68k import M68kTick
from controller.optim.recursion import ProjectedGradientRecursion
from controller.port import TickInputs
from controller.session import prepare_core
from controller.tick_budget import LIFTS, TRIAL_STEPS, WRENCH_SCALES
from hand_protocol import ContactState
from tests.controller.test_core_faults import FakeClock

Q16 = parse_q_format("Q16.16")


def _counted(plan, forces):
    """The fixed cost, the worst of TRIAL_STEPS steps and the worst of the
    retargets one wire step away and onto the lifted wrenches (LIFTS) of
    ``plan``'s tick from ``forces`` (N, 3) N, on a kernel made here from the
    plan's problem and its stages' constants (its own recursion and memory
    image, not the controller's)."""
    problem = dataclasses.replace(plan.problem, external_wrench=-(plan.grasp_matrix @ forces.ravel()))
    projector = ProjectedGradientRecursion(plan.cost, plan.affine, "reduced").projector
    recursion = FixedPointRecursion(problem, projector, Q16)
    machine = M68kTick(recursion, plan.on_cpu().m68k.stages)
    words, carry = Q16.from_float(forces), np.zeros((len(forces), 3), np.int64)
    fixed = machine.tick(words, carry, recursion.wrench, 0).cycles
    steps = []
    for _ in range(TRIAL_STEPS):
        result = machine.tick(words, carry, recursion.wrench, 1)
        steps.append(result.cycles - fixed)
        words, carry = result.forces, result.carry
    start, wire = Q16.from_float(forces), np.round(problem.external_wrench / WRENCH_SCALES).astype(int)
    retargets = [machine.retarget(start, tuple(int(v) for v in wire + sign * np.eye(6, dtype=int)[k])).cycles
                 for k in range(6) for sign in (1, -1)]
    retargets += [machine.retarget(start, tuple(int(v) for v in np.round(lift * problem.external_wrench
                                                                         / WRENCH_SCALES))).cycles
                  for lift in LIFTS]
    return fixed, max(steps), max(retargets)


@pytest.mark.parametrize("tick_hz,cpu_hz", [(250.0, 25e6), (1000.0, 25e6), (250.0, 1e9), (1000.0, 1e9)])
@pytest.mark.parametrize("arith", ["float", "m68k"])
def test_auto_k_on_the_paper_example_is_the_most_that_fits_the_budget(paper, paper_geometries, tick_hz, cpu_hz,
                                                                      arith):
    """K of the held grasp and of every sub-grasp is floor((budget - fixed)
    / per iteration), at least 1, from the 68040's cycles counted apart here;
    the budget is period x cpu_hz x 0.8, whatever the host's arith."""
    config = ControllerConfig(tick_hz=tick_hz, cpu_hz=cpu_hz, arith=arith, kernel="numpy")
    core = prepare_core(config, paper_geometries, TickInputs(wrench=paper.external_wrench.copy()), FakeClock())
    try:
        budget = 0.8 * cpu_hz / tick_hz
        assert set(core.budgets) == set(core.sub_grasps.plans) and len(core.budgets) == 5
        forces = dict(zip(core.grasp.nodes, core.grasp.forces))
        for lost, plan in core.sub_grasps.plans.items():
            fixed, per_iteration, retarget = _counted(plan, np.array([forces[node] for node in plan.nodes]))
            measured = core.budgets[lost]
            assert (measured.fixed_cycles, measured.cycles_per_iteration, measured.retarget_cycles) == \
                (fixed, per_iteration, retarget), lost
            assert measured.budget_cycles == pytest.approx(budget, rel=1e-12)
            assert measured.iterations == max(1, math.floor((budget - fixed) / per_iteration)), lost
            assert measured.fits == (fixed + per_iteration <= budget)
            # a retarget tick: the retarget, then the most iterations that still fit, or none
            k_r = max(0, math.floor((budget - retarget - fixed) / per_iteration))
            assert measured.retarget_iterations == k_r, lost
            tick = retarget + (fixed + k_r * per_iteration if k_r else 0)
            assert measured.retarget_tick_cycles == tick and measured.retarget_fits == (tick <= budget), lost
        assert core.max_iterations == core.budgets[frozenset()].iterations
        if cpu_hz == 1e9:  # a 1 GHz 68040 runs more than one iteration of every grasp in a tick
            assert all(entry.iterations >= 2 and entry.fits for entry in core.budgets.values())
        # a sub-grasp has fewer contacts: each of its iterations costs less
        assert all(entry.cycles_per_iteration < core.budgets[frozenset()].cycles_per_iteration
                   for lost, entry in core.budgets.items() if lost)
    finally:
        core.close()


def test_a_lost_finger_s_grasp_ticks_with_its_own_k(paper, paper_geometries):
    """Finger 2 faults: the others' sub-grasp runs its own K (more than the full grasp's, at 1 GHz)."""
    config = ControllerConfig(tick_hz=250.0, cpu_hz=1e9, kernel="numpy")
    core = prepare_core(config, paper_geometries, TickInputs(wrench=paper.external_wrench.copy()), FakeClock())
    try:
        full, without = core.budgets[frozenset()].iterations, core.budgets[frozenset({2})].iterations
        assert without > full
        applied = dict(core.last_valid)
        for tick in range(5):
            states = {node: ContactState(node, 0, *map(float, force), in_contact=True, fault=node == 2)
                      for node, force in applied.items()}
            out = core.update(TickInputs(states=states, wrench=paper.external_wrench.copy()), math.inf)
            applied |= out.setpoints
        assert out.lost == frozenset({2}) and core.max_iterations == out.iterations == without
    finally:
        core.close()


def test_a_retarget_tick_at_250_hz_runs_the_retarget_alone_when_an_iteration_does_not_fit_after_it(
        paper, paper_geometries):
    """At 250 Hz and 25 MHz (80 000 cycles) a plain retarget and one step of
    the full grasp do not fit one tick: K_r = 0, said in one line; a tick
    whose wrench changes by one wire step then runs no iteration and sends
    the retarget's setpoints, checked by the CPU and the host alike, and the
    next tick, under the same wrench, runs K again."""
    from controller.tick_budget import retarget_note

    config = ControllerConfig(arith="m68k", kernel="numpy")
    wire = tuple(int(v) for v in np.round(paper.external_wrench / WRENCH_SCALES))
    inputs = TickInputs(wrench=paper.external_wrench.copy(), wrench_wire=wire)
    core = prepare_core(config, paper_geometries, inputs, FakeClock())
    try:
        full = core.budgets[frozenset()]
        assert full.retarget_cycles + full.fixed_cycles + full.cycles_per_iteration > 80_000
        assert full.retarget_iterations == 0 and full.retarget_fits and full.iterations == 1
        assert "runs 0 iterations on grasp all" in retarget_note(core.budgets)
        moved = (wire[0] + 1, *wire[1:])
        applied = dict(core.last_valid)
        for wrench_wire, expected in ((moved, 0), (moved, 1)):
            states = {node: ContactState(node, 0, *map(float, force), in_contact=True) for node, force in applied.items()}
            out = core.update(TickInputs(states=states, wrench=np.asarray(wrench_wire) * WRENCH_SCALES,
                                         wrench_wire=wrench_wire), math.inf)
            assert out.iterations == expected and out.setpoints and not out.faults, out
            applied |= out.setpoints
        cycles = core.target_cycles
        assert cycles.retarget_ticks == 1 and cycles.overruns == 0 and cycles.check_disagreements == 0
        assert cycles.stage_calls["retarget"] == 1 and cycles.stage_calls["iterate"] == 1
    finally:
        core.close()


def test_a_configured_k_measures_nothing(paper, paper_geometries):
    config = ControllerConfig(max_iterations=3, kernel="numpy")
    core = prepare_core(config, paper_geometries, TickInputs(wrench=paper.external_wrench.copy()), FakeClock())
    try:
        assert core.budgets == {} and core.max_iterations == 3
    finally:
        core.close()


def test_a_tick_that_cannot_fit_one_iteration_gets_k_1_and_says_so(tmp_path, capsys):
    """At 1 MHz and 250 Hz the budget is 3200 cycles, under the fixed cost alone:
    K = 1 on every grasp, one warning line at start-up, the same line in the
    table, and the report's rows per grasp say the tick does not fit."""
    report_path = tmp_path / "report.json"
    assert main(["demo", "--tick-hz", "250", "--cpu-hz", "1e6", "--duration", "0.2", "--kernel", "numpy",
                 "--report", str(report_path)]) == 0
    captured = capsys.readouterr()
    warnings = [line for line in captured.err.splitlines() if "does not fit" in line]
    assert len(warnings) == 1 and warnings[0].startswith("controller: warning: K = 1 does not fit")
    report = json.loads(report_path.read_text())
    budget = report["cpu_budget"]
    assert budget["budget_cycles"] == pytest.approx(3200.0) and budget["auto"] is True
    assert list(budget["grasps"]) == ["all", "without 1", "without 2", "without 3", "without 4"]
    for name, entry in budget["grasps"].items():
        assert entry["iterations"] == 1 and entry["fits"] is False, name
        assert entry["fixed_cycles"] > 3200 and entry["cycles_per_iteration"] > 0, name
        assert name in warnings[0]
    assert budget["not_fitting"] in captured.out and report["iterations_per_tick"] == 1
    full = budget["grasps"]["all"]["cycles_per_iteration"]
    assert budget["iterations_in_paper_5ms"] == math.floor(125_000 / full)


def test_the_report_gives_each_grasp_s_cycles_and_k(tmp_path, capsys):
    """A budget of 5e5 cycles per tick (50 Hz, 50 MHz, half of it): a few
    iterations fit, and the host, with 20 ms per tick, runs every one of them."""
    report_path = tmp_path / "report.json"
    assert main(["demo", "--tick-hz", "50", "--cpu-hz", "5e7", "--cpu-budget", "0.5", "--duration", "0.4",
                 "--kernel", "numpy", "--report", str(report_path)]) == 0
    captured = capsys.readouterr()
    report = json.loads(report_path.read_text())
    budget = report["cpu_budget"]
    assert budget["cpu_budget"] == 0.5 and budget["budget_cycles"] == pytest.approx(5e5)
    assert budget["not_fitting"] is None and "does not fit" not in captured.err + captured.out
    full = budget["grasps"]["all"]
    assert report["iterations_per_tick"] == full["iterations"] >= 2 and full["fits"]
    assert full["fixed_cycles"] + full["iterations"] * full["cycles_per_iteration"] <= 5e5
    assert full["fixed_cycles"] + (full["iterations"] + 1) * full["cycles_per_iteration"] > 5e5
    line = next(line for line in captured.out.splitlines() if line.startswith("K from the emulated 68040's cycles"))
    assert f"fixed {full['fixed_cycles']} + {full['cycles_per_iteration']} cycles/iteration, K = {full['iterations']}" \
        in line
    assert max(report["iterations_histogram"], key=int) == str(full["iterations"])


@pytest.mark.parametrize("share", [0.0, -0.1, 1.5, float("nan")])
def test_the_cpu_budget_must_be_a_share_of_the_period(share):
    with pytest.raises(ValueError, match="cpu_budget"):
        ControllerConfig(cpu_budget=share)


def test_the_whole_period_may_be_the_cpu_s():
    assert ControllerConfig(cpu_budget=1.0, tick_hz=500.0, cpu_hz=25e6).cpu_budget_cycles == pytest.approx(50_000.0)


def test_target_mflops_is_gone(capsys):
    with pytest.raises(SystemExit) as refused:
        main(["demo", "--target-mflops", "3.5", "--duration", "0.1"])
    assert refused.value.code == 2 and "--target-mflops" in capsys.readouterr().err
