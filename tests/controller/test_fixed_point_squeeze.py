# The retarget's closed-form least squeeze against the doubling and bisection search it replaces.
import numpy as np
import pytest

from controller.arithmetic import FixedIterate
from controller.fixedpoint import FixedPointRecursion, parse_q_format
from controller.fixedpoint.squeeze import SqueezeRoots
from controller.grasp_model import internal_force_of
from controller.optim import InfeasibleGraspError, starting_point
from controller.optim.costs import make_cost
from controller.optim.projection import AffineSet
from controller.optim.random_grasp import random_grasp
from controller.optim.recursion import ProjectedGradientRecursion
from hand_protocol import WrenchForce, WrenchTorque, wire_scales

WRENCH_SCALES = np.array([float(scale) for scale in wire_scales(WrenchForce) + wire_scales(WrenchTorque)])
MARGIN = 0.01


def _iterates(q, grasps, seed):
    """FixedIterates (at the start point) of random grasps of 2 to 8 contacts with force closure."""
    for index in range(grasps):
        problem = random_grasp(np.random.default_rng(seed + index), 2 + index % 7)
        internal = internal_force_of(problem)
        if internal is None:
            continue
        affine = AffineSet(problem)
        projector = ProjectedGradientRecursion(make_cost("phi", problem), affine, "reduced").projector
        recursion = FixedPointRecursion(problem, projector, q)
        yield problem, FixedIterate(recursion, starting_point(problem, affine), None, internal, MARGIN)


def _squeezing_steps(problem, iterate, rng, count):
    """Wire integers (6,) of wrench steps (forces x 1.05 .. 4, torques x 0.5 .. 2) whose least shift leaves the margin."""
    recursion, found = iterate.recursion, []
    for _ in range(count):
        scales = np.concatenate([np.full(3, rng.uniform(1.05, 4.0)), np.full(3, rng.uniform(0.5, 2.0))])
        wire = tuple(int(v) for v in np.clip(np.round(problem.external_wrench * scales / WRENCH_SCALES), -32768, 32767))
        recursion.set_wrench(iterate.wrench_words.to_words(wire))
        if not recursion.inside(recursion.rebalance(iterate.words), iterate.margin):
            found.append(wire)
    return found


def _band(iterate, moved):
    """(L, U): the whole test fails at every squeeze up to L and passes from U on, by float64 bounds:
    per contact h = mu c1 - margin - |c_t| along the squeeze (real numbers, mu rounded down as the test's)
    differs from the integer test's a - margin - |t| by less than mu / 2 + 1 + 1/sqrt(2)."""
    recursion, q = iterate.recursion, iterate.recursion.q
    mu = recursion.mu / float(1 << recursion.mu_bits)
    band = mu / 2 + 1 + 2 ** -0.5 + 1e-6
    moved, internal = moved.astype(float), iterate.internal.astype(float) / q.one

    def h(steps):
        trial = moved + steps * internal
        return mu * trial[:, 0] - iterate.margin - np.hypot(trial[:, 1], trial[:, 2])

    def first(condition):  # the least integer steps >= 0 where condition holds (it holds from there on)
        low, high = -1, 1
        while not condition(high):
            low, high = high, 2 * high
        while high - low > 1:
            middle = (low + high) // 2
            low, high = (low, middle) if condition(middle) else (middle, high)
        return high

    return first(lambda steps: np.all(h(steps) > -band)) - 1, first(lambda steps: np.all(h(steps) >= band))


def _outcome(iterate, start, wire, closed_form: bool):
    """The retarget of the words ``start`` onto ``wire`` by the closed form
    or the search alone: its squeeze (grid steps) or its refusal's message."""
    iterate.words, iterate.roots.available = start, closed_form
    searches = iterate.squeeze_searches
    try:
        iterate.retarget(None, None, wire)
    except InfeasibleGraspError as error:
        return str(error)
    finally:
        iterate.roots.available = True
    assert iterate.squeeze_searches - searches == (not closed_form)  # the closed form's check never failed
    return iterate.squeeze_steps


@pytest.mark.parametrize("q_format", ["Q16.16", "Q8.24"])
def test_the_closed_form_squeeze_is_a_crossover_of_the_exact_test_and_the_search_s_where_it_has_one(q_format):
    """Random grasps of 2 to 8 contacts, wrench steps whose least shift leaves
    the margin: the same refusals as the search alone (a saturated or an
    out-of-range squeeze); a taken squeeze passes the exact whole test and
    one step less fails, as the search's; scanning the band outside which
    the test is monotone (float64 bounds), where the test has one crossover
    the two are that one, and elsewhere both are crossovers in the band.
    The closed form's check never fails here (no search after it)."""
    q, rng = parse_q_format(q_format), np.random.default_rng(29)
    compared = alike = 0
    for problem, iterate in _iterates(q, 40, 2900):
        recursion, start = iterate.recursion, iterate.words.copy()
        for wire in _squeezing_steps(problem, iterate, rng, 8):
            recursion.set_wrench(iterate.wrench_words.to_words(wire))
            moved = recursion.rebalance(start)

            def passes(steps):
                return recursion.inside(recursion.alu.add(moved, recursion.alu.mul(steps, iterate.internal)),
                                        iterate.margin)

            searched, closed_form = (_outcome(iterate, start, wire, available) for available in (False, True))
            if isinstance(searched, str):  # refused: alike
                assert closed_form == searched, (wire, searched)
                continue
            steps, searched = closed_form, searched
            assert steps > 0 and passes(steps) and (steps == 1 or not passes(steps - 1)), (wire, steps)
            low, high = _band(iterate, moved)
            crossovers = [s for s in range(max(1, low), high + 1) if passes(s) and (s == 1 or not passes(s - 1))]
            assert steps in crossovers and searched in crossovers, (wire, steps, searched, crossovers)
            compared += 1
            if len(crossovers) == 1:
                assert steps == searched
                alike += 1
    assert compared >= 100 and alike > 0, (compared, alike)


def test_the_search_decides_when_the_closed_form_s_check_fails(monkeypatch):
    """A contact estimate one step short of the least squeeze, checked by the
    whole test: it fails, and the search's squeeze is taken instead."""
    q, rng = parse_q_format("Q16.16"), np.random.default_rng(7)
    problem, iterate = next(_iterates(q, 4, 2900))
    wire = _squeezing_steps(problem, iterate, rng, 8)[0]
    start = iterate.words.copy()
    iterate.retarget(None, None, wire)
    closed_form, words = iterate.squeeze_steps, iterate.words.copy()
    monkeypatch.setattr(SqueezeRoots, "contact_least", lambda self, moved, contact, refuse: closed_form - 1)
    iterate.words = start
    iterate.retarget(None, None, wire)
    assert iterate.squeeze_searches == 1 and iterate.squeeze_steps == closed_form
    assert np.array_equal(iterate.words, words)
