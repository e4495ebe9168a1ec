# The fixed-point tick recursion: exact integer arithmetic, no float in the path, quality against float64.
import ast
import inspect
import textwrap
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.arithmetic import FixedIterate
from controller.fixedpoint import FixedALU, FixedPointRecursion, parse_q_format
from controller.fixedpoint import alu as alu_module
from controller.fixedpoint import recursion as recursion_module
from controller.fixedpoint import wire as wire_module
from controller.fixedpoint.qformat import QFormat
from controller.optim import solve, starting_point
from controller.optim.costs import make_cost
from controller.optim.projection import AffineSet
from controller.optim.random_grasp import random_grasp
from controller.optim.recursion import ProjectedGradientRecursion
from hand_protocol import WrenchForce, WrenchTorque, encode, decode, wire_scales

Q16 = parse_q_format("Q16.16")
WORDS = st.integers(min_value=-(1 << 31), max_value=(1 << 31) - 1)


def _nearest(value: Fraction) -> int:
    """Round to nearest, halves up (the ALU's rule), exactly."""
    return int((value + Fraction(1, 2)).__floor__())


@settings(max_examples=300, deadline=None)
@given(WORDS, WORDS)
def test_products_and_quotients_are_exactly_rounded_or_flagged(a, b):
    alu = FixedALU(Q16)
    exact = Fraction(a * b, 1 << 16)
    product = int(alu.mul(np.int64(a), np.int64(b)))
    expected = _nearest(exact)
    if Q16.min_raw <= expected <= Q16.max_raw:
        assert product == expected and alu.flags.overflows == 0
    else:
        assert product in (Q16.min_raw, Q16.max_raw) and alu.flags.overflows == 1
    assert alu.flags.underflows == int(expected == 0 and a * b != 0)
    if b != 0:
        before = alu.flags.overflows
        quotient = int(alu.div(np.int64(a), np.int64(b)))
        exact_quotient = Fraction(a * (1 << 16), b)
        nearest = round(exact_quotient)  # halves away from zero; the ALU's divide rounds so
        if abs(exact_quotient - int(exact_quotient)) == Fraction(1, 2):
            nearest = int(exact_quotient) + (1 if exact_quotient > 0 else -1)
        if Q16.min_raw <= nearest <= Q16.max_raw:
            assert quotient == nearest and alu.flags.overflows == before
        else:
            assert alu.flags.overflows == before + 1


def test_division_by_zero_saturates_and_is_flagged():
    alu = FixedALU(Q16)
    result = alu.div(np.array([5, -5], np.int64), np.array([0, 0], np.int64))
    assert result.tolist() == [Q16.max_raw, Q16.min_raw]
    assert alu.flags.zero_divides == 2 and alu.flags.overflows == 2


def test_sums_of_products_never_wrap_silently():
    alu = FixedALU(Q16)
    big = np.full((1, 48), Q16.max_raw, np.int64)  # 48 products of 2**62 would wrap int64
    total = alu.matmul(big, np.full(48, Q16.max_raw, np.int64))
    assert total.tolist() == [Q16.max_raw] and alu.flags.overflows == 1
    small = np.arange(-24, 24, dtype=np.int64).reshape(6, 8) * 70_000
    vector = np.arange(8, dtype=np.int64) * 90_000 - 300_000
    exact = [_nearest(Fraction(sum(int(x) * int(y) for x, y in zip(row, vector)), 1 << 16)) for row in small]
    assert alu.matmul(small, vector).tolist() == exact


def test_integer_words_only():
    with pytest.raises(TypeError):
        FixedALU(Q16).mul(np.array([1.5]), np.array([2], np.int64))


