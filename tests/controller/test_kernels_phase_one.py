# Phase I's compiled Newton steps against the numpy reference: the same points, the same infeasible verdicts.
from dataclasses import replace

import numpy as np
import pytest

from controller.optim import InfeasibleGraspError, load_grasp, numpy_lapack, phase_one
from controller.optim.compiled import warm_up_solver
from controller.optim.kernels import numpy_sum
from controller.optim.phase_one import strictly_feasible_forces
from controller.optim.projection import AffineSet
from controller.optim.random_grasp import random_grasp
from controller.optim.solve import starting_point
from tests.conftest import STRESS_FILES
from tests.controller.stress_grasps import edge_cases, stress_cases
from tests.controller.test_kernels import RANDOM, _signatures

RELATIVE = 1e-12
#: The stress families and the edge cases down to margins of 1e-10 (next to the edge the
#: kernel's Cholesky fails now and then: those steps take the reference's SVD fallback).
CASES = ([(f"{case.family}-{case.name}", case.problem) for case in stress_cases()]
         + [(case.name, case.problem) for case in edge_cases((1e-8, -1e-8, 1e-10, -1e-10))])

pytestmark = pytest.mark.skipif(not numpy_lapack.available(), reason="numpy's BLAS and LAPACK not found")


def _phase_one(problem, kernel):
    """(forces, None) or (None, the InfeasibleGraspError's message)."""
    try:
        affine = AffineSet(problem)
    except InfeasibleGraspError as error:  # outside W's range: refused before phase I
        return None, str(error)
    try:
        return strictly_feasible_forces(affine, kernel), None
    except InfeasibleGraspError as error:
        return None, str(error)


def _assert_same(problem):
    """The compiled phase I gives the reference's point (to 1e-12; measured: to the bit) or its
    error, word for word; returns whether the grasp is feasible."""
    ours, our_error = _phase_one(problem, "compiled")
    theirs, their_error = _phase_one(problem, "numpy")
    assert our_error == their_error
    if theirs is None:
        return False
    assert np.max(np.abs(ours - theirs)) <= RELATIVE * np.max(np.abs(theirs))
    return True


def test_the_paper_example(paper_path):
    problem = load_grasp(paper_path)
    ours = strictly_feasible_forces(AffineSet(problem), "compiled")
    np.testing.assert_array_equal(ours, strictly_feasible_forces(AffineSet(problem), "numpy"))


def test_50_random_grasps_of_2_to_16_contacts():
    assert {problem.n_contacts for problem in RANDOM} == set(range(2, 17))
    assert all(_assert_same(problem) for problem in RANDOM)


@pytest.mark.parametrize("path", STRESS_FILES, ids=lambda path: path.stem)
def test_the_stress_grasp_files(path):
    _assert_same(load_grasp(path))


def test_every_stress_case_with_the_same_verdicts(monkeypatch):
    """Feasible and infeasible cases alike, and the SVD fallback is taken on some of them."""
    fallbacks = []
    reference = phase_one._newton_step
    monkeypatch.setattr(phase_one, "_newton_step", lambda *arguments: fallbacks.append(1) or reference(*arguments))
    verdicts = []
    for _, problem in CASES:
        fallbacks.clear()
        _phase_one(problem, "compiled")
        taken = len(fallbacks)  # (the numpy run's calls come after)
        verdicts.append((_assert_same(problem), taken))
    assert any(feasible for feasible, _ in verdicts) and not all(feasible for feasible, _ in verdicts)
    assert any(taken for _, taken in verdicts), "no case took the SVD fallback"


def test_the_compiled_path_is_selected_by_the_kernel(monkeypatch, paper):
    """kernel numpy never builds the compiled centring; starting_point passes its kernel on."""
    affine = AffineSet(paper)
    problem = replace(paper, initial_forces=None)
    compiled = starting_point(problem, affine, "compiled")

    def refuse(*arguments):
        raise AssertionError("the compiled centring was used")

    monkeypatch.setattr(phase_one._CompiledCentring, "centre", refuse)
    np.testing.assert_array_equal(starting_point(problem, affine, "numpy"), compiled)
    with pytest.raises(AssertionError, match="compiled centring"):
        starting_point(problem, affine, "compiled")


def test_no_phase_one_kernel_compiles_after_the_warm_up():
    warm_up_solver()
    before = _signatures()
    for contacts in (2, 5, 16):
        strictly_feasible_forces(AffineSet(random_grasp(np.random.default_rng(contacts), contacts)), "compiled")
    assert _signatures() == before


def test_numpy_sum_is_numpys_pairwise_sum():
    rng = np.random.default_rng(3)
    for count in range(0, 481):
        values = rng.normal(size=count) * np.exp(5 * rng.normal(size=count))
        assert numpy_sum(values, count) == np.sum(values), count
