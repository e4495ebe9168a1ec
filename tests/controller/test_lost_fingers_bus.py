# Each finger of the paper's grasp lost in turn on the virtual bus, judged by what the simulated object felt.
"""The controller against firmware_sim, one EMCY per run, with the faulted
finger holding its force or going limp. The object's side is the
simulator's: its residual ``|W c_applied + f_ext|`` after the event
(:func:`firmware_sim.object_view.after_events`), its slip events per finger,
and the frames an outside observer saw (every setpoint valid, none to the
lost finger once the status frame says it is lost).
"""

from __future__ import annotations

import numpy as np
import pytest

from controller.config import ControllerConfig
from controller.safety import Fault
from hand_protocol import ContactState, ControllerStatus, Emergency, ForceSetpoint, GeometryPage, Sync, decode
from firmware_sim.object_view import AFTER_SYNCS, SETTLED
from tests.controller.test_controller_bus import assert_all_setpoints_valid, run_hand, statuses_of, switch_ticks

NODES = (1, 2, 3, 4)
TICK_HZ = 100.0     # a loaded CI machine keeps a 10 ms window: no finger goes stale by accident
TICKS = 150
#: The event comes after this tick of those the controller ran (0.5 s at 100 Hz), however long start-up took.
LOSS_TICK = 50
#: SYNCs the object may take to settle: a limp finger's force needs ~6 time constants (5 ms) to vanish.
SETTLE_SYNCS = 8


def lose_one(node: int, behaviour: str, **config):
    config = ControllerConfig(**({"tick_hz": TICK_HZ, "hold_ticks": 10} | config))
    return run_hand(TICKS, config, actuator={"fault_behaviour": behaviour},
                    tick_events={LOSS_TICK: [{"kind": "emergency", "finger": node}]})


def assert_settles_after_each_switch(summary, frames, from_tick=LOSS_TICK, settled=SETTLED, within=SETTLE_SYNCS,
                                     also=()):
    """The object's residual (the simulator's, per SYNC) is at most ``settled`` at every tick from
    ``from_tick`` on but two kinds of stretch: from a change on the hand's side (a scenario event, a
    watchdog trip: the finger's force moves at once) and the tick before it until the controller's
    next switch of the lost fingers (or a regrasp begun or ended), which it makes when it hears of
    it (``also``: ticks of other switches, a regrasp begun); and the ``within`` ticks after each
    switch. The event's loss is one switch; a loaded machine can add others (a finger late past
    stale_ticks; a setpoint watchdog that trips when the controller is held up)."""
    statuses = statuses_of(frames)
    regrasp = [bool(status.faults & Fault.REGRASP) for status in statuses]  # a regrasp can end within its tick
    switches = sorted({*switch_ticks(statuses), *(tick for tick in range(1, len(regrasp))
                                                  if regrasp[tick] != regrasp[tick - 1]), *also})
    residuals, times = summary["residuals"][1:], summary["residual_times_s"][1:]  # SYNC k + 1 is tick k's
    assert [tick for tick in switches if tick >= from_tick], "the event switched no finger"
    changes = [event["at_s"] for event in summary["after_events"]] + [trip["at_s"] for trip in summary["watchdog_log"]]
    excused = set()
    for at in changes:
        seen = next((tick for tick, time in enumerate(times) if time >= at), len(times))
        heard = next((switch for switch in switches if switch >= seen), len(times))
        excused |= set(range(seen - 1, heard))
    for switch in switches:
        excused |= set(range(switch - 1, switch + within))
    unsettled = [(tick, residual) for tick, residual in enumerate(residuals)
                 if tick >= from_tick and residual > settled and tick not in excused]
    assert not unsettled, (unsettled, switches)


def decoded(frames):
    """Every frame's message (the observer checks CRCs, not counters: a reboot restarts those)."""
    for frame in frames:
        yield decode(frame.arbitration_id, frame.data)


def assert_no_setpoint_once_lost(frames, node: int) -> None:
    """After the first status frame that names ``node`` lost, no setpoint goes to it, and every
    later status frame names it too."""
    lost_seen = False
    for message in decoded(frames):
        if isinstance(message, ControllerStatus):
            named = bool(message.lost_fingers >> (node - 1) & 1)
            assert named or not lost_seen
            lost_seen |= named
        elif isinstance(message, ForceSetpoint) and lost_seen:
            assert message.node != node
    assert lost_seen


