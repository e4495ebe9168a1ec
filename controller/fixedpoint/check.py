# The setpoint check in integers, on the wire integers sent: cone with margin and the force limits, conservative.
"""The integer twin of :func:`controller.safety.setpoint_problems` that the
emulated 68040 runs (:file:`controller/m68k/stages.c`, bit-identical to
:meth:`IntegerSetpointCheck.codes`).

A setpoint is three wire integers ``k`` meaning ``k * r`` N (r the wire's
resolution, the same for the three signals). The constants are rounded
toward refusal: mu down to ``2**-MU_BITS``, the margin up to
``r * 2**-MARGIN_BITS`` N, the limits down to whole wire steps (and to at
most ``LIMIT_STEPS``, far above any 16-bit signal, so that every square
below fits 64 bits). Per contact, with ``A = floor(mu' k1 / 2**(MU_BITS -
MARGIN_BITS)) - margin'`` (units ``r * 2**-MARGIN_BITS`` N):

* cone: ``A >= 0`` and ``A**2 >= (k2**2 + k3**2) * 2**(2 MARGIN_BITS)``
  (a passing A of 2**31 or more passes without its square);
* normal: ``k1 <= max_normal'``; tangential: ``|k2|, |k3| <= max_tangential'``.

Each is exact in integers, so a setpoint passes only when the real numbers
``mu c1 - |ct| >= margin``, ``c1 <= max_normal`` and ``|ct_i| <=
max_tangential`` hold. It refuses more than the float64 check only within
the constants' rounding: about ``c1 * 2**-MU_BITS + r * 2**-MARGIN_BITS`` N
of the margin, one wire step of a limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from fractions import Fraction
from typing import Sequence

import numpy as np

#: Fraction bits of mu (rounded down): mu below 128 fits a 32-bit word.
MU_BITS = 24
#: Fraction bits of a wire step in the margin (rounded up) and the cone test.
MARGIN_BITS = 6
#: The largest limit in wire steps (2**24 - 1): squares of two such sums stay below 2**63.
LIMIT_STEPS = (1 << 24) - 1
#: A contact's failed tests, or-ed into its code (0: it passes).
CONE, NORMAL, TANGENTIAL = 1, 2, 4


@dataclass(frozen=True)
class SetpointLimits:
    """What a setpoint must satisfy: ``mu c1 - |ct| >= cone_margin_n``,
    ``c1 <= max_normal_n``, ``|ct_i| <= max_tangential_n`` (all N)."""

    cone_margin_n: float
    max_normal_n: float
    max_tangential_n: float


#: ControllerConfig's defaults.
DEFAULT_LIMITS = SetpointLimits(0.01, 25.0, 25.0)


class IntegerSetpointCheck:
    """The check of one grasp's setpoints as integers: mu (N,) the contacts'
    friction coefficients, ``limits``, scales: the wire steps (N) of the
    normal and the two tangential signals (exact decimals,
    :func:`hand_protocol.wire_scales`), which must be equal."""

    def __init__(self, mu: np.ndarray, limits: SetpointLimits, scales: Sequence[Fraction]):
        if len(set(scales)) != 1:
            raise ValueError(f"integer setpoint check: the setpoint signals need one scale, got {list(scales)}")
        resolution = scales[0]
        mu = np.asarray(mu, float)
        if np.any(mu <= 0) or np.any(mu >= 1 << (31 - MU_BITS)):
            raise ValueError(f"integer setpoint check: mu must be in (0, {1 << (31 - MU_BITS)}), got {mu.tolist()}")
        self.mu = np.array([math.floor(Fraction(value) * (1 << MU_BITS)) for value in mu], np.int64)
        self.margin = math.ceil(Fraction(limits.cone_margin_n) / resolution * (1 << MARGIN_BITS))
        if not 0 <= self.margin <= np.iinfo(np.int32).max:
            raise ValueError(f"integer setpoint check: cone margin {limits.cone_margin_n} N is out of range")
        self.max_normal, self.max_tangential = (min(LIMIT_STEPS, math.floor(Fraction(limit) / resolution))
                                                for limit in (limits.max_normal_n, limits.max_tangential_n))

    def codes(self, wire: np.ndarray) -> np.ndarray:
        """Per contact (N,): 0 when setpoint wire integers ``wire`` (N, 3)
        pass; else NORMAL | TANGENTIAL of the limits they exceed, or CONE
        when within the limits but not inside the cone by the margin."""
        codes = []
        for mu, (normal, first, second) in zip(self.mu.tolist(), np.asarray(wire, np.int64).tolist()):
            code = (NORMAL if normal > self.max_normal else 0) | (
                TANGENTIAL if max(abs(first), abs(second)) > self.max_tangential else 0)
            if not code:  # |k| below 2**24: the squares below fit 64 bits
                reduced = ((mu * normal) >> (MU_BITS - MARGIN_BITS)) - self.margin
                squares = (first * first + second * second) << (2 * MARGIN_BITS)
                if reduced < 0 or (reduced < 1 << 31 and reduced * reduced < squares):
                    code = CONE
            codes.append(code)
        return np.array(codes, np.int64)
