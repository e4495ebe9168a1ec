# A take-over while a finger is silent (issue 31, case 2), judged from the simulated object, on the virtual bus.
"""Controller A holds the object and is gone; finger 3 then drops out for
1 s (silent and deaf, holding its force). Controller B joins: it waits for
the silent finger (the measured forces of the others miss the wrench) and
plans the whole hand from the measured forces; or, with a join wait too
short for the dropout, it starts with whoever answered, holding what their
measured forces miss as the silent finger's share, and takes finger 3 in
when it speaks again. The object's residual ``|W c_applied + f_ext|`` at
every SYNC from A's end on is the judge, as the simulator computes it."""

from __future__ import annotations

import itertools

import can

from controller.config import ControllerConfig
from controller.session import run, start
from firmware_sim import FingerBusSimulator
from tests.controller.test_controller_bus import _scenario

_channels = itertools.count()
#: The object-side bound of the issue (N, N m): what the object feels once the hand is controlled.
OBJECT_RESIDUAL_N = 0.05
#: Finger 3's dropout after A is gone (s).
DROPOUT_S = 1.0


def _takeover_with_a_quiet_finger(config_b: ControllerConfig, ticks_b: int):
    """A runs 100 ticks and stops; finger 3 drops out for DROPOUT_S; B starts
    with ``config_b`` and runs ``ticks_b`` ticks. Returns B's report, the
    object's residuals at the SYNCs from A's end on, and finger 3's setpoints accepted since then."""
    channel = f"takeover-quiet-{next(_channels)}"
    sim_bus = can.Bus(interface="virtual", channel=channel)
    simulator = FingerBusSimulator(sim_bus, _scenario()).start()
    dropout = _scenario(events=[{"at": 0.0, "kind": "dropout", "finger": 3, "duration": DROPOUT_S}]).events[0]
    try:
        with can.Bus(interface="virtual", channel=channel) as first_bus:
            run(start(first_bus, ControllerConfig(tick_hz=100.0)), 100)
        after_first, accepted_before = len(simulator.residuals), simulator.fingers[2].setpoints_accepted
        simulator._apply_event(dropout)
        with can.Bus(interface="virtual", channel=channel) as second_bus:
            report = run(start(second_bus, config_b), ticks_b)
    finally:
        simulator.shutdown()
        sim_bus.shutdown()
    residuals = [residual for _, residual in simulator.residuals[after_first:]]
    return report, residuals, simulator.fingers[2].setpoints_accepted - accepted_before


def test_a_take_over_waits_for_a_silent_finger_and_continues_the_measured_forces():
    """Before: B planned 3 fingers from phase I (first setpoint 16.19 N from the measured forces) and
    the object felt 4.70 N at every SYNC. Now B waits (the 3 fingers' measured forces miss the wrench
    by far more than 0.05 N), finger 3 answers within the join wait, and B starts the 4-finger grasp
    from the measured forces: the object feels at most 0.05 N at every SYNC, B's included."""
    report, residuals, accepted = _takeover_with_a_quiet_finger(ControllerConfig(tick_hz=100.0), 100)
    takeover = report["takeover"]
    assert report["fingers"] == [1, 2, 3, 4], takeover
    assert takeover["join"]["timed_out"] is False and takeover["join"]["measured_miss_n"] <= 0.05, takeover
    assert takeover["start_point"] == "measured" and takeover["first_setpoint_jump_n"] <= 0.05, takeover
    assert max(residuals) <= OBJECT_RESIDUAL_N, max(residuals)
    assert accepted > 0 and report["degraded"]["events"] == []


def test_a_finger_that_speaks_after_a_short_join_wait_is_taken_in_as_a_returning_finger():
    """With a join wait of 0.1 s B starts on the 3 fingers that answered, says so in its report, and
    holds what they miss of the wrench as the silent finger's share: they continue their measured
    forces. When finger 3 speaks again B asks for its geometry, plans the 4-finger grasp in the
    background and takes finger 3 in from its measured force: it takes setpoints, and the object
    feels at most 0.05 N at every SYNC of the run."""
    report, residuals, accepted = _takeover_with_a_quiet_finger(ControllerConfig(tick_hz=100.0, join_wait_s=0.1),
                                                                300)
    takeover = report["takeover"]
    join = takeover["join"]
    assert join["timed_out"] is True and join["measured_miss_n"] > 0.05 and any(join["silent_share"]), join
    assert takeover["start_point"] == "measured" and takeover["first_setpoint_jump_n"] <= 0.05, takeover
    assert report["fingers"] == [1, 2, 3, 4] and report["faults"]["events"]["fingers_joined"] == 1
    assert [event for event in report["degraded"]["events"] if 3 in event["returned"]], report["degraded"]
    assert accepted > 0
    assert max(residuals) <= OBJECT_RESIDUAL_N, [round(residual, 3) for residual in residuals]
