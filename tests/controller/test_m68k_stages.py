# The tick's stages after (17) on the emulated 68040 (retarget, squeeze, setpoint check) against their references.
import dataclasses
from fractions import Fraction

import numpy as np
import pytest

from controller.arithmetic import NO_INTERNAL_FORCE, FixedIterate
from controller.config import ControllerConfig
from controller.fixedpoint import FixedPointRecursion, parse_q_format
from controller.fixedpoint.check import (CONE, LIMIT_STEPS, MARGIN_BITS, MU_BITS, NORMAL, TANGENTIAL,
                                         IntegerSetpointCheck, SetpointLimits)
from controller.fixedpoint.squeeze import SqueezeRoots
from controller.fixedpoint.wire import WireWords
from controller.m68k import M68kTick
from controller.m68k.iterate import STAGES, M68kIterate
from controller.m68k.summary import TargetCycles, m68k_summary
from controller.optim import InfeasibleGraspError, starting_point
from controller.optim.costs import make_cost
from controller.optim.projection import AffineSet
from controller.optim.recursion import ProjectedGradientRecursion
from controller.safety import setpoint_problems
from hand_protocol import ForceSetpoint, WrenchForce, WrenchTorque, wire_scales
from tests.controller.test_m68k import MARGIN, RANDOM, stage_constants

Q16, Q8_24 = parse_q_format("Q16.16"), parse_q_format("Q8.24")
SETPOINT_SCALES = wire_scales(ForceSetpoint)
RESOLUTION = float(SETPOINT_SCALES[0])
WRENCH_SCALES = np.array([float(scale) for scale in wire_scales(WrenchForce) + wire_scales(WrenchTorque)])
#: Wrench steps (force scale, torque scale) of the grasp's own wrench; the last ones reach the signals' range.
STEPS = [(1.2, 0.8), (0.5, 1.5), (2.0, 1.0), (4.0, 3.0), (1.0, 1.0), (12.0, 1.0), (0.3, 5.0), (40.0, 8.0), (1.0, 1.0)]
#: Wrenches (N, N m) at the signals' range: in Q8.24 (+-128 N) some need a squeeze that saturates or leaves the range.
LARGE = [[30.0, -30.0, 30.0, 3.0, -3.0, 3.0], [0.0, 0.0, 30.0, 3.2, 0.0, 0.0], [5.0, 5.0, 5.0, 0.0, 0.0, 3.2]]
SATURATED, OUT_OF_RANGE = "the wrench (a result saturated)", "the squeeze the new wrench needs"


def _wire(wrench):
    """The wrench source's wire integers (6,) of ``wrench`` (N, N m), clipped to the 16-bit signals."""
    return tuple(int(value) for value in np.clip(np.round(np.asarray(wrench) / WRENCH_SCALES), -32768, 32767))


def _pair(problem, q):
    """The reference FixedIterate and the M68kIterate of ``problem`` in
    ``q``, each on its own recursion, and a third recursion for scratch."""
    affine = AffineSet(problem)
    projector = ProjectedGradientRecursion(make_cost("phi", problem), affine, "reduced").projector
    forces = starting_point(problem, affine)
    constants = stage_constants(problem, q)
    internal = None if constants.internal is None else q.to_float(constants.internal)
    wire = _wire(problem.external_wrench)
    iterates = []
    for kind in (FixedIterate, M68kIterate):
        recursion = FixedPointRecursion(problem, projector, q)
        extra = () if kind is FixedIterate else (M68kTick(recursion, constants),)
        iterates.append(kind(recursion, *extra, forces, wire, internal, MARGIN))
    return (*iterates, FixedPointRecursion(problem, projector, q))


def _outcome(iterate, wrench, wire) -> str:
    try:
        iterate.retarget(None, wrench, wire)
    except InfeasibleGraspError as error:
        return str(error).split(" is out")[0]
    return "taken"


def _assert_alike(reference, cpu, what):
    assert np.array_equal(reference.words, cpu.words) and np.array_equal(reference.carry, cpu.carry), what
    assert reference.flags() == cpu.flags() and reference.overflow_steps == cpu.overflow_steps, what
    assert np.array_equal(reference.recursion.wrench, cpu.recursion.wrench), what
    assert np.array_equal(reference.setpoints(), cpu.setpoints()), what


def _squeeze_needed(scratch, reference, wire) -> bool:
    """Whether the plain shift of ``reference``'s words onto the wrench of
    ``wire`` leaves the margin (found on the recursion ``scratch``)."""
    scratch.set_wrench(reference.wrench_words.to_words(wire))
    return not scratch.inside(scratch.rebalance(reference.words), reference.margin)


