# What the controller may send: setpoints rounded to the wire and checked; the status frame's fault flags.
"""Setpoint validity and fault flags.

A setpoint goes on the bus only after rounding to the wire resolution (the
DBC's scale) and a check of the rounded values: finite, inside the friction
cone with the configured margin, within the force limits. The checked
numbers are exactly the numbers sent.
"""

from __future__ import annotations

import enum

import numpy as np

from hand_protocol import database

from .optim.compiled import setpoint_problem_found


class Fault(enum.IntFlag):
    """Bits of ControllerStatus.faults."""

    STALE_NODE = 1          # a finger's state missing for stale_ticks
    STALE_WRENCH = 2        # the wrench missing for stale_ticks
    FRAME_ERROR = 4         # bad CRC, counter, DLC, unknown id or range this tick
    INFEASIBLE_WRENCH = 8   # the grasp cannot balance the wrench (or a setpoint failed its check)
    NODE_FAULT = 16         # a finger in fault, emergency, or not operational
    BUS_ERROR = 32          # a send failed (bus error, bus-off)
    REGRASP = 64            # a new grasp is being prepared
    SAFE_STATE = 128        # a fault outlasted hold_ticks: safe grip or release
    AUTH = 256              # a frame refused by authentication this tick, or a node's EMCY saying it refused one
    ACTUATOR_LIMIT = 512    # a finger saturated or slipping for actuator_fault_ticks: it cannot follow its setpoints


def wire_resolution_n() -> float:
    """The setpoint force resolution on the wire, N (DBC scale)."""
    message = database().get_message_by_name("FINGER_1_SETPOINT")
    return max(signal.scale for signal in message.signals if signal.name.startswith("Setpoint"))


def quantize(setpoints: np.ndarray, resolution: float) -> np.ndarray:
    """Setpoints (N, 3) rounded to the wire resolution (N)."""
    return np.round(setpoints / resolution) * resolution


def setpoint_problems(setpoints: np.ndarray, mu: np.ndarray, margin: float, max_normal: float,
                      max_tangential: float, *, kernel: str = "numpy") -> list[str]:
    """Why setpoints (N, 3) in N may not be sent; empty when they may.

    kernel "compiled" (the tick's): a compiled pass/fail test first
    (:func:`compiled.setpoint_problem_found`, the same tests in the same
    arithmetic, compiled when the held grasp is made); the list below, the
    reference, is built only when it fails, so the messages are the same.
    """
    if kernel == "compiled" and not setpoint_problem_found(setpoints, mu, margin, max_normal, max_tangential):
        return []
    problems = []
    if not np.all(np.isfinite(setpoints)):
        return ["non-finite setpoint"]
    margins = mu * setpoints[:, 0] - np.hypot(setpoints[:, 1], setpoints[:, 2])
    for index in np.flatnonzero(margins < margin - 1e-12):
        problems.append(f"finger {index}: cone margin {margins[index]:.4f} N < {margin} N")
    for index in np.flatnonzero(setpoints[:, 0] > max_normal):
        problems.append(f"finger {index}: normal {setpoints[index, 0]:.3f} N > {max_normal} N")
    for index in np.flatnonzero(np.abs(setpoints[:, 1:]).max(axis=1) > max_tangential):
        problems.append(f"finger {index}: tangential force above {max_tangential} N")
    return problems