@pytest.mark.parametrize("node,behaviour", [(node, "hold") for node in NODES] + [(3, "limp"), (4, "limp")])
def test_the_others_take_a_lost_finger_s_load_and_the_object_settles(node, behaviour):
    report, session, summary, frames = lose_one(node, behaviour)
    (after,) = [event for event in summary["after_events"] if event["kind"] == "emergency"]
    assert after["syncs"] >= 50                  # the event came mid-run
    assert_settles_after_each_switch(summary, frames)
    healthy = [count for index, count in enumerate(summary["slip_events_per_finger"]) if index + 1 != node]
    assert healthy == [0, 0, 0]
    assert_all_setpoints_valid(frames)
    assert_no_setpoint_once_lost(frames, node)
    degraded = report["degraded"]
    losses = [event for event in degraded["events"] if event["lost"] == [node]]
    assert losses and losses[0]["reasons"] == {str(node): "fault"} and degraded["held"]
    assert "SAFE_STATE" not in report["faults"]["ticks_with"] and degraded["lost_fingers"] == [node]
    assert report["sub_grasps"]["without"][str(node)]["can_balance"] == (node in (3, 4))


@pytest.mark.parametrize("node", [1, 2])
def test_a_limp_finger_the_others_cannot_replace_is_reported_and_ends_in_the_safe_state(node):
    report, session, summary, frames = lose_one(node, "limp")
    assert_all_setpoints_valid(frames)
    assert_no_setpoint_once_lost(frames, node)
    faults = report["faults"]["ticks_with"]
    assert faults["INFEASIBLE_WRENCH"] > 10 and faults["SAFE_STATE"] > 0
    assert not report["degraded"]["held"]
    (after,) = [event for event in summary["after_events"] if event["kind"] == "emergency"]
    assert after["syncs_to_settle"] is None      # the object is not held: the controller said so


def test_with_max_lost_two_two_fingers_that_hold_are_held():
    config = ControllerConfig(tick_hz=TICK_HZ, max_lost=2)
    events = {LOSS_TICK: [{"kind": "emergency", "finger": 3}], LOSS_TICK + 20: [{"kind": "emergency", "finger": 4}]}
    report, session, summary, frames = run_hand(TICKS, config, tick_events=events)
    assert_all_setpoints_valid(frames)
    assert_no_setpoint_once_lost(frames, 3)
    assert_no_setpoint_once_lost(frames, 4)
    assert report["sub_grasps"]["count"] == 10 and report["degraded"]["lost_fingers"] == [3, 4]
    assert report["degraded"]["held"] and "SAFE_STATE" not in report["faults"]["ticks_with"]
    assert_settles_after_each_switch(summary, frames)
    assert summary["slip_events_per_finger"][:2] == [0, 0]


def test_with_max_lost_zero_the_safe_grip_adds_no_squeeze_that_the_lost_finger_would_miss():
    """The loss is a fault as before sub-grasps; the grip does not squeeze (the issue's residual of 1.21)."""
    report, session, summary, frames = lose_one(1, "hold", hold_ticks=5, max_lost=0)
    assert report["faults"]["ticks_with"]["SAFE_STATE"] > 0 and report["degraded"]["events"] == []
    assert_all_setpoints_valid(frames)
    (after,) = [event for event in summary["after_events"] if event["kind"] == "emergency"]
    assert after["max_residual"] <= 0.01, after   # finger 1 holds, the others hold: still balanced


def test_a_rebooted_finger_rejoins_through_the_full_grasp():
    config = ControllerConfig(tick_hz=TICK_HZ)
    report, session, summary, frames = run_hand(TICKS, config, tick_events={LOSS_TICK: [{"kind": "reboot", "finger": 4}]})
    assert_all_setpoints_valid(frames)
    events = report["degraded"]["events"]
    assert [event["lost"] for event in events][:1] == [[4]] and [4] in [event["returned"] for event in events]
    assert report["degraded"]["lost_fingers"] == [] and report["degraded"]["held"]
    (after,) = [event for event in summary["after_events"] if event["kind"] == "reboot"]
    # the reboot drops the finger's force at once (nothing can balance that instant); the others take it
    # within a few SYNCs, and its return through the full grasp moves every force with the actuators' lag
    assert_settles_after_each_switch(summary, frames, settled=0.05, within=AFTER_SYNCS)
    assert_settles_after_each_switch(summary, frames)
    last = {message.node: message for message in decoded(frames) if isinstance(message, ForceSetpoint)}
    assert sorted(last) == list(NODES) and last[4].normal > 0
    # once the run's last tick is done the controller goes quiet, and a finger's setpoint watchdog may
    # trip (50 ms at 100 Hz) before the simulator shuts down: only EMCYs while the controller ticked count
    ended_at = max(frame.timestamp for frame in frames
                   if isinstance(decode(frame.arbitration_id, frame.data), ControllerStatus))
    while_ticking = [decode(frame.arbitration_id, frame.data) for frame in frames if frame.timestamp <= ended_at]
    assert [message for message in while_ticking if isinstance(message, Emergency)] == []
    assert np.isfinite(report["final_cost"])


