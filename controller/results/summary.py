# The report's Markdown summary, rendered only from the collected results (every number from a run).
"""Markdown of a report: the results table, then one section per plot with
the numbers behind it and the command that reproduces it; and the short
table of the README, drawn from the same results."""

from __future__ import annotations

from .figures import LP_LABELS
from .scaling import cpu_cycles

SOLVE_COMMAND = "python -m controller solve controller/grasps/paper_example.json --cost {cost} --method {method}"
PAPER_COUNTS = {"rec17/phi": "none given", "dikin/phi": "3-7", "dikin/psi": "3-7"}
SHORT_SOLVE_METHODS = ("dikin", "newton", "rec17")


def _ms(seconds: float) -> str:
    return f"{seconds * 1e3:.3f} ms"


def _us(microseconds: float) -> str:
    return f"{microseconds:.0f} µs"


def _solve_rows(results: dict) -> list[str]:
    case = results["solver"]
    rows = []
    for name, entry in case["methods"].items():
        method, cost = name.split("/")
        clarabel = case["clarabel"][cost]
        median = entry["time_s"]["median"]
        rows.append(f"| solve time, {name}, paper example (median of {results['options']['runs']}) | {_ms(median)}: "
                    f"{median / clarabel['solver_s']['median']:.2f}x Clarabel solver-only, "
                    f"{median / clarabel['total_s']['median']:.2f}x cvxpy + Clarabel total | "
                    f"Clarabel {cost}: {_ms(clarabel['solver_s']['median'])} solver-only, "
                    f"{_ms(clarabel['total_s']['median'])} total | "
                    f"`python -m controller bench solver --runs {results['options']['runs']}` |")
    return rows


def _iteration_rows(results: dict) -> list[str]:
    paper = results["paper"]
    rows = []
    for figure, run in paper["figures"].items():
        name = f"{run['method']}/{run['cost']}"
        rows.append(f"| iterations, {name} (Figure {figure}) | {run['iterations']} to stationarity "
                    f"{paper['stop_tolerance']:g}, {run['iterations_to_printed_optimum']} to the printed optimum "
                    f"(±{paper['tolerance_n']:g} N) | paper: {PAPER_COUNTS[name]} | "
                    f"`{SOLVE_COMMAND.format(cost=run['cost'], method=run['method'])}` |")
    for equation, run in paper["flows"].items():
        rows.append(f"| integration steps, flow ({equation}) on {run['cost']} | {run['iterations']} to stationarity "
                    f"{paper['stop_tolerance']:g}, {run['iterations_to_printed_optimum']} to the printed optimum | "
                    f"paper: {run['paper_steps']} | `{SOLVE_COMMAND.format(cost=run['cost'], method=run['method'])}` |")
    target = paper.get("newton_target", {})
    for cost, run in paper.get("newton", {}).items():
        rows.append(f"| iterations, newton/{cost} (beyond the paper) | {run['iterations']} to stationarity "
                    f"{paper['stop_tolerance']:g}, {run['iterations_to_target_stationarity']} to "
                    f"{target['stationarity']:g}, {run['iterations_to_printed_optimum']} to the printed optimum "
                    f"(±{paper['tolerance_n']:g} N) | paper: none; target: at most {target['iterations']} to "
                    f"{target['stationarity']:g} | `{SOLVE_COMMAND.format(cost=cost, method='newton')}` |")
    return rows


def _loop_rows(results: dict) -> list[str]:
    rows = []
    for profile, entry in results["loops"].items():
        if "demo" not in entry:
            rows.append(f"| tick loop {profile} | refused: {entry['refused']} | | |")
            continue
        demo, empty = entry["demo"], entry["empty"]
        response = results["loop_series"][profile]["response_us"]
        ordered = sorted(response)
        p99 = ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))]
        rows.append(f"| tick loop {profile}, {results['loop_scenario']}, {demo['ticks']} ticks, "
                    f"K = {demo['iterations_per_tick']} | overruns "
                    f"{demo['overrun_rate']:.2%}; due to sent p99 {_us(p99)}, max {_us(max(response))}; "
                    f"tick p99 {_us(demo['latency_us']['tick']['p99'])}, compute p99 "
                    f"{_us(demo['latency_us']['compute']['p99'])}; frames past their window "
                    f"{demo['missed_frames']:.2%} | empty loop: overruns "
                    f"{empty['overrun_rate']:.2%}, wake-up p99 {_us(empty['jitter_us']['p99'])}, max "
                    f"{_us(empty['jitter_us']['max'])}; deadline {_us(1e6 / entry['tick_hz'])} | "
                    f"`python -m controller bench loop --duration {results['options']['loop_duration_s']:g} "
                    f"--scenario {results['loop_scenario']} --profile '{profile}'` |")
    return rows


