# The float tick in double precision on the emulated 68040's FPU against its host oracle: every force, alpha and cost change to the bit.
import sys
import subprocess
from pathlib import Path

import numpy as np
import pytest

from controller.grasp_model import internal_force_of
from controller.m68k import layout
from controller.m68k.fpu_machine import FpuConstants, M68kFpuTick
from controller.m68k.fpu_reference import FpuReference
from controller.optim import starting_point
from controller.optim.compiled import CompiledRecursion
from controller.optim.costs import make_cost
from controller.optim.projection import AffineSet
from controller.optim.random_grasp import random_grasp
from tests.controller.test_m68k import defined, header_fields

# the m68k identity tests' matrix: 20 random grasps of 2 to 8 contacts
RANDOM = [random_grasp(np.random.default_rng(9100 + index), 2 + index % 7) for index in range(20)]
KERNEL_SOURCE = Path(layout.__file__).with_name("tick_fpu.c")
MARGIN = 0.01
EPS = float(np.finfo(float).eps)


def _grasp(problem):
    """The host's compiled float recursion, the oracle and the FPU tick of ``problem``, and its start forces."""
    affine = AffineSet(problem)
    recursion = CompiledRecursion(make_cost("phi", problem), affine, "reduced")
    constants = FpuConstants.of(recursion.cost, affine, recursion.projector, internal_force_of(problem), MARGIN,
                                16, 1 << 36)
    start = np.array(starting_point(problem, affine), float, order="C").reshape(-1, 3)
    return recursion, FpuReference(constants), M68kFpuTick(constants), start


def _same(result, forces, alpha=None, change=None):
    """Bit equality of a kernel call's forces (and alpha, cost change) with the oracle's."""
    return (np.array_equal(result.forces.view(np.int64), forces.view(np.int64))
            and (alpha is None or (result.alpha, result.change) == (alpha, change)))


def _assert_same_ticks(problem, ticks, wrench_factors=()):
    """``ticks`` ticks of K = 1, 2, 3 on the FPU and the oracle; after the ticks, a retarget to the
    start wrench times each factor (and a squeeze): the same bits throughout. Returns the retargets'
    squeeze steps and the cycles per iteration of the K = 1 ticks."""
    _, oracle, machine, forces = _grasp(problem)
    per_iteration, outcomes = [], []
    for tick in range(ticks):
        iterations = 1 + tick % 3
        result = machine.tick(forces, iterations)
        for _ in range(iterations):
            alpha, change = oracle.step(forces)
        assert _same(result, forces, alpha, change), f"tick {tick}"
        if iterations == 1:
            per_iteration.append(result.cycles)
    wrench = -(problem.grasp_matrix @ forces.ravel())
    for factor in wrench_factors:
        result = machine.retarget(forces, wrench, factor * wrench)
        steps = oracle.retarget(forces, wrench, factor * wrench)
        assert result.steps == steps and _same(result, forces), f"retarget x{factor}"
        outcomes.append(steps)
        if steps >= 0:
            wrench = factor * wrench
        squeezed = machine.squeeze(forces, 1.0)
        assert _same(squeezed, oracle.squeezed(forces, 1.0))
    return outcomes, per_iteration


def test_the_fpu_header_is_the_kernel_s_enum_in_order():
    source = KERNEL_SOURCE.read_text()
    assert header_fields(source) == [*layout.FPU_HEADER_FIELDS, "fields"]
    assert defined(source, "FPU_IO_BASE") == layout.FPU_IO_BASE


def test_the_paper_example_bit_identical_step_by_step_with_retargets(paper):
    outcomes, _ = _assert_same_ticks(paper, 12, wrench_factors=(1.2, 0.8, 1.0, 4.0, -3.0))
    assert 0 in outcomes and any(steps > 0 for steps in outcomes), outcomes  # a plain shift and a squeeze


def test_twenty_random_grasps_bit_identical_with_retargets():
    outcomes = []
    for problem in RANDOM:
        outcomes += _assert_same_ticks(problem, 3, wrench_factors=(1.2, 3.0, -2.0, 1e7))[0]
    assert {0, -1} <= set(outcomes) and any(steps > 0 for steps in outcomes), outcomes


