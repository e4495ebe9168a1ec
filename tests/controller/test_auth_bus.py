# Authenticated frames on a virtual CAN FD bus with an attacker: refused with --auth, applied without; key refusals.
import json
import subprocess
import sys
import time

import can

import numpy as np
import pytest

from controller.config import ControllerConfig
from controller.replay import ReplayError, read_log, replay, split_ticks
from controller.safety import Fault
from hand_protocol import (ContactGeometry, ControllerStatus, Emergency, ForceSetpoint, database, decode, encode,
                           geometry_pages)
from hand_protocol.secoc import AUTH_EMCY_CODE, AuthError, Keys, SecOC, layouts, write_key_file
from controller.session import StartupError
from firmware_sim import FingerBusSimulator
from tests.controller.test_controller_bus import MARGIN, _scenario, run_hand

DBC = database()
TICK_HZ = 100.0
ATTACKS = [{"at": 1.0, "kind": "forged_setpoint", "finger": 1, "count": 20, "value": [1.0, 6.0, 0.0]},
           {"at": 1.5, "kind": "replayed_setpoint", "finger": 2, "count": 20},
           {"at": 2.0, "kind": "forged_wrench", "count": 20, "value": [0.0, 0.0, 30.0, 0.0, 0.0, 0.0]}]
SETPOINTS_SECURED = {layout.secured_id for layout in layouts().values() if layout.name.endswith("_SETPOINT_SECURED")}
PAPER_MU = 0.4
AUTH = ControllerConfig(fd=True, auth=True, tick_hz=TICK_HZ)


@pytest.fixture(scope="module")
def attacked(tmp_path_factory):
    """300 ticks at 100 Hz of the paper's grasp under ATTACKS, with --fd --auth (logged) and with --fd alone."""
    keys = Keys.ephemeral()
    log = tmp_path_factory.mktemp("auth") / "auth.log"
    runs = {"auth": run_hand(300, AUTH, keys=keys, attacks=ATTACKS, log_paths=[log]),
            "plain": run_hand(300, ControllerConfig(fd=True, tick_hz=TICK_HZ), attacks=ATTACKS)}
    return keys, runs, log


def test_with_auth_every_forged_and_replayed_frame_is_refused_and_the_object_holds(attacked):
    keys, runs, _ = attacked
    report, _, summary, _ = runs["auth"]
    assert report["bus"]["auth"] is True
    assert summary["attacks_sent"] == {"forged_setpoint": 20, "replayed_setpoint": 20, "forged_wrench": 20}
    assert summary["forged_applied"] == 0
    assert summary["auth_rejected"] == 40
    assert summary["auth_rejected_by_kind"] == {"bad_mac": 20, "stale_freshness": 20}
    assert report["frames"]["bad_mac"] == 20  # every forged wrench, at the controller
    assert report["frames"]["impersonated"] == 40  # the controller saw setpoints it did not send
    assert summary["slip_events"] == 0 and summary["internal_errors"] == 0
    assert summary["after_startup"]["max_residual"] < 0.02
    attacks = _after_attacks(summary)  # what the object felt from each attack's first frame to the next's
    assert list(attacks) == ["forged_setpoint", "replayed_setpoint", "forged_wrench"]
    assert all(after["max_residual"] < 0.02 and after["min_cone_margin"] > 0.3 for after in attacks.values()), attacks
    assert report["setpoints"]["min_cone_margin"] >= MARGIN
    assert report["faults"]["ticks_with"]["AUTH"] >= 20
    written = json.dumps(report) + json.dumps(summary)
    assert not any(key in written for key in (keys.key(node).hex() for node in keys.nodes()))


def test_the_logged_auth_run_replays_with_its_keys_and_is_refused_without(attacked):
    keys, runs, log = attacked
    run = split_ticks(read_log(log))
    assert run.secured
    result = replay(run, AUTH, keys=keys)
    assert result.ticks == 300 and result.mismatches == 0 and result.fault_flag_mismatches == 0
    with pytest.raises(ReplayError, match="--key-file"):
        replay(run, AUTH)


