# `bench loop`: the demo in each bus profile (250 Hz classic, 1 and 2 kHz CAN FD) against an empty loop of the same period, in the same run.
"""Tick-loop benchmark.

For each profile: an empty loop on the same absolute-deadline schedule
(the machine's own jitter floor, like cyclictest), then the demo: the
controller and the finger bus on a bus. By default both are in this process
on a virtual bus, the demo run twice, at Python's GIL switch interval and
at LOW_SWITCH_INTERVAL_S (the handover between the controller's thread and
the simulator's); with ``peer_kind`` "process" a third time beside them,
the finger bus as a second process (``firmware_sim run``) on a fresh ipcbus
channel. With a python-can bus (``-i socketcan -c vcan0``, a real adapter)
the finger bus runs as a second process on that bus and the controller in
this one. Every demo is measured against the same empty loop.

Per profile it reports overrun rates, the per-stage latencies of the tick
(wake-up, SYNC sent, last frame in, compute, last setpoint sent), the
fraction of state and wrench frames that missed their receive window, and
the goals: overruns at most 1.5 times the empty loop's (+0.2 percentage
points for noise), under 1 % of the frames missing the window, compute p99
under 10 % of the period.
"""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass

import can
import numpy as np

from hand_protocol import BusLoadError

from ..config import ControllerConfig
from ..demo import load_peer, q_format_refusal
from ..loop import ScheduleCounts, run_schedule
from ..peer_process import PeerProcess, PeerProcessError
from ..report import tick_series
from ..session import StartupError, run, start
from .output import save_report


@dataclass(frozen=True)
class Profile:
    """A bus profile to measure: tick rate (Hz), CAN FD or classic, and the
    nominal and data bit rates (bit/s) of the bus-load budget."""

    name: str
    tick_hz: float
    fd: bool
    bitrate: int = 1_000_000
    data_bitrate: int = 5_000_000


PROFILES = (Profile("250 Hz classic", 250.0, False), Profile("1 kHz FD", 1000.0, True),
            Profile("2 kHz FD", 2000.0, True))
#: The switch interval (s) measured beside Python's own (0.005 s): a thread
#: that wants the GIL waits up to one interval for the running one to give it up.
LOW_SWITCH_INTERVAL_S = 0.0005
#: The goals: overrun rate at most OVERRUN_RATIO times the empty loop's plus
#: OVERRUN_NOISE; missed frames under MISSED_FRAMES_GOAL; compute p99 under
#: COMPUTE_SHARE_GOAL of the period.
OVERRUN_RATIO, OVERRUN_NOISE = 1.5, 0.002
MISSED_FRAMES_GOAL = 0.01
COMPUTE_SHARE_GOAL = 0.10
#: The emulated 68040's clock of ``--arith m68k`` (Hz), the controller's default.
DEFAULT_CPU_HZ = ControllerConfig.cpu_hz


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


def _config(profile: Profile, arith: str, q_format: str, cpu_hz: float, **extra) -> ControllerConfig:
    return ControllerConfig(tick_hz=profile.tick_hz, bitrate=profile.bitrate, fd=profile.fd,
                            data_bitrate=profile.data_bitrate, arith=arith, q_format=q_format, cpu_hz=cpu_hz,
                            **extra)


def _timing(report: dict, profile: Profile) -> dict:
    """The report's timing part, with the fraction of state and wrench frames that missed their window."""
    timing = {key: report[key] for key in ("ticks", "overruns", "overrun_rate", "missed_cycles", "latency_us",
                                            "iterations_per_tick", "frames", "bus_load", "final_cost_gap",
                                            "fixed_overflow_steps", "m68k")}
    expected = report["ticks"] * (len(report["fingers"]) + 1)  # every finger's state and the wrench, per tick
    return timing | {"missed_frames": report["frames"]["missing"] / max(1, expected),
                     "bitrate": profile.bitrate, "data_bitrate": profile.data_bitrate if profile.fd else None}


