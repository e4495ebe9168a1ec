# Command line of the hand computer: solve and bench.
"""``python -m controller run|demo|solve|bench``.

run [python-can bus options] [--tick-hz HZ] [--duration S] [--max-iter K|auto] [--report PATH]
    [--fd --auth --key-file KEYS.json]
demo [--duration S] [--tick-hz HZ] [--report PATH] [--plots DIR] [--fd [--auth [--key-file KEYS.json]]]
     [--peer thread|process]
solve GRASP.json|NAME [--cost phi|psi] [--method flow14|flow15|flow16|rec17|dikin|newton]
      [--tol T] [--max-iter K] [--time-limit S] [--json]
bench solver|loop|arith|codec|m68k [--runs R] [--out PATH] [--json] [--arith float|fixed|m68k] [--q-format Q16.16] [-i IFACE -c CHANNEL [--fd]] [--peer thread|process]
report [--out DIR] [--runs R] [--duration S] [--points P] [--max-fingers N] [--repeats K]
replay LOG [--json] [--from-tick N] [--ticks N] [--cone-margin N] [--hold-ticks T] [--max-lost N] ...
run and demo take --log FILE (repeatable): every frame through python-can's writers, and --fd
[--data-bitrate BITRATE] (python-can's own options): the CAN FD bus profile; --auth (with --fd) secures
the frames that carry forces, under the keys of --key-file (demo: ephemeral ones by default).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from hand_protocol import MAX_FINGERS
from hand_protocol.extras import missing_extra
from hand_protocol.json_keys import refuse_unknown_grasp_keys
from hand_protocol.bus_config import VCAN_HELP, BusOpenError, resolve_bus, vcan_missing
from hand_protocol.cli_types import (ArgumentParser, add_version, check_bus_numbers, integer, non_negative_int,
                                     positive_float, positive_int, program_name, writable_file, writable_folder)
from hand_protocol.interrupt import report_interrupt, sigterm_interrupts

from .fixedpoint import parse_q_format
from .optim import METHODS, GraspError, GraspFormatError, load_grasp, solve
from .optim.compiled import set_default_kernel, warm_up_solver
from .optim.cone import cone_margin
from .optim.solve import DEFAULT_TIME_LIMIT, DEFAULT_TOLERANCE

EXIT_BAD_INPUT = 2
#: solve's exit code when the method stopped before its tolerance (the JSON or table is still printed).
EXIT_NOT_CONVERGED = 1
EXIT_STATUS = """exit status:
  0    done; also run and demo stopped by SIGINT (Ctrl-C) or SIGTERM: the run ends at the next tick
       boundary in its safe state, prints and writes its report and logs (run without --duration runs until then)
  1    solve stopped before its tolerance; replay found setpoints that differ; bench m68k not bit-identical
  2    bad command-line input, a refused file or bus, an optional extra not installed; demo --peer process:
       the finger bus process failed to start, died or left no summary
  3    run and demo went on to their end, but a --log file misses frames (its write failed, e.g. a full
       disk, or the writer fell behind): a log never stops the run; stderr and the report's log say what
  130  interrupted by SIGINT (Ctrl-C) outside a run's tick loop (loading, start-up, bench, report)
  143  the same for SIGTERM"""

#: The grasps shipped inside the package; ``solve NAME`` reads ``NAME.json`` from here.
SHIPPED_GRASPS = Path(__file__).resolve().parent / "grasps"


def shipped_grasps() -> list[str]:
    """Names of the shipped grasps (file stems in ``controller/grasps``), sorted."""
    return sorted(path.stem for path in SHIPPED_GRASPS.glob("*.json"))


def grasp_path(text: str) -> Path:
    """The file of ``solve``'s grasp argument: an existing path as given, else
    the shipped grasp of that bare name (``paper_example`` or
    ``paper_example.json``); raises GraspError listing the shipped names."""
    path = Path(text)
    if path.is_file():
        return path
    shipped = SHIPPED_GRASPS / (text if text.endswith(".json") else f"{text}.json")
    if path.name == text and shipped.is_file():
        return shipped
    raise GraspError(f"grasp {text!r}: neither a grasp file nor a shipped grasp name "
                     f"(shipped: {', '.join(shipped_grasps())})")


def refuse_unknown_keys(grasp: object) -> None:
    """solve's check of a decoded grasp file: an unknown key at any level is
    a GraspFormatError naming its path and the closest known key."""
    refuse_unknown_grasp_keys(grasp, "", GraspFormatError)


def _solve_command(arguments: argparse.Namespace) -> int:
    """Solve one grasp file and print a table or one JSON object; exit 0
    when converged, EXIT_NOT_CONVERGED when not, EXIT_BAD_INPUT for bad or
    infeasible input."""
    try:
        problem = load_grasp(grasp_path(arguments.grasp), check=refuse_unknown_keys)
        if arguments.kernel == "compiled":
            warm_up_solver()  # compile or load the kernels before the clock starts
        start = time.perf_counter()
        result = solve(problem, arguments.cost, arguments.method, tolerance=arguments.tol,
                       max_iterations=arguments.max_iter, time_limit=arguments.time_limit, kernel=arguments.kernel)
        elapsed = time.perf_counter() - start
    except GraspError as error:
        print(f"error: {error}", file=sys.stderr)
        if arguments.json:
            print(json.dumps({"error": str(error)}))
        return EXIT_BAD_INPUT
    forces = result.forces.reshape(-1, 3)
    margins = cone_margin(forces, problem.mu)
    residual = float(np.linalg.norm(problem.grasp_matrix @ result.forces + problem.external_wrench))
    report = {
        "forces": [float(value) for value in result.forces],
        "cost": result.cost,
        "iterations": result.iterations,
        "converged": result.converged,
        "stop_reason": result.stopping_reason,
        "start": result.start,
        "method": result.method,
        "cost_function": result.cost_name,
        "residual": residual,
        "min_cone_margin": float(np.min(margins)),
        "time_s": elapsed,
    }
    status = 0 if result.converged else EXIT_NOT_CONVERGED
    if arguments.json:
        print(json.dumps(report))
        return status
    print(f"grasp {problem.name}: {problem.n_contacts} contacts, cost {result.cost_name}, "
          f"method {result.method}")
    print(f"{'contact':>7} {'normal N':>10} {'tangent1 N':>11} {'tangent2 N':>11} {'mu':>5} {'margin N':>9}")
    for index, (force, margin) in enumerate(zip(forces, margins)):
        print(f"{index:>7} {force[0]:>10.4f} {force[1]:>11.4f} {force[2]:>11.4f} "
              f"{problem.mu[index]:>5.2f} {margin:>9.4f}")
    print(f"cost {result.cost:.8g}   iterations {result.iterations} ({result.stopping_reason})   "
          f"residual |Wc + f_ext| {residual:.2e}   min cone margin {np.min(margins):.4f} N   "
          f"time {elapsed * 1e3:.2f} ms")
    return status


def _bench_bus_options(arguments: argparse.Namespace) -> dict | None:
    """``bench loop``'s python-can bus: ``can.Bus``'s arguments, ``fd``
    saying whether the bus carries CAN FD; None (in process on a virtual bus)
    when neither the options nor python-can's configuration name an
    interface, or they name ``virtual``, which no second process reaches.
    BusConfigError (a ValueError) for a bus that cannot be."""
    choice = resolve_bus(arguments, default=None)
    if choice is None or choice.interface == "virtual":
        return None
    return choice.config | {"fd": choice.fd}


def _bench_command(arguments: argparse.Namespace) -> int:
    if arguments.suite == "loop":
        try:
            check_bus_numbers(arguments)
            bus_options = _bench_bus_options(arguments)
        except ValueError as error:
            print(f"error: {error}", file=sys.stderr)
            return EXIT_BAD_INPUT
    if arguments.suite == "arith" and arguments.q_format == "auto":
        print("error: --q-format: bench arith measures one format Qm.n, got auto", file=sys.stderr)
        return EXIT_BAD_INPUT
    if arguments.suite == "loop":
        from .bench.loop import run_loop_bench

        return run_loop_bench(duration_s=arguments.duration, out=arguments.out,
                              arith=arguments.arith, q_format=arguments.q_format, scenario=arguments.scenario,
                              bus_options=bus_options, profiles=arguments.profile,
                              cpu_hz=arguments.cpu_hz, peer_kind=arguments.peer)
    if arguments.suite == "m68k":
        from .bench.m68k import run_m68k_bench

        return run_m68k_bench(q_format="Q16.16" if arguments.q_format == "auto" else arguments.q_format,
                              out=arguments.out, as_json=arguments.json)
    if arguments.suite == "codec":
        from .bench.codec import run_codec_bench

        return run_codec_bench(runs=arguments.runs or 2000, out=arguments.out)
    if arguments.suite == "arith":
        from .bench.arith import run_arith_bench
        from .demo import q_format_refusal

        try:
            return run_arith_bench(q_format=arguments.q_format, out=arguments.out)
        except (ArithmeticError, ValueError) as error:
            print(f"error: {q_format_refusal(arguments.q_format, error)}", file=sys.stderr)
            return EXIT_BAD_INPUT
    if arguments.arith != "float":
        print("error: bench solver compares the float methods with Clarabel; the fixed-point path is measured "
              "by bench arith and bench m68k (and bench loop --arith fixed|m68k)", file=sys.stderr)
        return EXIT_BAD_INPUT
    from .bench.solver import run_solver_bench

    return run_solver_bench(runs=arguments.runs or 100, out=arguments.out)


def _report_command(arguments: argparse.Namespace) -> int:
    from .results.collect import ReportOptions
    from .results.write import write_report

    write_report(ReportOptions(runs=arguments.runs, loop_duration_s=arguments.duration, points=arguments.points,
                               max_fingers=arguments.max_fingers, repeats=arguments.repeats), arguments.out)
    return 0


def _iterations(text: str) -> int | None:
    """``--max-iter`` of the tick loop: K >= 1, or auto (None)."""
    return None if text == "auto" else positive_int(text)


def _share(text: str) -> float:
    """``--cpu-budget``: a share of the period, 0 < share <= 1."""
    share = positive_float(text)
    if share > 1:
        raise argparse.ArgumentTypeError(f"must be a share of the period, 0 < share <= 1, got {text}")
    return share


def _q_format(text: str) -> str:
    """``--q-format``: a valid Qm.n, or auto."""
    if text != "auto":
        try:
            parse_q_format(text)
        except ValueError as error:
            raise argparse.ArgumentTypeError(str(error)) from None
    return text


def _cpus(text: str) -> tuple[int, ...]:
    """``--cpus``: CPU ids separated by commas, each one this process may run on."""
    cpus = tuple(non_negative_int(value) for value in text.split(","))
    allowed = os.sched_getaffinity(0)
    absent = [cpu for cpu in cpus if cpu not in allowed]
    if absent:
        raise argparse.ArgumentTypeError(f"CPU {', '.join(map(str, absent))} not available here "
                                         f"(this process may run on {', '.join(map(str, sorted(allowed)))})")
    return cpus


def _arith_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--arith", choices=("float", "fixed", "m68k", "m68k-fpu"), default="float",
                        help="the tick recursion in float64, in fixed-point integers, or in those integers as "
                             "MC68040 machine code on an emulated CPU (m68k), or the float64 tick in doubles on "
                             "that CPU's FPU (m68k-fpu; default float)")
    parser.add_argument("--cpu-hz", type=positive_float, default=25e6, metavar="HZ",
                        help="the emulated 68040's clock, Hz (default 25e6): its time for --arith m68k, and the "
                             "budget of --max-iter auto for every arith")
    parser.add_argument("--cpu-budget", type=_share, default=0.8, metavar="SHARE",
                        help="the share of each period the 68040 computes, the rest being its I/O (0 < SHARE <= 1, "
                             "default 0.8): period x --cpu-hz x SHARE cycles per tick")
    parser.add_argument("--q-format", type=_q_format, default="Q16.16", metavar="Qm.n|auto",
                        help="fixed-point format: m integer bits (sign included) + n fraction bits <= 32 "
                             "(default Q16.16); auto: the finest that holds the force limits, mu and cone margin")
    _kernel_option(parser)


def _kernel_option(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--kernel", choices=("compiled", "numpy"), default="compiled",
                        help="compiled numba kernels (default; compiled once, then loaded from the cache) or the "
                             "numpy reference")


def _core_options(parser: argparse.ArgumentParser) -> None:
    """The options that shape the controller core's answers (a replay needs the run's)."""
    parser.add_argument("--cone-margin", type=positive_float, default=0.01, help="cone margin of every setpoint, N")
    parser.add_argument("--safe-state", choices=("grip", "release"), default="grip",
                        help="after --hold-ticks of a fault: squeeze (grip) or NMT stop (release)")
    parser.add_argument("--hold-ticks", type=non_negative_int, default=50,
                        help="ticks the last valid setpoint holds in a fault")
    parser.add_argument("--projector", choices=("reduced", "literal"), default="reduced",
                        help="Q-bar of (17): 3N x 3N (default) or the paper's n^2 x n^2")
    parser.add_argument("--max-lost", type=integer(0, 7), default=1, metavar="N",
                        help="fingers that may be lost at once with the others taking their load on a sub-grasp "
                             "prepared at start-up (default 1; 0: a lost finger is a fault)")
    parser.add_argument("--max-delta-counter", type=integer(1, 7), default=1, metavar="N",
                        help="E2E profile 2's MaxDeltaCounterInit of the tick's frames (default 1): the "
                             "counter step accepted after a frame taken is N + 1, one more for each SYNC "
                             "without the frame")
    parser.add_argument("--actuator-fault-ticks", type=integer(1), default=3, metavar="N",
                        help="a finger that reports saturated or slip N ticks in a row is lost, its measured "
                             "force held, until the bit clears (default 3)")
    _arith_options(parser)


def _core_fields(arguments: argparse.Namespace) -> dict:
    """ControllerConfig fields from the core options (see _core_options)."""
    return {"cone_margin_n": arguments.cone_margin, "safe_state": arguments.safe_state,
            "hold_ticks": arguments.hold_ticks, "projector": arguments.projector, "max_lost": arguments.max_lost,
            "max_delta_counter": arguments.max_delta_counter, "actuator_fault_ticks": arguments.actuator_fault_ticks,
            "arith": arguments.arith, "q_format": arguments.q_format,
            "cpu_hz": arguments.cpu_hz, "cpu_budget": arguments.cpu_budget, "kernel": arguments.kernel}


def _loop_options(parser: argparse.ArgumentParser, default_duration: float | None) -> None:
    """The tick loop's options; ``default_duration``: s, None for a run until SIGINT (Ctrl-C) or SIGTERM."""
    parser.add_argument("--tick-hz", type=positive_float, default=250.0, help="tick rate, Hz (default 250)")
    parser.add_argument("--duration", type=positive_float, default=default_duration, metavar="S",
                        help="run time, s (default: " + ("until Ctrl-C or SIGTERM, which end the run at a tick "
                                                         "boundary with its report and exit 0)"
                                                         if default_duration is None else f"{default_duration:g})"))
    parser.add_argument("--cycle-model", choices=("musashi", "um"), default="musashi",
                        help="with --arith m68k: the emulated 68040's cycles by Musashi alone (default), or also by "
                             "the MC68040 User's Manual's times with an instruction-cache model (um: every "
                             "instruction priced, slow; the report's m68k.um_cycles_per_tick)")
    parser.add_argument("--max-iter", type=_iterations, default=None, metavar="K|auto",
                        help="iterations of (17) per tick; auto (default): per grasp, the most whose tick fits "
                             "the emulated 68040's budget (--cpu-hz, --cpu-budget), from its counted cycles")
    parser.add_argument("--report", type=writable_file, help="write the JSON report here")
    parser.add_argument("--log", type=writable_file, action="append", metavar="FILE",
                        help="record every frame, both directions, through python-can's writers (format from "
                             "the extension: .log candump, .asc, .blf, .csv, .trc); repeat for several formats. "
                             "A file that cannot be written (a full disk) or frames the writer falls too far "
                             "behind for are counted, the run goes on and exits 3 (see exit status)")
    parser.add_argument("--series-ticks", type=integer(1), default=10_000, metavar="N",
                        help="the last ticks the report's plots and series keep (default 10000); the whole run's "
                             "figures come from running aggregates, so memory stays fixed however long the run")
    _core_options(parser)
    parser.add_argument("--fingers", type=integer(1, MAX_FINGERS), default=None,
                        help=f"wait at start-up until this many fingers (1..{MAX_FINGERS}) answer")
    parser.add_argument("--geometry-timeout", type=positive_float, default=1.0, help="start-up wait for geometry, s")
    parser.add_argument("--join-wait", type=positive_float, default=2.0,
                        help="joining a running hand, the longest start-up waits for a silent finger, s (default 2)")
    parser.add_argument("--wrench-timeout", type=positive_float, default=0.1,
                        help="start-up wait for the first wrench after SYNC, s (default 0.1)")
    parser.add_argument("--overrun-policy", choices=("skip", "restart"), default="skip",
                        help="after an overrun: skip the missed cycles keeping the phase, or restart the schedule")
    parser.add_argument("--sched-fifo", type=integer(1, 99), metavar="PRIO",
                        help="run the loop SCHED_FIFO at PRIO 1..99")
    parser.add_argument("--cpus", type=_cpus, help="pin the loop to these CPUs, e.g. 1 or 0,1")
    parser.add_argument("--mlock", action="store_true", help="lock the process memory")
    parser.add_argument("--gc-freeze", action="store_true", help="freeze the garbage collector during the loop")
    parser.add_argument("--auth", action="store_true",
                        help="with --fd: SYNC, NMT, setpoints, contact states and the wrench travel SecOC-secured "
                             "(AES-128 CMAC truncated to 32 bits, 8-bit freshness), under one key per finger and "
                             "one for the wrench source")


