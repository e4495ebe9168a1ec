# The tick as MC68040 machine code on the emulated CPU against the Python fixed-point path: every word, carry and flag.
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from controller.arithmetic import margin_word
from controller.fixedpoint import FixedPointRecursion, parse_q_format
from controller.fixedpoint.check import IntegerSetpointCheck, SetpointLimits
from controller.fixedpoint.alu import ArithmeticFlags
from controller.fixedpoint.wire import WireWords
from controller.m68k import M68kTick
from controller.m68k import layout
from controller.grasp_model import internal_force_of
from controller.m68k.machine import M68kFault, StageConstants
from controller.optim import starting_point
from controller.optim.costs import make_cost
from controller.optim.projection import AffineSet
from controller.optim.random_grasp import random_grasp
from controller.optim.recursion import ProjectedGradientRecursion
from hand_protocol import ForceSetpoint, wire_scales
from tests.controller.test_fixed_point import _near_the_edge
from tests.controller.test_kernels_fixed import RETARGET_OUTCOMES, retarget_alike, start_alike

Q16 = parse_q_format("Q16.16")
RANDOM = [random_grasp(np.random.default_rng(9100 + index), 2 + index % 7) for index in range(20)]
KERNEL_SOURCE = Path(layout.__file__).with_name("tick.c")
SETPOINT_WORDS = WireWords(Q16, wire_scales(ForceSetpoint))
MARGIN = 0.01


def stage_constants(problem, q, margin=MARGIN):
    """The constants of the stages after (17) for ``problem`` in ``q``, as GraspPlan makes them."""
    internal = internal_force_of(problem)
    return StageConstants(None if internal is None else q.from_float(internal), margin_word(q, margin),
                          IntegerSetpointCheck(problem.mu, SetpointLimits(margin, 25.0, 25.0),
                                               wire_scales(ForceSetpoint)))


def _grasp(problem, q):
    """The numpy reference recursion of one grasp, its 68040 tick and the balanced start words."""
    affine = AffineSet(problem)
    projector = ProjectedGradientRecursion(make_cost("phi", problem), affine, "reduced").projector
    reference = FixedPointRecursion(problem, projector, q)
    words = reference.rebalance(q.from_float(starting_point(problem, affine)))
    reference.alu.flags = ArithmeticFlags()
    return reference, M68kTick(reference, stage_constants(problem, q)), words


def _reference_tick(reference, words, carry, iterations):
    """``iterations`` steps as FixedIterate.iterate takes them; (words, carry, overflow steps)."""
    overflow_steps = 0
    for _ in range(iterations):
        step = reference.step(words, carry)
        overflow_steps += step.status == "overflow"
        words, carry = step.forces, step.carry
    return words, carry, overflow_steps


