# Barrier optima against the friction-pyramid LP along a slowly rotating wrench.
"""The paper's argument against linear programming, measured.

The trajectory turns the paper example's external wrench (force and torque
alike) once about an axis of the object frame, in ``points`` equal steps.
At every point: the Phi and Psi optima (Dikin recursions (25), (26) to the
default tolerance) and the least-total-normal-force LPs with 4- and 8-sided
inscribed pyramids (:mod:`friction_lp`). For each method: the normal forces
c_i1 (N), the total normal force (N), the smallest cone margin
``mu c_n - |c_t|`` (N), and the largest change of any force between
neighbouring points (N), which shows the LP's jumps against the barrier's
continuity. The largest step's interval is then halved BISECTIONS times:
where the optimum is continuous the change shrinks with the interval, where
the method jumps it stays.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..optim import GraspProblem, solve
from ..optim.cone import cone_margin
from .friction_lp import solve_friction_lp

METHODS = ("phi", "psi", "lp4", "lp8")
DEFAULT_AXIS = (1.0, 1.0, 1.0)
#: Halvings of the largest step's interval that tell a jump from a steep stretch.
BISECTIONS = 8


def rotation(axis, angle_rad: float) -> np.ndarray:
    """The (3, 3) rotation by ``angle_rad`` about ``axis`` (Rodrigues)."""
    unit = np.asarray(axis, float) / np.linalg.norm(axis)
    cross = np.array([[0.0, -unit[2], unit[1]], [unit[2], 0.0, -unit[0]], [-unit[1], unit[0], 0.0]])
    return np.eye(3) + np.sin(angle_rad) * cross + (1.0 - np.cos(angle_rad)) * cross @ cross


def rotated(wrench: np.ndarray, axis, angle_rad: float) -> np.ndarray:
    """The wrench (6,) with its force and its torque turned by ``angle_rad`` about ``axis``."""
    turn = rotation(axis, angle_rad)
    return np.concatenate([turn @ wrench[:3], turn @ wrench[3:]])


def wrench_trajectory(wrench: np.ndarray, points: int, axis=DEFAULT_AXIS) -> tuple[np.ndarray, np.ndarray]:
    """Angles (points,) in rad over one turn and the rotated wrenches (points, 6)."""
    angles = np.linspace(0.0, 2.0 * np.pi, points)
    return angles, np.array([rotated(wrench, axis, angle) for angle in angles])


def _optimum(problem: GraspProblem, method: str) -> np.ndarray:
    if method.startswith("lp"):
        return solve_friction_lp(problem, int(method[2:]))
    return solve(problem, method, "dikin").forces.reshape(-1, 3)


def compare_along_trajectory(problem: GraspProblem, points: int = 121, axis=DEFAULT_AXIS,
                             progress=None) -> dict:
    """Every method's optimum at every point of the trajectory (JSON-ready)."""
    angles, wrenches = wrench_trajectory(problem.external_wrench, points, axis)
    forces = {method: [] for method in METHODS}
    for index, wrench in enumerate(wrenches):
        if progress:
            progress(f"LP comparison: point {index + 1}/{points}")
        moved = replace(problem, external_wrench=wrench, initial_forces=None)
        for method in METHODS:
            forces[method].append(_optimum(moved, method))
    result = {"axis": list(map(float, axis)), "angles_rad": angles.tolist(), "wrenches": wrenches.tolist(),
              "bisections": BISECTIONS, "methods": {}}
    for method, values in forces.items():
        array = np.array(values)
        margins = np.array([cone_margin(each, problem.mu).min() for each in array])
        steps = np.abs(np.diff(array, axis=0)).max(axis=(1, 2))
        result["methods"][method] = {
            "forces": array.tolist(),
            "total_normal_n": array[:, :, 0].sum(axis=1).tolist(),
            "min_cone_margin_n": margins.tolist(),
            "largest_step_n": float(steps.max()),
            "refined_largest_step_n": refined_largest_step(problem, method, angles, array, axis),
            "median_step_n": float(np.median(steps)),
            "mean_total_normal_n": float(array[:, :, 0].sum(axis=1).mean()),
            "smallest_margin_n": float(margins.min()),
        }
    return result


def refined_largest_step(problem: GraspProblem, method: str, angles: np.ndarray, forces: np.ndarray,
                         axis=DEFAULT_AXIS, bisections: int = BISECTIONS) -> float:
    """The force change (N) left across the largest step after halving that
    angle interval ``bisections`` times (following the larger half each
    time): it shrinks like the interval where the optimum is continuous and
    stays where the method jumps."""
    steps = np.abs(np.diff(forces, axis=0)).max(axis=(1, 2))
    index = int(np.argmax(steps))
    low, high = angles[index], angles[index + 1]
    low_forces, high_forces = forces[index], forces[index + 1]
    for _ in range(bisections):
        middle = 0.5 * (low + high)
        moved = replace(problem, external_wrench=rotated(problem.external_wrench, axis, middle), initial_forces=None)
        middle_forces = _optimum(moved, method)
        if np.abs(middle_forces - low_forces).max() >= np.abs(high_forces - middle_forces).max():
            high, high_forces = middle, middle_forces
        else:
            low, low_forces = middle, middle_forces
    return float(np.abs(high_forces - low_forces).max())
