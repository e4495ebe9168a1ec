# The tick's compiled retarget, squeeze and setpoint check against their numpy references.
import dataclasses

import numpy as np
import pytest

from controller.arithmetic import FloatIterate
from controller.grasp_model import GraspPlan, start_grasp
from controller.optim import InfeasibleGraspError, numpy_lapack
from controller.optim.compiled import CompiledRecursion, CompiledRetarget, setpoint_problem_found
from controller.optim.costs import make_cost
from controller.optim.grasp import Contact, GraspProblem, build_grasp_matrix
from controller.optim.phase_one import strictly_feasible_forces
from controller.optim.projection import AffineSet
from controller.optim.random_grasp import random_grasp
from controller.optim.recursion import ProjectedGradientRecursion
from controller.safety import quantize, setpoint_problems, wire_resolution_n
from tests.controller.test_kernels import _signatures

pytestmark = pytest.mark.skipif(not numpy_lapack.available(), reason="numpy's BLAS not found")

MARGIN = 0.01
MAX_NORMAL, MAX_TANGENTIAL = 25.0, 15.0


def _iterates(problem, internal):
    """The same iterate twice, on the compiled recursion and on the numpy reference."""
    cost, affine = make_cost("phi", problem), AffineSet(problem)
    forces = strictly_feasible_forces(affine, "numpy")
    compiled = FloatIterate(cost, affine, CompiledRecursion(cost, affine), forces, internal, MARGIN)
    reference = FloatIterate(cost, affine, ProjectedGradientRecursion(cost, affine), forces.copy(), internal, MARGIN)
    assert compiled.retargeting is not None and reference.retargeting is None
    return compiled, reference


def _internal_force(problem):
    """As the grasp plan's: unit mean normal force; None without force closure."""
    try:
        internal = strictly_feasible_forces(AffineSet(dataclasses.replace(problem, external_wrench=np.zeros(6))))
    except InfeasibleGraspError:
        return None
    return internal / np.mean(internal[:, 0])


def _retarget(state, old, new):
    """None, or the InfeasibleGraspError's message."""
    try:
        state.retarget(old, new, None)
    except InfeasibleGraspError as error:
        return str(error)
    return None


def _outcomes(compiled, reference, wrench, changes):
    """Retarget both along ``changes`` (wrench steps); every outcome and iterate the same, to the
    bit. Returns the counts of (plain shifts, squeezes, refusals)."""
    counts = [0, 0, 0]
    for change in changes:
        new = wrench + change
        shifted = reference.forces + reference.affine.shift(wrench, new)
        error = _retarget(compiled, wrench, new)
        assert error == _retarget(reference, wrench, new)
        np.testing.assert_array_equal(compiled.forces, reference.forces)  # refused: both unchanged
        counts[2 if error else (0 if reference._inside(shifted) else 1)] += 1
        if error is None:
            wrench = new
        np.testing.assert_array_equal(compiled.squeezed(1.5), reference.squeezed(1.5))
    return counts


def test_retargets_on_random_grasps_equal_the_reference():
    """Small wrench changes (a plain shift), large ones (a squeeze) and huge ones (refused: more
    than 1e6 N of squeeze) on grasps of 3 to 16 contacts (with force closure or without)."""
    totals, closures = np.zeros(3, int), 0
    for seed in range(20):
        rng = np.random.default_rng(500 + seed)
        problem = random_grasp(rng, 3 + seed % 14)
        internal = _internal_force(problem)
        closures += internal is not None
        compiled, reference = _iterates(problem, internal)
        scale = np.linalg.norm(problem.external_wrench)
        changes = [scale * factor * rng.normal(size=6) for factor in (0.001, 0.01, 0.3, 1.0, 3.0, 1e9) * 3]
        totals += _outcomes(compiled, reference, problem.external_wrench, changes)
    assert np.all(totals > 0) and closures >= 10, (totals, closures)


def _one_sided_grasp(wrench):
    """Three fingers all pushing along +y: no internal force."""
    contacts = tuple(Contact(np.array(position), np.array([0.0, 1.0, 0.0]), np.array([1.0, 0.0, 0.0]),
                             np.array([0.0, 0.0, 1.0]), 0.5)
                     for position in ([-0.05, -0.02, 0.0], [0.05, -0.02, 0.03], [0.0, -0.02, -0.04]))
    blocks = np.tile(np.eye(3), (3, 1, 1))
    return GraspProblem(build_grasp_matrix(contacts), np.full(3, 0.5), np.array(wrench, float), blocks, blocks,
                        None, contacts, "one-sided")


def test_without_an_internal_force_the_same_refusal():
    problem = _one_sided_grasp([0.0, -3.0, 0.0, 0.0, 0.0, 0.0])
    compiled, reference = _iterates(problem, None)
    pull = np.array([0.0, 6.0, 0.0, 0.0, 0.0, 0.0])  # (-3 + 6) pushes the object +y: no force can
    counts = _outcomes(compiled, reference, problem.external_wrench, [0.01 * pull, pull, -0.5 * pull])
    assert counts[2] >= 1
    assert compiled.squeezed(2.0) is compiled.forces  # no internal force: the iterate