def _bus_profile(bus: Mapping) -> dict:
    """ControllerConfig's fd, data_bitrate and bitrate from the bus's
    options (python-can's ``--fd``, ``--data-bitrate``, ``-b``, or its
    configuration); ValueError for a data bitrate without ``fd``."""
    fd, data_bitrate, bitrate = bus.get("fd", False), bus.get("data_bitrate"), bus.get("bitrate")
    if data_bitrate is not None and not fd:
        raise ValueError(f"--data-bitrate {data_bitrate}: the data phase is CAN FD's, give --fd too")
    return {"fd": bool(fd), **({"data_bitrate": data_bitrate} if data_bitrate is not None else {}),
            **({"bitrate": bitrate} if bitrate is not None else {})}


def _fd_options(parser: argparse.ArgumentParser) -> None:
    """python-can's ``--fd`` and ``--data-bitrate`` (``can.cli.add_bus_arguments``), for ``demo``'s virtual bus."""
    parser.add_argument("--fd", dest="fd", default=argparse.SUPPRESS, action="store_true",
                        help="the CAN FD bus profile: CAN FD frames with bit-rate switching, one setpoint frame for "
                             "every finger, the wrench in one frame (default: classic CAN)")
    parser.add_argument("--data-bitrate", dest="data_bitrate", type=int, default=argparse.SUPPRESS,
                        metavar="DATA_BITRATE", help="CAN FD data-phase bitrate for the bus load budget, bit/s "
                                                     "(default 5000000)")


