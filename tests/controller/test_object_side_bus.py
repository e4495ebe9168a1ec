# Regrasp, lifecycle and E2E defects judged on the virtual bus by what the simulated object felt.
"""The controller against firmware_sim, judged from the object's side: the
simulator's residual ``|W c_applied + f_ext|`` and slips
(:func:`firmware_sim.object_view.after_events`, ``after_startup``), and the
frames an outside observer saw. Each test is one case of the regrasp,
lifecycle and E2E review; tests/controller/test_lost_fingers_bus.py holds
the regrasps that succeed.
"""

from __future__ import annotations

import pytest

from controller.config import ControllerConfig
from controller.safety import Fault
from hand_protocol import (ContactState, ControllerStatus, ForceSetpoint, GeometryPage, Nmt, NmtCommand, Sync,
                           WrenchForce)
from tests.controller.test_controller_bus import assert_all_setpoints_valid, run_hand
from tests.controller.test_lost_fingers_bus import TICK_HZ, decoded

#: Finger 3's new contact (the others balance the wrench without it).
MOVED = {"position": [0.04, 0.02, 0.0], "normal": [0.0, -1.0, 0.0], "tangent1": [1.0, 0.0, 0.0],
         "tangent2": [0.0, 0.0, 1.0], "mu": 0.4}


def test_a_failed_regrasp_keeps_the_finger_out_until_a_valid_geometry_arrives():
    """Finger 3 moves to a frictionless contact (mu 0, refused on decode), then 0.6 s later to a valid
    one. In between it gets no setpoint, the others hold the object with no slip of theirs, and every
    status frame says REGRASP; once the valid geometry is in, finger 3 is back and the object settles."""
    config = ControllerConfig(tick_hz=TICK_HZ, fingers=4)
    report, session, summary, frames = run_hand(250, config, events=[
        {"at": 1.0, "kind": "contact_change", "finger": 3, "contact": MOVED | {"mu": 0.0}},
        {"at": 1.6, "kind": "contact_change", "finger": 3, "contact": MOVED}])
    assert report["frames"]["bad_geometry"] >= 1 and session.core.grasp.versions[3] == 2
    assert_all_setpoints_valid(frames)
    # finger 3 is out from the SYNC after its first state frame of version 1 (one in the window is seen
    # in that tick, a late one in the next) until the pages of version 2 are on the bus
    reported = frictionless = fixed = False
    for message in decoded(frames):
        if isinstance(message, ContactState) and message.node == 3:
            reported |= message.geometry_version == 1
        elif isinstance(message, GeometryPage) and message.node == 3:
            fixed |= message.version == 2
        elif isinstance(message, Sync):
            frictionless = reported and not fixed
        elif isinstance(message, ForceSetpoint) and message.node == 3 and frictionless and not fixed:
            pytest.fail("a setpoint to finger 3 while it reported its frictionless contact")
        elif isinstance(message, ControllerStatus) and frictionless:
            assert message.faults & Fault.REGRASP and message.lost_fingers == 0b0100
    assert reported and fixed
    failed, valid = summary["after_events"]
    assert summary["slip_events_per_finger"][:2] + summary["slip_events_per_finger"][3:] == [0, 0, 0]
    assert valid["syncs_to_settle"] is not None and valid["syncs_to_settle"] <= 10, valid
    assert failed["syncs"] >= 40


def test_a_rebooted_wrench_source_is_started_again_and_the_release_never_drops_the_object():
    """The wrench source resets mid-run (boot-up heartbeat, then pre-operational, no wrench). With the
    release safe state the controller starts it again within a few ticks: the wrench returns before
    the hold time ends, no NMT stop goes out, and the object stays balanced."""
    config = ControllerConfig(tick_hz=TICK_HZ, safe_state="release", hold_ticks=10)
    # after tick 50 of those run (an event timed in seconds fell in a start-up slowed by a loaded machine)
    report, session, summary, frames = run_hand(150, config, tick_events={50: [{"kind": "wrench_source_reboot"}]})
    assert session.core.events["wrench_source_restarts"] == 1 and summary["events_applied"] == {
        "wrench_source_reboot": 1}
    messages = list(decoded(frames))
    stops = [message for message in messages if isinstance(message, Nmt) and message.command == NmtCommand.STOP]
    starts = [message.node for message in messages if isinstance(message, Nmt) and message.command == NmtCommand.START]
    assert stops == [] and 9 in starts
    reboot_at = max(index for index, message in enumerate(messages) if isinstance(message, Nmt) and
                    message.command == NmtCommand.START and message.node == 9)
    assert any(isinstance(message, WrenchForce) for message in messages[reboot_at:])   # answering again
    statuses = [message for message in messages if isinstance(message, ControllerStatus)]
    assert not any(status.faults & Fault.SAFE_STATE for status in statuses)
    assert all(status.faults == 0 for status in statuses[-20:])
    # the fingers held their setpoints throughout: a dropped object leaves the whole wrench (1.87 N) unbalanced,
    # and 0.05 N leaves room for the actuators' lag behind setpoints that a loaded machine sends late
    (after,) = summary["after_events"]
    assert after["max_residual"] <= 0.05, after
    assert summary["after_startup"]["max_residual"] <= 0.05 and summary["slip_events"] == 0


def test_delayed_wrench_frames_never_pair_across_ticks_nor_beat_the_newer_wrench():
    """A quarter of the wrench frames arrive 1.5 periods late, around a 3 N step of the load. A late
    frame answers an earlier SYNC (its counter says which): it is counted late, never paired with
    the other half of a newer tick, never taken over the newer wrench, and never moves the E2E
    counter's reference back; MaxDeltaCounter 2 lets the fresh frame after a late one pass. So the
    setpoints follow the step and the object settles on the new load."""
    config = ControllerConfig(tick_hz=TICK_HZ, stale_ticks=5, hold_ticks=20, max_delta_counter=2)
    wrench = [{"at": 0.0, "kind": "constant", "value": [0.0, 0.0, -1.0, 0.0, 0.0, 0.0]},
              {"at": 0.6, "kind": "step", "value": [0.0, 0.0, -4.0, 0.0, 0.0, 0.0]}]
    report, session, summary, frames = run_hand(150, config, seed=3, wrench=wrench,
                                                faults={"delay": 0.25, "delay_s": 1.5 / TICK_HZ,
                                                        "frames": ["wrench"]})
    assert summary["faults_injected"]["delay"] > 20 and report["frames"]["late"] >= summary["faults_injected"]["delay"]
    assert report["frames"]["unpaired_wrench"] > 0      # a delayed half leaves its partner unpaired
    assert_all_setpoints_valid(frames)
    assert report["setpoints"]["max_residual"] <= 0.01
    (step,) = summary["after_events"]
    assert step["kind"] == "wrench_step" and step["syncs"] >= 50
    # a few SYNCs of the actuators' lag after the controller has the new wrench (31 when late frames moved
    # the E2E reference back and refused the fresh ones)
    assert step["syncs_to_settle"] is not None and step["syncs_to_settle"] <= 15, step
    assert summary["slip_events"] == 0
