# Random feasible grasps for tests and benchmarks, from a seeded generator.
"""Random grasps of an ellipsoidal object.

Contacts lie on an ellipsoid (semi-axes 3 to 10 cm) with inward normals,
randomly turned (and sometimes left-handed) tangent frames, mu in [0.3, 1]
(or a given range),
random symmetric positive definite weight blocks, and an external wrench
``-W c`` for forces c drawn strictly inside the cones, so the grasp can
always balance it.
"""

from __future__ import annotations

import numpy as np

from .grasp import Contact, GraspProblem, build_grasp_matrix


def random_spd_blocks(rng: np.random.Generator, count: int, low: float, high: float) -> np.ndarray:
    """(count, 3, 3) symmetric positive definite blocks, eigenvalues in [low, high]."""
    rotations = np.linalg.qr(rng.normal(size=(count, 3, 3)))[0]
    eigenvalues = rng.uniform(low, high, size=(count, 3))
    return rotations @ (eigenvalues[:, :, None] * np.swapaxes(rotations, 1, 2))


def random_contact(rng: np.random.Generator, axes: np.ndarray, mu_range: tuple[float, float] = (0.3, 1.0)) -> Contact:
    """A contact on the ellipsoid with semi-axes ``axes`` (3,), m, friction drawn from ``mu_range``."""
    direction = rng.normal(size=3)
    position = axes * direction / np.linalg.norm(direction)
    normal = -position / axes ** 2
    normal /= np.linalg.norm(normal)
    helper = np.eye(3)[np.argmin(np.abs(normal))]
    first = np.cross(normal, helper)
    first /= np.linalg.norm(first)
    second = np.cross(normal, first)
    angle = rng.uniform(0, 2 * np.pi)
    tangent1 = np.cos(angle) * first + np.sin(angle) * second
    tangent2 = np.cross(normal, tangent1) * (1 if rng.random() < 0.5 else -1)
    return Contact(position, normal, tangent1, tangent2, float(rng.uniform(*mu_range)))


def random_grasp(rng: np.random.Generator, n_contacts: int, *, scalar_weights: bool = False,
                 mu_range: tuple[float, float] = (0.3, 1.0)) -> GraspProblem:
    """A feasible random grasp with ``n_contacts`` contacts, friction
    coefficients drawn from ``mu_range`` and no start point."""
    axes = rng.uniform(0.03, 0.10, size=3)
    contacts = tuple(random_contact(rng, axes, mu_range) for _ in range(n_contacts))
    mu = np.array([contact.mu for contact in contacts])
    normal = rng.uniform(1.0, 10.0, size=n_contacts)
    radius = 0.8 * mu * normal * np.sqrt(rng.random(n_contacts))
    angle = rng.uniform(0, 2 * np.pi, size=n_contacts)
    forces = np.column_stack([normal, radius * np.cos(angle), radius * np.sin(angle)]).ravel()
    grasp_matrix = build_grasp_matrix(contacts)
    if scalar_weights:
        wp = np.tile(np.eye(3), (n_contacts, 1, 1))
        wi = np.tile(0.5 * np.eye(3), (n_contacts, 1, 1))
    else:
        wp = random_spd_blocks(rng, n_contacts, 0.5, 2.0)
        wi = random_spd_blocks(rng, n_contacts, 0.2, 1.0)
    return GraspProblem(grasp_matrix, mu, -grasp_matrix @ forces, wp, wi, None, contacts,
                        f"random-{n_contacts}")