class IntegerOnly(np.ndarray):
    """An array whose every numpy operation must stay integer (or exact Python ints)."""

    @staticmethod
    def _check(result):
        for each in result if isinstance(result, tuple) else (result,):
            if isinstance(each, (np.ndarray, np.generic)) and each.dtype.kind not in "iubO":
                raise TypeError(f"float arithmetic in the fixed-point path: {each.dtype}")
            if isinstance(each, float):
                raise TypeError("float arithmetic in the fixed-point path")
        return result

    def __array_ufunc__(self, ufunc, method, *inputs, **kwargs):
        plain = [x.view(np.ndarray) if isinstance(x, IntegerOnly) else x for x in inputs]
        for x in plain:
            if isinstance(x, float) or (isinstance(x, (np.ndarray, np.generic)) and x.dtype.kind == "f"):
                raise TypeError(f"float operand of {ufunc.__name__} in the fixed-point path")
        result = self._check(getattr(ufunc, method)(*plain, **kwargs))
        return result.view(IntegerOnly) if isinstance(result, np.ndarray) else result

    def __array_function__(self, func, types, args, kwargs):
        def plain(x):
            if isinstance(x, IntegerOnly):
                return x.view(np.ndarray)
            if isinstance(x, (list, tuple)):
                return type(x)(plain(y) for y in x)
            return x
        result = self._check(func(*plain(args), **{k: plain(v) for k, v in kwargs.items()}))
        return result.view(IntegerOnly) if isinstance(result, np.ndarray) else result


def _fixed(problem, q=Q16):
    affine = AffineSet(problem)
    recursion = ProjectedGradientRecursion(make_cost("phi", problem), affine, "reduced")
    return FixedPointRecursion(problem, recursion.projector, q), starting_point(problem, affine)


def test_no_float_operation_anywhere_in_a_step(paper):
    fixed, start = _fixed(paper)
    words = fixed.rebalance(Q16.from_float(start))
    for name, value in list(vars(fixed).items()):
        if isinstance(value, np.ndarray):
            setattr(fixed, name, value.view(IntegerOnly))
        elif isinstance(value, tuple) and isinstance(value[0], np.ndarray):
            setattr(fixed, name, (value[0].view(IntegerOnly), value[1]))
    words, carry = words.view(IntegerOnly), None
    for _ in range(5):
        step = fixed.step(words, carry)
        assert step.status == "step"
        words, carry = step.forces, step.carry
    assert isinstance(words, IntegerOnly) and words.dtype == np.int64 and isinstance(carry, IntegerOnly)
    with pytest.raises(TypeError):  # the guard itself works
        words * 0.5


TICK_PATH = [
    (alu_module.FixedALU, ["saturate", "_round_shift", "add", "sub", "mul", "mul_floor", "div", "matmul",
                           "_exact_sum_of_products", "_object_round", "wide_dot", "probe_failed"]),
    (recursion_module.FixedPointRecursion, ["_coordinates", "gradient", "direction", "_times", "inside",
                                            "residual", "rebalance", "scaled_direction", "_line", "_derivatives",
                                            "step", "_advance"]),
    (FixedIterate, ["iterate", "retarget"]),
    (wire_module.WireWords, ["to_words", "to_wire"]),
]


@pytest.mark.parametrize("owner, names", TICK_PATH, ids=lambda x: getattr(x, "__name__", "methods"))
def test_the_tick_path_has_no_float_in_its_source(owner, names):
    for name in names:
        tree = ast.parse(textwrap.dedent(inspect.getsource(getattr(owner, name))))
        for node in ast.walk(tree):
            assert not (isinstance(node, ast.Constant) and isinstance(node.value, float)), (name, node.value)
            assert not isinstance(node, ast.Div), f"{owner.__name__}.{name}: true division"
            if isinstance(node, ast.Name):
                assert node.id not in ("float", "math"), f"{owner.__name__}.{name}: {node.id}"
            if isinstance(node, ast.Attribute):
                assert node.attr not in ("sqrt", "to_float", "from_float", "linalg", "hypot", "log"), \
                    f"{owner.__name__}.{name}: {node.attr}"


def _run(fixed, words, limit):
    iterates, carry = [words], None
    for _ in range(limit):
        step = fixed.step(words, carry)
        if step.status != "step":
            break
        words, carry = step.forces, step.carry
        assert np.all((0 <= carry) & (carry < 1 << recursion_module.CARRY_BITS))
        iterates.append(words)
    return iterates


