# Wall time of one compiled iteration and projector memory against the number of fingers N, with fitted powers.
"""Scaling of one warm-started iteration with the number of contacts.

For N = 2..16 (random grasps, fixed seeds): the median wall time (s) of one
iteration of the compiled (numba) kernels the tick and the solvers run, the
reduced and the literal (17) (:class:`CompiledRecursion`) and the reduced
Dikin recursion (:class:`CompiledDikin`, its constrained gradient and step),
and the bytes of the precomputed projector (the Dikin recursion has none:
it rebuilds its projection every step). The growth is summarised by the
least-squares slope of log(time) against log(N) over N >= 4. The hand
computer's side, cycles per iteration on the emulated 68040 against N, is
``bench m68k``'s (the report's ``m68k`` section), plotted beside these.
"""

from __future__ import annotations

import time

import numpy as np

from ..optim.compiled import CompiledDikin, CompiledRecursion, Workspace
from ..optim.costs import make_cost
from ..optim.iteration import iterate
from ..optim.projection import AffineSet
from ..optim.random_grasp import random_grasp
from ..optim.recursion import ProjectedGradientRecursion
from ..optim.solve import starting_point

CONTACT_COUNTS = (2, 3, 4, 6, 8, 12, 16)
#: (label, compiled recursion class, projector form)
VARIANTS = (("rec17 reduced", CompiledRecursion, "reduced"),
            ("rec17 literal", CompiledRecursion, "literal"),
            ("dikin reduced", CompiledDikin, "reduced"))
FIT_FROM_N = 4
WARM_ITERATIONS = 10


def time_iteration(problem, recursion_class, form: str, repeats: int) -> dict:
    """Median wall time (s) of one iteration of ``recursion_class`` (a
    compiled one, or a numpy reference: ``bench solver`` times those) on Phi
    from the point that WARM_ITERATIONS reduced (17) iterations reach (the
    same for every variant, and not yet converged), the projector's bytes
    and its build time (s; a compiled kernel compiled or loaded before)."""
    cost = make_cost("phi", problem)
    affine = AffineSet(problem)
    compiled = issubclass(recursion_class, (CompiledRecursion, CompiledDikin))
    workspace = Workspace(cost, affine) if compiled else None
    arguments = (cost, affine, form) + ((workspace,) if compiled else ())
    if compiled:
        recursion_class(*arguments)  # compiled or loaded from the cache, not timed
    build = time.perf_counter()
    recursion = recursion_class(*arguments)
    build = time.perf_counter() - build
    warm_up = ProjectedGradientRecursion(cost, affine, "reduced")
    warm = iterate(warm_up.step, cost, affine, starting_point(problem, affine), tolerance=0.0,
                   max_iterations=WARM_ITERATIONS, method="warm-up").forces.reshape(-1, 3)
    warm, candidate = np.ascontiguousarray(warm, float), np.empty_like(warm)
    samples = []
    for _ in range(repeats):
        start = time.perf_counter()
        if isinstance(recursion, CompiledDikin):
            recursion.advance(warm, candidate, workspace.measure(warm))
        elif isinstance(recursion, CompiledRecursion):
            recursion.advance(warm, candidate)
        else:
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
    result = {"contact_counts": list(counts), "repeats": repeats, "kernel": "compiled", "variants": {}}
    for label, recursion_class, form in VARIANTS:
        series = {"iteration_s": [], "projector_bytes": [], "build_s": [],
                  "precomputed_projector": recursion_class is CompiledRecursion}
        for count in counts:
            if progress:
                progress(f"scaling: {label} N={count}")
            problem = random_grasp(np.random.default_rng(2000 + count), count)
            measured = time_iteration(problem, recursion_class, form, repeats if count < 12 else max(5, repeats // 10))
            for key in ("iteration_s", "projector_bytes", "build_s"):
                series[key].append(measured[key])
        if len(counts) >= 2 and sum(count >= FIT_FROM_N for count in counts) >= 2:
            series["time_power"] = fitted_power(counts, series["iteration_s"])
        result["variants"][label] = series
    return result


def cpu_cycles(m68k: dict) -> dict[str, dict[int, float]]:
    """The emulated 68040's cycles per iteration by N from ``bench m68k``'s
    summary, per clock: "Musashi" (``cycles_per_iteration``) and, when the
    summary has it, "MC68040 UM" (``um_cycles_per_iteration``, the User's
    Manual's times with the cache model); the paper example's entry is not an N."""
    clocks = {"Musashi": "cycles_per_iteration", "MC68040 UM": "um_cycles_per_iteration"}
    return {name: {int(n): cycles for n, cycles in m68k[key].items() if str(n).isdigit()}
            for name, key in clocks.items() if key in m68k}