def test_squeeze_search_codes():
    problem = random_grasp(np.random.default_rng(7), 4)
    affine = AffineSet(problem)
    internal = _internal_force(problem)
    retarget = CompiledRetarget(affine, problem.mu, internal, MARGIN)
    forces = strictly_feasible_forces(affine, "numpy")
    assert retarget.retarget(forces, problem.external_wrench, problem.external_wrench) == 0
    before = forces.copy()
    assert retarget.retarget(forces, problem.external_wrench, 1e9 * np.ones(6)) == CompiledRetarget.NONE
    np.testing.assert_array_equal(forces, before)
    steps = retarget.retarget(forces, problem.external_wrench, problem.external_wrench + 50.0 * np.ones(6))
    assert steps > 0


def _setpoint_cases(rng):
    """Random setpoints (N, 3) N with mu (N,): inside, outside, on the margin's boundary (to the
    last bit either side), non-finite and over either force limit."""
    for _ in range(300):
        n = int(rng.integers(1, 9))
        mu = rng.uniform(0.2, 1.2, n)
        normal = rng.uniform(-1.0, 30.0, n)
        angle = rng.uniform(0, 2 * np.pi, n)
        radius = np.abs(mu * normal) * rng.uniform(0.0, 1.3, n)
        setpoints = np.column_stack([normal, radius * np.cos(angle), radius * np.sin(angle)])
        yield setpoints, mu
        boundary = setpoints.copy()  # tangential force on the margin: mu c1 - |t| = margin - 1e-12
        boundary[:, 0] = np.abs(boundary[:, 0]) + 1.0
        radius = mu * boundary[:, 0] - (MARGIN - 1e-12)
        boundary[:, 1], boundary[:, 2] = radius * np.cos(angle), radius * np.sin(angle)
        for direction in (-np.inf, np.inf):
            nudged = boundary.copy()
            nudged[:, 1] = np.nextafter(nudged[:, 1], direction)
            yield nudged, mu
        yield quantize(boundary, wire_resolution_n()), mu
        broken = boundary.copy()
        broken[rng.integers(n), rng.integers(3)] = rng.choice([np.nan, np.inf, -np.inf])
        yield broken, mu
        limits = boundary.copy()
        limits[rng.integers(n), 0] = MAX_NORMAL * rng.choice([1.0, np.nextafter(1.0, 2.0), 1.5])
        yield limits, mu
        limits = boundary.copy()
        limits[rng.integers(n), 1 + rng.integers(2)] = MAX_TANGENTIAL * rng.choice([-1.5, 1.0, np.nextafter(1.0, 2.0)])
        yield limits, mu


def test_setpoint_check_agrees_with_setpoint_problems():
    rng = np.random.default_rng(11)
    passed = failed = 0
    for setpoints, mu in _setpoint_cases(rng):
        problems = setpoint_problems(setpoints, mu, MARGIN, MAX_NORMAL, MAX_TANGENTIAL)
        assert setpoint_problem_found(setpoints, mu, MARGIN, MAX_NORMAL, MAX_TANGENTIAL) == bool(problems)
        assert setpoint_problems(setpoints, mu, MARGIN, MAX_NORMAL, MAX_TANGENTIAL, kernel="compiled") == problems
        passed, failed = passed + (not problems), failed + bool(problems)
    assert passed > 100 and failed > 100


def test_no_kernel_compiles_in_the_ticks(paper, paper_geometries):
    """After the plan and the held grasp are made, ticks with retargets (squeezes included),
    safe squeezes and setpoint checks (limits given as ints too) add no compiled signature.
    (In a process that compiled them before, this shows that the tick's arguments keep their
    types; tests/controller/test_kernels.py covers the plan's own warm-up.)"""
    plan = GraspPlan(paper_geometries, margin=MARGIN, kernel="compiled")
    grasp = start_grasp(plan, paper.external_wrench)
    assert grasp.state.retargeting is not None
    codes = []
    retarget = grasp.state.retargeting.retarget
    grasp.state.retargeting.retarget = lambda *arguments: codes.append(retarget(*arguments)) or codes[-1]
    before = _signatures()
    for tick in range(40):
        grasp.iterate()
        if tick % 5 == 4:
            grasp.retarget(paper.external_wrench * (1 + 0.5 * tick))
        rounded = quantize(grasp.setpoints(), wire_resolution_n())
        setpoint_problems(rounded, plan.mu, MARGIN, 25, 25, kernel="compiled")
        squeezed = quantize(grasp.squeezed(1), wire_resolution_n())
        setpoint_problems(squeezed, plan.mu, MARGIN, 25.0, 15, kernel="compiled")
    assert _signatures() == before
    assert any(code > 0 for code in codes), codes  # some retargets squeezed