def _strictly_feasible_exactly(words, mu, q):
    """mu c1 > |(c2, c3)| in exact rational arithmetic (mu as the float it is)."""
    for row, friction in zip(words.tolist(), mu):
        c1, c2, c3 = (Fraction(value, q.one) for value in row)
        a = Fraction(friction) * c1
        if not (a > 0 and a * a > c2 * c2 + c3 * c3):
            return False
    return True


def test_paper_example_within_1e3_n_of_float_and_every_iterate_strictly_feasible(paper):
    fixed, start = _fixed(paper)
    iterates = _run(fixed, fixed.rebalance(Q16.from_float(start)), 400)
    reference = solve(paper, "phi", "rec17", tolerance=1e-9)
    final = Q16.to_float(iterates[-1]).ravel()
    assert np.max(np.abs(final - reference.forces)) <= 1e-3
    assert all(_strictly_feasible_exactly(words, paper.mu, Q16) for words in iterates)
    first = next(i for i, w in enumerate(iterates) if np.max(np.abs(Q16.to_float(w).ravel() - reference.forces)) <= 1e-3)
    floating = solve(paper, "phi", "rec17")
    float_first = next(i for i, r in enumerate(floating.history) if np.max(np.abs(r.forces.ravel() - reference.forces)) <= 1e-3)
    assert first <= 2 * float_first  # as fast as float to the tolerance, give or take
    assert np.max(np.abs(paper.grasp_matrix @ final + paper.external_wrench)) <= 2e-4  # balanced to rounding


# measured after 1500 iterations: at most 4.4e-4 N (Q16.16) and 3.3e-5 N (Q12.20); seed 8 is the worst
@pytest.mark.parametrize("q_format, tolerance", [("Q16.16", 1e-3), ("Q12.20", 1e-4)])
def test_random_grasps_within_the_stated_tolerance(q_format, tolerance):
    q = parse_q_format(q_format)
    errors = []
    for seed in (0, 1, 2, 3, 4, 5, 8):
        rng = np.random.default_rng(500 + seed)
        problem = random_grasp(rng, int(rng.integers(3, 9)))
        fixed, start = _fixed(problem, q)
        iterates = _run(fixed, fixed.rebalance(q.from_float(start)), 1500)
        assert all(_strictly_feasible_exactly(words, problem.mu, q) for words in iterates[::25] + iterates[-1:])
        reference = solve(problem, "phi", "rec17", tolerance=1e-9)
        errors.append(np.max(np.abs(q.to_float(iterates[-1]).ravel() - reference.forces)))
        assert fixed.alu.flags.overflows == 0
    assert max(errors) <= tolerance, errors


def test_an_overflowing_step_is_refused_and_flagged(paper):
    fixed, start = _fixed(paper)
    words = fixed.rebalance(Q16.from_float(start))
    huge = words.copy()
    huge[:, 0] = 1000 * Q16.one  # a = mu c1 >= 400 N: a^2 does not fit Q16.16
    huge[:, 1:] = 0
    step = fixed.step(huge)
    assert step.status == "overflow" and np.array_equal(step.forces, huge)
    assert fixed.alu.flags.overflows > 0
    with pytest.raises(OverflowError):
        Q16.from_float([40000.0])


