# The run report: JSON for machines, a readable table, and PNG plots.
"""Report of a controller run.

Latencies per tick (µs): jitter (actual start - scheduled start), receive
(start to window done), compute (update), tick (start to setpoints sent).
Every figure covers the whole run in fixed memory: counts, minima and
maxima exact, percentiles from log-spaced histograms within
``percentile_resolution`` (relative, :mod:`controller.tick_stats`); the
per-tick series (``tick_series``, the plots) hold only the last
``series_ticks`` ticks, from tick ``series_from_tick`` on.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from hand_protocol.secoc import AUTH_ERRORS

from .m68k.summary import m68k_summary
from .optim import solve
from .tick_budget import (PAPER_CPU_HZ, PAPER_OPTIMIZATION_S, budgets_summary, iterations_in_paper_time, not_fitting,
                          retarget_note)
from .tick_stats import LATENCY_GROUPS, RELATIVE_RESOLUTION


def takeover_summary(session) -> dict:
    """How start-up found the bus (nodes already operational, NMT starts
    sent, the start point) and the first setpoints: the tick (counted from
    1) and their largest component change from the forces measured at
    start-up (N; None without such a measurement)."""
    found = dict(session.takeover)
    measured = found.pop("measured_n", {})
    first = session.loop.first_setpoints
    jumps = [] if first is None else [float(np.max(np.abs(np.asarray(force) - measured[node])))
                                      for node, force in first[1].items() if node in measured]
    return found | {"ticks_to_first_setpoint": None if first is None else first[0] + 1,
                    "first_setpoint_jump_n": max(jumps, default=None)}


def build_report(session) -> dict:
    """The JSON report of a finished session."""
    loop, core, port, config = session.loop, session.core, session.port, session.config
    grasp = core.grasp
    offline = solve(grasp.current_problem(), "phi", "dikin", start=grasp.forces.ravel())
    final_cost = grasp.cost_value()
    frames = {key: int(port.frames.get(key, 0)) for key in
              ("sent", "received", "late", "missing", "bad_crc", "bad_counter", "bad_dlc", "unknown",
               "duplicate", "bad_range", "bad_mux", "undecodable", "unpaired_wrench", "bad_geometry",
               "geometry_requests", "flood_dropped", *AUTH_ERRORS)}
    stats = loop.stats
    latency = loop.latencies.summary()
    return {
        "ticks": loop.ticks,
        "tick_hz": config.tick_hz,
        "fingers": core.nodes,
        "overruns": loop.counts.overruns,
        "overrun_rate": loop.counts.overruns / max(1, loop.ticks),
        "missed_cycles": loop.counts.missed_cycles,
        "overrun_policy": config.overrun_policy,
        "latency_us": latency,
        "percentile_resolution": RELATIVE_RESOLUTION,
        **series_window(loop),
        "iterations_per_tick": core.max_iterations,
        "iterations_histogram": {str(k): v for k, v in sorted(core.iterations_histogram.items())},
        "frames": frames,
        "e2e": port.decoder.summary(),
        "bus_errors": port.bus_errors,
        "setpoints": {"count": stats.count,
                      "min_cone_margin": None if math.isinf(stats.min_margin) else stats.min_margin,
                      "max_residual": stats.max_residual, "max_force": stats.max_force,
                      "cone_margin_required": config.cone_margin_n},
        "final_cost": final_cost,
        "offline_optimum_cost": offline.cost,
        "final_cost_gap": final_cost - offline.cost,
        "faults": {"ticks_with": dict(core.fault_ticks), "events": dict(core.events),
                   "slip_reports": core.slip_reports,
                   "node_states": {str(node): state.name for node, state in core.node_states.items()}},
        "regrasp_ticks": list(core.regrasp_ticks),
        "regrasp_ticks_dropped": core.regrasp_ticks.dropped,
        "stopped_by_signal": session.stop,
        "log": None if port.log is None else port.log.summary(),
        "takeover": takeover_summary(session),
        "degraded": core.degraded.summary(),
        "sub_grasps": core.sub_grasps.summary(),
        "arith": config.arith,
        "kernel": grasp.plan.kernel,
        "q_format": grasp.state.q_format,
        "fixed_overflow_steps": grasp.overflow_steps,
        "fixed_point_flags": grasp.state.flags(),
        "m68k": None if not config.arith.startswith("m68k") else m68k_summary(
            core.target_cycles),
        "bus_load": session.bus_load,
        "bus_load_warning": session.load_warning,
        "bus": {"profile": "fd" if config.fd else "classic", "auth": config.auth, "bitrate": config.bitrate,
                "data_bitrate": config.data_bitrate if config.fd else None},
        "cpu_budget": cpu_budget_summary(core),
        "realtime": session.realtime,
    }


def table(report: dict) -> str:
    """A readable summary of a report."""
    latency = report["latency_us"]
    setpoints = report["setpoints"]
    frames = report["frames"]
    lines = [
        f"ticks {report['ticks']} at {report['tick_hz']:g} Hz, fingers {report['fingers']}, "
        f"K = {report['iterations_per_tick']} iterations/tick, bus load {report['bus_load']:.1%}, "
        f"arithmetic {report['arith']}" + (f" {report['q_format']} ({report['fixed_overflow_steps']} steps or "
                                           "retargets refused on overflow)" if report["arith"] != "float" else ""),
        f"overruns {report['overruns']} ({report['overrun_rate']:.2%}), missed cycles {report['missed_cycles']}"
        + (f"; emulated 68040 overruns {report['m68k']['emulated_overruns']} of {report['m68k']['ticks']}"
           if report["m68k"] and report["m68k"]["ticks"] else ""),
        f"{'latency µs':<12} {'p50':>9} {'p99':>9} {'p99.9':>9} {'max':>9}",
    ]
    for name in LATENCY_GROUPS:
        values = latency[name]
        lines.append(f"{name:<12} " + " ".join(f"{(values[key] or 0):>9.1f}" for key in ("p50", "p99", "p999", "max")))
    lines += [
        f"setpoints {setpoints['count']}: smallest cone margin {setpoints['min_cone_margin']:.4f} N "
        f"(required {setpoints['cone_margin_required']} N), largest residual {setpoints['max_residual']:.2e}, "
        f"largest force {setpoints['max_force']:.3f} N" if setpoints["count"] else "setpoints: none sent",
        f"cost {report['final_cost']:.6f}, offline optimum {report['offline_optimum_cost']:.6f}, "
        f"gap {report['final_cost_gap']:.2e}",
        "frames " + ", ".join(f"{key} {value}" for key, value in frames.items() if value or key in ("sent", "received")),
        f"faults (ticks with) {report['faults']['ticks_with'] or 'none'}; events {report['faults']['events'] or 'none'}",
        *_degraded_lines(report["degraded"]),
        *_cpu_budget_lines(report["cpu_budget"]),
        f"wall compute p50 {(latency['compute']['p50'] or 0.0):.0f} µs/tick",
        *_m68k_lines(report["m68k"]),
    ]
    return "\n".join(lines)


def cpu_budget_summary(core) -> dict:
    """The emulated 68040's budget per tick (cycles: period x cpu_hz x
    cpu_budget) and, with ``--max-iter auto``, per grasp ("all", "without
    3") its fixed cycles, cycles per iteration and K (:mod:`controller.tick_budget`),
    and the iterations of the full grasp in the paper's 5 ms at 25 MHz."""
    config = core.config
    full = core.budgets.get(frozenset())
    return {"cpu_hz": config.cpu_hz, "cpu_budget": config.cpu_budget, "budget_cycles": config.cpu_budget_cycles,
            "auto": bool(core.budgets), "grasps": budgets_summary(core.budgets),
            "not_fitting": not_fitting(core.budgets), "retarget_note": retarget_note(core.budgets),
            "paper_optimization_s": PAPER_OPTIMIZATION_S, "paper_cpu_hz": PAPER_CPU_HZ,
            "iterations_in_paper_5ms": None if full is None else iterations_in_paper_time(full.cycles_per_iteration)}


def _cpu_budget_lines(budget: dict) -> list[str]:
    """The table's lines on K from counted cycles (none for a configured K)."""
    if not budget["auto"]:
        return []
    grasps = budget["grasps"]
    full = grasps["all"]
    others = [entry for name, entry in grasps.items() if name != "all"]
    lines = [f"K from the emulated 68040's cycles: budget {budget['budget_cycles']:.0f} cycles/tick "
             f"({budget['cpu_budget']:g} of the period at {budget['cpu_hz'] / 1e6:g} MHz); all fingers: fixed "
             f"{full['fixed_cycles']} + {full['cycles_per_iteration']} cycles/iteration, K = {full['iterations']}; "
             f"a retarget tick: retarget {full['retarget']['retarget_cycles']} cycles, K_r = "
             f"{full['retarget']['iterations']} ({full['retarget']['tick_cycles']} cycles)"
             + (f"; {len(others)} sub-grasps: K {min(e['iterations'] for e in others)}.."
                f"{max(e['iterations'] for e in others)}" if others else "")
             + f"; the paper's 5 ms at 25 MHz holds {budget['iterations_in_paper_5ms']} iteration(s)"]
    return lines + [budget[note] for note in ("not_fitting", "retarget_note") if budget[note]]


def _m68k_lines(m68k: dict | None) -> list[str]:
    """The table's lines on the emulated 68040 (none unless arith m68k ran it)."""
    if not m68k or not m68k["ticks"]:
        return []
    ticks = m68k["cycles_per_tick"]
    return [f"emulated MC68040 at {m68k['cpu_hz'] / 1e6:g} MHz: {m68k['cycles_per_iteration']:.0f} cycles/iteration, "
            f"cycles/tick p50 {ticks['p50']:.0f} p99 {ticks['p99']:.0f} max {ticks['max']:.0f} "
            f"({m68k['tick_ms_p50']:.2f} ms), emulated overruns {m68k['emulated_overruns']} of {m68k['ticks']} "
            f"({m68k['retarget_overruns']} of the {m68k['retarget_ticks']} that retargeted) "
            f"(budget {m68k['budget_cycles']:.0f} cycles); Musashi's count, not silicon",
            f"stages on the emulated MC68040: {', '.join(m68k['stages'])}; its integer setpoint check and the "
            f"host's float64 one disagreed {m68k['check_disagreements']} times of {m68k['checks']}"] + _um_lines(m68k)


def _um_lines(m68k: dict) -> list[str]:
    """The table's line on the second clock (none unless --cycle-model um priced the ticks)."""
    ticks = m68k.get("um_cycles_per_tick")
    if not ticks:
        return []
    return [f"MC68040 User's Manual times: cycles/tick p50 {ticks['p50']:.0f} p99 {ticks['p99']:.0f} "
            f"max {ticks['max']:.0f}, {m68k['um_icache_misses_per_tick_mean']:.0f} instruction-cache misses a tick, "
            f"{m68k['um_unpriced_instructions']} instructions without a time; an estimate, not silicon"]


def _degraded_lines(degraded: dict) -> list[str]:
    """The table's line on lost fingers (none when no finger was lost)."""
    losses = [event for event in degraded["events"] if event["lost"]]
    if not degraded["events"]:
        return []
    return [f"lost fingers: {len(losses)} losses, {'all' if degraded['held'] else 'NOT all'} held by the others, "
            f"ticks to rebalance {degraded['ticks_to_rebalance']}, largest residual "
            f"{degraded['max_residual_after_n']['n']}+ ticks after a switch "
            f"{degraded['max_residual_after_n']['residual']:.2e}, {degraded['ticks_degraded']} ticks degraded, "
            f"lost at the end {degraded['lost_fingers'] or 'none'}"]


def series_window(loop) -> dict:
    """The ticks the series hold: how many (the last ones) and the first (None for no tick)."""
    return {"series_ticks": len(loop.records), "series_from_tick": loop.records[0].tick if loop.records else None}


def tick_series(session) -> dict:
    """Per-tick series of the last ``config.series_ticks`` ticks of a
    finished session for plots (JSON-ready): tick, cost, iterations, tick
    latency (start to setpoints sent, µs), response (due time to setpoints
    sent, µs), and the normal setpoints c_i1 (N) of the last ticks that sent
    them (None for a finger sent none); and :func:`series_window`."""
    records = session.loop.records
    normals = session.loop.stats.normals
    return {"tick": [r.tick for r in records], "cost": [r.cost for r in records],
            "iterations": [r.iterations for r in records],
            "tick_latency_us": [(r.sent - r.started) * 1e6 for r in records],
            "response_us": [(r.sent - r.due) * 1e6 for r in records],
            "setpoint_tick": [tick for tick, _ in normals],
            "normal_setpoints_n": [[None if np.isnan(value) else float(value) for value in values]
                                   for _, values in normals],
            "fingers": list(session.core.nodes), "tick_hz": session.config.tick_hz, **series_window(session.loop)}


def plots(session, directory: str | Path) -> list[Path]:
    """The demo's PNG plot (normal forces, cost, iterations per tick, tick
    latency histogram with the deadline) in ``directory``."""
    from .results.figures import realtime_figure

    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    return [realtime_figure(tick_series(session), None, directory / "realtime.png")]