def _wrenches(problem):
    """The wrench steps of ``problem``'s own wrench, then the large ones, each followed by its own wrench."""
    own = problem.external_wrench
    steps = [np.concatenate([force * own[:3], torque * own[3:]]) for force, torque in STEPS]
    return steps + [wrench for large in LARGE for wrench in (np.array(large), own)]


@pytest.mark.parametrize("q,expected", [(Q16, {"taken", "squeezed", SATURATED}),
                                        (Q8_24, {"taken", "squeezed", SATURATED, OUT_OF_RANGE})],
                         ids=["Q16.16", "Q8.24"])
def test_the_retarget_on_the_68040_is_the_reference_s_through_wrench_steps(paper, q, expected):
    """The paper example and 20 random grasps of 2 to 8 contacts, each
    through wrench steps with two iterations after each: the same outcome
    (taken, or the refusal's cause), words, carry, counters, refused steps,
    wrench words and wire integers; the CPU's check codes are the
    reference check's of its wire integers, the same squeeze (grid steps),
    and each retarget is one call on the CPU with its cycles (none handed
    back: its sums are exact in 64 bits), its stages with the squeeze
    exactly when it squeezed. Q16.16 takes them, some with a squeeze, and refuses a
    large one whose squeeze search saturates; Q8.24 (+-128 N) also refuses
    one whose squeeze leaves its range."""
    seen, calls = set(), []
    for problem in [paper] + RANDOM:
        reference, cpu, scratch = _pair(problem, q)
        check = cpu.machine.stages.check
        for index, wrench in enumerate(_wrenches(problem)):
            wire = _wire(wrench)
            squeeze = _squeeze_needed(scratch, reference, wire)
            outcome = _outcome(reference, wrench, wire)
            assert _outcome(cpu, wrench, wire) == outcome, (index, outcome)
            _assert_alike(reference, cpu, (index, outcome))
            call = cpu.take_calls()
            assert len(call) == 1 and call[0][1] > 0
            calls.append(call[0][0])
            seen.add(("squeezed" if squeeze else "taken") if outcome == "taken" else outcome)
            assert cpu.squeeze_steps == reference.squeeze_steps and (reference.squeeze_steps > 0) == (
                squeeze and outcome == "taken"), index
            assert ("squeeze" in call[0][0]) == (reference.squeeze_steps > 0), (index, call)
            if outcome == "taken":  # the CPU's check of its wire integers is the reference's
                assert np.array_equal(cpu.verdicts, check.codes(np.rint(cpu.setpoints() / RESOLUTION)))
            for _ in range(2):
                reference.iterate()
            cpu.iterate_tick(2)
            _assert_alike(reference, cpu, (index, "iterations"))
            cpu.take_calls()
        assert cpu.cpu_faults == 0
    assert set(calls) == {("retarget", "check"), ("retarget", "squeeze", "check"), ("retarget",)}
    assert seen == expected


def test_a_grasp_without_an_internal_force_refuses_on_the_68040_as_the_reference(paper):
    """Without an internal force a wrench that leaves the margin is refused alike (no refused step counted)."""
    reference, cpu, _ = _pair(paper, Q16)
    reference.internal = cpu.internal = None
    cpu.machine = M68kTick(cpu.recursion, dataclasses.replace(stage_constants(paper, Q16), internal=None))
    wrench = np.concatenate([12.0 * paper.external_wrench[:3], paper.external_wrench[3:]])
    outcomes = {_outcome(iterate, wrench, _wire(wrench)) for iterate in (reference, cpu)}
    assert outcomes == {NO_INTERNAL_FORCE}
    _assert_alike(reference, cpu, outcomes)
    assert cpu.overflow_steps == 0


def test_the_squeeze_on_the_68040_is_the_reference_s(paper):
    """The safe grip's squeeze of 0, 1 and 7.5 N on the paper example and
    20 random grasps: the same setpoints and counters as the reference,
    the iterate unchanged, the CPU's check codes the reference check's."""
    for problem in [paper] + RANDOM:
        reference, cpu, _ = _pair(problem, Q16)
        words = cpu.words.copy()
        for squeeze in (0.0, 1.0, 7.5):
            expected = reference.squeezed(squeeze)
            assert np.array_equal(cpu.squeezed(squeeze), expected) and reference.flags() == cpu.flags()
            assert np.array_equal(cpu.verdicts, cpu.machine.stages.check.codes(np.rint(expected / RESOLUTION)))
            assert [stages for stages, cycles, _ in cpu.take_calls() if cycles > 0] == [("squeeze", "check")]
        assert np.array_equal(cpu.words, words)


