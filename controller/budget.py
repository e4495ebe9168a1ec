# The embedded budget: flops of one (17) iteration and the iteration cap they allow on an MC68040.
"""A model of the target hand computer.

The paper ran (17) on a 25 MHz MC68040 in 5 ms per optimization. The
default sustained rate, 3.5 MFLOPS, is the figure usually quoted for that
part's on-chip FPU at 25 MHz; no primary source could be retrieved here, so
it is a parameter (``--target-mflops``) and every report states it.

Flops of one reduced (17) iteration at N contacts, counted from the code
(one multiply or add or divide = 1, a square root = 1):

* gradient: per contact the adjugate inverse (20), ``P^-1 Wi P^-1`` (two 3x3
  products, 90), the adjoint to force coordinates (6): 116 N;
* projection by the precomputed 3N x 3N Q-bar: 2 (3N)^2 = 18 N^2;
* line search set-up: per contact two 3x3 quadratic forms for J and K (60)
  and the closed-form eigenvalues (12): 72 N;
* line search: 6 Newton steps of 24 flops per contact: 144 N;
* update: 6 N.

Flops of one reduced Dikin iteration (25)/(26), which rebuilds its
projection every step because the metric (8) moves with P:

* gradient as above: 116 N;
* metric blocks: ``P^-1 E_k P^-1`` for the 3 basis blocks (six 3x3
  products, 270) and their adjoints (18), then the 3x3 inverse of each
  metric block (45): 333 N;
* metric projector ``M^-1 - M^-1 C' (C M^-1 C')^-1 C M^-1`` with C (6, 3N),
  as the code forms it densely: ``C M^-1`` 108 N^2, ``(C M^-1) C'`` 216 N,
  the 6x6 factorisation 144 and its solve for 3N columns 216 N, the outer
  product 108 N^2, the subtraction 9 N^2; applied to the gradient 18 N^2;
* normalisation 6 N, then the same line search and update as (17):
  72 N + 144 N + 6 N.
"""

from __future__ import annotations

import math

PAPER_OPTIMIZATION_S = 5e-3
NEWTON_STEPS = 6


#: The same flops split by kind (per contact; the projection is 9 N^2 of
#: each): modelled from the code, not counted. The fixed-point path's
#: operations are counted exactly by its ALU.
FLOAT_SPLIT_PER_CONTACT = {
    "gradient": {"multiplies": 63, "divides": 6, "adds": 47},
    "line set-up": {"multiplies": 40, "divides": 4, "adds": 28},
    "line search": {"multiplies": 12 * NEWTON_STEPS, "divides": 2 * NEWTON_STEPS, "adds": 10 * NEWTON_STEPS},
    "update": {"multiplies": 3, "divides": 0, "adds": 3},
}


def float_operations(n_contacts: int) -> dict[str, int]:
    """Multiplies, divides and adds of one reduced float (17) iteration
    (they sum to :func:`iteration_flops`)."""
    totals = {"multiplies": 9 * n_contacts ** 2, "divides": 0, "adds": 9 * n_contacts ** 2}
    for stage in FLOAT_SPLIT_PER_CONTACT.values():
        for kind, count in stage.items():
            totals[kind] += count * n_contacts
    return totals


def iteration_flops(n_contacts: int) -> int:
    """Floating-point operations of one reduced (17) iteration."""
    return (116 + 72 + 24 * NEWTON_STEPS + 6) * n_contacts + 18 * n_contacts ** 2


def literal_iteration_flops(n_contacts: int) -> int:
    """The same with the literal n^2 x n^2 Q-bar product instead of 3N x 3N."""
    return iteration_flops(n_contacts) - 18 * n_contacts ** 2 + 2 * (9 * n_contacts ** 2) ** 2


def dikin_iteration_flops(n_contacts: int) -> int:
    """Floating-point operations of one reduced Dikin iteration."""
    return (116 + 333 + 216 + 216 + 6 + 72 + 24 * NEWTON_STEPS + 6) * n_contacts + 243 * n_contacts ** 2 + 144


def modelled_time_s(n_contacts: int, iterations: int, mflops: float, flops=iteration_flops) -> float:
    """Modelled target time (s) of ``iterations`` iterations whose flops
    per iteration are ``flops(n_contacts)`` (default: reduced (17))."""
    return iterations * flops(n_contacts) / (mflops * 1e6)


def auto_iterations(n_contacts: int, period_s: float, compute_share: float, mflops: float) -> int:
    """Iterations per tick that fit ``compute_share`` of the period (s) on
    the target; at least 1."""
    per_iteration = modelled_time_s(n_contacts, 1, mflops)
    return max(1, math.floor(compute_share * period_s / per_iteration))
