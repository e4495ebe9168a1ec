# The compiled float kernels against the numpy reference: every method's iterates, the building blocks, no compiling in a tick.
import numba
import numpy as np
import pytest

from controller.grasp_model import GraspPlan, start_grasp
from controller.optim import cone, jit, kernels, solve
from controller.optim.compiled import Workspace, warm_up_solver
from controller.optim.costs import make_cost
from controller.optim.metric import constrained_gradient
from controller.optim.projection import AffineSet
from controller.optim.random_grasp import random_grasp

RELATIVE = 1e-12
#: 50 random grasps of N = 2..16 contacts (fixed seed).
RANDOM = [random_grasp(np.random.default_rng(9000 + index), 2 + index % 15) for index in range(50)]


def _relative(a, b) -> float:
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b))) / max(np.max(np.abs(b)), 1e-300))


def _assert_same_run(compiled, reference):
    assert (compiled.iterations, compiled.stopping_reason) == (reference.iterations, reference.stopping_reason)
    assert len(compiled.history) == len(reference.history)
    for ours, theirs in zip(compiled.history, reference.history):
        assert _relative(ours.forces, theirs.forces) <= RELATIVE
        assert abs(ours.cost - theirs.cost) <= RELATIVE * abs(theirs.cost)
        assert abs(ours.alpha - theirs.alpha) <= RELATIVE * max(abs(theirs.alpha), 1.0)


@pytest.mark.parametrize("cost", ["phi", "psi"])
def test_dikin_every_iterate_equals_the_reference_on_the_paper_example(paper, cost):
    _assert_same_run(solve(paper, cost, "dikin", kernel="compiled"), solve(paper, cost, "dikin", kernel="numpy"))


@pytest.mark.parametrize("cost", ["phi", "psi"])
def test_dikin_every_iterate_equals_the_reference_on_50_random_grasps(cost):
    for problem in RANDOM:
        _assert_same_run(solve(problem, cost, "dikin", kernel="compiled", max_iterations=200),
                         solve(problem, cost, "dikin", kernel="numpy", max_iterations=200))


@pytest.mark.parametrize("cost", ["phi", "psi"])
def test_newton_every_iterate_equals_the_reference_on_the_paper_example(paper, cost):
    _assert_same_run(solve(paper, cost, "newton", kernel="compiled"), solve(paper, cost, "newton", kernel="numpy"))


@pytest.mark.parametrize("cost", ["phi", "psi"])
def test_newton_every_iterate_equals_the_reference_on_50_random_grasps(cost):
    """Every iterate, step size and cost to 1e-12 (the reference sums its
    Hessian, its reduced system and its Cholesky in the kernel's order:
    they agree bit for bit here)."""
    for problem in RANDOM:
        _assert_same_run(solve(problem, cost, "newton", kernel="compiled", max_iterations=200),
                         solve(problem, cost, "newton", kernel="numpy", max_iterations=200))


@pytest.mark.parametrize("cost", ["phi", "psi"])
@pytest.mark.parametrize("form", ["reduced", "literal"])
def test_rec17_every_iterate_equals_the_reference(paper, cost, form):
    """(17) on the paper example (to the default tolerance) and on the random
    grasps (to 1e-6 or 150 iterations, the literal form up to N = 6: the
    numpy reference is slow): every iterate, step size and cost to 1e-12. (The
    reference sums its block products in a fixed order, cone.block_product,
    and both take the projection from BLAS, so they agree bit for bit here.)"""
    _assert_same_run(solve(paper, cost, "rec17", form=form, kernel="compiled"),
                     solve(paper, cost, "rec17", form=form, kernel="numpy"))
    for problem in RANDOM:
        if form == "literal" and problem.n_contacts > 6:
            continue
        options = {"form": form, "tolerance": 1e-6, "max_iterations": 150}
        _assert_same_run(solve(problem, cost, "rec17", kernel="compiled", **options),
                         solve(problem, cost, "rec17", kernel="numpy", **options))


