# The fixed-point tick: ALU ties and word limits, exact integer arithmetic, no float in the path, quality against float64.
import ast
import inspect
import os
import textwrap
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from controller.arithmetic import FixedIterate
from controller.fixedpoint import CompiledFixedPointRecursion, FixedALU, FixedPointRecursion, parse_q_format
from controller.fixedpoint import alu as alu_module
from controller.fixedpoint import recursion as recursion_module
from controller.fixedpoint import wire as wire_module
from controller.fixedpoint.qformat import QFormat
from controller.fixedpoint.squeeze import SqueezeRoots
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
def test_products_are_exactly_rounded_or_flagged(a, b):
    alu = FixedALU(Q16)
    exact = Fraction(a * b, 1 << 16)
    product = int(alu.mul(np.int64(a), np.int64(b)))
    expected = _nearest(exact)
    if Q16.min_raw <= expected <= Q16.max_raw:
        assert product == expected and alu.flags.overflows == 0
    else:
        assert product in (Q16.min_raw, Q16.max_raw) and alu.flags.overflows == 1
    assert alu.flags.underflows == int(expected == 0 and a * b != 0)


def test_property_tests_draw_the_same_examples_in_ci():
    """tests/conftest.py loads a derandomized "ci" profile when CI is set (CI
    runs with CI=true), so a run there cannot fail by chance; local runs keep
    the default profile and draw new examples. Options a test's @settings names
    (max_examples above) apply under either."""
    ci = settings.get_profile("ci")
    assert ci.derandomize and ci.deadline is None and ci.print_blob
    if "CI" in os.environ:
        assert settings.default.derandomize and settings(max_examples=300).max_examples == 300


def test_a_reciprocal_of_zero_or_less_saturates_and_is_flagged():
    alu = FixedALU(Q16)
    weight, exponent = alu.reciprocal(np.array([0, -5], np.int64))
    assert weight.tolist() == [1 << 30, 1 << 30] and exponent.tolist() == [-59, -59]
    assert alu.flags.zero_divides == 2 and alu.flags.overflows == 2 and alu.flags.divides == 2


@settings(max_examples=300, deadline=None)
@given(st.integers(min_value=1, max_value=(1 << 31) - 1))
def test_a_reciprocal_is_the_rounded_quotient_of_2_59_by_the_normalised_word(d):
    """w 2**e within half a unit of w of 1/d, w in (2**29, 2**30]: one 64/32 division."""
    alu = FixedALU(Q16)
    weight, exponent = (int(value) for value in alu.reciprocal(np.int64(d)))
    length = d.bit_length()
    normal = d << (30 - length) if length <= 30 else (d + 1) >> 1
    assert weight == _nearest(Fraction(1 << 59, normal)) and exponent == -29 - length
    assert (1 << 29) < weight <= (1 << 30) or (normal == 1 << 30 and weight == 1 << 29)
    relative = abs(Fraction(weight) * Fraction(2) ** exponent * d - 1)
    assert relative <= Fraction(1, 1 << 29)


@settings(max_examples=300, deadline=None)
@given(st.integers(min_value=-(1 << 61), max_value=1 << 61), st.integers(min_value=1, max_value=1 << 61))
def test_a_newton_step_is_the_rounded_quotient_after_dropping_the_denominator_s_bits_past_30(numerator, denominator):
    drop = max(0, denominator.bit_length() - 30)
    exact = _away(Fraction((numerator >> drop) << 28, denominator >> drop))
    assert FixedALU.newton_quotient(numerator, denominator, 28) == max(-Q16.max_raw, min(Q16.max_raw, exact))


def test_exact_sums_round_once_and_saturate():
    alu = FixedALU(Q16)
    small = np.arange(-24, 24, dtype=np.int64).reshape(6, 8) * 70_000
    vector = np.arange(8, dtype=np.int64) * 90_000 - 300_000
    exact = [_nearest(Fraction(sum(int(x) * int(y) for x, y in zip(row, vector)), 1 << 16)) for row in small]
    assert alu.extract(small @ vector, 16, Q16.min_raw, Q16.max_raw).tolist() == exact
    assert alu.extract(np.int64(Q16.max_raw) << 17, 16).tolist() == Q16.max_raw and alu.flags.overflows == 1
    assert alu.extract(np.int64(1) << 40, 70).tolist() == 0  # beyond 62 bits: nothing left


