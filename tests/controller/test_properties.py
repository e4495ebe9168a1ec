# Properties over random grasps (hypothesis): feasibility and balance of every iterate, monotone cost, typed errors.
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from controller.optim import InfeasibleGraspError, cone, solve
from controller.optim.compiled import KERNELS
from controller.optim.grasp import Contact, GraspProblem, build_grasp_matrix
from controller.optim.random_grasp import random_grasp

SETTINGS = settings(max_examples=25, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow])
RECURSIONS = st.sampled_from([("rec17", "phi"), ("rec17", "psi"), ("dikin", "phi"), ("dikin", "psi")])


@pytest.mark.parametrize("kernel", KERNELS)
@SETTINGS
@given(seed=st.integers(0, 2 ** 32 - 1), n_contacts=st.integers(2, 8), pair=RECURSIONS)
def test_every_iterate_balances_the_wrench_inside_the_cones(seed, n_contacts, pair, kernel):
    problem = random_grasp(np.random.default_rng(seed), n_contacts)
    method, cost = pair
    result = solve(problem, cost, method, max_iterations=300, kernel=kernel)
    scale = max(1.0, np.max(np.abs(problem.external_wrench)))
    for record in result.history:
        assert cone.is_strictly_feasible(record.forces, problem.mu)
        residual = problem.grasp_matrix @ record.forces.ravel() + problem.external_wrench
        assert np.max(np.abs(residual)) <= 1e-9 * scale
    costs = [record.cost for record in result.history]
    assert all(later <= earlier for earlier, later in zip(costs, costs[1:]))
    assert abs(costs[-1] - result.cost) <= 1e-9 * abs(result.cost)


def _pushing_contact(rng):
    """A contact whose normal has a y-component >= 0.3 and whose friction is
    too low for any force in its cone to have a negative y-component."""
    normal = rng.normal(size=3)
    normal[1] = 0.0
    normal = normal / np.linalg.norm(normal) * np.sqrt(1 - rng.uniform(0.3, 1.0) ** 2)
    normal[1] = np.sqrt(1 - normal @ normal)
    tangent1 = np.cross(normal, rng.normal(size=3))
    tangent1 /= np.linalg.norm(tangent1)
    tangent2 = np.cross(normal, tangent1)
    mu = min(1.0, 0.9 * normal[1] / max(np.hypot(tangent1[1], tangent2[1]), 1e-12))
    return Contact(rng.uniform(-0.05, 0.05, 3), normal, tangent1, tangent2, mu)


@SETTINGS
@given(seed=st.integers(0, 2 ** 32 - 1), n_contacts=st.integers(3, 8),
       pull=st.floats(0.01, 100.0), cost=st.sampled_from(["phi", "psi"]))
def test_a_wrench_no_grasp_force_can_balance_is_a_typed_error(seed, n_contacts, pull, cost):
    """Any force in these cones gives W c a y-component >= sum c1 (n_y - mu |t_y|)
    > 0, so a wrench that needs a -y contact force cannot be balanced."""
    rng = np.random.default_rng(seed)
    contacts = tuple(_pushing_contact(rng) for _ in range(n_contacts))
    mu = np.array([contact.mu for contact in contacts])
    wrench = np.zeros(6)
    wrench[1] = pull  # W c = -f_ext needs a y-force of -pull
    blocks = np.tile(np.eye(3), (n_contacts, 1, 1))
    infeasible = GraspProblem(build_grasp_matrix(contacts), mu, wrench, blocks, blocks, None, contacts)
    with pytest.raises(InfeasibleGraspError):
        solve(infeasible, cost, "dikin")
