# Every command line refuses a bad value as a user meets it: exit 2, one short line naming the option, no traceback.
"""Each case runs ``python -m <package> ...`` in a subprocess, as a user runs
it. The whole table runs once, four at a time, in a module fixture; the
tests look their case up. Every bad value must fail before a run starts; the
options a case does not test are set to short runs, in case it does not."""

from __future__ import annotations

import errno
import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from tests.conftest import REPOSITORY
from tests.forked_command_lines import run_all

MISSING = "/nonexistent-folder/out.json"
PAPER_GRASP = REPOSITORY / "firmware_sim" / "scenarios" / "paper_example.json"
SCENARIOS = {
    "bad_json": "{not json",
    "no_grasp": json.dumps({"grasp": "absent_grasp.json"}),
    "bad_rate": json.dumps({"grasp": str(PAPER_GRASP), "faults": {"drop": 1.5}}),
    "bad_event": json.dumps({"grasp": str(PAPER_GRASP), "events": [{"at": 0, "kind": "explode", "finger": 1}]}),
    "typo": json.dumps({"grasp": str(PAPER_GRASP), "actuator": {"time_constant": 0.5}}),
}
TYPO_GRASP = json.loads(PAPER_GRASP.read_text())
TYPO_GRASP["contacts"][0]["nromal"] = TYPO_GRASP["contacts"][0].pop("normal")
#: An unknown key's case -> the end of its one stderr line.
TYPO = "typo.json: actuator.time_constant: unknown key (did you mean 'time_constant_s'?)"
UNKNOWN_KEYS = {
    "firmware_sim run --scenario {tmp}/typo.json": TYPO,
    "demo --scenario {tmp}/typo.json": TYPO,
    "solve {tmp}/typo_grasp.json": "typo_grasp.json: contacts[0].nromal: unknown key (did you mean 'normal'?)",
}
SCENARIO_CASES = [("--scenario", "{tmp}/absent.json"), ("--scenario", "{tmp}"), ("--scenario", "nosuch"),
                  *(("--scenario", f"{{tmp}}/{name}.json") for name in SCENARIOS)]

#: The tick loop's options (run and demo share them): demo tries every value, run the first of each.
LOOP_CASES = {
    "--tick-hz": ["0", "-250", "nan", "inf", "fast"], "--duration": ["-1", "0", "nan", "inf"],
    "--max-iter": ["0", "-3", "many"], "--report": [MISSING, "{tmp}"],
    "--cpu-budget": ["0", "-0.5", "1.5", "nan", "most"], "--target-mflops": ["3.5"],  # the MFLOPS model is gone
    "--cone-margin": ["0", "-0.01"], "--safe-state": ["drop"], "--hold-ticks": ["-1", "1.5"], "--fingers": ["0", "9"],
    "--geometry-timeout": ["0", "-1"], "--overrun-policy": ["ignore"], "--projector": ["full"], "--arith": ["double"],
    "--wrench-timeout": ["0", "-0.1", "nan"], "--join-wait": ["0", "-1", "nan"], "--max-lost": ["-1", "8", "one"],
    "--actuator-fault-ticks": ["0", "2.5"],
    "--q-format": ["Q16", "Q1.5", "Q20.20"], "--sched-fifo": ["0", "100"],
    "--cpus": ["1,,2", "-1", "a", str(max(os.sched_getaffinity(0)) + 1)],
    "--mlock=yes": [], "--gc-freeze=no": [], "--log": [MISSING, "{tmp}/bus.xyz", "{tmp}"],
}
BUS_CASES = [("-b", "0"), ("-b", "-5"), ("-b", "x"), ("--data-bitrate", "0"), ("-i", "nosuch"),
             ("--bus-kwargs", "=1")]

COMMANDS = {
    "run": ["controller", "run", "-i", "virtual", "-c", "bad-run", "--duration", "0.2"],
    "demo": ["controller", "demo", "--duration", "0.2"],
    "solve": ["controller", "solve"],
    "bench": ["controller", "bench"],
    "bench loop": ["controller", "bench", "loop", "--duration", "0.05"],
    "report": ["controller", "report", "--out", "{tmp}/report", "--runs", "1", "--duration", "0.05", "--points", "2",
               "--max-fingers", "2", "--repeats", "1"],
    "firmware_sim run": ["firmware_sim", "run", "-i", "virtual", "-c", "bad-sim", "--duration", "0.2"],
    "firmware_sim slcan": ["firmware_sim", "slcan", "--duration", "0.2"],
    "hand_protocol table": ["hand_protocol", "table"],
    "replay": ["controller", "replay"],
}
LONG_NAMES = {"-b": "--bitrate", "-i": "--interface"}