def test_integer_words_only():
    with pytest.raises(TypeError):
        FixedALU(Q16).mul(np.array([1.5]), np.array([2], np.int64))


# Ties and saturation boundaries, drawn on purpose: a property over the whole
# word range almost never draws an exact half, nor a result one word past the limit.

FORMATS = [parse_q_format(text) for text in ("Q16.16", "Q12.20", "Q2.30", "Q24.8", "Q18.6", "Q8.8", "Q4.12")]


def _rounded(exact: int, shift: int, q: QFormat) -> tuple[int, int, int]:
    """(word, overflows, underflows) the ALU must give for ``exact / 2**shift``:
    nearest with halves up (exact for shift <= 0), saturated to q; an underflow
    is a nonzero exact value that rounds to zero."""
    nearest = _nearest(Fraction(exact, 1 << shift)) if shift > 0 else exact << -shift
    word = min(max(nearest, q.min_raw), q.max_raw)
    return word, int(word != nearest), int(nearest == 0 and exact != 0)


def _away(value: Fraction) -> int:
    """Nearest, halves away from zero (the ALU's divide), exactly."""
    magnitude = int((abs(value) + Fraction(1, 2)).__floor__())
    return magnitude if value >= 0 else -magnitude


def _check_extract(q: QFormat, exact: int, shift: int):
    """The exact value (a product or an exact sum of products) rounded once by
    ``shift`` into q's range, as the tick's sums are."""
    alu = FixedALU(q)
    word, overflows, _ = _rounded(exact, shift, q)
    assert int(alu.extract(np.int64(exact), shift, q.min_raw, q.max_raw)) == word, (str(q), exact, shift)
    assert alu.flags.overflows == overflows and alu.flags.underflows == 0, (str(q), exact, shift)


def _tie_factors(odd: int, shift: int) -> tuple[int, int]:
    """Words a, b with ``a * b = odd * 2**(shift - 1)``: an exact half at ``shift``."""
    left = (shift - 1) // 2
    return odd << left, 1 << (shift - 1 - left)


@pytest.mark.parametrize("odd", [1, -1, 3, -3, 5, -5, 255, -255])
def test_exact_halves_round_up_at_every_shift_of_a_product(odd):
    """mul's shift is the fraction bits plus a block exponent (1 to 61 over the
    formats and exponents the tick uses): odd/2 rounds to (odd + 1) / 2, so
    +0.5 -> 1, -0.5 -> 0 (an underflow), -2.5 -> -2."""
    for shift in range(1, 62):
        a, b = _tie_factors(odd, shift)
        if abs(a) > Q16.max_raw:
            continue
        alu = FixedALU(Q16)
        product = int(alu.mul(np.int64(a), np.int64(b), shift - Q16.fraction_bits))
        assert product == (odd + 1) // 2, (odd, shift)
        assert alu.flags.underflows == int(odd == -1) and alu.flags.overflows == 0, (odd, shift)
        _check_extract(Q16, a * b, shift)  # the same exact value, rounded once as a sum is


@pytest.mark.parametrize("q", FORMATS, ids=str)
def test_halves_of_the_last_bit_in_each_format(q):
    """The plain product of every format: +-1/2 and +-3/2 of the last bit,
    and one below and above each half."""
    half = 1 << (q.fraction_bits - 1)
    for a, b, expected in [(1, half, 1), (-1, half, 0), (3, half, 2), (-3, half, -1), (half, -3, -1)]:
        alu = FixedALU(q)
        assert int(alu.mul(np.int64(a), np.int64(b))) == expected, (str(q), a, b)
        assert alu.flags.underflows == int(expected == 0)
    for odd in (1, -1, 3, -3):
        for offset in (-1, 0, 1):
            _check_extract(q, odd * half + offset, q.fraction_bits)


