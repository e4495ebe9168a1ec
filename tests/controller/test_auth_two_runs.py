# Two --auth runs under one key file: run B's attacker replays run A's log, and the freshness store makes it old.
"""Run A is ``demo --fd --auth --key-file K --log A.blf``; run B, new
processes under the same key file, has an attacker that replays every frame
of A.blf (``replay_log``) half a second after B's first setpoint. Each run is
``python -m controller demo`` of its own (B's finger bus and attacker in a
process of their own, so that replaying thousands of frames takes no time from
B's controller). A ticks at 250 Hz and B at 50 Hz, so that A's replayed
freshness overtakes B's within a second. Without the
store beside the key file (removed between the runs: new freshness under old
keys) A's frames are then fresh again to B, which the contrast case shows."""
import json
import subprocess
import sys

import can
import pytest

from hand_protocol.secoc import Keys, controller_secured_ids, layouts, write_key_file
from tests.conftest import REPOSITORY

#: s a failing demo gets before the test gives up on it (a bound, never a measurement).
BOUND_S = 300
#: Run A's rate, and run B's: the replay adds five times B's own frames, and at 100 Hz a loaded machine
#: (load 3.6 on 2 cores) made B overrun 119 of 400 ticks and drop 211 frames in a flood; at 50 Hz its
#: ticks have the room.
TICK_HZ_A, TICK_HZ_B = "250", "50"


def _demo(tick_hz: str, *options) -> subprocess.CompletedProcess:
    done = subprocess.run([sys.executable, "-m", "controller", "demo", "--fd", "--auth", "--tick-hz", tick_hz,
                           *options], cwd=REPOSITORY, capture_output=True, text=True, timeout=BOUND_S)
    assert done.returncode == 0, done.stderr
    return done


@pytest.fixture(scope="module")
def run_a(tmp_path_factory):
    """Run A: 2 s under key file K, logged to A.blf, whose secured frames python-can copies to
    A-secured.blf; (folder, key file, those frames). The plain ones (heartbeats, status, geometry
    request) are left out: they are not authenticated yet, and a replayed boot-up heartbeat makes B
    restart a node, whose setpoints pause until its next heartbeat (issue 32's secured node state)."""
    folder = tmp_path_factory.mktemp("two-runs")
    write_key_file(folder / "K.json", Keys.ephemeral())
    _demo(TICK_HZ_A, "--key-file", str(folder / "K.json"), "--log", str(folder / "A.blf"), "--duration", "2")
    frames = [frame for frame in can.LogReader(str(folder / "A.blf")) if frame.arbitration_id in layouts()]
    with can.Logger(str(folder / "A-secured.blf")) as logger:
        for frame in frames:
            logger(frame)
    return folder, folder / "K.json", frames


def _run_b(folder, key_file, name: str) -> dict:
    scenario = folder / f"{name}.json"
    scenario.write_text(json.dumps({"grasp": str(REPOSITORY / "firmware_sim" / "scenarios" / "paper_example.json"),
                                    "attacks": [{"at": 0.5, "kind": "replay_log", "log": "A-secured.blf"}]}))
    report = folder / f"{name}-report.json"
    _demo(TICK_HZ_B, "--peer", "process", "--key-file", str(key_file), "--scenario", str(scenario), "--duration", "5", "--report", str(report))
    return json.loads(report.read_text())


