# `python -m controller report`: run everything, draw the PNGs, write summary.json and summary.md.
"""The report folder: ``summary.json`` (everything measured), ``summary.md``
(the readable summary with the results table) and one PNG per plot."""

from __future__ import annotations

import json
from pathlib import Path

from .collect import ReportOptions, collect
from .figures import bus_load_figure, flows_figure, lp_figure, paper_figure, realtime_figure, scaling_figure
from .scaling import cpu_cycles
from .summary import render, results_table


def draw(results: dict, directory: Path) -> dict[str, str]:
    """Every plot of ``results`` into ``directory``; returns section key -> file name."""
    paths = {f"figure_{figure}": paper_figure(figure, run, directory / f"figure_{figure}.png")
             for figure, run in results["paper"]["figures"].items()}
    paths["flows"] = flows_figure(results["paper"]["flows"], directory / "flows.png")
    for key, profile, name in (("realtime", "250 Hz classic", "realtime_250hz.png"),
                               ("realtime_1khz", "1 kHz FD", "realtime_1khz.png")):
        if profile in results["loop_series"]:
            paths[key] = realtime_figure(results["loop_series"][profile], results["loops"][profile]["empty"]["jitter_us"],
                                         directory / name)
    paths["lp"] = lp_figure(results["lp_comparison"], directory / "lp_comparison.png")
    paths["scaling"] = scaling_figure(results["scaling"], cpu_cycles(results["m68k"]), directory / "scaling.png")
    paths["bus_load"] = bus_load_figure(results["bus_load"], directory / "bus_load.png")
    return {key: path.name for key, path in paths.items()}


def write_report(options: ReportOptions, out: str | Path) -> dict:
    """Run, draw and write the report into ``out``; returns the results."""
    directory = Path(out)
    directory.mkdir(parents=True, exist_ok=True)
    results = collect(options)
    plots = draw(results, directory)
    command = options.command(str(out))
    results["command"] = command
    results["plots"] = plots
    (directory / "summary.json").write_text(json.dumps(results, indent=1))
    (directory / "summary.md").write_text(render(results, command, plots))
    print(results_table(results))
    print(f"report: {directory / 'summary.md'}, {directory / 'summary.json'}, {len(plots)} plots")
    return results