@pytest.mark.parametrize("method, cost", [("flow14", "phi"), ("flow15", "phi"), ("flow16", "psi")])
def test_flows_every_iterate_equals_the_reference(paper, method, cost):
    """The flows with compiled right-hand sides and measures: every accepted
    point, step size and cost to 1e-12 (measured: to the bit) on the paper
    example and random grasps of 2 to 16 contacts (first 40 steps). A
    difference in the last bit of (13)'s least squares does not stay there:
    the step-size control reads it through the error estimate, a difference of
    nearly equal stages, and moved the points of a two-finger grasp by up to
    2e-10 in 40 steps. So the kernel makes numpy's BLAS calls: on a
    one-dimensional null space (two fingers) Q' rhs is a dot product, as
    numpy's matmul takes it, and Z is C-contiguous on both sides."""
    _assert_same_run(solve(paper, cost, method, kernel="compiled"), solve(paper, cost, method, kernel="numpy"))
    problems = RANDOM[::5]
    assert {problem.n_contacts for problem in problems} >= {2, 7, 12}
    for problem in problems:
        _assert_same_run(solve(problem, cost, method, kernel="compiled", max_iterations=40),
                         solve(problem, cost, method, kernel="numpy", max_iterations=40))


def _random_point(problem, rng):
    """Forces strictly inside the cones (not balanced), normal 1..5 N."""
    normal = rng.uniform(1.0, 5.0, problem.n_contacts)
    radius = 0.9 * problem.mu * normal * np.sqrt(rng.random(problem.n_contacts))
    angle = rng.uniform(0, 2 * np.pi, problem.n_contacts)
    return np.column_stack([normal, radius * np.cos(angle), radius * np.sin(angle)])


@pytest.mark.parametrize("cost", ["phi", "psi"])
def test_building_blocks_equal_the_reference(cost):
    rng = np.random.default_rng(4)
    for problem in RANDOM[:20]:
        objective = make_cost(cost, problem)
        affine = AffineSet(problem)
        workspace = Workspace(objective, affine)
        forces = _random_point(problem, rng)
        n = problem.n_contacts
        out = np.empty((n, 3, 3))
        kernels.inverse(forces, problem.mu, out)
        assert _relative(out, cone.inverse(forces, problem.mu)) <= RELATIVE
        for exponent in (0.5, -0.5):
            kernels.power(forces, problem.mu, exponent, out)
            assert _relative(out, cone.power(forces, problem.mu, exponent)) <= RELATIVE
        assert abs(workspace.value(forces) - objective.value(forces)) <= RELATIVE * abs(objective.value(forces))
        kernels.euclidean_gradient(forces, workspace.mu, workspace.wp, workspace.wi, workspace.inverse_barrier,
                                   workspace.p_inverse, out)
        assert _relative(out, objective.euclidean_gradient(forces)) <= RELATIVE
        theirs = constrained_gradient(objective, affine, forces)
        ours = workspace.measure(forces)
        assert _relative(ours.gradient, theirs.gradient) <= 1e-10  # a least-squares solution: QR's rounding
        for name in ("norm", "scale", "floor"):
            assert abs(getattr(ours, name) - getattr(theirs, name)) <= 1e-10 * abs(getattr(theirs, name))
        assert ours.norm_limit == theirs.norm_limit
        assert workspace.value(-forces) == np.inf == objective.value(-forces)