def _config_and_realtime(arguments: argparse.Namespace, bus: Mapping):
    """The controller's configuration and real-time options, on the bus of
    ``bus`` (its options, see :func:`_bus_profile`)."""
    from .config import ControllerConfig
    from .realtime import RealtimeOptions

    config = ControllerConfig(**_bus_profile(bus), auth=arguments.auth, tick_hz=arguments.tick_hz,
                              max_iterations=arguments.max_iter,
                              overrun_policy=arguments.overrun_policy,
                              fingers=arguments.fingers, geometry_timeout_s=arguments.geometry_timeout,
                              join_wait_s=arguments.join_wait,
                              wrench_timeout_s=arguments.wrench_timeout,
                              series_ticks=arguments.series_ticks, cycle_model=arguments.cycle_model,
                              **_core_fields(arguments))
    return config, RealtimeOptions(arguments.sched_fifo, arguments.cpus, arguments.mlock, arguments.gc_freeze)


def _demo_command(arguments: argparse.Namespace) -> int:
    from .demo import demo

    try:
        check_bus_numbers(arguments)
        config, realtime = _config_and_realtime(arguments, vars(arguments))
        keys = _keys(arguments, ephemeral=True)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT
    return demo(config, arguments.duration, arguments.report, arguments.plots, arguments.scenario, realtime,
                arguments.log or [], arguments.peer, keys)