def demo_loop(profile: Profile, ticks: int, scenario: str | None = None, arith: str = "float",
              q_format: str = "Q16.16", switch_interval: float | None = None,
              cpu_hz: float = DEFAULT_CPU_HZ) -> tuple[dict, dict]:
    """The demo in-process on a virtual bus for ``ticks`` ticks in ``profile``
    on the finger bus ``scenario`` (default the peer's), at the GIL switch
    interval ``switch_interval`` s (None: as it is): the timing part of the
    report and the per-tick series (:func:`controller.report.tick_series`)."""
    channel = f"bench-loop-{os.getpid()}-{profile.tick_hz:g}-{profile.fd}"
    protocol = can.CanProtocol.CAN_FD if profile.fd else can.CanProtocol.CAN_20
    previous = sys.getswitchinterval()
    with can.Bus(interface="virtual", channel=channel, protocol=protocol) as peer_bus, \
            can.Bus(interface="virtual", channel=channel, protocol=protocol) as bus:
        peer = load_peer()(peer_bus, scenario, **({"fd": True} if profile.fd else {}))
        try:
            session = start(bus, _config(profile, arith, q_format, cpu_hz))
            sys.setswitchinterval(switch_interval or previous)
            report = run(session, ticks)
        finally:
            sys.setswitchinterval(previous)
            peer.shutdown()
    return _timing(report, profile) | {"switch_interval_s": switch_interval or previous}, tick_series(session)


def simulator_bus_arguments(bus_options: dict) -> list[str]:
    """``firmware_sim run``'s bus options for the bus of ``bus_options``
    (``can.Bus``'s arguments): ``-i``, ``-c`` and ``-b`` when set, the plain
    values among the rest as ``--bus-kwargs``; ``fd`` and the bit timing
    follow the profile."""
    named = {"interface": "-i", "channel": "-c", "bitrate": "-b"}
    arguments = [part for key, flag in named.items() if bus_options.get(key) is not None
                 for part in (flag, str(bus_options[key]))]
    rest = [f"{key}={value}" for key, value in bus_options.items() if key not in named
            and key not in ("fd", "data_bitrate", "timing", "single_handle") and isinstance(value, (str, int, float))]
    return arguments + (["--bus-kwargs", *rest] if rest else [])


def external_demo(profile: Profile, ticks: int, bus_options: dict, scenario: str | None = None,
                  arith: str = "float", q_format: str = "Q16.16", cpu_hz: float = DEFAULT_CPU_HZ) -> dict:
    """The demo on a python-can bus (``bus_options``: interface, channel and
    the rest of ``can.Bus``'s arguments) with the finger bus as a second
    process, ``python -m firmware_sim run``, on the same bus
    (:class:`controller.peer_process.PeerProcess`); PeerProcessError when
    that process fails."""
    with can.Bus(**dict(bus_options, fd=profile.fd)) as bus, \
            PeerProcess(simulator_bus_arguments(bus_options), scenario, fd=profile.fd) as peer:
        peer.start(bus)
        report = run(start(bus, _config(profile, arith, q_format, cpu_hz)), ticks)
    peer.summary()  # a finger bus that died during the run leaves none
    return _timing(report, profile)


def process_peer_demo(profile: Profile, ticks: int, scenario: str | None = None, arith: str = "float",
                      q_format: str = "Q16.16", cpu_hz: float = DEFAULT_CPU_HZ) -> dict:
    """The demo with the finger bus as a second process on a fresh ipcbus channel (:func:`external_demo`)."""
    channel = f"bench-loop-{os.getpid()}-{profile.tick_hz:g}-{profile.fd}"
    return external_demo(profile, ticks, {"interface": "ipcbus", "channel": channel}, scenario, arith, q_format,
                         cpu_hz)


