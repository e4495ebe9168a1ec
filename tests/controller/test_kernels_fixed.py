# The compiled fixed-point step against the numpy reference: bit-identical words, statuses and every ALU counter.
import numpy as np
import pytest

from controller.fixedpoint import CompiledFixedPointRecursion, FixedPointRecursion, parse_q_format
from controller.fixedpoint import kernels
from controller.fixedpoint.alu import ArithmeticFlags
from controller.optim import starting_point
from controller.optim.costs import make_cost
from controller.optim.projection import AffineSet
from controller.optim.random_grasp import random_grasp
from controller.optim.recursion import ProjectedGradientRecursion
from tests.controller.test_fixed_point import _near_the_edge

Q16 = parse_q_format("Q16.16")
RANDOM = [random_grasp(np.random.default_rng(7000 + index), 2 + index % 7) for index in range(12)]


def _pair(problem, q):
    """The reference and the compiled recursion of one grasp, and the balanced start words."""
    affine = AffineSet(problem)
    projector = ProjectedGradientRecursion(make_cost("phi", problem), affine, "reduced").projector
    reference = FixedPointRecursion(problem, projector, q)
    compiled = CompiledFixedPointRecursion(problem, projector, q)
    start = q.from_float(starting_point(problem, affine))
    words = reference.rebalance(start)
    assert np.array_equal(compiled.rebalance(start), words)
    reference.alu.flags, compiled.alu.flags = ArithmeticFlags(), ArithmeticFlags()  # count the steps only
    return reference, compiled, words


def _trace(recursion, words, steps):
    """(words, status, carry, every counter) after each step until one is not a step."""
    trace, carry = [], None
    for _ in range(steps):
        step = recursion.step(words, carry)
        trace.append((step.forces.tolist(), step.status, step.carry.tolist(), dict(vars(recursion.alu.flags))))
        if step.status != "step":
            break
        words, carry = step.forces, step.carry
    return trace


def _assert_same_path(problem, q, steps, words=None):
    reference, compiled, start = _pair(problem, q)
    words = start if words is None else words
    ours, theirs = _trace(compiled, words, steps), _trace(reference, words, steps)
    assert len(ours) == len(theirs)
    for index, (mine, expected) in enumerate(zip(ours, theirs)):
        assert mine == expected, f"step {index}"
    return compiled, ours


def test_paper_example_bit_identical_with_every_counter(paper):
    """400 steps of Q16.16 on the paper example: the same words, carries,
    statuses and counts of multiplies, divides, adds, overflows, underflows
    and zero divides after every step (the same operations on the same
    path), all of it in the compiled kernel."""
    _, trace = _assert_same_path(paper, Q16, 400)
    assert trace[-1][3]["multiplies"] > 0 and trace[-1][3]["divides"] > 0  # counted, not trivially zero


@pytest.mark.parametrize("q_format", ["Q16.16", "Q12.20", "Q20.12"])
def test_random_grasps_bit_identical(q_format):
    q = parse_q_format(q_format)
    for problem in RANDOM:
        _assert_same_path(problem, q, 150)


def test_the_constants_guard_bits_keep_every_exact_sum_within_64_bits():
    """The largest words of the projector (its pair sums take 33-bit factors),
    and of W, S and the metric (32-bit factors), times as many terms as their
    sums have: below 2**63 for every grasp up to 16 contacts, so no sum needs
    more than 64 bits (the old kernel handed such steps to the reference)."""
    for problem in RANDOM + [random_grasp(np.random.default_rng(1), 16)]:
        reference, _, _ = _pair(problem, parse_q_format("Q12.20"))
        size = reference.mu.size * 3
        largest = max(np.max(np.abs(reference.projector_upper)), np.max(np.abs(reference.projector_diagonal)))
        assert largest * (1 << 32) * size < 1 << 63
        for (words, _), terms in ((reference.grasp_matrix, size), (reference.shift, 6), (reference.metric, size)):
            assert np.max(np.abs(words)) * (1 << 31) * terms < 1 << 63


@pytest.mark.parametrize("q_format", ["Q18.6", "Q16.2", "Q20.4"])
def test_formats_with_few_fraction_bits_take_the_same_path(paper, q_format):
    """Directions beyond 2**n (a negative block exponent): left shifts that saturate."""
    _assert_same_path(paper, parse_q_format(q_format), 20)


def test_an_overflowing_step_is_refused_the_same_way(paper):
    reference, compiled, words = _pair(paper, Q16)
    near = _near_the_edge(reference, words, 2)  # the barrier's gradient leaves Q16.16
    for recursion in (reference, compiled):
        step = recursion.step(near)
        assert step.status == "overflow" and np.array_equal(step.forces, near)
    assert vars(compiled.alu.flags) == vars(reference.alu.flags) and compiled.alu.flags.overflows > 0


def test_a_zero_divide_is_counted_the_same_way(paper):
    """A contact on the cone's edge (q = a^2 - x^2 - y^2 = 0, so D = a q = 0)
    and one with a = 0: a zero divide each, the step refused as an overflow."""
    reference, compiled, words = _pair(paper, Q16)
    flat = words.copy()
    flat[0] = [1, 0, 0]  # a = mu * 1 raw word, rounded down: 0
    for case in (_near_the_edge(reference, words, 0), flat):
        statuses = [recursion.step(case).status for recursion in (reference, compiled)]
        assert statuses == ["overflow", "overflow"]
    assert vars(compiled.alu.flags) == vars(reference.alu.flags) and compiled.alu.flags.zero_divides == 2