@pytest.mark.parametrize("cost", ["phi", "psi"])
def test_newton_building_blocks_equal_the_reference(cost):
    """kernels.cost_hessian and cholesky_solve against newton's, at random points."""
    from controller.optim import newton

    rng = np.random.default_rng(6)
    for problem in RANDOM[:20]:
        objective = make_cost(cost, problem)
        forces = _random_point(problem, rng)
        n = problem.n_contacts
        out = np.empty((n, 3, 3))
        kernels.cost_hessian(forces, problem.mu, np.ascontiguousarray(objective.wi), objective.inverse_barrier,
                             np.empty((n, 3, 3)), np.empty((n, 3, 3)), np.empty((n, 3, 3, 3)), np.empty((n, 3, 3, 3)),
                             out)
        assert _relative(out, newton.cost_hessian(objective, forces)) <= RELATIVE
        k = 3 * n - 6 if n > 2 else 1
        factor = rng.normal(size=(k, k))
        matrix = factor @ factor.T + np.eye(k)
        rhs = rng.normal(size=k)
        solution = np.empty(k)
        assert kernels.cholesky_solve(matrix.copy(), rhs, solution)
        assert _relative(solution, newton.cholesky_solve(matrix, rhs)) <= RELATIVE
    assert not kernels.cholesky_solve(np.diag([1.0, -1.0]), np.ones(2), np.empty(2))


def _dispatchers():
    from controller.fixedpoint import kernels as fixed_kernels

    return {f"{module.__name__}.{name}": value for module in (kernels, fixed_kernels)
            for name, value in vars(module).items() if isinstance(value, numba.core.registry.CPUDispatcher)}


def _signatures():
    return {name: tuple(dispatcher.signatures) for name, dispatcher in _dispatchers().items()}


@pytest.mark.parametrize("arith", ["float", "fixed"])
def test_no_kernel_compiles_after_the_plan_is_built(paper, paper_geometries, arith):
    """The grasp plan compiles (or loads) its kernels; the ticks after it,
    retargets included, add no compiled signature to any kernel: the first
    tick runs the same machine code as the rest."""
    plan = GraspPlan(paper_geometries, margin=0.01, arith=arith, kernel="compiled")
    warm_up_solver()
    grasp = start_grasp(plan, paper.external_wrench)
    before = _signatures()
    assert before[f"{kernels.__name__}.recursion_step"] or arith == "fixed"
    for tick in range(30):
        grasp.iterate()
        if arith == "float" and tick % 10 == 9:  # (fixed point retargets on wire integers)
            grasp.retarget(paper.external_wrench * (1 + 0.01 * tick))
    assert _signatures() == before


def test_solve_compiles_nothing_once_warm(paper):
    warm_up_solver()
    before = _signatures()
    for problem in [paper] + RANDOM[:5]:
        for method in ("rec17", "dikin", "newton"):
            for cost in ("phi", "psi"):
                solve(problem, cost, method, kernel="compiled", max_iterations=5)
    assert _signatures() == before


def test_a_kernel_that_cannot_be_cached_still_compiles(monkeypatch, capsys):
    """No writable cache location: numba's njit(cache=True) raises; the kernel
    compiles without a cache, and says so once."""
    real = numba.njit

    def no_locator(*args, **options):
        if options.get("cache"):
            raise RuntimeError("cannot cache function 'twice': no locator available for file 'x.py'")
        return real(*args, **options)

    monkeypatch.setattr(numba, "njit", no_locator)
    monkeypatch.setattr(jit, "caching", True)

    def twice(x):
        return 2.0 * x

    compiled = jit.kernel(twice)
    assert compiled(1.5) == 3.0 and not jit.caching
    assert "without a cache" in capsys.readouterr().err
    assert jit.kernel(twice)(2.0) == 4.0  # the next ones go straight to no cache


def test_a_one_contact_grasp_is_a_point_for_both_kernels():
    """N = 1: W has rank 3, the affine set is one point, V and the direction
    are zero (an empty least-squares system in the compiled kernel)."""
    problem = random_grasp(np.random.default_rng(0), 1)
    for method, cost in [("dikin", "phi"), ("dikin", "psi"), ("rec17", "phi"), ("flow15", "phi"), ("newton", "phi"),
                         ("newton", "psi")]:
        _assert_same_run(solve(problem, cost, method, kernel="compiled"), solve(problem, cost, method, kernel="numpy"))