@pytest.mark.parametrize("q", FORMATS, ids=str)
def test_saturation_at_the_word_limits_and_one_past(q):
    top, bottom, one = q.max_raw, q.min_raw, q.one
    alu = FixedALU(q)
    assert alu.saturate(np.array([top, top + 1, bottom, bottom - 1, 0], np.int64)).tolist() == [top, top, bottom,
                                                                                                 bottom, 0]
    assert alu.flags.overflows == 2
    sums = [(alu.add, top, 0, top, 0), (alu.add, top, 1, top, 1), (alu.add, bottom, -1, bottom, 1),
            (alu.sub, bottom, 1, bottom, 1), (alu.sub, top, -1, top, 1), (alu.sub, 0, bottom, top, 1),
            (alu.sub, -1, bottom, top, 0), (alu.add, top, bottom, -1, 0), (alu.add, bottom, 0, bottom, 0)]
    for operation, a, b, expected, overflows in sums:
        before = alu.flags.overflows
        assert int(operation(np.int64(a), np.int64(b))) == expected, (operation.__name__, a, b)
        assert alu.flags.overflows - before == overflows, (operation.__name__, a, b)
    # products at the limits (times 1.0 exactly), one bit of the multiplier past them, and -bottom
    products = [(top, one, 0), (bottom, one, 0), (top, -one, 0), (top, one - 1, 0), (bottom, one - 1, 0),
                (top, one + 1, 1), (bottom, one + 1, 1), (bottom, -one, 1), (top >> 1, 2 * one - 1, 0)]
    for a, b, overflows in products:
        alu = FixedALU(q)
        word, expected_overflows, _ = _rounded(a * b, q.fraction_bits, q)
        assert expected_overflows == overflows, (str(q), a, b)  # the case is the one intended
        assert int(alu.mul(np.int64(a), np.int64(b))) == word and alu.flags.overflows == overflows, (str(q), a, b)
    # results half a bit from the limits: the half above the top saturates, the half below the bottom does not
    shift = q.fraction_bits
    for exact in [top << shift, (top << shift) + (1 << (shift - 1)) - 1, (top << shift) + (1 << (shift - 1)),
                  bottom << shift, (bottom << shift) - (1 << (shift - 1)), (bottom << shift) - (1 << (shift - 1)) - 1]:
        _check_extract(q, exact, shift)


def test_products_of_two_words_that_land_half_a_bit_past_the_limits():
    """Single Q16.16 products (no sum) exactly on the halves next to the limits."""
    # 2**15 (2**32 - 1) = (2**15 * 17 * 257) * (3 * 5 * 65537): value 2**31 - 1/2 -> 2**31, saturated
    a, b = (1 << 15) * 17 * 257, 3 * 5 * 65537
    assert a * b == ((Q16.max_raw << 16) + (1 << 15)) and max(a, b) <= Q16.max_raw
    alu = FixedALU(Q16)
    assert int(alu.mul(np.int64(a), np.int64(b))) == Q16.max_raw and alu.flags.overflows == 1
    # -2**15 (2**32 + 1) = (-641 * 2**15) * 6700417: value -2**31 - 1/2 -> -2**31, the bottom itself
    a, b = -641 * (1 << 15), 6700417
    assert a * b == ((Q16.min_raw << 16) - (1 << 15))
    alu = FixedALU(Q16)
    assert int(alu.mul(np.int64(a), np.int64(b))) == Q16.min_raw and alu.flags.overflows == 0


def test_reciprocal_edge_cases():
    """The denominators at the ends of each bit length, the word's top (31
    bits: rounded right by one before the division) and the halves of 2**59."""
    alu = FixedALU(Q16)
    cases = [(1, 1 << 30, -30), (2, 1 << 30, -31), (3, _nearest(Fraction(1 << 59, 3 << 28)), -31),
             ((1 << 29), 1 << 30, -59), ((1 << 30) - 1, _nearest(Fraction(1 << 59, (1 << 30) - 1)), -59),
             (1 << 30, 1 << 30, -60), (Q16.max_raw, 1 << 29, -60), (Q16.max_raw - 1, _nearest(Fraction(1 << 59, (1 << 30) - 1)), -60)]
    for d, weight, exponent in cases:
        assert [int(value) for value in alu.reciprocal(np.int64(d))] == [weight, exponent], d
    assert alu.flags.overflows == 0 and alu.flags.divides == len(cases)