def goals(empty: dict, demo: dict, profile: Profile) -> dict:
    """The three goals of a profile's demo against its empty loop."""
    allowed = OVERRUN_RATIO * empty["overrun_rate"] + OVERRUN_NOISE
    compute_share = demo["latency_us"]["compute"]["p99"] * 1e-6 * profile.tick_hz
    result = {"overrun_rate_allowed": allowed, "overruns_met": demo["overrun_rate"] <= allowed,
              "missed_frames_met": demo["missed_frames"] < MISSED_FRAMES_GOAL,
              "compute_p99_share": compute_share, "compute_met": compute_share < COMPUTE_SHARE_GOAL}
    return result | {"met": result["overruns_met"] and result["missed_frames_met"] and result["compute_met"]}


def measure_loops(duration_s: float, profiles=PROFILES, scenario: str | None = None, arith: str = "float",
                  q_format: str = "Q16.16", bus_options: dict | None = None,
                  cpu_hz: float = DEFAULT_CPU_HZ, peer_kind: str = "thread") -> tuple[dict, dict]:
    """Empty loop and demo in each profile for ``duration_s`` s (in process,
    with ``peer_kind`` "process" also with the finger bus as a second process:
    ``demo_process`` and ``goals_process``); returns the results and the
    in-process demos' per-tick series, by profile name. A profile the
    bus-load budget or the bus refuses is reported as refused, with the
    reason."""
    results, series = {}, {}
    for profile in profiles:
        ticks = max(1, int(duration_s * profile.tick_hz))
        print(f"bench loop: {profile.name}, empty loop, {ticks} ticks", file=sys.stderr)
        entry: dict = {"tick_hz": profile.tick_hz, "fd": profile.fd, "empty": empty_loop(profile.tick_hz, ticks)}
        print(f"bench loop: {profile.name}, demo, {ticks} ticks", file=sys.stderr)
        if bus_options is not None and profile.fd and not bus_options.get("fd"):
            results[profile.name] = entry | {"refused": "the bus was opened without --fd"}
            continue
        try:
            if bus_options is None:
                entry["demo"], series[profile.name] = demo_loop(profile, ticks, scenario, arith, q_format,
                                                                cpu_hz=cpu_hz)
                print(f"bench loop: {profile.name}, demo at switch interval {LOW_SWITCH_INTERVAL_S * 1e3:g} ms",
                      file=sys.stderr)
                entry["demo_low_switch_interval"] = demo_loop(profile, ticks, scenario, arith, q_format,
                                                              LOW_SWITCH_INTERVAL_S, cpu_hz)[0]
                if peer_kind == "process":
                    print(f"bench loop: {profile.name}, demo with the finger bus process", file=sys.stderr)
                    entry["demo_process"] = process_peer_demo(profile, ticks, scenario, arith, q_format, cpu_hz)
                    entry["goals_process"] = goals(entry["empty"], entry["demo_process"], profile)
            else:
                entry["demo"] = external_demo(profile, ticks, bus_options, scenario, arith, q_format, cpu_hz)
        except (BusLoadError, StartupError, PeerProcessError, can.CanError, OSError) as error:
            entry["refused"] = f"{type(error).__name__}: {error}"
            results[profile.name] = entry
            continue
        entry["goals"] = goals(entry["empty"], entry["demo"], profile)
        results[profile.name] = entry
    return results, series


def _row(profile: str, name: str, entry: dict) -> str:
    if name == "empty":
        jitter, compute, missed = entry["jitter_us"], "", ""
    else:
        jitter = entry["latency_us"]["jitter"]
        compute = f"{entry['latency_us']['compute']['p99']:.0f}"
        missed = f"{100 * entry['missed_frames']:.2f}"
    return (f"{profile:<15} {name:<16} {entry['ticks']:>6} {100 * entry['overrun_rate']:>9.2f} {jitter['p50']:>8.0f} "
            f"{jitter['p99']:>8.0f} {jitter['max']:>8.0f} {compute:>11} {missed:>9}")