def test_each_operation_rounds_once_to_double(paper):
    """1 + (2^-53 + 2^-65) rounds up to 1 + 2^-52 in one rounding; rounded first to extended
    precision (Musashi's default) it is a tie, which goes to 1. The squeeze is that sum."""
    import dataclasses

    _, _, machine, forces = _grasp(paper)
    constants = dataclasses.replace(machine.constants, internal=np.full_like(forces, 2.0 ** -53 + 2.0 ** -65))
    forces[:] = 1.0
    squeezed = M68kFpuTick(constants).squeeze(forces, 1.0)
    assert np.all(squeezed.forces == 1.0 + 2.0 ** -52)
    assert _same(squeezed, FpuReference(constants).squeezed(forces, 1.0))


def test_the_oracle_is_the_float_tick_up_to_the_order_of_its_sums():
    """From the same forces, the oracle's direction and the float tick's (BLAS) differ by at most the
    bound of two summation orders of each row, 2 (3N) eps sum |Q_ij g_j|."""
    for problem in [*RANDOM[:7]]:
        recursion, oracle, _, forces = _grasp(problem)
        host = forces.copy()
        recursion.advance(host, host)
        oracle.step(forces)
        host_direction, direction = recursion.workspace.direction, oracle._buffers[3]
        gradient = recursion.workspace.force_gradient.ravel()
        bound = 2 * gradient.size * EPS * (np.abs(recursion.projector) @ np.abs(gradient))
        assert np.all(np.abs(host_direction.ravel() - direction.ravel()) <= bound)


def test_the_config_and_the_command_line_take_m68k_fpu_and_refuse_what_it_cannot_run():
    from controller.config import ControllerConfig

    assert ControllerConfig(arith="m68k-fpu").arith == "m68k-fpu"
    for options, message in [({"kernel": "numpy"}, "needs kernel compiled"), ({"projector": "literal"}, "reduced"),
                             ({"cycle_model": "um"}, "needs arith m68k")]:
        with pytest.raises(ValueError, match=message):
            ControllerConfig(arith="m68k-fpu", **options)
    with pytest.raises(ValueError, match="m68k-fpu, got m68k-fp"):
        ControllerConfig(arith="m68k-fp")
    done = subprocess.run([sys.executable, "-m", "controller", "demo", "--arith", "m68k-fpu", "--kernel", "numpy",
                           "--duration", "0.1"], capture_output=True, text=True, timeout=120)
    assert done.returncode == 2 and "needs kernel compiled" in done.stderr and "Traceback" not in done.stderr


def test_demo_runs_the_float_tick_on_the_emulated_fpu_with_its_cycles_in_the_report(tmp_path):
    """``demo --arith m68k-fpu`` (250 Hz, 25 MHz, the paper's hand lifting its object): K from the
    FPU kernel's counted cycles (at least 1), the iterations and the retargets on the CPU, every
    setpoint in its cone by the margin, the emulated overruns counted."""
    import json

    report_path = tmp_path / "report.json"
    done = subprocess.run([sys.executable, "-m", "controller", "demo", "--arith", "m68k-fpu", "--duration", "2.5",
                           "--report", str(report_path)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    report = json.loads(report_path.read_text())
    m68k, full = report["m68k"], report["cpu_budget"]["grasps"]["all"]
    assert report["arith"] == "m68k-fpu" and m68k["cpu_hz"] == 25e6 and 0 < m68k["ticks"] <= report["ticks"]
    assert full["iterations"] >= 1 and report["iterations_per_tick"] >= 1 and full["cycles_per_iteration"] > 0
    assert m68k["stages"] == ["iterate", "retarget"] and m68k["retarget_ticks"] > 0
    assert 0 <= m68k["emulated_overruns"] <= m68k["ticks"] and m68k["checks"] == 0
    assert report["setpoints"]["min_cone_margin"] >= report["setpoints"]["cone_margin_required"]
    assert "emulated MC68040 at 25 MHz" in done.stdout
