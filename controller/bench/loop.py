# `bench loop`: the demo at 250 Hz and 1 kHz against an empty loop of the same period, in the same run.
"""Tick-loop benchmark.

For each rate: an empty loop on the same absolute-deadline schedule (the
machine's own jitter floor, like cyclictest), then the demo (controller and
in-process finger bus on a virtual bus). Reports overrun rates and latency
percentiles of both, and the goal at 1 kHz: overrun rate at most 1.5 times
the empty loop's, compute p99 under 10% of the period.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

import can
import numpy as np

from ..config import ControllerConfig
from ..demo import load_peer, q_format_refusal
from ..loop import ScheduleCounts, run_schedule
from ..report import tick_series
from ..session import run, start

RATES_HZ = (250.0, 1000.0)
#: Four fingers at 1 kHz need 1.57 Mbit/s, more than classic CAN's 1 Mbit/s
#: (hand_protocol's budget refuses it); the virtual bus has no bitrate, so
#: the 1 kHz case assumes a 2 Mbit/s bus, and the report says so.
BITRATES = {250.0: 1_000_000, 1000.0: 2_000_000}


def empty_loop(tick_hz: float, ticks: int) -> dict:
    """The schedule with no work: jitter percentiles (µs) and overrun rate."""
    jitter = []
    counts = ScheduleCounts()

    def body(index: int, due: float, missed: int) -> float:
        now = time.perf_counter()
        jitter.append(now - due)
        return now

    run_schedule(1.0 / tick_hz, ticks, body, "skip", counts, time.perf_counter, time.sleep)
    values = np.array(jitter)
    return {"ticks": len(jitter), "overruns": counts.overruns, "overrun_rate": counts.overruns / len(jitter),
            "missed_cycles": counts.missed_cycles,
            "jitter_us": {"p50": float(np.percentile(values, 50) * 1e6), "p99": float(np.percentile(values, 99) * 1e6),
                          "p999": float(np.percentile(values, 99.9) * 1e6), "max": float(values.max() * 1e6)}}


def demo_loop(tick_hz: float, ticks: int, scenario: str | None = None, arith: str = "float",
              q_format: str = "Q16.16") -> tuple[dict, dict]:
    """The demo for ``ticks`` ticks at ``tick_hz`` on the finger bus
    ``scenario`` (default the peer's): the report's timing part and the
    per-tick series (:func:`controller.report.tick_series`)."""
    channel = f"bench-loop-{os.getpid()}-{tick_hz:g}"
    with can.Bus(interface="virtual", channel=channel) as peer_bus, \
            can.Bus(interface="virtual", channel=channel) as bus:
        peer = load_peer()(peer_bus, scenario)
        try:
            session = start(bus, ControllerConfig(tick_hz=tick_hz, bitrate=BITRATES[tick_hz], arith=arith,
                                                  q_format=q_format))
            report = run(session, ticks)
        finally:
            peer.shutdown()
    timing = {key: report[key] for key in ("ticks", "overruns", "overrun_rate", "missed_cycles", "latency_us",
                                            "iterations_per_tick", "frames", "bus_load", "final_cost_gap",
                                            "fixed_overflow_steps")}
    return timing | {"bitrate": BITRATES[tick_hz]}, tick_series(session)


def measure_loops(duration_s: float, rates=RATES_HZ, scenario: str | None = None, arith: str = "float",
                  q_format: str = "Q16.16") -> tuple[dict, dict]:
    """Empty loop and demo at each rate for ``duration_s`` s; returns the
    results (with the 1 kHz goal when 1 kHz is among the rates) and the
    demo's per-tick series per rate."""
    results, series = {}, {}
    for rate in rates:
        ticks = max(1, int(duration_s * rate))
        print(f"bench loop: {rate:g} Hz, empty loop, {ticks} ticks", file=sys.stderr)
        empty = empty_loop(rate, ticks)
        print(f"bench loop: {rate:g} Hz, demo, {ticks} ticks", file=sys.stderr)
        demo, series[f"{rate:g}"] = demo_loop(rate, ticks, scenario, arith, q_format)
        results[f"{rate:g}"] = {"empty": empty, "demo": demo}
    if "1000" in results:
        fast = results["1000"]
        goal = {"overrun_ratio": fast["demo"]["overrun_rate"]
                / max(fast["empty"]["overrun_rate"], 1.0 / fast["empty"]["ticks"]),
                "compute_p99_share": fast["demo"]["latency_us"]["compute"]["p99"] / 1000.0}
        goal["met"] = goal["overrun_ratio"] <= 1.5 and goal["compute_p99_share"] < 0.10
        results["goal_1khz"] = goal
    return results, series


def run_loop_bench(duration_s: float = 10.0, out: str = "bench_loop.json", arith: str = "float",
                   q_format: str = "Q16.16", scenario: str | None = None) -> int:
    """Run both rates on the finger bus ``scenario``, print the table, write JSON."""
    try:  # a bad scenario fails now, not after the first empty loop
        with can.Bus(interface="virtual", channel=f"bench-loop-{os.getpid()}-check") as bus:
            load_peer()(bus, scenario).shutdown()
    except ValueError as error:  # the peer's ScenarioError is one
        print(f"error: --scenario: {error}", file=sys.stderr)
        return 2
    try:
        results = measure_loops(duration_s, scenario=scenario, arith=arith, q_format=q_format)[0]
    except (ArithmeticError, ValueError) as error:
        if arith != "fixed":
            raise
        print(f"error: {q_format_refusal(q_format, error)}", file=sys.stderr)
        return 2
    results["arith"] = {"arith": arith, "q_format": q_format if arith == "fixed" else None}
    goal = results["goal_1khz"]
    Path(out).write_text(json.dumps(results, indent=2))
    print(f"{'rate':>6} {'loop':<6} {'ticks':>6} {'overrun %':>9} {'jitter p50':>10} {'p99':>8} {'p99.9':>8} "
          f"{'max':>8} {'compute p99':>11}")
    for rate in RATES_HZ:
        for name in ("empty", "demo"):
            entry = results[f"{rate:g}"][name]
            jitter = entry["jitter_us"] if name == "empty" else entry["latency_us"]["jitter"]
            compute = "" if name == "empty" else f"{entry['latency_us']['compute']['p99']:.0f} µs"
            print(f"{rate:>6g} {name:<6} {entry['ticks']:>6} {100 * entry['overrun_rate']:>9.2f} "
                  f"{jitter['p50']:>10.0f} {jitter['p99']:>8.0f} {jitter['p999']:>8.0f} {jitter['max']:>8.0f} "
                  f"{compute:>11}")
    print(f"1 kHz goal: overrun ratio {goal['overrun_ratio']:.2f} (<= 1.5), compute p99 "
          f"{100 * goal['compute_p99_share']:.1f}% of the period (< 10%): {'met' if goal['met'] else 'NOT met'}")
    print(f"JSON report: {out}")
    return 0
