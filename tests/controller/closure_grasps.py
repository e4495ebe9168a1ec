# Seeded random force-closure grasps of 4 and 5 contacts (mu 0.3-0.9), on which rec17 used to stop "stalled".
"""The suite of issue 33: independent random grasps (one generator seed
each, :func:`controller.optim.random_grasp.random_grasp`) of 4 or 5 contacts
with friction coefficients in [0.3, 0.9] and the controller's scalar
weights (Wp = I, Wi = 0.5 I), kept only when they have force closure (an
internal force ``W e = 0`` strictly inside every cone, found by phase I on
the zero wrench)."""

from __future__ import annotations

import dataclasses

import numpy as np

from controller.optim.errors import InfeasibleGraspError
from controller.optim.phase_one import strictly_feasible_forces
from controller.optim.projection import AffineSet
from controller.optim.random_grasp import random_grasp

#: The seed of the first grasp; grasp k comes from the k-th seed after it that gives force closure.
FIRST_SEED = 33_000
#: How many grasps the suite holds.
SIZE = 49


def has_force_closure(problem) -> bool:
    """Whether some internal force is strictly inside every cone."""
    unloaded = dataclasses.replace(problem, external_wrench=np.zeros(6))
    try:
        strictly_feasible_forces(AffineSet(unloaded), kernel="numpy")
    except InfeasibleGraspError:
        return False
    return True


def closure_grasp(seed: int):
    """The grasp of one seed (4 or 5 contacts, mu in [0.3, 0.9]), or None without force closure."""
    rng = np.random.default_rng(seed)
    problem = random_grasp(rng, int(rng.integers(4, 6)), mu_range=(0.3, 0.9), scalar_weights=True)
    return problem if has_force_closure(problem) else None


def closure_suite(size: int = SIZE) -> list[tuple[int, object]]:
    """(seed, grasp) for the first ``size`` seeds from FIRST_SEED with force closure."""
    suite, seed = [], FIRST_SEED
    while len(suite) < size:
        problem = closure_grasp(seed)
        if problem is not None:
            suite.append((seed, problem))
        seed += 1
    return suite