def test_an_observer_with_the_keys_finds_every_genuine_setpoint_valid_and_every_attack_refused(attacked):
    keys, runs, _ = attacked
    report, _, summary, frames = runs["auth"]
    verifier = SecOC(keys)
    genuine, refused, plain_forces = [], [], []
    for frame in frames:
        if frame.arbitration_id in SETPOINTS_SECURED:
            DBC.decode_message(frame.arbitration_id, bytes(frame.data))  # cantools decodes every secured frame
            try:
                genuine.append(decode(*verifier.verify(frame.arbitration_id, bytes(frame.data))))
            except AuthError as error:
                refused.append(error.kind)
        elif DBC.get_message_by_frame_id(frame.arbitration_id).name in ("SETPOINT_ALL", "WRENCH") or \
                0x201 <= frame.arbitration_id <= 0x208:
            plain_forces.append(frame)
    assert not plain_forces and all(frame.is_fd for frame in frames)
    assert sorted(refused) == ["bad_mac"] * 20 + ["stale_freshness"] * 20
    assert len(genuine) == report["setpoints"]["count"]
    forces = np.array([[message.normal, message.tangent1, message.tangent2] for message in genuine])
    assert all(isinstance(message, ForceSetpoint) for message in genuine) and np.isfinite(forces).all()
    assert (PAPER_MU * forces[:, 0] - np.hypot(forces[:, 1], forces[:, 2]) >= MARGIN).all()
    assert forces.max() <= ControllerConfig().max_normal_n


def test_each_refusing_finger_says_so_once_per_burst_and_the_status_frames_carry_the_auth_bit(attacked):
    _, runs, _ = attacked
    _, _, summary, frames = runs["auth"]
    emergencies, faults = [], 0
    for frame in frames:
        message = decode(*SecOC.strip(frame.arbitration_id, bytes(frame.data)))  # EMCY secured, status plain
        if isinstance(message, Emergency) and message.code == AUTH_EMCY_CODE:
            emergencies.append(message.node)
        elif isinstance(message, ControllerStatus):
            faults |= message.faults
    assert sorted(emergencies) == [1, 2] and summary["auth_emergencies"] == 2  # one burst each
    assert faults & Fault.AUTH


def test_without_auth_the_same_attack_is_applied_and_the_object_feels_it(attacked):
    _, runs, _ = attacked
    report, _, summary, _ = runs["plain"]
    assert summary["attacks_sent"] == {"forged_setpoint": 20, "replayed_setpoint": 20, "forged_wrench": 20}
    assert summary["forged_applied"] > 0 and summary["auth_rejected"] == 0
    attacks = _after_attacks(summary)
    assert attacks["forged_setpoint"]["min_cone_margin"] < 0  # finger 1 pushed outside its cone
    assert attacks["forged_wrench"]["max_residual"] > 5.0  # the forged 30 N push, balanced by the fingers
    assert report["frames"]["bad_mac"] == 0


def _after_attacks(summary) -> dict:
    """The simulator's after_events of the attacks, by attack kind."""
    return {event["kind"].removeprefix("attack_"): event for event in summary["after_events"]
            if event["kind"].startswith("attack_")}


# --- the command lines ---------------------------------------------------------------------------------

