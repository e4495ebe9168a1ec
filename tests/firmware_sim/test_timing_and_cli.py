# The bus timing model, the command line with python-can's bus options, and scenario validation.
import json
import os
import signal
import socket
import threading
import time
from datetime import datetime, timezone
from importlib.metadata import version

import can
import pytest

from firmware_sim import ScenarioError, load_scenario, scenario_from_dict
from firmware_sim.cli import main
from firmware_sim.scenario import DEFAULT_SCENARIO, shipped_scenarios
from hand_protocol import ContactState, Heartbeat, Nmt, NmtCommand, NodeState, Sync, encode, frame_bits

from .client import ScriptedClient, messages_of
from .conftest import paper_scenario


def test_bus_timing_model_spaces_frames_by_the_bitrate(simulated):
    bitrate = 125_000
    simulator, client = simulated(bus_timing={"bitrate": bitrate}, heartbeat_period_s=10.0)
    client.start_all()
    client.collect(0.05)
    sent, items = client.sync_and_collect(0.05)
    arrivals = sorted(item.time for item in items)
    frame_time = frame_bits(8) / bitrate  # 1.08 ms
    assert len(arrivals) == 6  # 4 states and 2 wrench frames
    assert arrivals[-1] - arrivals[0] >= 3.5 * frame_time  # seen from outside, through noisy wake-ups
    summary = simulator.summary()
    assert summary["late_frames"] >= 5 and summary["max_lateness_s"] >= 4.5 * frame_time


def test_default_scenario_is_the_paper(paper_data):
    scenario = load_scenario()
    assert [c.position for c in scenario.contacts] == [tuple(c["position"]) for c in paper_data["contacts"]]
    assert scenario.external_wrench == tuple(paper_data["external_wrench"])
    assert [c.left_handed for c in scenario.contacts] == [True, True, False, False]
    packaged = json.loads((DEFAULT_SCENARIO.parent / "paper_example.json").read_text())
    assert packaged == paper_data


def _client_thread(channel, results):
    with can.Bus(interface="virtual", **({} if channel is None else {"channel": channel})) as bus:
        client = ScriptedClient(bus)
        assert client.wait_for(Heartbeat, 10.0)  # the simulator is up (a loaded machine can be slow to start it)
        client.start_all()
        for _ in range(5):
            client.sync_and_collect(0.01)
        client.collect(0.1)
        results.extend(client.log)


#: how the bus is named -> (command line, environment, ~/.canrc); {channel} is the test's channel
BUS_PATHS = {
    "arguments": (["-i", "virtual", "-c", "{channel}"], {}, None),
    "environment": ([], {"CAN_INTERFACE": "virtual", "CAN_CHANNEL": "{channel}", "CAN_BITRATE": "500000"}, None),
    "config file": ([], {}, "[default]\ninterface = virtual\nchannel = {channel}\n"),
    "bus kwargs": (["--bus-kwargs", "interface=virtual", "channel={channel}"], {}, None),
    "no channel": (["-i", "virtual"], {}, None),
}


@pytest.mark.parametrize("how", sorted(BUS_PATHS))
def test_command_line_runs_on_python_can_bus_options(how, monkeypatch, tmp_path, capsys):
    options, environment, canrc = BUS_PATHS[how]
    channel = None if how == "no channel" else f"cli-{how.replace(' ', '-')}"
    for variable in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(variable, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))  # python-can reads ~/.canrc: this test's, not the user's
    monkeypatch.setattr(can.util, "CONFIG_FILES", [path for path in can.util.CONFIG_FILES if path.startswith("~")])
    for variable, value in environment.items():
        monkeypatch.setenv(variable, value.format(channel=channel))
    if canrc is not None:
        (tmp_path / ".canrc").write_text(canrc.format(channel=channel))
    argv = ["run", *(option.format(channel=channel) for option in options)]
    results = []
    thread = threading.Thread(target=_client_thread, args=(channel, results))
    thread.start()
    summary_path = tmp_path / "summary.json"
    assert main(argv + ["--duration", "0.5", "--summary", str(summary_path)]) == 0
    thread.join()
    assert len(messages_of(results, ContactState)) == 20
    assert messages_of(results, Heartbeat)
    captured = capsys.readouterr()
    printed = json.loads(captured.out)
    assert printed == json.loads(summary_path.read_text()) and printed["ticks_served"] == 5
    assert printed["bus"] == {"interface": "virtual", "channel": channel, "fd": False,
                              "bitrate": 500000 if how == "environment" else None}
    assert printed["host"] == socket.gethostname() and printed["version"] == version("grasp-force-can")
    assert datetime.fromisoformat(printed["started_utc"]) <= datetime.now(timezone.utc)
    assert "\r" not in captured.err and captured.err.endswith("\n")  # not a terminal: plain lines
    assert captured.err.splitlines()[-1].split("ticks")[1].split()[0] == "5"  # the last line has the final counts


