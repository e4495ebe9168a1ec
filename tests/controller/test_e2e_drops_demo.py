# The measured E2E case as a demo run: 5 % of the state frames dropped for 5 s at 250 Hz.
"""`controller demo --scenario` with the finger bus dropping 5 % of its
state frames (firmware_sim's seeded ``faults``): profile 2's receiver, whose
window grows with each cycle without new data, refuses none of the frames
that arrive, and the drops cost at most one finger loss. With the fixed
window of 1 the same run refused 405..425 good frames and lost a finger
27..43 times (docs/can.md)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

REPOSITORY = Path(__file__).resolve().parents[2]
GRASP = REPOSITORY / "firmware_sim" / "scenarios" / "paper_example.json"


def test_five_percent_of_state_frames_dropped_cost_no_good_frame_and_at_most_one_finger_loss(tmp_path):
    scenario = tmp_path / "state_drops.json"
    scenario.write_text(json.dumps({"name": "state_drops", "grasp": str(GRASP), "heartbeat_period_s": 0.1,
                                    "faults": {"drop": 0.05, "frames": ["state"]}, "seed": 1}))
    report_path = tmp_path / "report.json"
    done = subprocess.run([sys.executable, "-m", "controller", "demo", "--scenario", str(scenario),
                           "--duration", "5", "--report", str(report_path)],
                          cwd=REPOSITORY, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    report = json.loads(report_path.read_text())
    dropped = report["peer"]["faults_injected"]["drop"]
    losses = sum(len(event["lost"]) for event in report["degraded"]["events"])
    assert dropped >= 0.03 * 4 * report["ticks"], dropped           # the drops happened
    assert report["e2e"]["statuses"]["ok_some_lost"] > 0             # and the frames after them were taken
    assert report["frames"]["bad_counter"] == 0 and losses <= 1, (report["frames"], losses)
