# Every way python-can names a bus, for the controller's and the simulator's command lines alike.
"""Each bus path (options, ``--bus-kwargs``, ``~/.canrc``, ``CAN_INTERFACE``
& co., ``CAN_CONFIG``) resolves to the same bus for ``controller run``,
``controller bench loop`` and ``firmware_sim run``, and to the bus python-can's
own ``can.cli.create_bus_from_namespace`` opens: a frame sent on one arrives
on the other. HOME points to a temporary folder, so the user's own
config files are never read."""

from __future__ import annotations

import json
import re
import socket
import subprocess
import sys
import tomllib
from datetime import datetime, timedelta, timezone
from importlib.metadata import metadata, version

import can
import can.cli
import pytest

from controller.bench.loop import simulator_bus_arguments
from controller.cli import _bench_bus_options, build_parser as controller_parser, main as controller_main
from firmware_sim.cli import build_parser as simulator_parser, main as simulator_main
from firmware_sim.peer import start_peer
from hand_protocol import bus_config
from hand_protocol.bus_config import INTERFACE_EXTRAS, resolve_bus
from tests.conftest import REPOSITORY

CANRC = "[default]\ninterface = virtual\nchannel = from-file\nbitrate = 500000\n"
#: path -> (bus options on the command line, environment, ~/.canrc, the bus expected, where its interface is from)
PATHS = {
    "options": (["-i", "virtual", "-c", "from-options", "-b", "250000"], {}, None,
                {"interface": "virtual", "channel": "from-options", "bitrate": 250000}, "command line"),
    "options without a channel": (["-i", "virtual"], {}, None, {"interface": "virtual", "channel": None},
                                  "command line"),
    "bus kwargs": (["-i", "virtual", "--bus-kwargs", "channel=from-kwargs", "receive_own_messages=False"], {}, None,
                   {"interface": "virtual", "channel": "from-kwargs", "receive_own_messages": False}, "command line"),
    "config file": ([], {}, CANRC, {"interface": "virtual", "channel": "from-file", "bitrate": 500000},
                    "config file ~/.canrc"),
    "environment": ([], {"CAN_INTERFACE": "virtual", "CAN_CHANNEL": "from-env", "CAN_BITRATE": "800000"}, None,
                    {"interface": "virtual", "channel": "from-env", "bitrate": 800000}, "environment CAN_INTERFACE"),
    "CAN_CONFIG": ([], {"CAN_CONFIG": json.dumps({"interface": "virtual", "channel": "from-json", "fd": True})}, None,
                   {"interface": "virtual", "channel": "from-json", "fd": True}, "environment CAN_CONFIG"),
    # key by key: the channel from the options, the bitrate from the environment, the interface from the file
    "options over environment over file": (["-c", "from-options"], {"CAN_BITRATE": "125000"}, CANRC,
                                           {"interface": "virtual", "channel": "from-options", "bitrate": 125000},
                                           "config file ~/.canrc"),
}
REFUSED = "udp_multicast (from the {}) refused: its frames travel as UDP multicast datagrams on the network, so " \
          "they leave this machine"