def test_log_records_both_sides_of_the_bus(tmp_path, capsys):
    results = []
    thread = threading.Thread(target=_client_thread, args=("cli-log", results))
    thread.start()
    paths = [tmp_path / "sim.log", tmp_path / "sim.blf"]
    argv = ["run", "-i", "virtual", "-c", "cli-log", "--duration", "0.5"]
    assert main(argv + [option for path in paths for option in ("--log", str(path))]) == 0
    thread.join()
    sent_by_client = [encode(Nmt(NmtCommand.START, 0))] + [encode(Sync.of_tick(tick)) for tick in range(1, 6)]
    received_by_client = [(item.frame.arbitration_id, bytes(item.frame.data)) for item in results]
    for path in paths:
        with can.LogReader(path) as reader:
            logged = [(frame.arbitration_id, bytes(frame.data)) for frame in reader]
        assert all(frame in logged for frame in sent_by_client)  # the client's side
        assert all(frame in logged for frame in received_by_client)  # the simulator's
    assert len(messages_of(results, ContactState)) == 20


def test_command_line_refuses_a_bad_scenario(tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"grasp": "missing.json"}))
    assert main(["run", "-i", "virtual", "-c", "x", "--scenario", str(bad)]) == 2
    assert "grasp" in capsys.readouterr().err


def _terminate_when_up(channel: str) -> None:
    """SIGTERM to this process once the simulator's thread sends heartbeats (a boot-up is sent before it runs)."""
    with can.Bus(interface="virtual", channel=channel) as bus:
        client = ScriptedClient(bus)
        deadline = time.monotonic() + 60  # a bound, never reached by a working simulator
        while time.monotonic() < deadline and not any(beat.state != NodeState.BOOT
                                                      for beat in messages_of(client.collect(0.05), Heartbeat)):
            pass
    os.kill(os.getpid(), signal.SIGTERM)


@pytest.mark.parametrize("command", ["run", "slcan"])
def test_sigterm_ends_a_run_like_ctrl_c_with_its_summary_and_exit_0(command, tmp_path, monkeypatch, capsys):
    summary_path = tmp_path / "summary.json"
    channel = "cli-sigterm" if command == "run" else f"slcan-{os.getpid()}"  # slcan's in-process bus
    stopper = threading.Thread(target=_terminate_when_up, args=(channel,))
    stopper.start()
    try:
        code = main([command, *(["-i", "virtual", "-c", channel] if command == "run" else []),
                     "--summary", str(summary_path)])
    finally:
        stopper.join()
    assert code == 0
    out = capsys.readouterr().out
    printed, written = json.loads(out.split("\n", 1)[1] if command == "slcan" else out), json.loads(summary_path.read_text())
    assert printed["frames_sent"] == written["frames_sent"] and written["frames_sent"]["heartbeat"] > 0


def test_a_bad_scenario_name_lists_the_shipped_ones(capsys):
    assert main(["run", "-i", "virtual", "-c", "x", "--scenario", "nosuch"]) == 2
    error = capsys.readouterr().err
    assert error.count("\n") == 1 and "'nosuch'" in error
    assert all(name in error for name in ("attacks", "controller_loss", "lift_hold_shake", "paper"))
    assert "paper_example" not in error  # the grasp file beside them is no scenario


@pytest.mark.parametrize("name", shipped_scenarios())
def test_a_shipped_scenario_loads_by_its_bare_name_with_or_without_json(name):
    assert load_scenario(name) == load_scenario(f"{name}.json") == load_scenario(DEFAULT_SCENARIO.parent / f"{name}.json")


BAD = {
    "no grasp": ({"grasp": None}, "grasp"),
    "bad mu": ({"grasp": {"contacts": [{"position": [0, 0, 0], "normal": [0, 1, 0], "tangent1": [1, 0, 0],
                                        "tangent2": [0, 0, 1], "mu": -0.1}]}}, "grasp.contacts[0].mu"),
    "negative lag": ({"actuator": {"time_constant_s": -1}}, "actuator.time_constant_s"),
    "unknown event": ({"events": [{"at": 0, "kind": "explode", "finger": 1}]}, "events[0].kind"),
    "event finger": ({"events": [{"at": 0, "kind": "reboot", "finger": 9}]}, "events[0].finger"),
    "dropout without duration": ({"events": [{"at": 0, "kind": "dropout", "finger": 1}]}, "events[0].duration"),
    "fault rate": ({"faults": {"drop": 1.5}}, "faults.drop"),
    "fault frame kind": ({"faults": {"frames": ["sync"]}}, "faults.frames"),
    "unknown fault": ({"faults": {"gremlins": 0.1}}, "faults"),
    "bitrate": ({"bus_timing": {"bitrate": 0}}, "bus_timing.bitrate"),
    "finger actuator of no finger": ({"actuator": {"fingers": {"5": {"force_limit_n": 4.0}}}}, "actuator.fingers"),
    "finger actuator not a number": ({"actuator": {"fingers": {"two": {"force_limit_n": 4.0}}}}, "actuator.fingers"),
    "finger actuator's lag": ({"actuator": {"fingers": {"2": {"time_constant_s": 0.01}}}}, "actuator.fingers.2"),
    "finger actuator limit": ({"actuator": {"fingers": {"2": {"force_limit_n": 0}}}},
                              "actuator.fingers.2.force_limit_n"),
    "finger actuators a list": ({"actuator": {"fingers": [4.0]}}, "actuator.fingers"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_scenario_errors_name_the_field(case):
    changes, field = BAD[case]
    with pytest.raises(ScenarioError) as error:
        paper_scenario(**changes)
    assert str(error.value).startswith(field), str(error.value)


def test_scenario_must_be_an_object():
    with pytest.raises(ScenarioError):
        scenario_from_dict([1, 2])
