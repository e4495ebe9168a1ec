# Time, flops and projector memory of one iteration against the number of fingers N, with fitted powers.
"""Scaling of one warm-started iteration with the number of contacts.

For N = 2..16 (random grasps, fixed seeds): the median wall time (s) of one
iteration of the reduced and the literal (17) and of the reduced Dikin
recursion, their modelled flops (:mod:`controller.budget`) and the bytes of
the precomputed projector (the Dikin recursion has none: it rebuilds its
projection every step). The growth is summarised by the least-squares
slope of log(time) and log(flops) against log(N) over N >= 4, where the
work, not Python's per-call overhead, dominates.
"""

from __future__ import annotations

import time

import numpy as np

from ..budget import dikin_iteration_flops, iteration_flops, literal_iteration_flops
from ..optim.costs import make_cost
from ..optim.dikin import DikinRecursion
from ..optim.iteration import iterate
from ..optim.projection import AffineSet
from ..optim.random_grasp import random_grasp
from ..optim.recursion import ProjectedGradientRecursion
from ..optim.solve import starting_point

CONTACT_COUNTS = (2, 3, 4, 6, 8, 12, 16)
#: (label, recursion class, projector form, flop model)
VARIANTS = (("rec17 reduced", ProjectedGradientRecursion, "reduced", iteration_flops),
            ("rec17 literal", ProjectedGradientRecursion, "literal", literal_iteration_flops),
            ("dikin reduced", DikinRecursion, "reduced", dikin_iteration_flops))
FIT_FROM_N = 4
WARM_ITERATIONS = 10


def time_iteration(problem, recursion_class, form: str, repeats: int) -> dict:
    """Median wall time (s) of one iteration on Phi from the point that
    WARM_ITERATIONS reduced (17) iterations reach (the same for every
    variant, and not yet converged), the projector's bytes and its build
    time (s)."""
    cost = make_cost("phi", problem)
    affine = AffineSet(problem)
    build = time.perf_counter()
    recursion = recursion_class(cost, affine, form)
    build = time.perf_counter() - build
    warm_up = ProjectedGradientRecursion(cost, affine, "reduced")
    warm = iterate(warm_up.step, cost, affine, starting_point(problem, affine), tolerance=0.0,
                   max_iterations=WARM_ITERATIONS, method="warm-up").forces.reshape(-1, 3)
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        gradient = cost.euclidean_gradient(warm)
        recursion.step(warm, gradient, cost.force_gradient(warm))
        samples.append(time.perf_counter() - start)
    projector = getattr(recursion, "projector", None)
    return {"iteration_s": float(np.median(samples)), "build_s": build,
            "projector_bytes": 0 if projector is None else int(projector.nbytes)}


def fitted_power(counts, values) -> float:
    """Least-squares slope of log(values) against log(counts) for counts >= FIT_FROM_N."""
    counts, values = np.asarray(counts, float), np.asarray(values, float)
    keep = counts >= FIT_FROM_N
    return float(np.polyfit(np.log(counts[keep]), np.log(values[keep]), 1)[0])


def scaling(counts=CONTACT_COUNTS, repeats: int = 200, progress=None) -> dict:
    """Per-variant series over ``counts`` and their fitted powers (JSON-ready)."""
    result = {"contact_counts": list(counts), "repeats": repeats, "variants": {}}
    for label, recursion_class, form, flops in VARIANTS:
        series = {"iteration_s": [], "flops": [], "projector_bytes": [], "build_s": [],
                  "precomputed_projector": recursion_class is ProjectedGradientRecursion}
        for count in counts:
            if progress:
                progress(f"scaling: {label} N={count}")
            problem = random_grasp(np.random.default_rng(2000 + count), count)
            measured = time_iteration(problem, recursion_class, form, repeats if count < 12 else max(5, repeats // 10))
            for key in ("iteration_s", "projector_bytes", "build_s"):
                series[key].append(measured[key])
            series["flops"].append(flops(count))
        if len(counts) >= 2 and sum(count >= FIT_FROM_N for count in counts) >= 2:
            series["time_power"] = fitted_power(counts, series["iteration_s"])
            series["flops_power"] = fitted_power(counts, series["flops"])
        result["variants"][label] = series
    return result
