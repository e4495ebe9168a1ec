# The embedding (3) of Coulomb friction cones as positive definite 3x3 blocks.
"""Friction cones as positive definite matrices, Lemma 1 and equation (3).

Contact i with forces (c1, c2, c3) in N and friction coefficient mu maps to

    P_i = [[mu c1, 0, c2], [0, mu c1, c3], [c2, c3, mu c1]]            # (3)

whose eigenvalues are a, a - r, a + r with a = mu c1 and r = |(c2, c3)|, so
P_i > 0 exactly when mu c1 > r (the open cone). Everything here is
vectorised over contacts: ``forces`` is (N, 3), blocks are (N, 3, 3).

The map c -> P is linear, ``P_i = c1 E1 + c2 E2 + c3 E3`` with
``E1 = mu I``, ``E2 = e1 e3' + e3 e1'``, ``E3 = e2 e3' + e3 e2'``;
:func:`force_gradient` is its adjoint (a gradient in P to a gradient in c).
"""

from __future__ import annotations

import numpy as np


def embed(forces: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """Blocks P_i (N, 3, 3) of (3) for forces (N, 3) in N."""
    a = mu * forces[:, 0]
    blocks = np.zeros((forces.shape[0], 3, 3))
    blocks[:, 0, 0] = blocks[:, 1, 1] = blocks[:, 2, 2] = a
    blocks[:, 0, 2] = blocks[:, 2, 0] = forces[:, 1]
    blocks[:, 1, 2] = blocks[:, 2, 1] = forces[:, 2]
    return blocks


def forces_of(blocks: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """Forces (N, 3) in N read back from structured blocks (N, 3, 3)."""
    return np.stack([blocks[:, 0, 0] / mu, blocks[:, 0, 2], blocks[:, 1, 2]], axis=1)


def cone_margin(forces: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """Friction cone margin ``mu c1 - |(c2, c3)|`` per contact (N,), in N;
    positive strictly inside the cone."""
    return mu * forces[:, 0] - np.hypot(forces[:, 1], forces[:, 2])


def is_strictly_feasible(forces: np.ndarray, mu: np.ndarray) -> bool:
    """True when every contact is strictly inside its cone (P > 0)."""
    return bool(np.all(cone_margin(forces, mu) > 0))


def inverse(forces: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """Blocks of P^-1 (N, 3, 3) in closed form (adjugate over determinant);
    forces (N, 3) must be strictly inside their cones."""
    a = mu * forces[:, 0]
    x, y = forces[:, 1], forces[:, 2]
    determinant = a * (a * a - x * x - y * y)
    adjugate = np.empty((forces.shape[0], 3, 3))
    adjugate[:, 0, 0] = a * a - y * y
    adjugate[:, 1, 1] = a * a - x * x
    adjugate[:, 2, 2] = a * a
    adjugate[:, 0, 1] = adjugate[:, 1, 0] = x * y
    adjugate[:, 0, 2] = adjugate[:, 2, 0] = -a * x
    adjugate[:, 1, 2] = adjugate[:, 2, 1] = -a * y
    return adjugate / determinant[:, None, None]


def block_product(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    """``left @ right`` per block (N, 3, 3), each entry summed in the fixed
    order ``(l0 r0 + l1 r1) + l2 r2``: elementwise operations only, so the
    compiled kernels (:mod:`kernels`) reproduce it bit for bit, which a BLAS
    product (its own order, fused multiply-adds) would not allow."""
    return (left[:, :, 0, None] * right[:, None, 0, :] + left[:, :, 1, None] * right[:, None, 1, :]
            + left[:, :, 2, None] * right[:, None, 2, :])


def log_det(forces: np.ndarray, mu: np.ndarray) -> float:
    """``log det P`` summed over contacts; -inf outside the open cones."""
    a = mu * forces[:, 0]
    radial = a * a - forces[:, 1] ** 2 - forces[:, 2] ** 2
    if np.any(a <= 0) or np.any(radial <= 0):
        return -np.inf
    return float(np.sum(np.log(a) + np.log(radial)))


def force_gradient(blocks: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """Adjoint of the embedding: ``<M_i, E_j>`` per contact (N, 3) for
    symmetric blocks M (N, 3, 3), i.e. a gradient in P to a gradient in c."""
    gradient = np.empty((blocks.shape[0], 3))
    gradient[:, 0] = mu * (blocks[:, 0, 0] + blocks[:, 1, 1] + blocks[:, 2, 2])
    gradient[:, 1] = blocks[:, 0, 2] + blocks[:, 2, 0]
    gradient[:, 2] = blocks[:, 1, 2] + blocks[:, 2, 1]
    return gradient


def frobenius_metric(mu: np.ndarray) -> np.ndarray:
    """Diagonal (3N,) of the Gram matrix ``<E_j, E_k>`` (Frobenius inner
    product of vec(P)): (3 mu^2, 2, 2) per contact."""
    return np.column_stack([3 * mu * mu, np.full_like(mu, 2.0), np.full_like(mu, 2.0)]).ravel()


def power(forces: np.ndarray, mu: np.ndarray, exponent: float) -> np.ndarray:
    """Blocks P^exponent (N, 3, 3) for forces (N, 3) strictly inside their
    cones, from the closed-form eigenvectors of (3): P = a I + S has
    eigenvalue a on (u2, -u1, 0) and a +- r on (u1, u2, +-1) / sqrt(2), with
    r = |(c2, c3)| and u = (c2, c3) / r (any unit u when r = 0). No inverse
    and no iteration, so P^(1/2) and P^(-1/2) are accurate next to the
    boundary too (to the rounding of a - r)."""
    a = mu * forces[:, 0]
    radius = np.hypot(forces[:, 1], forces[:, 2])
    tangential = radius > 0
    u1 = np.where(tangential, forces[:, 1] / np.where(tangential, radius, 1.0), 1.0)
    u2 = np.where(tangential, forces[:, 2] / np.where(tangential, radius, 1.0), 0.0)
    zero, half = np.zeros_like(a), np.sqrt(0.5)
    vectors = (np.stack([u2, -u1, zero], axis=1), half * np.stack([u1, u2, np.ones_like(a)], axis=1),
               half * np.stack([u1, u2, -np.ones_like(a)], axis=1))
    return sum(_power_of(value, exponent)[:, None, None] * vector[:, :, None] * vector[:, None, :]
               for value, vector in zip((a, a + radius, a - radius), vectors))


def _power_of(values: np.ndarray, exponent: float) -> np.ndarray:
    """``values ** exponent``, the square roots (exponent +-1/2) from np.sqrt:
    correctly rounded wherever it runs, where numpy's vectorised pow may
    differ in the last bit from libm's (and so from the compiled kernels)."""
    if exponent == 0.5:
        return np.sqrt(values)
    if exponent == -0.5:
        return 1.0 / np.sqrt(values)
    return values ** exponent


def whitened_basis(inverse_root: np.ndarray, mu: np.ndarray) -> np.ndarray:
    """Blocks (N, 3, 3, 3) ``P^-1/2 E_k P^-1/2`` for k = 1, 2, 3 (axis 1),
    given ``inverse_root`` = P^-1/2 (N, 3, 3): the force directions in the
    whitened coordinates where the metric (8) is the Frobenius product,
    ``g(P; E(d), E(e)) = <sum_k d_k B_k, sum_k e_k B_k>_F``."""
    first, second, third = (inverse_root[:, :, j] for j in range(3))  # the columns of P^-1/2

    def symmetric_outer(left: np.ndarray, right: np.ndarray) -> np.ndarray:
        return left[:, :, None] * right[:, None, :] + right[:, :, None] * left[:, None, :]

    return np.stack([mu[:, None, None] * block_product(inverse_root, inverse_root), symmetric_outer(first, third),
                     symmetric_outer(second, third)], axis=1)