def _cases() -> dict[str, tuple[list[str], str]]:
    """case id -> (argv after ``python -m``, what stderr must name: by
    default the case's first option)."""
    cases = {}

    def add(command, options, named=None):
        flag = next(option.split("=")[0] for option in options if option.startswith("-")) if named is None else named
        cases[f"{command} {' '.join(options)}"] = (COMMANDS[command] + list(options), LONG_NAMES.get(flag, flag))

    for option, values in LOOP_CASES.items():
        for index, value in enumerate(values or [None]):
            options = (option,) if value is None else (option, value)
            add("demo", options)
            if index == 0:
                add("run", options)
    for options in BUS_CASES:
        add("run", options)
        add("firmware_sim run", options)
    for options in SCENARIO_CASES:
        for command in ("demo", "bench loop", "firmware_sim run", "firmware_sim slcan"):
            add(command, options)
    add("demo", ("--arith", "fixed", "--projector", "literal"), "projector")
    add("demo", ("--q-format", "Q2.1", "--arith", "fixed"))
    add("demo", ("--plots", "{tmp}/a_file/plots"))
    add("solve", ("/nonexistent-folder/grasp.json",), "grasp")
    add("solve", ("{tmp}/typo_grasp.json",), "contacts[0].nromal")
    for options in [("--cost", "chi"), ("--method", "simplex"), ("--tol", "0"), ("--tol", "-1"), ("--tol", "nan"),
                    ("--tol", "inf"), ("--max-iter", "-1"), ("--max-iter", "x")]:
        add("solve", ("paper_example", *options))
    add("bench", ("everything",), "suite")
    for options in [("solver", "--runs", "0"), ("solver", "--runs", "-5"), ("loop", "--duration", "-2"),
                    ("loop", "--duration", "nan"), ("solver", "--out", MISSING), ("arith", "--out", "{tmp}"),
                    ("arith", "--q-format", "auto"), ("arith", "--q-format", "Q16"), ("arith", "--q-format", "Q2.1"),
                    ("solver", "--arith", "fixed"), ("loop", "--arith", "double"),
                    ("loop", "--q-format", "Q2.1", "--arith", "fixed", "--duration", "0.02")]:
        add("bench", options)
    for options in [("--out", "{tmp}/a_file"), ("--runs", "0"), ("--duration", "0"), ("--duration", "nan"),
                    ("--points", "1"), ("--max-fingers", "1"), ("--repeats", "0"), ("--target-mflops", "3.5")]:
        add("report", options)
    for options in [("--duration", "-3"), ("--duration", "0"), ("--duration", "nan"), ("--duration", "inf"),
                    ("--summary", MISSING), ("--summary", "{tmp}")]:
        add("firmware_sim run", options)
        add("firmware_sim slcan", options)
    for options in [("--log", MISSING), ("--log", "{tmp}/bus.xyz"), ("--log", "{tmp}")]:
        add("firmware_sim run", options)
    add("replay", ("{tmp}/absent.log",), "absent.log")
    add("replay", ("{tmp}/a_file",), "a_file")
    add("replay", ("{tmp}/bad_json.json",), "bad_json.json")
    add("replay", ("{tmp}/foreign.log",), "foreign.log")
    for options in [("--from-tick", "-1"), ("--from-tick", "x"), ("--ticks", "0"), ("--ticks", "nan"),
                    ("--hold-ticks", "-1"), ("--cone-margin", "0"), ("--safe-state", "drop"),
                    ("--q-format", "Q16"), ("--max-lost", "8"), ("--cpu-budget", "2")]:
        add("replay", ("{tmp}/foreign.log", *options))
    add("hand_protocol table", ("--out", MISSING))
    add("hand_protocol table", ("--out", "{tmp}"))
    for package in ("controller", "firmware_sim", "hand_protocol"):
        cases[f"{package} without a command"] = ([package], "command")
        cases[f"{package} unknown command"] = ([package, "fly"], "command")
    return cases