# The same, drawn: values k 2**s + 2**(s - 1) (+-1) for the shifts the ALU does, near zero and near the limits.

@st.composite
def rounding_cases(draw):
    """(q, exact, shift): ``exact = R 2**s - 2**(s - 1) + offset``, whose
    value ``R - 1/2 + offset / 2**s`` is an exact half (offset 0) or one unit
    either side, for a result R near zero, near either limit or anywhere."""
    q = draw(st.sampled_from(FORMATS))
    target = draw(st.one_of(st.integers(q.max_raw - 2, q.max_raw + 2), st.integers(q.min_raw - 2, q.min_raw + 2),
                            st.integers(-3, 3), st.integers(q.min_raw, q.max_raw)))
    # every shift up to what three words hold (mul's 1 to 2n - 1, the sums', the carry's)
    shift = draw(st.integers(1, max(1, 2 * q.word_bits - 5 - abs(target).bit_length())))
    exact = (target << shift) - (1 << (shift - 1)) + draw(st.sampled_from([0, 0, -1, 1]))
    assume(abs(exact) < 1 << (2 * q.word_bits - 3))
    return q, exact, shift


@settings(max_examples=400, deadline=None)
@given(rounding_cases())
def test_drawn_halves_round_up_and_saturate(case):
    _check_extract(*case[:3])


# Few fraction bits: a direction larger than 2**fraction_bits N gives a block
# exponent k < -fraction_bits, so the tick's products alpha * d / 2**(n + k)
# shift left. This used to raise "negative shift count" (e.g. --q-format Q16.2).

@pytest.mark.parametrize("q", [parse_q_format(text) for text in ("Q18.6", "Q16.2", "Q20.4", "Q28.4")], ids=str)
def test_a_shift_below_zero_is_an_exact_left_shift_that_saturates(q):
    top, bottom, n = q.max_raw, q.min_raw, q.fraction_bits
    for left in (0, 1, 5, 20, q.word_bits - 2):
        # small products, and factors whose product lands on each limit or one word past it
        for a, b in [(3, 5), (-3, 5), (top >> left, 1), ((top >> left) + 1, 1), (bottom >> left, 1),
                     ((bottom >> left) - 1, 1)]:
            alu = FixedALU(q)
            word, overflows, _ = _rounded(a * b, -left, q)
            assert int(alu.mul(np.int64(a), np.int64(b), -n - left)) == word, (str(q), a, left)
            assert alu.flags.overflows == overflows and alu.flags.underflows == 0, (str(q), a, left)
    alu = FixedALU(q)  # far past the word: saturated, not wrapped around int64
    assert int(alu.mul(np.int64(top), np.int64(top), -n - 30)) == top and alu.flags.overflows == 1
    assert int(FixedALU(q).mul(np.int64(top), np.int64(bottom), -n - 30)) == bottom
    assert int(FixedALU(q).extract(np.int64(3 * 5 + 4 * 6), -1, bottom, top)) == 78  # a sum's exact left shift


@pytest.mark.parametrize("q_format", ["Q18.6", "Q16.2", "Q20.4"])
def test_formats_with_few_fraction_bits_run_the_tick(paper, q_format, recursion_class):
    """Forces of few fraction bits: their words are normalised per contact like
    any other, the steps run, never raise, never leave the cones. In Q16.2
    (0.25 N) the balanced start has a contact outside its cone with a = mu c1
    rounded down (x^2 + y^2 = 65 > a^2 = 64 words): q <= 0, a zero divide,
    the step refused and the iterate kept."""
    q = parse_q_format(q_format)
    fixed, start = _fixed(paper, q, recursion_class)
    words = fixed.rebalance(q.from_float(start))
    iterates = _run(fixed, words, 20)
    assert all(_strictly_feasible_exactly(w, paper.mu, q) for w in iterates)
    if q_format == "Q16.2":
        assert not fixed.inside(words) and len(iterates) == 1 and fixed.alu.flags.zero_divides == 1
    else:
        assert len(iterates) == 21 and fixed.alu.flags.overflows == 0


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