def print_table(results: dict) -> None:
    """The readable table of :func:`measure_loops`' results."""
    print(f"{'profile':<15} {'loop':<16} {'ticks':>6} {'overrun %':>9} {'wake p50':>8} {'p99':>8} {'max':>8} "
          f"{'compute p99':>11} {'missed %':>9}")
    for profile, entry in results.items():
        print(_row(profile, "empty", entry["empty"]))
        if "refused" in entry:
            print(f"{profile:<15} {'demo':<16} refused: {entry['refused']}")
            continue
        print(_row(profile, "demo", entry["demo"]))
        if "demo_low_switch_interval" in entry:
            print(_row(profile, f"demo {LOW_SWITCH_INTERVAL_S * 1e3:g} ms GIL", entry["demo_low_switch_interval"]))
        if "demo_process" in entry:
            print(_row(profile, "demo process", entry["demo_process"]))
    print("(wake: due time to the tick's start, µs; compute: µs; missed: state and wrench frames past their window; "
          "demo process: the finger bus as a second process on ipcbus)")
    for profile, entry in results.items():
        for demo, goal, label in (("demo", "goals", profile), ("demo_process", "goals_process",
                                                                f"{profile}, demo process")):
            if goal in entry:
                print(_goals_line(label, entry[goal]))
                stages = entry[demo]["latency_us"]
                print(f"{label}: tick p50 by stage, µs: " + ", ".join(
                    f"{name} {stages[name]['p50']:.0f}" for name in ("jitter", "sync", "wait", "compute", "send")))


def _goals_line(label: str, goal: dict) -> str:
    return (f"{label}: overruns {'met' if goal['overruns_met'] else 'NOT met'} "
            f"(<= {100 * goal['overrun_rate_allowed']:.2f} %), missed frames "
            f"{'met' if goal['missed_frames_met'] else 'NOT met'} (< {100 * MISSED_FRAMES_GOAL:g} %), "
            f"compute p99 {100 * goal['compute_p99_share']:.1f} % of the period "
            f"({'met' if goal['compute_met'] else 'NOT met'}, < {100 * COMPUTE_SHARE_GOAL:g} %)")


def run_loop_bench(duration_s: float = 10.0, out: str | None = None, arith: str = "float",
                   q_format: str = "Q16.16", scenario: str | None = None, bus_options: dict | None = None,
                   profiles: list[str] | None = None, cpu_hz: float = DEFAULT_CPU_HZ,
                   peer_kind: str = "thread") -> int:
    """Run the profiles named (default all of PROFILES) on the finger bus
    ``scenario`` (in process, with ``peer_kind`` "process" also as a second
    process on ipcbus; or with ``bus_options`` on that bus with the finger
    bus as a second process), print the table, write the JSON report to
    ``out`` (None: no file)."""
    chosen = [profile for profile in PROFILES if not profiles or profile.name in profiles]
    if bus_options is None:
        try:  # a bad scenario fails now, not after the first empty loop
            with can.Bus(interface="virtual", channel=f"bench-loop-{os.getpid()}-check") as bus:
                load_peer()(bus, scenario).shutdown()
        except ValueError as error:  # the peer's ScenarioError is one
            print(f"error: --scenario: {error}", file=sys.stderr)
            return 2
    try:
        results = measure_loops(duration_s, chosen, scenario=scenario, arith=arith, q_format=q_format,
                                bus_options=bus_options, cpu_hz=cpu_hz, peer_kind=peer_kind)[0]
    except (ArithmeticError, ValueError) as error:
        if arith == "float":
            raise
        print(f"error: {q_format_refusal(q_format, error)}", file=sys.stderr)
        return 2
    report = {"profiles": results, "arith": {"arith": arith, "q_format": None if arith == "float" else q_format},
              "bus": f"{bus_options['interface']} {bus_options['channel']}, finger bus in a second process"
              if bus_options is not None else "virtual, in process" + (
                  "; demo process: ipcbus, finger bus in a second process" if peer_kind == "process" else "")}
    print_table(results)
    save_report(report, out)
    return 0