CASES = _cases()
#: Bus failures, run like the table but checked on their own.
SPECIAL = {
    "run without bus options": ["controller", "run", "--duration", "0.1"],
    "firmware_sim run without bus options": ["firmware_sim", "run", "--duration", "0.1"],
    "run on socketcan can9": ["controller", "run", "-i", "socketcan", "-c", "can9", "--duration", "0.1"],
    "run on channel can9": ["controller", "run", "-c", "can9", "--duration", "0.1"],
    "firmware_sim on socketcan can9": ["firmware_sim", "run", "-i", "socketcan", "-c", "can9", "--duration", "0.1"],
}


def _kernel_has_socketcan() -> bool:
    try:
        socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW).close()
    except AttributeError:  # no AF_CAN in this Python
        return False
    except OSError as error:
        return error.errno != errno.EAFNOSUPPORT
    return True


@pytest.fixture(scope="module")
def completed(tmp_path_factory) -> dict[str, subprocess.CompletedProcess]:
    """Every case of CASES and SPECIAL, each its own process (forked from one
    that loaded the command lines, tests/forked_command_lines.py), four at a time."""
    folder = tmp_path_factory.mktemp("command_lines")
    for name, text in SCENARIOS.items():
        (folder / f"{name}.json").write_text(text)
    (folder / "typo_grasp.json").write_text(json.dumps(TYPO_GRASP))
    (folder / "a_file").write_text("not a folder")
    (folder / "foreign.log").write_text("".join(f"({1.0 + index:f}) vcan0 7F0#01 R\n" for index in range(20)))
    runs = {name: [part.format(tmp=folder) for part in argv]
            for name, argv in {**{name: case[0] for name, case in CASES.items()}, **SPECIAL}.items()}
    environment = {key: value for key, value in os.environ.items() if not key.startswith("CAN_")} | {"HOME": str(folder)}
    return run_all(runs, folder, environment)


def _assert_refused(result: subprocess.CompletedProcess, max_lines: int = 3) -> None:
    assert result.returncode == 2, (result.returncode, result.stderr[-2000:])
    assert "Traceback" not in result.stdout + result.stderr, result.stderr
    assert len(result.stderr.splitlines()) <= max_lines, result.stderr


@pytest.mark.parametrize("case", sorted(CASES))
def test_a_bad_value_exits_2_with_a_short_line_naming_it(case, completed):
    result = completed[case]
    _assert_refused(result)
    assert CASES[case][1] in result.stderr, result.stderr
    assert result.stdout == "", result.stdout


@pytest.mark.parametrize("case", sorted(UNKNOWN_KEYS))
def test_an_unknown_key_is_one_line_naming_its_path_and_the_closest_key(case, completed):
    result = completed[case]
    _assert_refused(result, max_lines=1)
    assert result.stderr.rstrip("\n").endswith(UNKNOWN_KEYS[case]), result.stderr


@pytest.mark.parametrize("command", ["demo", "bench loop", "firmware_sim run", "firmware_sim slcan"])
def test_a_scenario_name_that_is_not_shipped_is_refused_listing_the_shipped_ones(command, completed):
    result = completed[f"{command} --scenario nosuch"]
    _assert_refused(result, max_lines=1)
    shipped = sorted(path.stem for path in PAPER_GRASP.parent.glob("*.json") if path != PAPER_GRASP)
    assert f"(shipped: {', '.join(shipped)})" in result.stderr, result.stderr


@pytest.mark.skipif(os.path.exists("/sys/class/net/vcan0"), reason="vcan0 exists here")
@pytest.mark.parametrize("case", ["run without bus options", "firmware_sim run without bus options"])
def test_run_without_bus_options_or_vcan0_says_how_to_create_it(case, completed):
    from hand_protocol.bus_config import VCAN_HELP

    result = completed[case]
    _assert_refused(result, max_lines=VCAN_HELP.count("\n") + 1)
    assert VCAN_HELP in result.stderr


@pytest.mark.skipif(_kernel_has_socketcan(), reason="this kernel has SocketCAN")
@pytest.mark.parametrize("case", ["run on socketcan can9", "run on channel can9", "firmware_sim on socketcan can9"])
def test_socketcan_on_a_kernel_without_it_says_so(case, completed):
    result = completed[case]
    _assert_refused(result, max_lines=1)
    assert "SocketCAN" in result.stderr and "kernel" in result.stderr and "can9" in result.stderr
    assert "Namespace(" not in result.stderr and "Unable to instantiate" not in result.stderr