def _assert_same_ticks(problem, q, ticks, words=None, wrench_steps=False):
    """``ticks`` ticks of K = 1, 2, 4, ... on both, with the wrench stepped
    between ticks when asked: the same words, carry, counters, overflow steps
    and wire integers after every tick. Returns the 68040 cycles per tick and
    the steps run."""
    reference, machine, start = _grasp(problem, q)
    words = start if words is None else words
    carry = np.zeros_like(words)
    wrench = reference.wrench.copy()
    cycles, steps = [], 0
    for tick in range(ticks):
        iterations = (1, 2, 4)[tick % 3]
        if wrench_steps and tick % 4 == 3:  # a wrench step of -20 .. +20 %, by the retarget's shift
            reference.set_wrench(wrench * (8 + tick % 5) // 10)
            moved = reference.rebalance(words)
            if reference.inside(moved):  # else the retarget would squeeze first (the held-grasp test's case)
                words, carry = moved, np.zeros_like(words)
        before = reference.alu.flags.snapshot()
        result = machine.tick(words, carry, reference.wrench, iterations)
        words, carry, overflow_steps = _reference_tick(reference, words, carry, iterations)
        counts = reference.alu.flags.since(before)
        assert np.array_equal(result.forces, words) and np.array_equal(result.carry, carry), f"tick {tick}"
        assert result.counts.tolist() == list(vars(counts).values()), f"tick {tick}"
        assert result.overflow_steps == overflow_steps and result.done == iterations
        if q == Q16:
            assert np.array_equal(result.wire, SETPOINT_WORDS.to_wire(words)), f"tick {tick}"
        assert np.array_equal(result.verdicts, machine.stages.check.codes(result.wire)), f"tick {tick}"
        steps += result.done
        cycles.append(result.cycles)
    return cycles, steps


def header_fields(source: str) -> list[str]:
    """The names of a kernel source's ``enum header``, lower case, without their ``H_``."""
    enum = re.search(r"enum header \{(.*?)\};", source, re.S).group(1)
    return [name.strip()[2:].lower() for name in enum.replace("\n", " ").split(",") if name.strip()]


def defined(source: str, name: str) -> int:
    """The integer a kernel source's ``#define name`` gives (decimal or 0x hex)."""
    return int(re.search(rf"#define {name} (0x[0-9a-fA-F]+|\d+)", source).group(1), 0)


def test_the_header_is_the_kernel_s_enum_in_order():
    source = KERNEL_SOURCE.read_text()
    assert header_fields(source) == [*layout.HEADER_FIELDS, "fields"]
    assert defined(source, "IO_BASE") == layout.IO_BASE and defined(source, "MAX_CONTACTS") == layout.MAX_CONTACTS
    counters = re.search(r"enum counter \{(.*?)\};", source, re.S).group(1)
    assert counters.count(",") == layout.COUNTERS  # seven counters, then COUNTERS
    assert layout.CODE_BASE == int(re.search(r"\. = (0x[0-9a-f]+);", KERNEL_SOURCE.with_name("tick.ld").read_text())
                                   .group(1), 16)


def test_the_paper_example_bit_identical_tick_by_tick(paper):
    """120 ticks of K = 1, 2, 4 on the paper example in Q16.16: every word,
    carry, counter (multiplies, divides, adds, overflows, underflows, zero
    divides, probe overflows) and wire integer as the Python fixed point's."""
    cycles, steps = _assert_same_ticks(paper, Q16, 120)
    assert min(cycles) > 0 and steps == 280


def test_twenty_random_grasps_with_wrench_steps_bit_identical():
    for problem in RANDOM:
        _assert_same_ticks(problem, Q16, 12, wrench_steps=True)


@pytest.mark.parametrize("q_format", ["Q20.12", "Q18.6", "Q16.2", "Q6.26"])
def test_other_formats_and_saturating_left_shifts_take_the_same_path(paper, q_format):
    """Few fraction bits: directions beyond 2**n, left shifts that saturate;
    Q6.26: a range of +-32 whose products saturate near the optimum."""
    _assert_same_ticks(paper, parse_q_format(q_format), 15, wrench_steps=True)


def test_terms_at_0_beyond_the_common_format_converge_as_in_python(paper):
    """The Q6.26 point near the optimum whose terms at 0 leave the line's common format."""
    from .test_fixed_point import NEAR_OPTIMUM_Q6_26

    q = parse_q_format("Q6.26")
    reference, machine, _ = _grasp(paper, q)
    words = np.array(NEAR_OPTIMUM_Q6_26, np.int64)
    result = machine.tick(words, np.zeros_like(words), reference.wrench, 1)
    step = reference.step(words)
    assert step.status == result.status == "converged" and np.array_equal(result.forces, words)
    assert result.counts.tolist() == list(vars(reference.alu.flags).values())
    assert reference.alu.flags.probe_overflows == 1 and reference.alu.flags.overflows == 0


def test_an_overflowing_and_a_zero_dividing_iterate_are_refused_as_in_python(paper):
    reference, machine, words = _grasp(paper, Q16)
    for inside_by in (2, 0):  # the barrier's gradient leaves Q16.16; on the edge D = a q = 0
        case = _near_the_edge(reference, words, inside_by)
        before = reference.alu.flags.snapshot()
        result = machine.tick(case, np.zeros_like(case), reference.wrench, 2)
        expected, _, overflow_steps = _reference_tick(reference, case, np.zeros_like(case), 2)
        counts = reference.alu.flags.since(before)
        assert result.done == 2 and result.status == "overflow" and counts.overflows > 0
        assert result.counts.tolist() == list(vars(counts).values())
        assert counts.zero_divides == (2 if inside_by == 0 else 0)
        assert result.overflow_steps == overflow_steps == 2 and np.array_equal(result.forces, case)
        assert np.array_equal(expected, case)


def test_finer_formats_run_every_step_on_the_68040():
    """Q12.20, whose sums of products once passed 2**63 and went to the
    reference: every step on the 68040, the same words and counters."""
    for problem in RANDOM[:8]:
        _assert_same_ticks(problem, parse_q_format("Q12.20"), 30)


def test_a_held_grasp_takes_the_same_ticks_through_wrench_changes_and_refusals(paper, paper_geometries):
    """The held grasp on the 68040 and in Python fixed point through wrench
    changes (shift, squeeze search, saturation refusals) and K-step ticks:
    the same words, flags, setpoints and refusals at every tick."""
    grasps = start_alike(paper, paper_geometries, [{"arith": arith, "kernel": "numpy"} for arith in ("m68k", "fixed")])
    seen = set()
    for tick in range(50):
        seen.add(retarget_alike(grasps, paper.external_wrench, tick))
        grasps[0].state.iterate_tick(3)
        for _ in range(3):
            grasps[1].iterate()
        assert np.array_equal(grasps[0].state.words, grasps[1].state.words), tick
        assert grasps[0].state.flags() == grasps[1].state.flags(), tick
        assert np.array_equal(grasps[0].setpoints(), grasps[1].setpoints()), tick
    assert grasps[0].overflow_steps == grasps[1].overflow_steps == 2
    assert seen == RETARGET_OUTCOMES
    assert grasps[0].state.last_cycles > 0


def test_two_grasps_share_the_one_cpu_each_with_its_own_constants():
    first, second = (_grasp(problem, Q16) for problem in RANDOM[2:4])
    alone = first[1].tick(first[2], np.zeros_like(first[2]), first[0].wrench, 2)
    second[1].tick(second[2], np.zeros_like(second[2]), second[0].wrench, 2)  # loads the second grasp
    again = first[1].tick(first[2], np.zeros_like(first[2]), first[0].wrench, 2)  # and the first one back
    assert np.array_equal(alone.forces, again.forces) and alone.cycles == again.cycles
    assert first[1].computer.loads >= 3


def test_an_access_outside_the_ram_ends_the_run_as_a_fault(paper):
    reference, machine, words = _grasp(paper, Q16)
    broken = M68kTick(reference, stage_constants(paper, Q16))
    image = bytearray(broken.image)
    image[4 * layout.FIELD["mu"]:4 * layout.FIELD["mu"] + 4] = (0x7FFF0000).to_bytes(4, "big")
    broken.image = bytes(image)
    with pytest.raises(M68kFault, match="invalid"):
        broken.tick(words, np.zeros_like(words), reference.wrench, 1)
    # the CPU is still usable: the next grasp loads and ticks
    result = machine.tick(words, np.zeros_like(words), reference.wrench, 1)
    assert np.array_equal(result.forces, _reference_tick(reference, words, np.zeros_like(words), 1)[0])


def test_the_committed_binaries_are_what_the_build_script_makes(tmp_path):
    """The reproducible build of both kernels (fixed point and FPU): skipped only where the cross compiler
    is absent (CI installs it)."""
    import shutil

    if shutil.which("m68k-linux-gnu-gcc") is None:
        pytest.skip("no m68k-linux-gnu-gcc here: .ci/run installs it and runs this check")
    script = Path(__file__).parents[2] / "scripts" / "build-m68k"
    subprocess.run([str(script), str(tmp_path)], check=True, capture_output=True)
    for name in ("tick.bin", "tick.map", "tick_fpu.bin", "tick_fpu.map"):
        assert (tmp_path / name).read_bytes() == KERNEL_SOURCE.with_name(name).read_bytes(), name


def test_demo_runs_on_the_emulated_68040_with_its_cycles_in_the_report(tmp_path):
    """``demo --arith m68k`` without --scenario: the paper's hand lifting its
    object (paper_lift: the load steps up by 25 % at 1 s and at 3 s of the
    finger bus's clock, each time set down over 1 s after; the clock starts
    before the controller's start-up: 2.5 s of ticks that start before 3 s
    meet a lift), so the CPU retargets, squeezes (a 25 % lift leaves the
    least shift short of the margin), iterates and checks; a steady tick
    fits its K by construction and a retarget tick its K_r, the squeeze's
    retarget included (measured at start-up), so no tick overruns outside
    the safe state."""
    report_path = tmp_path / "report.json"
    done = subprocess.run([sys.executable, "-m", "controller", "demo", "--arith", "m68k", "--duration", "2.5",
                           "--report", str(report_path)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    import json

    report = json.loads(report_path.read_text())
    m68k, full = report["m68k"], report["cpu_budget"]["grasps"]["all"]
    assert report["arith"] == "m68k" and m68k["cpu_hz"] == 25e6 and 0 < m68k["ticks"] <= report["ticks"]
    assert 0 < m68k["cycles_per_tick"]["p50"] <= m68k["cycles_per_tick"]["max"]
    assert full["fits"] and m68k["cycles_per_tick"]["p50"] <= m68k["budget_cycles"]
    assert m68k["stages"] == ["iterate", "retarget", "squeeze", "check"], m68k
    assert m68k["retarget_ticks"] >= m68k["retarget_squeezes"] > 0 and full["retarget"]["fits"], m68k
    # none overran; only a tick in the safe state (a host too loaded to feed the wrench in time) may: its
    # iteration and the safe grip's squeeze are about 83 000 cycles
    assert m68k["emulated_overruns"] <= report["faults"]["ticks_with"].get("SAFE_STATE", 0), m68k
    assert m68k["checks"] >= m68k["stage_calls"]["iterate"] > 0 and m68k["check_disagreements"] == 0
    assert "emulated MC68040 at 25 MHz" in done.stdout
    assert "stages on the emulated MC68040: iterate, retarget, squeeze, check" in done.stdout
    assert "disagreed 0 times" in done.stdout
    assert f"K_r = {full['retarget']['iterations']}" in done.stdout
    assert report["setpoints"]["min_cone_margin"] >= report["setpoints"]["cone_margin_required"]


def test_a_logged_m68k_run_replays_exactly_on_the_68040_and_in_python_fixed_point(tmp_path):
    """The paper's scenario at 100 Hz on the 68040 with K from its counted
    cycles (--max-iter auto at 400 MHz: several steps fit the budget), logged,
    then replayed through the emulated CPU and through the Python fixed-point
    path: no setpoint differs. The ticks that continue from the last one's
    iterate fit the budget (a tick after a wrench change may not:
    :mod:`controller.tick_budget`). The object's side: every setpoint an
    outside observer saw is in its cone by the margin, and the object did not slip."""
    from controller.replay import read_log, replay, split_ticks
    from controller.config import ControllerConfig
    from tests.controller.test_controller_bus import assert_all_setpoints_valid
    from tests.controller.test_replay import logged_run

    config = ControllerConfig(arith="m68k", tick_hz=100.0, cpu_hz=400e6)
    paths, report, frames = logged_run(tmp_path, "m68k", 120, config, (".log",))
    assert_all_setpoints_valid(frames)
    m68k = report["m68k"]
    full = report["cpu_budget"]["grasps"]["all"]
    assert report["iterations_per_tick"] == full["iterations"] >= 2 and full["fits"]
    assert m68k["budget_cycles"] == full["budget_cycles"] == 0.8 * 400e6 / 100
    assert m68k["ticks"] == report["ticks"] == 120 and m68k["emulated_overruns"] < 120
    assert m68k["cycles_per_tick"]["p50"] <= m68k["budget_cycles"]
    logged = split_ticks(read_log(paths[0]))
    for arith in ("m68k", "fixed"):
        result = replay(logged, ControllerConfig(arith=arith, tick_hz=100.0, cpu_hz=400e6))
        assert result.setpoints_compared == report["setpoints"]["count"] > 0, arith
        assert (result.mismatches, result.fault_flag_mismatches, result.max_difference_n) == (0, 0, 0.0), arith


def test_a_lost_finger_and_a_regrasp_switch_grasps_on_the_one_cpu():
    """Finger 3 faults (its sub-grasp takes over) and finger 2 moves to a
    new contact (a regrasp): each new grasp's constants are loaded into the
    emulated 68040 when it is first ticked, and every setpoint an outside
    observer saw is valid; the healthy fingers did not slip."""
    from controller.config import ControllerConfig
    from controller.m68k.machine import hand_computer
    from tests.controller.test_controller_bus import assert_all_setpoints_valid, run_hand
    from tests.controller.test_replay import REGRASP_CONTACT

    loads = hand_computer().loads
    config = ControllerConfig(tick_hz=100.0, arith="m68k", max_iterations=1, hold_ticks=10)
    events = [{"at": 0.6, "kind": "emergency", "finger": 3},
              {"at": 1.2, "kind": "contact_change", "finger": 2, "contact": REGRASP_CONTACT}]
    report, session, summary, frames = run_hand(200, config, actuator={"fault_behaviour": "hold"}, events=events)
    assert_all_setpoints_valid(frames)
    assert report["degraded"]["lost_fingers"] == [3] and report["regrasp_ticks"]
    # the sub-grasp and the regrasped grasp at least (the full grasp too when a tick came before the fault)
    assert report["m68k"]["ticks"] > 100 and hand_computer().loads - loads >= 2
    assert [count for node, count in enumerate(summary["slip_events_per_finger"], 1) if node not in (2, 3)] == [0, 0]


def test_a_cpu_fault_runs_that_tick_on_the_reference_and_the_next_on_the_cpu_again(paper, paper_geometries):
    from controller.grasp_model import GraspPlan, start_grasp

    grasps = [start_grasp(GraspPlan(paper_geometries, margin=0.01, arith=arith, kernel="numpy"),
                          paper.external_wrench) for arith in ("m68k", "fixed")]
    state = grasps[0].state
    good = state.machine.image
    broken = bytearray(good)
    broken[4 * layout.FIELD["mu"]:4 * layout.FIELD["mu"] + 4] = (0x7FFF0000).to_bytes(4, "big")
    state.machine.image, state.machine.computer.loaded = bytes(broken), None
    for tick, image in enumerate((bytes(broken), good, good)):
        state.machine.image = image
        state.iterate_tick(2)
        grasps[1].iterate()
        grasps[1].iterate()
        assert np.array_equal(state.words, grasps[1].state.words) and state.flags() == grasps[1].state.flags()
        assert np.array_equal(grasps[0].setpoints(), grasps[1].setpoints())
        assert (state.last_cycles is None) == (tick == 0)
    assert state.cpu_faults == 1 and "invalid" in state.last_fault