def _m68k_rows(results: dict) -> list[str]:
    """The emulated 68040's measured cycles."""
    m68k = results["m68k"]
    paper = m68k["paper"]
    ticks = ", ".join(f"K = {tick['iterations']}: {tick['ms_at_25mhz']:.1f} ms" for tick in m68k["ticks"])
    return [f"| emulated MC68040 at 25 MHz, one (17) iteration, paper example, Musashi's count "
            f"(User's Manual times) | {paper['cycles_per_iteration']:.0f} cycles = "
            f"{paper['ms_per_iteration_at_25mhz']:.2f} ms ({paper['um_cycles_per_iteration']:.0f} cycles = "
            f"{paper['um_ms_per_iteration_at_25mhz']:.2f} ms) "
            f"({'bit-identical' if m68k['identical_to_fixed'] else 'NOT identical'} to the Python fixed point); "
            f"ticks {ticks}; {paper['iterations_in_5_ms']} ({paper['um_iterations_in_5_ms']}) iteration(s) fit "
            f"{_ms(m68k['paper_optimization_s'])} | "
            f"paper: {_ms(m68k['paper_optimization_s'])} per optimization "
            f"| `python -m controller bench m68k` |"]


def results_table(results: dict) -> str:
    """The results table (Markdown)."""
    lines = ["| measure | this machine | reference | command |", "| --- | --- | --- | --- |"]
    lines += _solve_rows(results) + _iteration_rows(results) + _loop_rows(results) + _m68k_rows(results)
    return "\n".join(lines)


def _joined(values, spec: str) -> str:
    return " / ".join(format(value, spec) for value in values)


def _short_solve_rows(results: dict) -> list[str]:
    """One row per method that solves both costs: median solve time (ms) and its ratio to Clarabel's solver."""
    case = results["solver"]
    rows = []
    for method in SHORT_SOLVE_METHODS:
        names = [name for name in case["methods"] if name.split("/")[0] == method]
        if not names:
            continue
        costs = [name.split("/")[1] for name in names]
        times = [case["methods"][name]["time_s"]["median"] for name in names]
        ratios = [time / case["clarabel"][cost]["solver_s"]["median"] for time, cost in zip(times, costs)]
        rows.append(f"| solve, paper example, {method} {' / '.join(costs)} (median of {results['options']['runs']}) | "
                    f"{_joined([time * 1e3 for time in times], '.3f')} ms | "
                    f"{' / '.join(f'{ratio:.2f}x' for ratio in ratios)} Clarabel solver-only |")
    return rows


def _short_count_rows(results: dict) -> list[str]:
    """Iterations of the paper's Figures, integration steps of its flows, Newton's iterations to its target."""
    paper = results["paper"]
    figures, flows = paper["figures"], paper["flows"]
    rows = [f"| iterations to stationarity {paper['stop_tolerance']:g}, Figures {' / '.join(figures)} "
            f"({', '.join(run['method'] + '/' + run['cost'] for run in figures.values())}) | "
            f"{_joined([run['iterations'] for run in figures.values()], 'd')} | "
            f"paper: {' / '.join(PAPER_COUNTS[run['method'] + '/' + run['cost']] for run in figures.values())} |",
            f"| integration steps, flows ({') / ('.join(flows)}) | "
            f"{_joined([run['iterations'] for run in flows.values()], 'd')} | "
            f"paper: {_joined([run['paper_steps'] for run in flows.values()], 'd')} |"]
    newton, target = paper.get("newton", {}), paper.get("newton_target", {})
    if newton:
        rows.append(f"| iterations, newton {' / '.join(newton)} to {target['stationarity']:g} | "
                    f"{_joined([run['iterations_to_target_stationarity'] for run in newton.values()], 'd')} | "
                    f"target: at most {target['iterations']} |")
    return rows


def _short_loop_rows(results: dict) -> list[str]:
    rows = []
    for profile, entry in results["loops"].items():
        if "demo" not in entry:
            rows.append(f"| tick loop {profile} | refused | {entry['refused']} |")
            continue
        demo = entry["demo"]
        rows.append(f"| tick loop {profile}, K = {demo['iterations_per_tick']} | overruns {demo['overrun_rate']:.2%}, "
                    f"frames past their window {demo['missed_frames']:.2%} | "
                    f"empty loop: overruns {entry['empty']['overrun_rate']:.2%} |")
    return rows


def _short_target_rows(results: dict) -> list[str]:
    """The emulated 68040's iteration of (17) on the paper example, in counted cycles."""
    m68k = results["m68k"]
    paper = m68k["paper"]
    return [f"| emulated MC68040 at 25 MHz, one (17) iteration, Musashi's count / User's Manual times | "
            f"{paper['cycles_per_iteration']:.0f} / {paper['um_cycles_per_iteration']:.0f} cycles = "
            f"{paper['ms_per_iteration_at_25mhz']:.2f} / {paper['um_ms_per_iteration_at_25mhz']:.2f} ms: "
            f"{paper['iterations_in_5_ms']} / {paper['um_iterations_in_5_ms']} in {_ms(m68k['paper_optimization_s'])} "
            f"| paper: {_ms(m68k['paper_optimization_s'])} per optimization |"]


