# PNG plots (matplotlib, Agg) of the report's data; every function takes JSON-ready data and a path.
"""Figures of the report. Each function draws from the data its runner
returned (never from a live object) and returns the path it wrote."""

from __future__ import annotations

from pathlib import Path

import numpy as np

DPI = 110


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(figure, path: Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    figure.tight_layout()
    figure.savefig(path, dpi=DPI)
    _pyplot().close(figure)
    return path


def paper_figure(figure_number: str, run: dict, path: Path) -> Path:
    """The paper's Figure 2, 3 or 4: (a) normal forces c_i1, (b) cost, (c) alpha per iteration."""
    plt = _pyplot()
    figure, (forces, cost, alpha) = plt.subplots(1, 3, figsize=(12, 3.6))
    normals = np.array(run["normal_forces_n"])
    iterations = np.arange(normals.shape[0])
    for contact in range(normals.shape[1]):
        forces.plot(iterations, normals[:, contact], marker=".", label=f"c_{contact + 1},1")
    forces.set(title="(a) normal forces c_i1", xlabel="iteration k", ylabel="N")
    forces.legend(fontsize=8)
    name = "Φ" if run["cost"] == "phi" else "Ψ"
    cost.plot(iterations, run["cost_values"], marker=".", color="tab:green")
    cost.set(title=f"(b) cost {name}", xlabel="iteration k")
    alpha.plot(iterations[1:], run["alpha"][1:], marker=".", color="tab:purple")
    alpha.set(title="(c) step size α_k", xlabel="iteration k")
    method = "recursion (17)" if run["method"] == "rec17" else ("Dikin (25)" if run["cost"] == "phi" else "Dikin (26)")
    figure.suptitle(f"Figure {figure_number}: {method} on the paper example, {run['iterations']} iterations "
                    f"to the stopping rule, {run['iterations_to_printed_optimum']} to the printed optimum")
    return _save(figure, path)


def flows_figure(flows: dict, path: Path) -> Path:
    """The flows (14), (15), (16): cost against accepted integration step, with the paper's counts."""
    plt = _pyplot()
    figure, axes = plt.subplots(1, 3, figsize=(12, 3.6))
    for axis, (equation, run) in zip(axes, flows.items()):
        axis.plot(np.arange(len(run["cost_values"])), run["cost_values"], marker=".", markersize=3)
        name = "Φ" if run["cost"] == "phi" else "Ψ"
        axis.set(title=f"flow ({equation}) on {name}: {run['iterations']} steps (paper {run['paper_steps']})",
                 xlabel="integration step", ylabel=name)
    return _save(figure, path)


def realtime_figure(series: dict, floor_us: dict | None, path: Path) -> Path:
    """A demo run: normal setpoints and cost over ticks, iterations per tick,
    and the histogram of due-to-sent latency with the deadline (one period)
    and, when given, the empty loop's wake-up latency p50 / p99 (µs)."""
    plt = _pyplot()
    figure, ((forces, cost), (iterations, latency)) = plt.subplots(2, 2, figsize=(12, 7))
    normals = np.array(series["normal_setpoints_n"], dtype=float).reshape(-1, len(series["fingers"]))
    for index, node in enumerate(series["fingers"]):
        forces.plot(series["setpoint_tick"], normals[:, index], label=f"finger {node}")
    forces.set(title="normal setpoints c_i1 sent", xlabel="tick", ylabel="N")
    forces.legend(fontsize=8)
    cost.plot(series["tick"], series["cost"], color="tab:green")
    cost.set(title="cost Φ of the iterate", xlabel="tick")
    cost.ticklabel_format(useOffset=False)
    iterations.step(series["tick"], series["iterations"], where="post", color="tab:orange")
    iterations.set(title="iterations of (17) per tick", xlabel="tick", ylabel="iterations")
    period_us = 1e6 / series["tick_hz"]
    latency.hist(series["response_us"], bins=60, color="tab:blue")
    latency.axvline(period_us, color="tab:red", label=f"deadline {period_us:.0f} µs")
    if floor_us:
        latency.axvline(floor_us["p50"], color="black", linestyle=":", label=f"empty loop p50 {floor_us['p50']:.0f} µs")
        latency.axvline(floor_us["p99"], color="black", linestyle="--", label=f"empty loop p99 {floor_us['p99']:.0f} µs")
    latency.set(title=f"due to setpoints sent, {series['tick_hz']:g} Hz", xlabel="µs", ylabel="ticks", yscale="log")
    latency.legend(fontsize=8)
    return _save(figure, path)


LP_LABELS = {"phi": "barrier Φ", "psi": "barrier Ψ", "lp4": "LP, 4-sided pyramid", "lp8": "LP, 8-sided pyramid"}


def lp_figure(comparison: dict, path: Path) -> Path:
    """Barrier optima against the friction LPs along the wrench trajectory."""
    plt = _pyplot()
    figure, axes = plt.subplots(2, 3, figsize=(14, 7.5))
    degrees = np.degrees(comparison["angles_rad"])
    methods = comparison["methods"]
    for axis, method in zip(axes[0], ("phi", "lp4", "lp8")):
        normals = np.array(methods[method]["forces"])[:, :, 0]
        for contact in range(normals.shape[1]):
            axis.plot(degrees, normals[:, contact], label=f"c_{contact + 1},1")
        axis.set(title=f"normal forces: {LP_LABELS[method]}", xlabel="wrench angle, degrees", ylabel="N")
        axis.legend(fontsize=8)
    total, margin, steps = axes[1]
    for method, entry in methods.items():
        total.plot(degrees, entry["total_normal_n"], label=LP_LABELS[method])
        margin.plot(degrees, entry["min_cone_margin_n"], label=LP_LABELS[method])
        step = np.abs(np.diff(np.array(entry["forces"]), axis=0)).max(axis=(1, 2))
        steps.plot(degrees[1:], step, label=LP_LABELS[method])
    total.set(title="total normal force", xlabel="wrench angle, degrees", ylabel="N")
    margin.set(title="smallest cone margin mu c_n - |c_t|", xlabel="wrench angle, degrees", ylabel="N")
    steps.set(title="largest force change from the previous point", xlabel="wrench angle, degrees", ylabel="N",
              yscale="log")
    for axis in (total, margin, steps):
        axis.legend(fontsize=8)
    figure.suptitle(f"paper wrench turned once about {comparison['axis']} in {len(degrees)} points")
    return _save(figure, path)


def scaling_figure(result: dict, cycles: dict[str, dict[int, float]], path: Path) -> Path:
    """Against N (log-log): the compiled kernels' wall time per iteration,
    the emulated 68040's cycles per iteration per clock (``cycles``: clock
    name -> N -> cycles, :func:`controller.results.scaling.cpu_cycles`) and
    the projector's memory; every N of the runs labelled once on each axis."""
    plt = _pyplot()
    from matplotlib.ticker import NullFormatter, NullLocator

    figure, (times, on_cpu, memory) = plt.subplots(1, 3, figsize=(14, 4))
    counts = result["contact_counts"]
    for label, series in result["variants"].items():
        power = f" (N^{series['time_power']:.2f})" if "time_power" in series else ""
        times.loglog(counts, np.array(series["iteration_s"]) * 1e6, marker="o", label=label + power)
        if any(series["projector_bytes"]):
            memory.loglog(counts, np.array(series["projector_bytes"]) / 1024, marker="o", label=label)
    for clock, by_n in cycles.items():
        on_cpu.loglog(sorted(by_n), [by_n[n] for n in sorted(by_n)], marker="o", label=f"rec17 fixed point, {clock}")
    times.set(title="wall time per iteration, compiled kernel (this machine)", xlabel="contacts N", ylabel="µs")
    on_cpu.set(title="cycles per iteration on the emulated MC68040", xlabel="contacts N", ylabel="cycles")
    memory.set(title="precomputed Q-bar", xlabel="contacts N", ylabel="KiB")
    for axis, ticks in ((times, counts), (on_cpu, sorted({n for by_n in cycles.values() for n in by_n})),
                        (memory, counts)):
        axis.set_xticks(ticks, [str(n) for n in ticks])
        axis.xaxis.set_minor_locator(NullLocator())
        axis.xaxis.set_minor_formatter(NullFormatter())
        axis.legend(fontsize=8)
    return _save(figure, path)


def bus_load_figure(sweep: dict, path: Path) -> Path:
    """Worst-case bus load against tick rate, per bitrate and finger count."""
    plt = _pyplot()
    bitrates = sorted({curve["bitrate"] for curve in sweep["curves"].values()})
    figure, axes = plt.subplots(1, len(bitrates), figsize=(6 * len(bitrates), 4), squeeze=False)
    for axis, bitrate in zip(axes[0], bitrates):
        for curve in sweep["curves"].values():
            if curve["bitrate"] == bitrate:
                axis.plot(sweep["tick_rates_hz"], np.array(curve["load"]) * 100, label=f"{curve['fingers']} fingers")
        for level, style in zip(sweep["lines"], (":", "--")):
            axis.axhline(level * 100, color="tab:red", linestyle=style, label=f"{level:.0%}")
        axis.set(title=f"{bitrate / 1e6:g} Mbit/s", xlabel="tick rate, Hz", ylabel="bus load, %", ylim=(0, 150))
        axis.legend(fontsize=8)
    return _save(figure, path)