def _run(*arguments):
    return subprocess.run([sys.executable, *arguments], capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("command", [["-m", "controller", "demo", "--auth", "--duration", "0.1"],
                                     ["-m", "firmware_sim", "run", "-i", "virtual", "-c", "x", "--auth"]])
def test_auth_without_fd_exits_2_with_one_line(command):
    done = _run(*command)
    assert done.returncode == 2 and "--fd" in done.stderr and len(done.stderr.strip().splitlines()) == 1


@pytest.fixture
def key_files(tmp_path):
    keys = Keys.ephemeral()
    good = tmp_path / "keys.json"
    write_key_file(good, keys)
    loose = tmp_path / "loose.json"
    loose.write_text(good.read_text())
    loose.chmod(0o644)
    broken = tmp_path / "broken.json"
    broken.write_text(good.read_text()[:-10])
    broken.chmod(0o600)
    return keys, good, loose, broken


@pytest.mark.parametrize("program", [["-m", "controller", "run"], ["-m", "firmware_sim", "run"]])
def test_a_refused_key_file_exits_2_naming_the_path_and_printing_no_key(key_files, program):
    keys, good, loose, broken = key_files
    for path, reason in ((loose, "too open"), (broken, "not JSON")):
        done = _run(*program, "-i", "virtual", "-c", "keys-test", "--fd", "--auth", "--key-file", str(path),
                    "--duration", "0.2")
        assert done.returncode == 2 and len(done.stderr.strip().splitlines()) == 1
        assert str(path) in done.stderr and reason in done.stderr
        assert not any(keys.key(node).hex() in done.stderr + done.stdout for node in keys.nodes())
    done = _run(*program, "-i", "virtual", "-c", "keys-test", "--auth", "--key-file", str(good), "--duration", "0.2")
    assert done.returncode == 2 and "--fd" in done.stderr  # a good file still needs the FD profile


def test_demo_with_auth_refuses_the_attacks_scenario_and_reports_no_key(tmp_path):
    report_path = tmp_path / "report.json"
    done = _run("-m", "controller", "demo", "--fd", "--auth", "--tick-hz", "100", "--duration", "2.8",
                "--scenario", "attacks", "--report", str(report_path))
    assert done.returncode == 0, done.stderr
    report = json.loads(report_path.read_text())
    peer = report["peer"]
    assert peer["auth"] and peer["forged_applied"] == 0 and peer["slip_events"] == 0
    assert peer["attacks_sent"] == {"forged_setpoint": 25, "replayed_setpoint": 25, "forged_wrench": 25}
    assert peer["auth_rejected"] == 50 and report["frames"]["bad_mac"] == 25
    assert "frames secured" in done.stderr and "bad_mac 25" in done.stdout


def test_a_rebooted_finger_and_wrench_source_keep_their_freshness_and_are_taken_back_without_a_refusal():
    """Firmware keeps its freshness counters across a reset: the controller takes the rebooted nodes'
    secured frames at once (their E2E counters restart, their freshness does not), starts them
    again with secured NMT, and no frame of the run is refused."""
    events = [{"at": 0.8, "kind": "reboot", "finger": 2}, {"at": 1.6, "kind": "wrench_source_reboot"}]
    report, session, summary, _ = run_hand(300, AUTH, keys=Keys.ephemeral(), events=events)
    assert summary["events_applied"] == {"reboot": 1, "wrench_source_reboot": 1}
    # each reboot starts its node again; on a loaded machine a late heartbeat can start one once more (a
    # restart, never a refusal: the frames' checks below)
    assert session.core.events["wrench_source_restarts"] >= 1 and session.core.events["node_restarts"] >= 1
    assert summary["node_states"] == {1: "OPERATIONAL", 2: "OPERATIONAL", 3: "OPERATIONAL", 4: "OPERATIONAL"}
    assert all(report["frames"][name] == 0 for name in ("bad_mac", "stale_freshness", "unauthenticated",
                                                         "impersonated"))
    assert summary["auth_rejected"] == 0 and summary["slip_events"] == 0
    assert "AUTH" not in report["faults"]["ticks_with"]


def test_start_up_refuses_keys_that_miss_a_node_found_and_the_simulator_keys_without_fd():
    keys = Keys.ephemeral()
    with pytest.raises(StartupError, match="no key for WRENCH_SOURCE"):
        run_hand(10, AUTH, keys=keys, controller_keys=keys.only([1, 2, 3, 4]))
    with pytest.raises(ValueError, match="no key for FINGER_4"):
        FingerBusSimulator(None, _scenario(), fd=True, keys=keys.only([1, 2, 3, 9]))
    with pytest.raises(ValueError, match="--fd"):
        FingerBusSimulator(None, _scenario(), keys=keys)


def test_a_forged_friction_page_plain_or_under_a_wrong_key_never_changes_the_mu_the_controller_plans_with():
    """A third node sends finger 1's four geometry pages of a new version with mu 2.0, once as plain
    frames and once secured under a key of its own: the controller refuses all eight, and the grasp
    it holds keeps the mu of 0.4 that finger 1 reported."""
    impostor = SecOC(Keys.ephemeral())
    pages = geometry_pages(ContactGeometry(1, 5, (-0.1, -0.02, 0.0), (0.0, 1.0, 0.0), (1.0, 0.0, 0.0), 2.0, False))
    plain = [encode(page) for page in pages]
    forged = [impostor.protect(*frame) for frame in plain]

    def third_peer(channel):
        bus = can.Bus(interface="virtual", channel=channel, protocol=can.CanProtocol.CAN_FD)
        time.sleep(0.3)
        for frame_id, data in plain + forged:
            bus.send(can.Message(arbitration_id=frame_id, data=data, is_extended_id=False, is_fd=True))
        return bus.shutdown

    report, session, summary, _ = run_hand(100, AUTH, keys=Keys.ephemeral(), third_peer=third_peer)
    assert report["frames"]["unauthenticated"] == 4 and report["frames"]["bad_mac"] == 4
    assert session.core.reported_mu(1) == pytest.approx(PAPER_MU) and session.core.events.get("regrasps", 0) == 0
    assert summary["slip_events"] == 0 and summary["auth_rejected"] == 0  # the fingers take no geometry