def _near_the_limits(rng, mu, count, margin=MARGIN):
    """``count`` setpoints (count, 3) as wire integers for contacts of
    friction ``mu`` (count,): most near the cone's margin (some within a few
    µN, most within a few N), some past the 25 N limits or pulling."""
    normal = rng.integers(-200, 30_000, count)
    slack = np.where(rng.random(count) < 0.5, rng.uniform(-1e-4, 1e-4, count), rng.uniform(-2.0, 2.0, count))
    radius = np.maximum(mu * normal * RESOLUTION - margin + slack, 0.0)
    radius = np.where(rng.random(count) < 0.05, rng.uniform(0.0, 40.0, count), radius)
    angle = rng.uniform(0.0, 2 * np.pi, count)
    return np.column_stack([normal, np.rint(radius * np.cos(angle) / RESOLUTION),
                            np.rint(radius * np.sin(angle) / RESOLUTION)]).astype(np.int64)


def _exact(mu: float, wire, limits: SetpointLimits) -> tuple[bool, float]:
    """Whether the setpoint of wire integers ``wire`` passes ``limits`` in
    exact rationals, and its cone slack ``mu c1 - margin - |ct|`` (N, float)."""
    normal, first, second = (int(k) * SETPOINT_SCALES[0] for k in wire)
    reduced = Fraction(mu) * normal - Fraction(limits.cone_margin_n)
    squares = first * first + second * second
    passes = (reduced >= 0 and reduced * reduced >= squares and normal <= Fraction(limits.max_normal_n)
              and max(abs(first), abs(second)) <= Fraction(limits.max_tangential_n))
    return passes, float(reduced) - float(squares) ** 0.5