@pytest.fixture
def home(monkeypatch, tmp_path):
    """A HOME of its own, no CAN_ variable, and none of python-can's machine-wide files: only what a test sets."""
    for variable in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(variable, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setattr(can.util, "CONFIG_FILES", [path for path in can.util.CONFIG_FILES if path.startswith("~")])
    return tmp_path


def _set_up(path: str, home, monkeypatch) -> list[str]:
    options, environment, canrc, _, _ = PATHS[path]
    for variable, value in environment.items():
        monkeypatch.setenv(variable, value)
    if canrc is not None:
        (home / ".canrc").write_text(canrc)
    return options


def _subprocess_environment(home, **variables) -> dict:
    """The environment of a command a user runs, with ``home`` as HOME and only the CAN_ variables given."""
    import os

    if os.path.exists("/etc/can.conf"):
        pytest.skip("this machine has a /etc/can.conf, which python-can reads in every process")
    return {key: value for key, value in os.environ.items() if not key.startswith("CAN_")} | {"HOME": str(home)} \
        | variables


@pytest.mark.parametrize("path", sorted(PATHS))
def test_both_command_lines_resolve_the_bus_python_can_opens(path, home, monkeypatch):
    options = _set_up(path, home, monkeypatch)
    expected, source = PATHS[path][3], PATHS[path][4]
    controller = resolve_bus(controller_parser().parse_args(["run", *options]))
    simulator = resolve_bus(simulator_parser().parse_args(["run", *options]))
    assert controller == simulator
    assert {key: controller.config.get(key) for key in expected} == expected and controller.source == source
    namespace = simulator_parser().parse_args(["run", *options])
    with controller.open() as ours, can.cli.create_bus_from_namespace(namespace) as python_cans:
        ours.send(can.Message(arbitration_id=0x123, data=b"\x01", is_extended_id=False))
        heard = python_cans.recv(timeout=5.0)
    assert heard is not None and heard.arbitration_id == 0x123  # python-can's own resolution: the same channel


@pytest.mark.parametrize("path", sorted(PATHS))
def test_bench_loop_runs_in_process_on_a_virtual_bus_whatever_names_it(path, home, monkeypatch):
    options = _set_up(path, home, monkeypatch)
    assert _bench_bus_options(controller_parser().parse_args(["bench", "loop", *options])) is None


def test_the_default_is_socketcan_vcan0_for_both_and_in_process_for_bench_loop(home):
    for parser in (controller_parser(), simulator_parser()):
        assert resolve_bus(parser.parse_args(["run"])).config == {"interface": "socketcan", "channel": "vcan0"}
        named = resolve_bus(parser.parse_args(["run", "-c", "can1"]))
        assert named.config == {"interface": "socketcan", "channel": "can1"} and named.source == "default"
    assert _bench_bus_options(controller_parser().parse_args(["bench", "loop"])) is None


def test_bench_loop_hands_its_bus_to_the_simulator_it_starts(home, monkeypatch):
    """``bench loop`` on a bus a second process reaches: the simulator's
    command line, resolved again, is the same bus."""
    monkeypatch.setenv("CAN_BITRATE", "500000")
    options = _bench_bus_options(controller_parser().parse_args(
        ["bench", "loop", "-i", "slcan", "-c", "/dev/ttyACM0", "--bus-kwargs", "tty_baudrate=115200"]))
    assert options == {"interface": "slcan", "channel": "/dev/ttyACM0", "bitrate": 500000, "tty_baudrate": 115200,
                       "fd": False}
    again = resolve_bus(simulator_parser().parse_args(["run", *simulator_bus_arguments(options)]))
    assert again.config == {key: value for key, value in options.items() if key != "fd"}


@pytest.mark.parametrize("path", ["config file", "environment", "options without a channel"])
def test_run_on_each_path_closes_the_loop_and_reports_its_bus(path, home, monkeypatch, tmp_path_factory, capsys):
    options = _set_up(path, home, monkeypatch)
    expected = PATHS[path][3]
    report_path = tmp_path_factory.mktemp("report") / "run.json"
    before = datetime.now(timezone.utc)
    with can.Bus(interface="virtual", **({"channel": expected["channel"]} if expected["channel"] else {})) as bus:
        peer = start_peer(bus)
        try:
            code = controller_main(["run", *options, "--duration", "0.2", "--report", str(report_path)])
        finally:
            peer.shutdown()
    assert code == 0, capsys.readouterr().err
    report = json.loads(report_path.read_text())
    assert report["bus"] | expected == report["bus"] and report["bus"]["fd"] is False
    assert report["bus"]["budget_bitrate"] == expected.get("bitrate", 1_000_000)
    assert before - timedelta(seconds=1) <= datetime.fromisoformat(report["started_utc"]) <= datetime.now(timezone.utc)
    assert report["host"] == socket.gethostname() and report["version"] == version("grasp-force-can")
    assert "controller: bus virtual" in capsys.readouterr().err


def test_demo_reports_its_virtual_bus_and_the_fd_profile(tmp_path, capsys):
    report_path = tmp_path / "demo.json"
    assert controller_main(["demo", "--fd", "--data-bitrate", "2000000", "--duration", "0.2",
                            "--report", str(report_path)]) == 0
    report = json.loads(report_path.read_text())
    bus = report["bus"]
    assert bus["interface"] == "virtual" and re.fullmatch(r"grasp-demo-\d+", bus["channel"])
    assert bus["fd"] is True and bus["data_bitrate"] == 2_000_000 and bus["bitrate"] == 1_000_000
    assert datetime.fromisoformat(report["started_utc"]).tzinfo == timezone.utc
    assert report["host"] == socket.gethostname() and report["version"] == version("grasp-force-can")


def test_run_on_a_config_file_without_fingers_says_which_bus_and_exits_2(home):
    """The user's case: ``~/.canrc`` names the bus, ``-c`` is not given,
    and nothing answers on it (a virtual bus of its own process)."""
    (home / ".canrc").write_text(CANRC)
    result = subprocess.run([sys.executable, "-m", "controller", "run", "--duration", "0.1", "--geometry-timeout",
                             "0.2"], cwd=home, env=_subprocess_environment(home), capture_output=True, text=True,
                            timeout=120)
    assert result.returncode == 2 and "Traceback" not in result.stderr, result.stderr
    assert result.stderr.splitlines() == ["controller: bus virtual channel 'from-file' (from the config file ~/.canrc)",
                                          "error: 0 fingers sent their geometry within 0.2 s"]


def _forbid_opening(monkeypatch):
    def refuse(*args, **kwargs):
        raise AssertionError(f"a bus was opened: {kwargs}")

    monkeypatch.setattr(can, "Bus", refuse)


@pytest.mark.parametrize("how", ["option", "bus kwargs", "environment", "config file"])
@pytest.mark.parametrize("command", ["run", "bench loop", "firmware_sim run", "firmware_sim attack"])
def test_udp_multicast_is_refused_in_one_line_whatever_names_it(command, how, home, monkeypatch, capsys):
    options = {"option": ["-i", "udp_multicast"],
               "bus kwargs": ["--bus-kwargs", "interface=udp_multicast"]}.get(how, [])
    if how == "environment":
        monkeypatch.setenv("CAN_INTERFACE", "udp_multicast")
    if how == "config file":
        (home / ".canrc").write_text("[default]\ninterface = udp_multicast\nchannel = 239.74.163.2\n")
    _forbid_opening(monkeypatch)
    argv = {"run": ["run"], "bench loop": ["bench", "loop", "--duration", "0.01"], "firmware_sim run": ["run"],
            "firmware_sim attack": ["attack", "--scenario", str(REPOSITORY / "firmware_sim/scenarios/attacks.json")]}
    main = simulator_main if command.startswith("firmware_sim") else controller_main
    assert main(argv[command] + options) == 2
    source = {"option": "command line", "bus kwargs": "command line", "environment": "environment CAN_INTERFACE",
              "config file": "config file ~/.canrc"}[how]
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and REFUSED.format(source) in err, err


@pytest.mark.parametrize("interface, module, extra", [("slcan", "serial", "serial"), ("gs_usb", "usb", "gs-usb")])
def test_a_missing_module_names_the_extra_that_installs_it(interface, module, extra, home, monkeypatch, capsys):
    if interface == "slcan":
        monkeypatch.setattr("can.interfaces.slcan.serial", None)  # as python-can sees a missing pyserial
    else:
        monkeypatch.setitem(sys.modules, module, None)  # `import usb` fails
        monkeypatch.delitem(sys.modules, "can.interfaces.gs_usb", raising=False)
    monkeypatch.chdir(REPOSITORY)
    assert controller_main(["run", "-i", interface, "-c", "/dev/ttyACM0", "--duration", "0.1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1, err
    hint = f"the {interface} interface needs the [{extra}] extra: pip install -e '.[{extra}]'"
    assert err.rstrip("\n").endswith(hint), err
    assert INTERFACE_EXTRAS[interface] == extra


@pytest.mark.parametrize("interface, channel, library", [("pcan", "PCAN_USBBUS1", "PCAN-Basic"),
                                                         ("kvaser", "0", "CANlib")])
def test_a_missing_vendor_library_is_named_as_not_a_pip_package(interface, channel, library, home, capsys):
    import ctypes.util

    if ctypes.util.find_library(bus_config.VENDOR_LIBRARIES[interface][0]):
        pytest.skip(f"the {interface} library is installed here")
    assert simulator_main(["run", "-i", interface, "-c", channel, "--duration", "0.1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and library in err and err.rstrip("\n").endswith("pip cannot install it"), err


def _requirements(requires: list[str], extra: str) -> set[str]:
    """The distribution names of ``extra``'s requirements among ``Requires-Dist`` lines."""
    return {re.match(r"[A-Za-z0-9._-]+", line)[0].lower() for line in requires
            if re.search(rf'extra == "{re.escape(extra)}"', line)}


def test_each_extra_holds_the_packages_of_python_cans_extra_of_that_name():
    """Against python-can's own metadata: its ``serial`` extra is pyserial, its ``gs-usb`` extra gs-usb."""
    ours = tomllib.loads((REPOSITORY / "pyproject.toml").read_text())["project"]["optional-dependencies"]
    python_can = metadata("python-can").get_all("Requires-Dist")
    for extra in set(INTERFACE_EXTRAS.values()):
        theirs = _requirements(python_can, extra)
        assert theirs, f"python-can has no extra {extra!r}"
        assert theirs <= {re.match(r"[A-Za-z0-9._-]+", line)[0].lower() for line in ours[extra]}, extra


@pytest.mark.parametrize("environment, line", [
    ({"CAN_INTERFACE": "nosuch"}, 'environment CAN_INTERFACE: Unknown interface type "nosuch"'),
    ({"CAN_INTERFACE": "virtual", "CAN_BITRATE": "fast"},
     "bitrate 'fast' from the environment CAN_BITRATE: must be a whole number > 0"),
    ({"CAN_CONFIG": "[1]"}, "environment CAN_CONFIG: must be a JSON object, got '[1]'"),
    ({"CAN_CONFIG": "{not json"}, "environment CAN_CONFIG: not JSON"),
])
def test_a_bad_python_can_configuration_is_one_line_naming_its_source(environment, line, home, monkeypatch, capsys):
    for variable, value in environment.items():
        monkeypatch.setenv(variable, value)
    assert controller_main(["run", "--duration", "0.1"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"error: {line}"), err