def _fixed(problem, q=Q16, recursion_class=FixedPointRecursion):
    affine = AffineSet(problem)
    recursion = ProjectedGradientRecursion(make_cost("phi", problem), affine, "reduced")
    return recursion_class(problem, recursion.projector, q), starting_point(problem, affine)


@pytest.fixture(params=[FixedPointRecursion, CompiledFixedPointRecursion], ids=["numpy", "compiled"])
def recursion_class(request):
    """The fixed-point recursion of each kernel (tests/controller/test_kernels_fixed.py: the same path)."""
    return request.param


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
    (alu_module.FixedALU, ["saturate", "_round_shift", "add", "sub", "mul", "probe_failed", "extract",
                           "extract_wide", "_clip", "add_words", "reciprocal", "newton_quotient"]),
    (alu_module, ["bit_length"]),
    (recursion_module.FixedPointRecursion, ["_a", "inside", "residual", "rebalance", "_normalised", "_times_forms",
                                            "gradient", "direction", "_slope", "_line", "_terms", "_slope_terms",
                                            "_curvature_terms", "_probe", "step", "_advance"]),
    (FixedIterate, ["iterate", "retarget"]),
    (SqueezeRoots, ["root", "contact_passes", "contact_least", "least"]),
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
        iterates.append(words.copy())  # the compiled recursion reuses its buffers
    return iterates


def _strictly_feasible_exactly(words, mu, q):
    """mu c1 > |(c2, c3)| in exact rational arithmetic (mu as the float it is)."""
    for row, friction in zip(words.tolist(), mu):
        c1, c2, c3 = (Fraction(value, q.one) for value in row)
        a = Fraction(friction) * c1
        if not (a > 0 and a * a > c2 * c2 + c3 * c3):
            return False
    return True


def test_paper_example_within_1e3_n_of_float_and_every_iterate_strictly_feasible(paper, recursion_class):
    fixed, start = _fixed(paper, Q16, recursion_class)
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


# measured after 1500 iterations: at most 3.6e-4 N (Q16.16) and 2.5e-4 N (Q12.20; the step's own words
# have the same precision in every format, the forces' finer words alone change little); seed 4 is the worst
@pytest.mark.parametrize("q_format, tolerance", [("Q16.16", 1e-3), ("Q12.20", 1e-3)])
def test_random_grasps_within_the_stated_tolerance(q_format, tolerance):
    """On the compiled kernel: the numpy reference takes the same path step for step
    (tests/controller/test_kernels_fixed.py), at about a hundredth of the speed."""
    q = parse_q_format(q_format)
    errors = []
    for seed in (0, 1, 2, 3, 4, 5, 8):
        rng = np.random.default_rng(500 + seed)
        problem = random_grasp(rng, int(rng.integers(3, 9)))
        fixed, start = _fixed(problem, q, CompiledFixedPointRecursion)
        iterates = _run(fixed, fixed.rebalance(q.from_float(start)), 1500)
        assert all(_strictly_feasible_exactly(words, problem.mu, q) for words in iterates[::25] + iterates[-1:])
        reference = solve(problem, "phi", "rec17", tolerance=1e-9)
        errors.append(np.max(np.abs(q.to_float(iterates[-1]).ravel() - reference.forces)))
        assert fixed.alu.flags.overflows == 0
    assert max(errors) <= tolerance, errors