def short_table(results: dict) -> str:
    """The README's results table (Markdown, at most 10 rows of short cells); the full one is ``results_table``."""
    lines = ["| measure | this machine | paper or reference |", "| --- | --- | --- |"]
    lines += (_short_solve_rows(results) + _short_count_rows(results) + _short_loop_rows(results)
              + _short_target_rows(results))
    return "\n".join(lines)


def _lp_section(results: dict) -> list[str]:
    comparison = results["lp_comparison"]
    interval = 360.0 / (len(comparison["angles_rad"]) - 1)
    lines = [f"The paper's wrench turned once about {comparison['axis']} in {len(comparison['angles_rad'])} "
             f"points ({interval:.2f} degrees apart). Steps are the largest change of any force between neighbouring "
             f"points; the largest step's interval is then halved {comparison['bisections']} times "
             f"(to {interval / 2 ** comparison['bisections']:.4f} degrees): a continuous optimum's change shrinks "
             "with it, a jump stays.", "",
             "| method | mean total normal force | smallest cone margin | median step | largest step | "
             "largest step, refined |", "| --- | --- | --- | --- | --- | --- |"]
    for method, entry in comparison["methods"].items():
        lines.append(f"| {LP_LABELS[method]} | {entry['mean_total_normal_n']:.3f} N | {entry['smallest_margin_n']:.2e} N | "
                     f"{entry['median_step_n']:.4f} N | {entry['largest_step_n']:.4f} N | "
                     f"{entry['refined_largest_step_n']:.4f} N |")
    return lines


def _scaling_section(results: dict) -> list[str]:
    scaled = results["scaling"]
    counts = scaled["contact_counts"]
    lines = ["| variant (compiled kernel) | " + " | ".join(f"N={n}" for n in counts) + " | time ~ N^a |",
             "| --- |" + " --- |" * (len(counts) + 1)]
    for label, series in scaled["variants"].items():
        cells = [f"{t * 1e6:.1f} µs" + (f", {b / 1024:.1f} KiB" if series["precomputed_projector"] else "")
                 for t, b in zip(series["iteration_s"], series["projector_bytes"])]
        power = f"{series['time_power']:.2f}" if "time_power" in series else "n/a"
        lines.append(f"| {label} | " + " | ".join(cells) + f" | {power} |")
    for clock, by_n in cpu_cycles(results["m68k"]).items():
        lines.append(f"| rec17 on the emulated MC68040, {clock} | "
                     + " | ".join(f"{by_n[n]:.0f} cycles" if n in by_n else "" for n in counts) + " | |")
    return lines


def _bus_section(results: dict) -> list[str]:
    lines = ["| fingers | bitrate | tick rate at 70 % | tick rate at 100 % |", "| --- | --- | --- | --- |"]
    for curve in results["bus_load"]["curves"].values():
        lines.append(f"| {curve['fingers']} | {curve['bitrate'] / 1e6:g} Mbit/s | {curve['rate_at_70_percent_hz']:.0f} Hz | "
                     f"{curve['rate_at_100_percent_hz']:.0f} Hz |")
    return lines


def render(results: dict, command: str, plots: dict[str, str]) -> str:
    """The whole summary; ``plots`` maps a section key to its PNG file name."""
    machine = results["machine"]
    lines = ["# Results", "", f"Reproduce: `{command}`", "",
             f"Machine: {machine['cpus']} CPUs, {machine['platform']}, Python {machine['python']}. "
             "Wall times move by tens of percent between runs on a shared machine; ratios are against a "
             "baseline run in the same process.", "", "## Results table", "", results_table(results), "",
             "## The paper's Figures 2 to 4", ""]
    lines += [f"![Figure {figure}]({plots['figure_' + figure]})" for figure in results["paper"]["figures"]]
    lines += ["", "## The flows (14), (15), (16)", "", f"![flows]({plots['flows']})", "",
              "## Real time on the bus", "", f"![tick loop at 250 Hz]({plots['realtime']})", "",
              "## Barrier costs against the friction-pyramid LP", "", f"![LP comparison]({plots['lp']})", ""]
    lines += _lp_section(results)
    lines += ["", "## Scaling with the number of fingers", "",
              f"Least-squares powers over N >= 4 (N = {results['scaling']['contact_counts']}).", "",
              f"![scaling]({plots['scaling']})", ""]
    lines += _scaling_section(results)
    lines += ["", "Wall time per iteration of the compiled kernels on this machine: "
              + "; ".join(f"{label} grows as N^{series['time_power']:.2f}"
                          for label, series in results["scaling"]["variants"].items() if "time_power" in series)
              + ". The hand computer's time is the emulated MC68040's counted cycles (the last rows, from "
                "`python -m controller bench m68k`), not a model."]
    lines += ["", "## Bus load", "", f"![bus load]({plots['bus_load']})", ""]
    lines += _bus_section(results)
    return "\n".join(lines) + "\n"