def test_the_step_returns_buffers_that_the_next_step_does_not_overwrite(paper):
    _, compiled, words = _pair(paper, Q16)
    first = compiled.step(words)
    kept = first.forces.copy()
    second = compiled.step(first.forces, first.carry)
    assert second.status == "step" and np.array_equal(first.forces, kept)
    assert second.forces is not first.forces


def test_counters_name_the_alu_flags_in_order():
    names = list(vars(ArithmeticFlags()))
    assert [names.index(name) for name in ("multiplies", "divides", "adds", "overflows", "underflows",
                                           "zero_divides", "probe_overflows")] == [
        kernels.MULTIPLIES, kernels.DIVIDES, kernels.ADDS, kernels.OVERFLOWS, kernels.UNDERFLOWS,
        kernels.ZERO_DIVIDES, kernels.PROBE_OVERFLOWS]


def test_rebalance_and_the_cone_test_match_the_reference():
    rng = np.random.default_rng(3)
    for problem in RANDOM:
        reference, compiled, words = _pair(problem, Q16)
        for _ in range(5):
            moved = words + rng.integers(-Q16.one, Q16.one, size=words.shape)
            assert np.array_equal(compiled.rebalance(moved), reference.rebalance(moved))
            for margin in (0, Q16.one // 4, 4 * Q16.one):
                assert compiled.inside(moved, margin) == reference.inside(moved, margin)
        assert vars(compiled.alu.flags) == vars(reference.alu.flags)


#: Q6.26 holds +-32 N: at tick 30 the wrench saturates, at tick 40 it needs a squeeze beyond the range.
BEYOND_Q6_26 = {30: (30.0, 6.0), 40: (20.0, 1.0)}
#: What each refusal of :func:`retarget_alike` says, and "taken".
RETARGET_OUTCOMES = {"taken", "the wrench (a result saturated)", "the squeeze the new wrench needs"}


def wrench_wire(wrench):
    """The wire integers of a wrench (6,) N, N m, as the wrench source's frames carry them."""
    from hand_protocol import WrenchForce, WrenchTorque, decode, encode

    return decode(*encode(WrenchForce(1, *wrench[:3]))).wire + decode(*encode(WrenchTorque(1, *wrench[3:]))).wire


def start_alike(paper, paper_geometries, variants):
    """The held Q6.26 grasp of the paper example once per ``variants`` entry (GraspPlan's keyword arguments)."""
    from controller.grasp_model import GraspPlan, start_grasp

    wrench = paper.external_wrench
    return [start_grasp(GraspPlan(paper_geometries, margin=0.01, q_format="Q6.26", **variant), wrench,
                        wrench_wire=wrench_wire(wrench)) for variant in variants]


def retarget_alike(grasps, wrench, tick) -> str:
    """Every grasp retargeted to the schedule's wrench of ``tick`` (a slow
    swing of ``wrench``, and BEYOND_Q6_26): the same outcome for each, returned
    as "taken" or the refusal's cause."""
    from controller.optim import InfeasibleGraspError

    force_scale, torque_scale = BEYOND_Q6_26.get(tick, (1.0 + 0.5 * np.sin(tick / 5.0), 1 + 0.2 * np.cos(tick / 7.0)))
    target = np.concatenate([force_scale * wrench[:3], torque_scale * wrench[3:]])
    outcomes = []
    for grasp in grasps:
        try:
            grasp.retarget(target, wrench_wire(target))
            outcomes.append("taken")
        except InfeasibleGraspError as error:
            outcomes.append(str(error))
    assert outcomes.count(outcomes[0]) == len(outcomes), (tick, outcomes)
    return outcomes[0].split(" is out")[0]


def test_a_held_fixed_point_grasp_takes_the_same_ticks(paper, paper_geometries):
    """The held grasp of each kernel through wrench changes (shift, squeeze
    search, refusals) and iterations: the same words and counters at every tick."""
    grasps = start_alike(paper, paper_geometries, [{"arith": "fixed", "kernel": kernel}
                                                   for kernel in ("compiled", "numpy")])
    assert isinstance(grasps[0].state.recursion, CompiledFixedPointRecursion)
    assert type(grasps[1].state.recursion) is FixedPointRecursion
    seen = set()
    for tick in range(60):
        seen.add(retarget_alike(grasps, paper.external_wrench, tick))
        for grasp in grasps:
            grasp.iterate()
        assert np.array_equal(grasps[0].state.words, grasps[1].state.words), tick
        assert grasps[0].state.flags() == grasps[1].state.flags(), tick
    assert grasps[0].overflow_steps == grasps[1].overflow_steps == 2
    assert seen == RETARGET_OUTCOMES


def test_a_one_contact_grasp_takes_the_same_path():
    _assert_same_path(random_grasp(np.random.default_rng(0), 1), Q16, 5)