def _run_command(arguments: argparse.Namespace) -> int:
    from .demo import execute
    from .port import shutdown_bus

    try:
        check_bus_numbers(arguments)
        choice = resolve_bus(arguments)
        if vcan_missing(choice):
            print(VCAN_HELP, file=sys.stderr)
            return EXIT_BAD_INPUT
        config, realtime = _config_and_realtime(arguments, choice.config)
        keys = _keys(arguments)
        bus = choice.open()
    except (ValueError, BusOpenError) as error:  # BusConfigError is a ValueError
        print(f"error: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT
    print(f"controller: bus {choice.describe()}", file=sys.stderr)
    try:
        return execute(bus, config, arguments.duration, arguments.report, None, realtime,
                       log_paths=arguments.log or [], log_channel=choice.channel, keys=keys,
                       bus_summary=choice.summary())
    finally:
        if (problem := shutdown_bus(bus)) is not None:
            print(f"warning: {problem}", file=sys.stderr)


def _keys(arguments: argparse.Namespace, ephemeral: bool = False):
    """The links' keys from ``--key-file`` for ``--auth`` (None without it:
    ``ephemeral`` ones then, demo's, else refused); ValueError (KeyFileError)
    for a refused file or a missing flag."""
    from hand_protocol.secoc import load_key_file

    if arguments.key_file is not None and not arguments.auth:
        raise ValueError("--key-file: the keys serve --auth, which was not given")
    if arguments.auth and arguments.key_file is None and not ephemeral:
        raise ValueError("--auth: give the links' keys with --key-file KEYS.json")
    return None if arguments.key_file is None else load_key_file(arguments.key_file)


def _replay_command(arguments: argparse.Namespace) -> int:
    from hand_protocol.secoc import load_key_file

    from .config import ControllerConfig
    from .replay import ReplayError, read_log, replay, replay_table, split_ticks

    try:
        config = ControllerConfig(**_core_fields(arguments))
        keys = None if arguments.key_file is None else load_key_file(arguments.key_file)
        result = replay(split_ticks(read_log(arguments.log)), config, from_tick=arguments.from_tick,
                        ticks=arguments.ticks, keep_rows=arguments.ticks is not None and not arguments.json,
                        keys=keys)
    except (ReplayError, GraspError, ValueError, ArithmeticError) as error:
        print(f"error: {arguments.log}: {error}", file=sys.stderr)
        return EXIT_BAD_INPUT
    print(json.dumps(result.as_dict()) if arguments.json else replay_table(result))
    return 0 if result.mismatches == 0 and result.fault_flag_mismatches == 0 else 1


def _key_file_option(parser: argparse.ArgumentParser, more: str) -> None:
    parser.add_argument("--key-file", metavar="KEYS.json",
                        help="with --auth: JSON of node name (FINGER_1..FINGER_8, WRENCH_SOURCE) to its 128-bit "
                             "key in hex, readable by its owner only (chmod 600); the freshness is kept beside it "
                             f"in KEYS.json.freshness{more}")


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``python -m controller``."""
    parser = ArgumentParser(prog=program_name("controller"), description="Grasp-force optimization for a dexterous hand.",
                            epilog=EXIT_STATUS, formatter_class=argparse.RawDescriptionHelpFormatter)
    add_version(parser)
    commands = parser.add_subparsers(dest="command", required=True)
    run_parser = commands.add_parser("run", help="the tick loop on a CAN bus (options, else python-can's "
                                                 "configuration, else SocketCAN vcan0: docs/buses.md)")
    import can.cli

    can.cli.add_bus_arguments(run_parser)
    _loop_options(run_parser, default_duration=None)
    _key_file_option(run_parser, "")
    run_parser.set_defaults(handler=_run_command)
    demo_parser = commands.add_parser("demo", help="the finger bus and the controller on a bus of their own: in "
                                                   "process on a virtual bus, or two processes on ipcbus")
    _loop_options(demo_parser, default_duration=5.0)
    demo_parser.add_argument("--plots", type=writable_folder, help="write PNG plots into this folder")
    demo_parser.add_argument("--scenario", help="finger bus scenario (default: the paper's)")
    demo_parser.add_argument("--peer", choices=("thread", "process"), default="thread",
                             help="the finger bus in a thread of this process on a virtual bus (default), or as "
                                  "its own process, python -m firmware_sim run, both on a fresh ipcbus channel")
    _fd_options(demo_parser)
    _key_file_option(demo_parser, "; both sides use it (default: ephemeral keys, in memory)")
    demo_parser.set_defaults(handler=_demo_command)
    solve_parser = commands.add_parser("solve", help="optimise the contact forces of one grasp")
    solve_parser.add_argument("grasp", metavar="GRASP",
                              help="grasp JSON file (format of paper_example.json), or the name of a grasp "
                                   f"shipped with the package, from any folder: {', '.join(shipped_grasps())}; "
                                   "an existing file wins over a name")
    solve_parser.add_argument("--cost", choices=("phi", "psi"), default="phi",
                              help="Phi (6) or Psi (7); default phi")
    solve_parser.add_argument("--method", choices=METHODS, default="dikin",
                              help="algorithm; default dikin ((25) for phi, (26) for psi)")
    solve_parser.add_argument("--tol", type=positive_float, default=DEFAULT_TOLERANCE,
                              help=f"stop when the relative stationarity (the constrained gradient in the "
                                   "metric (8) over the size of its terms, docs/optimizer.md) is below T "
                                   f"(default {DEFAULT_TOLERANCE:g})")
    solve_parser.add_argument("--max-iter", type=non_negative_int, default=None,
                              help="most iterations (integration steps for flows)")
    solve_parser.add_argument("--time-limit", type=positive_float, default=DEFAULT_TIME_LIMIT, metavar="S",
                              help=f"start no new step after S seconds (default {DEFAULT_TIME_LIMIT:g}); a run "
                                   "that stops before its tolerance exits 1 and still prints its result")
    solve_parser.add_argument("--json", action="store_true", help="one JSON object on stdout")
    _kernel_option(solve_parser)
    solve_parser.set_defaults(handler=_solve_command)
    bench_parser = commands.add_parser("bench", help="benchmarks that print figures")
    bench_parser.add_argument("suite", choices=("solver", "loop", "arith", "codec", "m68k"),
                              help="which benchmark (arith: float64 against fixed point; codec: µs per frame of "
                                   "the compiled codec against cantools; m68k: the tick kernel's cycles on the "
                                   "emulated MC68040)")
    bench_parser.add_argument("--json", action="store_true", help="m68k: one JSON object on stdout")
    bench_parser.add_argument("--runs", type=positive_int, default=None,
                              help="solver: solves per case (default 100); codec: timed calls per frame and path "
                                   "(default 2000)")
    bench_parser.add_argument("--duration", type=positive_float, default=10.0,
                              help="loop: seconds per rate (default 10)")
    bench_parser.add_argument("--out", type=writable_file, help="write the JSON report here (default: none, the table only)")
    bench_parser.add_argument("--scenario", help="loop: finger bus scenario (default: the paper's)")
    bench_parser.add_argument("--peer", choices=("thread", "process"), default="thread",
                              help="loop, in process: the demo with the finger bus in a thread on a virtual bus "
                                   "(default), or also, beside it, as its own process on a fresh ipcbus channel")
    from .bench.loop import PROFILES as LOOP_PROFILES

    bench_parser.add_argument("--profile", action="append", choices=[profile.name for profile in LOOP_PROFILES],
                              help="loop: a bus profile to measure (repeat for several; default all)")
    can.cli.add_bus_arguments(bench_parser, group_title="loop: a python-can bus (default: python-can's configuration, "
                                                        "else virtual, in process; docs/buses.md); the finger bus "
                                                        "runs as a second process on it, and the CAN FD profiles run "
                                                        "only with --fd")
    _arith_options(bench_parser)
    bench_parser.set_defaults(handler=_bench_command)
    report_parser = commands.add_parser("report", help="the paper's figures, LP comparison, scaling, bus load: "
                                                       "PNGs and a Markdown summary")
    report_parser.add_argument("--out", type=writable_folder, default="report",
                               help="the folder it writes summary.md, summary.json and the PNGs into (default: "
                                    "./report, made if absent)")
    report_parser.add_argument("--runs", type=positive_int, default=20, help="solves per method for the timing table")
    report_parser.add_argument("--duration", type=positive_float, default=5.0,
                               help="tick loop seconds per rate (default 5)")
    report_parser.add_argument("--points", type=integer(2), default=241,
                               help="points of the rotating-wrench trajectory")
    report_parser.add_argument("--max-fingers", type=integer(2), default=16, help="largest N of the scaling runs")
    report_parser.add_argument("--repeats", type=positive_int, default=200, help="timed iterations per scaling point")
    _kernel_option(report_parser)
    report_parser.set_defaults(handler=_report_command)
    replay_parser = commands.add_parser("replay", help="a logged run's ticks again, no bus, no clock: are the "
                                                       "logged setpoints reproduced?")
    replay_parser.add_argument("log", metavar="LOG", help="a controller's --log file (any can.LogReader format)")
    replay_parser.add_argument("--json", action="store_true", help="one JSON object on stdout")
    replay_parser.add_argument("--from-tick", type=non_negative_int, default=0,
                               help="compare from this tick on (counted from 0; earlier ones are replayed too)")
    replay_parser.add_argument("--ticks", type=positive_int, default=None,
                               help="compare this many ticks, and list their setpoints (default: all, summary only)")
    replay_parser.add_argument("--key-file", metavar="KEYS.json",
                               help="an --auth run's key file: the received frames are verified as they were live")
    _core_options(replay_parser)
    replay_parser.set_defaults(handler=_replay_command)
    return parser


def missing_extras(arguments: argparse.Namespace) -> str | None:
    """The line for an optional extra the command needs and lacks (None:
    nothing missing), so it is refused before any work starts."""
    command, suite = arguments.command, getattr(arguments, "suite", None)
    if command == "demo" and arguments.plots:
        return missing_extra("demo --plots", "plots", ("matplotlib",))
    if suite == "solver":
        return missing_extra("bench solver", "bench", ("cvxpy", "clarabel"))
    if command == "report":
        return missing_extra("report", "report", ("matplotlib", "scipy", "cvxpy", "clarabel"))
    return None


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code (EXIT_STATUS)."""
    try:
        with sigterm_interrupts():
            return _command(build_parser().parse_args(argv))
    except KeyboardInterrupt as interrupt:
        return report_interrupt(interrupt)


def _command(arguments: argparse.Namespace) -> int:
    missing = missing_extras(arguments)
    if missing:
        print(f"error: {missing}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if getattr(arguments, "kernel", None):
        set_default_kernel(arguments.kernel)  # every solve and plan the command makes
    return arguments.handler(arguments)