def test_a_regrasp_is_a_finger_lost_and_found_and_no_setpoint_is_for_its_old_contact():
    """Finger 2 moves to a contact with mu 0.15. The simulator re-reads its force in the new frame at
    once (a slip the controller cannot prevent: it learns of the change from the geometry pages);
    from the next SYNC on (setpoints already computed may still be on their way) every setpoint the
    observer sees is inside the cone of the geometry its finger reported last, the object settles
    within a few SYNCs, and the report checks the same thing."""
    from controller.grasp_model import contact_of
    from hand_protocol import GeometryAssembler

    contact = {"position": [0.12, -0.02, 0.0], "normal": [0.0, 1.0, 0.0], "tangent1": [1.0, 0.0, 0.0],
               "tangent2": [0.0, 0.0, 1.0], "mu": 0.15}
    config = ControllerConfig(tick_hz=TICK_HZ)
    report, session, summary, frames = run_hand(TICKS, config, tick_events={
        LOSS_TICK: [{"kind": "contact_change", "finger": 2, "contact": contact}]})
    assembler, reported, geometries, margins = GeometryAssembler(), {}, {}, []
    for message in decoded(frames):
        if isinstance(message, GeometryPage) and (geometry := assembler.add(message)) is not None:
            reported[geometry.node] = geometry
        elif isinstance(message, Sync):
            geometries = dict(reported)             # what the controller can know in this tick
        elif isinstance(message, ForceSetpoint):
            mu = contact_of(geometries[message.node]).mu
            margins.append(mu * message.normal - np.hypot(message.tangent1, message.tangent2))
    assert reported[2].mu == pytest.approx(0.15) and min(margins) >= config.cone_margin_n
    assert report["setpoints"]["min_cone_margin"] == pytest.approx(min(margins), abs=1e-9)
    assert_settles_after_each_switch(summary, frames, also=[session.core.regrasp_started - 1])  # core ticks from 1
    events = report["degraded"]["events"]
    # lost while its new plan was prepared (unless the worker had it within the same tick), then found
    assert all(event["lost"] in ([], [2]) and event["reasons"] in ({}, {"2": "regrasp"}) for event in events)
    assert [2] in [event["returned"] for event in events]
    assert len(report["regrasp_ticks"]) == 1 and report["degraded"]["lost_fingers"] == []


def test_lost_geometry_pages_are_asked_for_again_and_the_regrasp_still_happens():
    """30 % of the geometry pages are dropped: a change's incomplete version is asked for again until
    it is whole, so the controller ends on finger 3's new contact and the object settles."""
    contact = {"position": [0.04, 0.02, 0.0], "normal": [0.0, -1.0, 0.0], "tangent1": [1.0, 0.0, 0.0],
               "tangent2": [0.0, 0.0, 1.0], "mu": 0.4}
    config = ControllerConfig(tick_hz=TICK_HZ, fingers=4, geometry_timeout_s=3.0)
    report, session, summary, frames = run_hand(200, config, seed=1, faults={"drop": 0.3, "frames": ["geometry"]},
                                                tick_events={100: [{"kind": "contact_change", "finger": 3,
                                                                    "contact": contact}]})
    assert summary["faults_injected"]["drop"] > 10 and report["frames"]["geometry_requests"] > 0
    assert session.core.geometries[3].version == 1 and session.core.grasp.versions[3] == 1
    assert_all_setpoints_valid(frames)
    assert_settles_after_each_switch(summary, frames, from_tick=100, within=30)   # pages asked for: a few SYNCs more


def test_a_regrasp_whose_pages_are_all_lost_is_seen_in_the_state_frames_and_fetched_at_once():
    """Finger 3 moves and no page of its change reaches the bus (before, nothing showed it until the
    1 s geometry poll). Its state frames name the new version: the controller takes it out within the
    tick, asks for its geometry and regrasps. An observer sees no setpoint to finger 3 from the SYNC
    after its first state frame of version 1 (one in the window is seen in that tick; a late one in
    the next) until the pages of version 1, and the object settles within a few SYNCs."""
    contact = {"position": [0.04, 0.02, 0.0], "normal": [0.0, -1.0, 0.0], "tangent1": [1.0, 0.0, 0.0],
               "tangent2": [0.0, 0.0, 1.0], "mu": 0.4}
    config = ControllerConfig(tick_hz=TICK_HZ, fingers=4)
    report, session, summary, frames = run_hand(TICKS, config, tick_events={
        LOSS_TICK: [{"kind": "contact_change", "finger": 3, "contact": contact, "pages_lost": True}]})
    assert session.core.grasp.versions[3] == 1 and session.core.events["geometry_mismatches"] == 1
    assert report["frames"]["geometry_requests"] >= 1
    assert_all_setpoints_valid(frames)
    reported = known = fetched = False
    for message in decoded(frames):
        if isinstance(message, ContactState) and message.node == 3:
            reported |= message.geometry_version == 1
        elif isinstance(message, GeometryPage) and message.node == 3:
            fetched |= message.version == 1
        elif isinstance(message, Sync):
            known = reported
        elif isinstance(message, ForceSetpoint) and message.node == 3:
            assert fetched or not known, "a setpoint of the old geometry after the finger reported the new one"
    assert known and fetched
    assert_settles_after_each_switch(summary, frames)
    assert summary["slip_events_per_finger"] == [0, 0, 0, 0]