def test_the_integer_check_never_passes_what_the_exact_check_fails_and_agrees_with_the_float_one():
    """20 000 setpoints near the cone's margin and the limits: the integer
    check passes only setpoints that pass in exact rationals (and so the
    float64 check of controller.safety); it refuses one that the float64
    check passes only within its constants' rounding of the margin
    (``(k1 / 2**18 + 2) r / 64`` N, r the wire's step), never at a limit:
    here about 1 % of them, half of which are drawn within 0.1 mN of the margin."""
    rng = np.random.default_rng(2912)
    limits = SetpointLimits(MARGIN, 25.0, 24.9995)
    outcomes = {"both pass": 0, "both fail": 0, "float only": 0}
    for problem in RANDOM:
        check = IntegerSetpointCheck(problem.mu, limits, SETPOINT_SCALES)
        for contact, mu in enumerate(problem.mu):
            wire = _near_the_limits(rng, np.full(1000 // len(problem.mu), mu), 1000 // len(problem.mu))
            codes = IntegerSetpointCheck(np.full(len(wire), mu), limits, SETPOINT_SCALES).codes(wire)
            assert check.mu[contact] == IntegerSetpointCheck([mu], limits, SETPOINT_SCALES).mu[0]
            for row, code in zip(wire, codes.tolist()):
                floating = not setpoint_problems((row * RESOLUTION)[None], np.array([mu]), *vars(limits).values())
                exact, slack = _exact(float(mu), row, limits)
                assert exact or not floating, row  # the float check passes only what the exact one does
                if code == 0:
                    assert exact and floating, (mu, row)
                    outcomes["both pass"] += 1
                elif floating:  # the integer check's rounding of mu and the margin, never a limit
                    assert code == CONE and slack < (row[0] / 2 ** 18 + 2) * RESOLUTION / 2 ** MARGIN_BITS, (mu, row)
                    outcomes["float only"] += 1
                else:
                    outcomes["both fail"] += 1
    assert outcomes["both pass"] > 4_000 and outcomes["both fail"] > 4_000, outcomes
    assert outcomes["float only"] > 0, outcomes  # the samples reach into the rounding band


def test_the_check_on_the_68040_is_the_reference_s_on_random_setpoints(paper):
    """Setpoints near the margin and the limits (through the squeeze of 0 N,
    whose words are the iterate's): the CPU's wire integers are wire.py's and
    its check codes IntegerSetpointCheck's, every kind of code among them."""
    rng = np.random.default_rng(2913)
    words_of = WireWords(Q16, SETPOINT_SCALES)
    kinds = set()
    for problem in [paper] + RANDOM[:6]:
        _, cpu, _ = _pair(problem, Q16)
        check = cpu.machine.stages.check
        for _ in range(25):
            wire = _near_the_limits(rng, problem.mu, len(problem.mu))
            words = np.rint(wire * RESOLUTION * Q16.one).astype(np.int64)
            result = cpu.machine.squeeze(words, 0)
            assert np.array_equal(result.wire, words_of.to_wire(words))
            assert np.array_equal(result.verdicts, check.codes(result.wire)), result.wire
            kinds.update(result.verdicts.tolist())
    assert {0, CONE, NORMAL, TANGENTIAL} <= kinds, kinds


def test_the_limits_above_the_wire_s_range_are_clamped_and_mu_and_margin_rounded_toward_refusal():
    check = IntegerSetpointCheck([0.4, 1 / 3], SetpointLimits(0.01, 1e9, 30.0), SETPOINT_SCALES)
    assert check.max_normal == LIMIT_STEPS and check.max_tangential == 30_000
    assert check.mu.tolist() == [int(Fraction(0.4) * 2 ** MU_BITS), int(Fraction(1 / 3) * 2 ** MU_BITS)]
    assert Fraction(int(check.margin), 2 ** MARGIN_BITS) * SETPOINT_SCALES[0] >= Fraction(0.01)
    with pytest.raises(ValueError, match="mu must be in"):
        IntegerSetpointCheck([200.0], SetpointLimits(0.01, 25.0, 25.0), SETPOINT_SCALES)
    with pytest.raises(ValueError, match="one scale"):
        IntegerSetpointCheck([0.4], SetpointLimits(0.01, 25.0, 25.0), (*SETPOINT_SCALES[:2], Fraction(1, 100)))


def test_a_tick_s_cycles_are_the_sum_of_its_cpu_calls_and_a_faulted_tick_is_not_counted():
    target = TargetCycles(cpu_hz=25e6, budget_s=0.004)
    target.add_calls([(("retarget", "check"), 40_000, None), (("iterate", "check"), 300_000, None)], 2)
    target.add_calls([(("iterate", "check"), 150_000, None), (("squeeze", "check"), 20_000, None)], 1)
    target.add_calls([(("retarget",), 30_000, None), (("iterate", "check"), None, None)], 3)  # faulted: the reference ran it
    target.add_calls([], 0)
    target.add_calls([(("retarget", "squeeze", "check"), 60_000, None)], 0)  # a retarget that squeezed
    target.add_check(True, True)
    target.add_check(False, True)
    summary = m68k_summary(target)
    assert summary["ticks"] == 3 and summary["cycles_per_tick"]["max"] == pytest.approx(340_000, rel=1e-2)
    assert summary["cycles_per_iteration"] == pytest.approx(150_000, rel=1e-2)  # the iterate calls only
    assert summary["stages"] == list(STAGES)
    assert summary["stage_calls"] == {"iterate": 2, "retarget": 3, "squeeze": 2, "check": 5}
    assert (summary["retarget_ticks"], summary["retarget_squeezes"], summary["retarget_overruns"]) == (2, 1, 1)
    assert (summary["checks"], summary["check_disagreements"]) == (2, 1)


def _wrench_from_tick(tick, segments):
    """A run_hand progress that has the wrench source follow ``segments``
    (their ``at`` counted from the end of that tick run), so that a slow
    start-up cannot play them before the controller runs."""
    from firmware_sim.wrench import WrenchSchedule

    ticks_run = []

    def after_tick(simulator, record):
        ticks_run.append(record.tick)
        if len(ticks_run) == tick:
            elapsed = simulator.clock() - simulator.started_at
            simulator.wrench = WrenchSchedule([segment | {"at": segment["at"] + elapsed} for segment in segments],
                                              simulator.wrench.at(elapsed))
    return after_tick


def test_a_run_on_the_68040_runs_all_four_stages_there_and_both_checks_agree(paper):
    """The paper's hand at 100 Hz on the emulated 68040 through a wrench
    swing (a retarget every tick), a step it cannot hold (refused, then the
    safe grip's squeeze after hold_ticks) and back: the report lists the
    four stages as run on the CPU, the host's float64 check never disagreed
    with the CPU's integer one, and every setpoint an outside observer saw
    on the bus is in its cone by the margin and within the limits."""
    from tests.controller.test_controller_bus import assert_all_setpoints_valid, run_hand

    own = list(paper.external_wrench)
    wrench = [{"at": 0.0, "kind": "sine", "amplitude": [0.5, 0.5, 0.5, 0.05, 0.05, 0.05], "frequency_hz": 2.0,
               "duration": 0.6},
              {"at": 0.7, "kind": "step", "value": [30.0, -1.0, 30.0, 0.0, 0.0, 0.0]},
              {"at": 1.1, "kind": "step", "value": own}]
    config = ControllerConfig(arith="m68k", tick_hz=100.0, max_iterations=1, hold_ticks=10)
    report, session, summary, frames = run_hand(180, config, progress=_wrench_from_tick(20, wrench))
    assert_all_setpoints_valid(frames)
    m68k = report["m68k"]
    assert m68k["stages"] == list(STAGES) and m68k["check_disagreements"] == 0, m68k
    calls = m68k["stage_calls"]
    assert m68k["checks"] >= calls["iterate"] > 100 and calls["retarget"] > 10 and calls["squeeze"] > 0, m68k
    assert report["faults"]["ticks_with"]["SAFE_STATE"] > 0, report["faults"]
    assert "m68k_cpu_faults" not in report["faults"]["events"] and m68k["ticks"] >= calls["iterate"]


def test_a_demo_on_the_68040_reports_the_four_stages_and_its_logged_setpoints_are_valid(tmp_path, paper):
    """``demo --arith m68k`` with a scenario whose wrench swings, then steps
    to one the grasp cannot hold and back, every second for a minute (so a
    slow start-up still meets it): the report lists the four stages as run
    on the CPU with no check disagreement, and every setpoint in the logged
    frames, decoded by an outside reader, is valid."""
    import json
    import subprocess
    import sys

    import can

    from firmware_sim.scenario import DEFAULT_SCENARIO
    from tests.controller.test_controller_bus import assert_all_setpoints_valid

    own = list(paper.external_wrench)
    wrench = [segment for start in range(60) for segment in (
        {"at": start, "kind": "sine", "amplitude": [0.5, 0.5, 0.5, 0.05, 0.05, 0.05], "frequency_hz": 4.0,
         "duration": 0.5},
        {"at": start + 0.5, "kind": "step", "value": [30.0, -1.0, 30.0, 0.0, 0.0, 0.0]},
        {"at": start + 0.8, "kind": "step", "value": own})]
    scenario = tmp_path / "swing_and_pull.json"
    scenario.write_text(json.dumps({"grasp": str(DEFAULT_SCENARIO.parent / "paper_example.json"), "wrench": wrench}))
    report_path, log_path = tmp_path / "report.json", tmp_path / "frames.log"
    done = subprocess.run([sys.executable, "-m", "controller", "demo", "--arith", "m68k", "--duration", "2.5",
                           "--hold-ticks", "10", "--scenario", str(scenario), "--report", str(report_path),
                           "--log", str(log_path)], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    report = json.loads(report_path.read_text())
    m68k = report["m68k"]
    assert m68k["stages"] == list(STAGES) and m68k["check_disagreements"] == 0, m68k
    # a tick whose frames came late runs no iteration (on a loaded machine): counted only when the CPU ran
    assert m68k["checks"] >= m68k["stage_calls"]["iterate"] > 0 and m68k["ticks"] >= m68k["stage_calls"]["iterate"]
    assert report["faults"]["ticks_with"]["SAFE_STATE"] > 0, report["faults"]
    assert_all_setpoints_valid(list(can.LogReader(log_path)))


def test_without_the_closed_form_the_68040_searches_as_the_reference(paper):
    """Contact 0's internal force a word past its cone's edge (no closed form
    for the grasp): lifts of 20 %, 50 % and x2 are squeezed by the search on
    both, alike (words, counters, squeeze)."""
    reference, cpu, _ = _pair(paper, Q16)
    internal = reference.internal.copy()
    internal[0, 1] = ((int(reference.recursion.mu[0]) * int(internal[0, 0])) >> reference.recursion.mu_bits) + 1
    internal[0, 2] = 0
    for iterate in (reference, cpu):
        iterate.internal = internal
        iterate.roots = SqueezeRoots(iterate.recursion, internal, iterate.margin)
        assert not iterate.roots.available
    cpu.machine = M68kTick(cpu.recursion, dataclasses.replace(stage_constants(paper, Q16), internal=internal))
    start = reference.words.copy()
    for lift in (1.2, 1.5, 2.0):
        wrench = lift * paper.external_wrench
        reference.words = cpu.words = start
        outcomes = {_outcome(iterate, wrench, _wire(wrench)) for iterate in (reference, cpu)}
        assert outcomes == {"taken"} and reference.squeeze_steps > 0, (lift, outcomes)
        _assert_alike(reference, cpu, lift)
        assert cpu.squeeze_steps == reference.squeeze_steps
    assert reference.squeeze_searches == 3