# measured: at most 4.5e-4 N (N = 3, index 1), median 6.9e-5 N; the paper example 4.1e-5 N (400 steps)
def test_twenty_random_grasps_within_1e3_n_of_float64_after_3000_steps():
    """The 68040 tests' twenty grasps (2 to 8 contacts), compiled kernel
    (bit-identical to the reference, tests/controller/test_kernels_fixed.py):
    3000 steps from phase I's point, against float64 (17) solved to 1e-9."""
    errors = []
    for index in range(20):
        problem = random_grasp(np.random.default_rng(9100 + index), 2 + index % 7)
        fixed, start = _fixed(problem, Q16, CompiledFixedPointRecursion)
        iterates = _run(fixed, fixed.rebalance(Q16.from_float(start)), 3000)
        reference = solve(problem, "phi", "rec17", tolerance=1e-9)
        errors.append(np.max(np.abs(Q16.to_float(iterates[-1]).ravel() - reference.forces)))
        assert fixed.alu.flags.overflows == 0
    assert max(errors) <= 1e-3, errors


def _near_the_edge(fixed, words, inside_by):
    """``words`` with contact 0 at (1 N, a - inside_by raw words, 0): on the cone's edge for inside_by = 0."""
    edge = words.copy()
    edge[0] = [Q16.one, 0, 0]
    edge[0, 1] = ((fixed.mu[0] * edge[0, 0]) >> fixed.mu_bits) - inside_by
    return edge


def test_an_overflowing_step_is_refused_and_flagged(paper, recursion_class):
    """Two words inside the cone's edge the barrier's gradient leaves Q16.16: refused, the iterate kept."""
    fixed, start = _fixed(paper, Q16, recursion_class)
    near = _near_the_edge(fixed, fixed.rebalance(Q16.from_float(start)), 2)
    step = fixed.step(near)
    assert step.status == "overflow" and np.array_equal(step.forces, near)
    assert fixed.alu.flags.overflows > 0 and fixed.alu.flags.zero_divides == 0
    with pytest.raises(OverflowError):
        Q16.from_float([40000.0])


#: The paper example in Q6.26 near its optimum (a point of test_fixed_point_bus's Q6.26 run, the setpoints'
#: margin 805 307): the slope at 0 is so small that the curvature's terms at 0 leave the line's common format.
NEAR_OPTIMUM_Q6_26 = [[259840158, 8200031, 81839892], [379818966, 27822452, -115394325],
                      [302164263, 11256825, -89063759], [270385995, 19829553, 55509326]]


def test_terms_at_0_beyond_the_common_format_end_the_step_as_converged(paper, recursion_class):
    """Newton's beta would be below its last bits: "converged" with the iterate
    kept, a probe overflow counted and no overflow (so not a refused step)."""
    fixed, _ = _fixed(paper, parse_q_format("Q6.26"), recursion_class)
    fixed.step_margin = 805307
    words = np.array(NEAR_OPTIMUM_Q6_26, np.int64)
    step = fixed.step(words)
    assert step.status == "converged" and np.array_equal(step.forces, words)
    assert fixed.alu.flags.overflows == 0 and fixed.alu.flags.probe_overflows == 1


def test_forces_whose_squares_leave_the_word_still_step(paper, recursion_class):
    """a = mu c1 = 8000 N: a^2 is far beyond Q16.16, but no square of a force is
    a word here (each contact is normalised by a power of two first)."""
    fixed, start = _fixed(paper, Q16, recursion_class)
    huge = np.zeros((4, 3), np.int64)
    huge[:, 0] = 20000 * Q16.one
    step = fixed.step(huge)
    assert step.status == "step" and fixed.alu.flags.overflows == 0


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
    from controller.grasp_model import GraspPlan, start_grasp
    from controller.optim import InfeasibleGraspError

    wrench = paper.external_wrench
    big = np.concatenate([force_scale * wrench[:3], torque_scale * wrench[3:]])
    grasp = start_grasp(GraspPlan(paper_geometries, margin=0.01, arith="fixed", q_format="Q6.26"), wrench,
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
    floating = start_grasp(GraspPlan(paper_geometries, margin=0.01), wrench)
    floating.retarget(big)
    assert np.max(floating.forces) > 32.0