def test_run_a_replayed_during_run_b_under_the_same_key_file_applies_nothing(run_a):
    """Every secured frame of A.blf goes out again during B; the fingers refuse A's SYNC, NMT and setpoints and
    the controller A's states and wrench (their freshness is below what B's receivers start from):
    no replayed setpoint is applied, the object holds within 0.02 N, every finger ends operational."""
    folder, key_file, frames = run_a
    report = _run_b(folder, key_file, "replayed")
    peer = report["peer"]
    assert peer["attacks_sent"] == {"replay_log": len(frames)}
    assert peer["forged_applied"] == 0 and peer["slip_events"] == 0
    # the object from the replay's first frame to the end of the run (start-up's own transient is not the attack's)
    [attack] = [event for event in peer["after_events"] if event["kind"] == "attack_replay_log"]
    assert attack["syncs"] > 0 and attack["max_residual"] <= 0.02
    assert peer["node_states"] == {"1": "OPERATIONAL", "2": "OPERATIONAL", "3": "OPERATIONAL", "4": "OPERATIONAL"}
    # counted in the log by python-can: A's secured frames, the controller's (SYNC, NMT, setpoints) and the nodes'
    controllers = sum(1 for frame in frames if frame.arbitration_id in controller_secured_ids())
    nodes = len(frames) - controllers
    assert controllers > 0 and nodes > 0
    assert peer["auth_rejected"] == controllers
    # the controller overhears A's frames of its own kinds and refuses the nodes' ones (all, unless a
    # flood's drain dropped some unread: counted as flood_dropped)
    assert report["frames"]["impersonated"] + report["frames"]["flood_dropped"] >= controllers
    assert report["frames"]["bad_mac"] + report["frames"]["stale_freshness"] + report["frames"]["flood_dropped"] >= nodes


def test_without_the_freshness_store_run_as_frames_are_fresh_again_to_run_b(run_a, tmp_path):
    """The contrast: the same keys with the store removed start B's counters at 0, as every run did
    before the store, and some of A's replayed setpoints are applied."""
    folder, key_file, _ = run_a
    fresh = tmp_path / "K.json"
    fresh.write_bytes(key_file.read_bytes())
    fresh.chmod(0o600)
    (tmp_path / "A-secured.blf").write_bytes((folder / "A-secured.blf").read_bytes())
    report = _run_b(tmp_path, fresh, "without-store")
    assert report["peer"]["forged_applied"] > 0


def test_demo_with_its_finger_bus_process_keeps_both_sides_freshness_in_the_key_files_store(tmp_path):
    """``--peer process`` hands the finger bus process the key file itself: the store beside it then
    holds the controller's reserved SYNC and setpoint blocks and the fingers' state blocks, and the
    values each side accepted from the other."""
    write_key_file(tmp_path / "K.json", Keys.ephemeral())
    _demo(TICK_HZ_B, "--peer", "process", "--key-file", str(tmp_path / "K.json"), "--duration", "1")
    document = json.loads((tmp_path / "K.json.freshness").read_text())
    names = {layouts()[int(frame_id)].name for frame_id in document["sent"]}
    assert {"SYNC_SECURED", "FINGER_1_SETPOINT_SECURED", "FINGER_1_STATE_SECURED", "WRENCH_SECURED"} <= names
    accepted = {(layouts()[int(key.split("/")[0])].name, int(key.split("/")[1])) for key in document["accepted"]}
    assert {("SYNC_SECURED", 1), ("SYNC_SECURED", 9), ("FINGER_1_STATE_SECURED", 1), ("WRENCH_SECURED", 9)} <= accepted


@pytest.mark.parametrize("options, reason", [(["--fd", "--auth"], "too open"), ([], "serve --auth")])
def test_demo_refuses_a_key_file_it_cannot_use_in_one_line_with_exit_2(tmp_path, options, reason):
    keys = Keys.ephemeral()
    write_key_file(tmp_path / "K.json", keys)
    if options:
        (tmp_path / "K.json").chmod(0o644)
    done = subprocess.run([sys.executable, "-m", "controller", "demo", *options, "--key-file", str(tmp_path / "K.json"),
                           "--duration", "0.1"], cwd=REPOSITORY, capture_output=True, text=True, timeout=BOUND_S)
    assert done.returncode == 2 and len(done.stderr.strip().splitlines()) == 1 and reason in done.stderr
    assert not any(keys.key(node).hex() in done.stderr + done.stdout for node in keys.nodes())