def test_the_wrench_enters_as_wire_integers_and_setpoints_leave_as_them(paper):
    fixed, start = _fixed(paper)
    forces_n = solve(paper, "phi", "dikin").forces.reshape(-1, 3)
    wrench = paper.external_wrench
    force_frame = decode(*encode(WrenchForce(1, *wrench[:3])))
    torque_frame = decode(*encode(WrenchTorque(1, *wrench[3:])))
    wire = force_frame.wire + torque_frame.wire
    state = FixedIterate(fixed, forces_n, wire, None, margin=0.01)
    scales = wire_scales(WrenchForce) + wire_scales(WrenchTorque)
    expected = [_nearest(integer * scale * Q16.one) for integer, scale in zip(wire, scales)]
    assert fixed.wrench.tolist() == expected
    setpoints = state.setpoints()
    for row, words in zip(setpoints, state.words.tolist()):
        for value, word in zip(row, words):
            assert round(value * 1000) == _nearest(Fraction(word, Q16.one) * 1000)
    moved = wrench * 1.02
    wire = decode(*encode(WrenchForce(2, *moved[:3]))).wire + decode(*encode(WrenchTorque(2, *moved[3:]))).wire
    state.retarget(wrench, moved, wire)
    balance = paper.grasp_matrix @ state.forces.ravel() + moved
    assert np.max(np.abs(balance)) <= 2e-4


def test_q_formats_parse_and_refuse():
    assert parse_q_format("Q12.20") == QFormat(12, 20) and str(QFormat(12, 20)) == "Q12.20"
    for bad in ("Q16", "16.16", "Q20.20", "Q1.8"):
        with pytest.raises(ValueError):
            parse_q_format(bad)


def test_the_chosen_q_format_holds_the_largest_intermediates_and_no_finer_one_does():
    from controller.fixedpoint.qformat import q_format_for

    chosen = q_format_for(25.0, 1.0, 0.512, 0.01)
    largest = 2.0 * max(25.0 ** 2, 3 * 0.512 * 25.0 ** 2, 0.512 / 0.01 ** 2)  # headroom 2
    assert chosen.largest > largest
    finer = QFormat(chosen.integer_bits - 1, chosen.fraction_bits + 1)
    assert finer.largest <= largest
    assert q_format_for(10.0, 0.5, 0.512, 0.05).fraction_bits > chosen.fraction_bits  # a gentler hand, finer words
    with pytest.raises(ValueError):
        q_format_for(1e6, 1.0, 0.512, 0.01)


def _wrench_wire(wrench):
    return decode(*encode(WrenchForce(1, *wrench[:3]))).wire + decode(*encode(WrenchTorque(1, *wrench[3:]))).wire


@pytest.mark.parametrize("force_scale,torque_scale,reason", [(30, 6, "a result saturated"),
                                                              (20, 1, "the squeeze the new wrench needs")])
def test_a_wrench_beyond_the_q_range_is_refused_counted_and_leaves_the_state(paper, paper_geometries, force_scale,
                                                                             torque_scale, reason):
    """Q6.26 holds +-32 N; these wrenches need more (float balances them with over 32 N)."""
    from controller.grasp_model import HeldGrasp
    from controller.optim import InfeasibleGraspError

    wrench = paper.external_wrench
    big = np.concatenate([force_scale * wrench[:3], torque_scale * wrench[3:]])
    grasp = HeldGrasp(paper_geometries, wrench, margin=0.01, arith="fixed", q_format="Q6.26",
                      wrench_wire=_wrench_wire(wrench))
    words, wrench_words = grasp.state.words.copy(), grasp.state.recursion.wrench.copy()
    with pytest.raises(InfeasibleGraspError, match=rf"{reason}.* is out of Q6.26's range"):
        grasp.retarget(big, _wrench_wire(big))
    assert grasp.overflow_steps == 1 and (grasp.state.flags()["overflows"] > 0) == ("saturated" in reason)
    assert np.array_equal(grasp.state.words, words) and np.array_equal(grasp.state.recursion.wrench, wrench_words)
    assert np.array_equal(grasp.wrench, wrench)
    grasp.retarget(2 * wrench, _wrench_wire(2 * wrench))  # in range: taken, nothing more refused
    assert grasp.overflow_steps == 1
    assert np.max(np.abs(paper.grasp_matrix @ grasp.forces.ravel() + 2 * wrench)) <= 1e-4
    floating = HeldGrasp(paper_geometries, wrench, margin=0.01)
    floating.retarget(big)
    assert np.max(floating.forces) > 32.0