def best_common_margin_with_limit(node: int, limit: float) -> float:
    """Clarabel's largest common cone margin (N) of the paper's grasp balancing its wrench with finger
    ``node``'s force components within ``limit`` N (the others' within the controller's 25 N)."""
    import cvxpy as cp

    from controller.optim import load_grasp
    from controller.optim.grasp import build_grasp_matrix
    from firmware_sim.scenario import DEFAULT_SCENARIO

    grasp = load_grasp(DEFAULT_SCENARIO.parent / "paper_example.json")
    grasp_matrix, mu = build_grasp_matrix(grasp.contacts), [contact.mu for contact in grasp.contacts]
    forces, margin = cp.Variable((len(mu), 3)), cp.Variable()
    constraints = [grasp_matrix @ cp.reshape(forces, (3 * len(mu),), order="C") == -grasp.external_wrench,
                   cp.abs(forces) <= 25.0, cp.abs(forces[node - 1]) <= limit]
    constraints += [cp.SOC(mu[index] * forces[index, 0] - margin, forces[index, 1:]) for index in range(len(mu))]
    cp.Problem(cp.Maximize(margin), constraints).solve(solver=cp.CLARABEL)
    return float(margin.value)


@pytest.mark.parametrize("node,limit", [(2, 4.3), (3, 4.0)])
def test_a_finger_that_saturates_is_lost_with_its_force_held_and_the_others_take_over_where_they_can(node, limit):
    """Finger ``node``'s actuator stops at ``limit`` N, below its optimum normal force (5.66 N for
    finger 2, 4.50 N for finger 3). Its state frames say ``saturated``; from the status frame after
    the actuator_fault_ticks-th of them (the next one if that frame came late) to the end, the
    status frames flag ACTUATOR_LIMIT and name the finger lost, it gets no setpoint, and the report
    names the reason. Without finger 3 the others balance the wrench with its held force: the object
    settles and nothing slips (before: 0.50 N of residual to the end, a clean report). With finger 2
    at 4.3 N no grasp inside the cones exists (Clarabel), so the loss is reported as not held and
    the safe state follows (before: 1.38 N, one slip and a clean report)."""
    config = ControllerConfig(tick_hz=TICK_HZ, hold_ticks=10)
    report, session, summary, frames = run_hand(TICKS, config,
                                                actuator={"fingers": {str(node): {"force_limit_n": limit}}})
    statuses, saturated, flagged_by = 0, 0, None
    for message in decoded(frames):
        if isinstance(message, ControllerStatus):
            statuses += 1
        elif isinstance(message, ContactState) and message.node == node and message.saturated and flagged_by is None:
            saturated += 1
            if saturated == config.actuator_fault_ticks:
                flagged_by = statuses + 1       # status frames, this tick's counted
    flags = [bool(status.faults & Fault.ACTUATOR_LIMIT) and status.lost_fingers == 1 << (node - 1)
             for status in statuses_of(frames)]
    first = flags.index(True)
    assert first <= flagged_by and all(flags[first:]), (first, flagged_by)
    assert_no_setpoint_once_lost(frames, node)
    assert_all_setpoints_valid(frames)
    (loss,) = [event for event in report["degraded"]["events"] if event["lost"]]
    assert loss["lost"] == [node] and loss["reasons"] == {str(node): "saturated"}
    assert session.core.events["fingers_saturated"] == 1
    if node == 3:
        assert best_common_margin_with_limit(node, limit) > config.cone_margin_n
        assert report["degraded"]["held"] and "SAFE_STATE" not in report["faults"]["ticks_with"]
        assert_settles_after_each_switch(summary, frames, from_tick=first)
        assert summary["slip_events_per_finger"] == [0, 0, 0, 0]
    else:
        assert best_common_margin_with_limit(node, limit) < 0
        assert not report["degraded"]["held"] and report["faults"]["ticks_with"]["SAFE_STATE"] > 0
