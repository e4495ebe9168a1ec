# The fingers' watchdog: heartbeat and setpoint timeouts, the hold and what follows, resume, counts, scenario keys.
"""Under the injected clock each check is exact: the simulator's loop runs
the watchdog's checks from its own schedule (:func:`run_once`), so a trip
comes at its deadline and not a step before. The last test runs the real
controller on ``virtual``, stops its ticks mid-run and judges the fingers
from the simulator's summary and an observer's frames.
"""

from __future__ import annotations

import itertools
import math
import time

import can
import numpy as np
import pytest

from controller.config import ControllerConfig
from controller.session import start
from firmware_sim import FingerBusSimulator, ScenarioError, load_scenario
from firmware_sim.scenario import Event
from firmware_sim.simulator import WATCH_DRAIN_S
from firmware_sim.watchdog import (ERROR_REGISTER, HEARTBEAT_ERROR, HEARTBEAT_PERIOD_S, HEARTBEAT_PERIODS,
                                   SETPOINT_PERIODS, SETPOINT_TIMEOUT_ERROR, SYNC_PERIOD_S, TICK_WINDOW,
                                   WatchdogConfig)
from hand_protocol import (CONTROLLER_NODE, ControllerStatus, ForceSetpoint, Heartbeat, Nmt, NmtCommand, NodeState,
                           Sync, decode)
from hand_protocol.messages import Emergency

from .conftest import paper_scenario
from .test_bookkeeping import HandClock, RecordingBus, frame, operational, run_once, simulator

START = 50.0
PERIOD = 0.004  # s, the controller's default 250 Hz tick
FORCE = (3.0, 0.4, -0.2)  # N, inside every paper contact's cone
#: Short timeouts for exact checks: 0.3 s heartbeat, 0.05 s setpoints, 0.1 s hold.
WATCHED = {"heartbeat_timeout_s": 0.3, "setpoint_timeout_s": 0.05, "hold_s": 0.1, "then": "hold"}


class Controller:
    """Plays the controller's frames into a simulator under a hand clock:
    per tick a SYNC, setpoints, its status; heartbeats when asked."""

    def __init__(self, sim: FingerBusSimulator, clock: HandClock):
        self.sim, self.clock = sim, clock
        self.counters = {finger.node: 15 for finger in sim.fingers}
        self.ticks = 0

    def frames(self, nodes=(1, 2, 3, 4), lost: int = 0) -> list[can.Message]:
        """One tick's frames: SYNC, setpoints FORCE to ``nodes``, the status with the lost mask ``lost``."""
        self.ticks += 1
        frames = [frame(Sync.of_tick(self.ticks))]
        for node in nodes:
            self.counters[node] = (self.counters[node] + 1) % 16
            frames.append(frame(ForceSetpoint(node, self.counters[node], *FORCE)))
        return frames + [frame(ControllerStatus(self.ticks % 65536, 1, 0, 0, 0.1, lost))]

    def tick(self, nodes=(1, 2, 3, 4), lost: int = 0, heartbeat: bool = False) -> None:
        """One tick at the clock's time, handled as it arrives, then a pass of the loop."""
        for each in self.frames(nodes, lost):
            self.sim._handle(each)
        if heartbeat:
            self.heartbeat()
        run_once(self.sim)

    def heartbeat(self) -> None:
        self.sim._handle(frame(Heartbeat(CONTROLLER_NODE, NodeState.OPERATIONAL)))

    def run(self, seconds: float, period: float = PERIOD, heartbeats: bool = True, **tick) -> None:
        """Ticks every ``period`` s for ``seconds`` s, with ``heartbeats`` one
        every 0.1 s from the first; the clock ends at the last tick."""
        for index in range(round(seconds / period)):
            if self.ticks:
                self.clock.now += period
            self.tick(heartbeat=heartbeats and index % max(1, round(0.1 / period)) == 0, **tick)

    def until(self, when: float, step: float = 0.001) -> None:
        """Let the clock run to ``when`` (s), the loop passing every ``step`` s, no frame from the controller."""
        while self.clock.now + step < when:
            self.clock.now += step
            run_once(self.sim)
        self.clock.now = when
        run_once(self.sim)


def watched(**watchdog):
    """(simulator, clock, controller): the paper's hand, operational, with WATCHED changed by ``watchdog``."""
    clock = HandClock(START)
    sim = operational(simulator(clock, watchdog=WATCHED | watchdog))
    sim.started_at = START
    return sim, clock, Controller(sim, clock)


def emergencies(sim):
    return [message for message in sim.bus.messages() if isinstance(message, Emergency)]


def applied(sim, node: int) -> np.ndarray:
    finger = sim.fingers[node - 1]
    finger.advance(sim.clock())
    return finger.applied.copy()


# no trip ------------------------------------------------------------------------------

def test_no_trip_while_heartbeats_and_setpoints_come():
    sim, clock, controller = watched()
    controller.run(2.0)
    assert emergencies(sim) == [] and sim.summary()["watchdog_trips"] == 0
    for finger in sim.fingers:  # armed all along: the next check is due one timeout after the last frames
        assert finger.watchdog.heartbeat_at is not None and finger.watchdog.deadline() == pytest.approx(clock.now + 0.05)


def test_a_finger_waiting_at_start_up_or_poked_by_a_script_never_trips():
    clock = HandClock(START)
    sim = simulator(clock, watchdog=WATCHED)
    for finger in sim.fingers:
        finger.boot(clock.now)
    sim._handle(frame(Heartbeat(CONTROLLER_NODE, NodeState.OPERATIONAL)))   # heard while pre-operational
    sim._handle(frame(Nmt(NmtCommand.START, 0)))
    sim._handle(frame(ForceSetpoint(1, 0, *FORCE)))                          # a setpoint, but no controller ticking
    Controller(sim, clock).until(START + 10.0, step=0.05)
    assert emergencies(sim) == [] and [finger.watchdog.deadline() for finger in sim.fingers] == [None] * 4
    assert sim.fingers[0].setpoints_accepted == 1


def test_a_finger_the_status_marks_lost_gets_no_setpoint_and_does_not_trip():
    sim, clock, controller = watched()
    controller.run(0.2)
    controller.run(1.0, nodes=(1, 3, 4), lost=0b0010)
    assert emergencies(sim) == [] and sim.fingers[1].watchdog.setpoint_at == clock.now


# trips ---------------------------------------------------------------------------------

def test_a_lost_heartbeat_trips_at_its_timeout_with_one_emcy_0x8130():
    sim, clock, controller = watched(setpoint_timeout_s=100.0)
    controller.run(0.4)                       # the last heartbeat at 0.3 s
    last_heartbeat = START + 0.3
    controller.until(last_heartbeat + 0.3 - 1e-6)
    assert emergencies(sim) == []
    controller.until(last_heartbeat + 0.3)
    assert emergencies(sim) == [Emergency(node, HEARTBEAT_ERROR, ERROR_REGISTER, 0) for node in (1, 2, 3, 4)]
    controller.until(last_heartbeat + 5.0, step=0.01)  # the silence goes on: still one EMCY per finger
    summary = sim.summary()
    assert len(emergencies(sim)) == 4 and summary["frames_sent"]["emergency"] == 4
    assert summary["watchdog_trips"] == 4 and summary["watchdog_trips_per_finger"] == [1, 1, 1, 1]
    assert summary["watchdog_log"][0] == {"at_s": pytest.approx(0.6), "finger": 1, "code": HEARTBEAT_ERROR,
                                          "timeout_s": 0.3}
    assert all(finger.state == NodeState.OPERATIONAL and finger.error_code == HEARTBEAT_ERROR
               for finger in sim.fingers)


def test_lost_setpoints_trip_at_their_timeout_with_emcy_0x8250():
    sim, clock, controller = watched()
    controller.run(0.2)
    controller.run(0.2, nodes=(1, 3, 4))      # finger 2's setpoints stop; the controller does not say it is lost
    last = 0.196                              # s from start: finger 2's last setpoint
    assert [message.node for message in emergencies(sim)] == [2]
    (entry,) = sim.summary()["watchdog_log"]
    assert (entry["finger"], entry["code"], entry["timeout_s"]) == (2, SETPOINT_TIMEOUT_ERROR, 0.05)
    assert last + 0.05 - 1e-9 <= entry["at_s"] < last + 0.05 + PERIOD  # at the first tick past the deadline
    assert sim.summary()["watchdog_trips_per_finger"] == [0, 1, 0, 0]


def test_the_trip_comes_exactly_at_the_setpoint_deadline():
    sim, clock, controller = watched()
    controller.run(0.2, heartbeats=False)     # no heartbeat: only the setpoint monitor is armed
    last = clock.now
    controller.until(last + 0.05 - 1e-6)
    assert emergencies(sim) == []
    controller.until(last + 0.05)
    assert emergencies(sim) == [Emergency(node, SETPOINT_TIMEOUT_ERROR, ERROR_REGISTER, 0) for node in (1, 2, 3, 4)]


@pytest.mark.parametrize("tick_hz,timeout_s", [(250.0, 0.02), (50.0, 0.1), (5.0, 1.0), (1000.0, 0.02)])
def test_the_automatic_setpoint_timeout_is_five_of_the_controller_s_ticks(tick_hz, timeout_s):
    sim, clock, controller = watched(setpoint_timeout_s="auto", heartbeat_timeout_s=100.0)
    period = 1.0 / tick_hz
    controller.run(12 * period, period=period)   # more ticks than the window of 8 intervals
    last = clock.now
    controller.until(last + timeout_s - 1e-6, step=period / 4)
    assert emergencies(sim) == []
    controller.until(last + timeout_s + 1e-9)
    assert len(emergencies(sim)) == 4
    assert sim.summary()["watchdog_log"][0]["timeout_s"] == pytest.approx(timeout_s)


@pytest.mark.parametrize("tick_hz,timeout_s", [(250.0, 0.3), (50.0, 0.3), (5.0, 0.6)])
def test_the_automatic_heartbeat_timeout_is_three_heartbeat_periods_or_ticks(tick_hz, timeout_s):
    sim, clock, controller = watched(setpoint_timeout_s=100.0, heartbeat_timeout_s="auto")
    period = 1.0 / tick_hz
    controller.run(12 * period, period=period)   # a heartbeat with the last tick: at most 0.1 s later
    controller.heartbeat()
    last = clock.now
    controller.until(last + timeout_s - 1e-6, step=period / 4)
    assert emergencies(sim) == []
    controller.until(last + timeout_s + 1e-9)
    assert emergencies(sim) == [Emergency(node, HEARTBEAT_ERROR, ERROR_REGISTER, 0) for node in (1, 2, 3, 4)]
    assert sim.summary()["watchdog_log"][0]["timeout_s"] == pytest.approx(timeout_s)


def test_the_automatic_timeout_takes_the_longest_recent_tick():
    sim, clock, controller = watched(setpoint_timeout_s="auto", heartbeat_timeout_s=100.0)
    controller.run(0.1)
    clock.now += 3 * PERIOD                  # the next tick 4 periods after the last: 3 cycles missed
    controller.run(0.02)
    assert sim.fingers[0].watchdog.setpoint_timeout_s() == pytest.approx(5 * 4 * PERIOD)


@pytest.mark.parametrize("nodes,tripped", [((1, 2, 3, 4), []), ((1, 3, 4), [2])], ids=["all came", "one missing"])
def test_frames_that_waited_while_the_simulator_was_held_up_are_judged_first(nodes, tripped):
    sim, clock, controller = watched()
    controller.run(0.2, heartbeats=False)
    clock.now += 0.08                          # held up past every deadline (0.05 s) while the next tick
    sim.bus.script.extend(controller.frames(nodes))  # waited in the bus
    run_once(sim)
    assert [message.node for message in emergencies(sim)] == tripped


def test_a_flood_delays_the_verdict_by_watch_drain_s_at_most():
    sim, clock, controller = watched()
    controller.run(0.2, heartbeats=False)
    due = clock.now + 0.05
    controller.until(due - 0.001)
    flood = [can.Message(arbitration_id=0x7F0, data=bytes(8), is_extended_id=False)] * 100

    class FloodBus(RecordingBus):
        """A frame every 1 ms, the clock with it; the EMCYs are sent while it lasts."""
        def recv(self, timeout=None):
            clock.now += 0.001
            return super().recv(timeout)

        def send(self, message, timeout=None):
            super().send(message, timeout)
            self.left = len(self.script)

    sim.bus = FloodBus(flood)
    run_once(sim)
    assert len(emergencies(sim)) == 4 and sim.bus.left > 50
    assert due + WATCH_DRAIN_S <= START + sim.summary()["watchdog_log"][0]["at_s"] <= due + WATCH_DRAIN_S + 0.002


# the hold and what follows ------------------------------------------------------------

def _tripped(then: str):
    """A simulator whose fingers tripped on lost setpoints at the returned time (s), forces settled."""
    sim, clock, controller = watched(then=then)
    controller.run(0.2, heartbeats=False)
    tripped_at = clock.now + 0.05
    controller.until(tripped_at)
    assert len(emergencies(sim)) == 4
    return sim, clock, controller, tripped_at


@pytest.mark.parametrize("then", ["hold", "ramp_down", "open"])
def test_a_tripped_finger_holds_its_force_for_hold_s(then):
    sim, clock, controller, tripped_at = _tripped(then)
    held = applied(sim, 1)
    np.testing.assert_allclose(held, FORCE, atol=1e-9)      # settled through the lag by then
    controller.until(tripped_at + 0.1 - 1e-6)
    np.testing.assert_array_equal(applied(sim, 1), held)


def test_then_hold_keeps_the_force():
    sim, clock, controller, tripped_at = _tripped("hold")
    held = applied(sim, 1)
    controller.until(tripped_at + 5.0, step=0.01)
    np.testing.assert_array_equal(applied(sim, 1), held)


def test_then_ramp_down_decays_through_the_actuator_lag():
    sim, clock, controller, tripped_at = _tripped("ramp_down")
    held = applied(sim, 1)
    tau = sim.scenario.actuator.time_constant_s
    controller.until(tripped_at + 0.1)
    clock.now += tau
    np.testing.assert_allclose(applied(sim, 1), held * math.exp(-1), rtol=1e-6)
    clock.now += 9 * tau
    assert np.abs(applied(sim, 1)).max() < 1e-3 * np.abs(held).max()


def test_then_open_drops_the_force_at_once():
    sim, clock, controller, tripped_at = _tripped("open")
    controller.until(tripped_at + 0.1)
    np.testing.assert_array_equal(applied(sim, 1), np.zeros(3))
    sim._handle(frame(Sync.of_tick(controller.ticks + 1)))  # and it says so: no contact, no fault bit
    states = [message for message in sim.bus.messages() if type(message).__name__ == "ContactState"]
    assert states[-4].node == 1 and not states[-4].in_contact and not states[-4].fault


# resume and the lifecycle ---------------------------------------------------------------

def test_returning_setpoints_resume_the_finger_and_a_second_loss_trips_again():
    sim, clock, controller, tripped_at = _tripped("open")
    controller.until(tripped_at + 0.2)
    assert np.all(applied(sim, 1) == 0)
    controller.tick()                        # the controller is back: its first setpoint is applied again,
    assert all(finger.watchdog.tripped is None and finger.watchdog.setpoint_at == clock.now  # and watched
               for finger in sim.fingers)
    controller.run(0.2, heartbeats=False)
    np.testing.assert_allclose(applied(sim, 1), FORCE, atol=1e-9)
    assert all(finger.watchdog.tripped is None and finger.watchdog.setpoint_at == clock.now for finger in sim.fingers)
    controller.until(clock.now + 0.05)
    summary = sim.summary()
    assert summary["watchdog_trips"] == 8 and summary["watchdog_trips_per_finger"] == [2, 2, 2, 2]
    assert summary["frames_sent"]["emergency"] == 8 and summary["node_states"] == {n: "OPERATIONAL" for n in range(1, 5)}


def test_a_stop_while_tripped_ends_the_trip_before_its_then():
    sim, clock, controller, tripped_at = _tripped("open")
    held = applied(sim, 1)
    sim._handle(frame(Nmt(NmtCommand.STOP, 1)))          # stopped: the actuator's own safe behaviour, "hold"
    controller.until(tripped_at + 0.5, step=0.01)
    np.testing.assert_array_equal(applied(sim, 1), held)
    assert np.all(applied(sim, 2) == 0)                   # the others opened


@pytest.mark.parametrize("how", ["emergency", "dropout", "stop"])
def test_a_faulted_dropped_or_stopped_finger_does_not_trip(how):
    sim, clock, controller = watched()
    controller.run(0.2)
    if how == "emergency":
        sim._apply_event(Event(0.0, "emergency", 3, {"code": 0x1000}))
    elif how == "dropout":
        sim._apply_event(Event(0.0, "dropout", 3, {"duration": 0.5}))
    else:
        sim._handle(frame(Nmt(NmtCommand.STOP, 3)))
    sim.bus.sent.clear()
    controller.run(1.0, nodes=(1, 2, 4))
    assert emergencies(sim) == []


def test_a_switched_off_watchdog_never_arms():
    clock = HandClock(START)
    sim = operational(simulator(clock, watchdog=None))
    controller = Controller(sim, clock)
    controller.run(0.2)
    controller.until(clock.now + 10.0, step=0.05)
    assert emergencies(sim) == [] and sim.scenario.watchdog is None and sim.summary()["watchdog_trips"] == 0


# scenario keys ---------------------------------------------------------------------------

def test_the_defaults_fit_the_controller_s_heartbeat_and_tick():
    assert paper_scenario().watchdog == WatchdogConfig("auto", "auto", 0.5, "hold")
    assert paper_scenario(watchdog={"then": "open", "hold_s": 0}).watchdog == WatchdogConfig("auto", "auto", 0.0,
                                                                                             "open")
    assert paper_scenario(watchdog={"setpoint_timeout_s": 1, "heartbeat_timeout_s": 2}).watchdog == \
        WatchdogConfig(2.0, 1.0, 0.5, "hold")
    assert paper_scenario(watchdog=None).watchdog is None


@pytest.mark.parametrize("watchdog,message", [
    ({"heartbeat_timeout": 0.3}, "watchdog.heartbeat_timeout: unknown key (did you mean 'heartbeat_timeout_s'?)"),
    ({"then": "drop"}, "watchdog.then: must be one of ('hold', 'ramp_down', 'open'), got 'drop'"),
    ({"heartbeat_timeout_s": 0}, 'watchdog.heartbeat_timeout_s: must be a number > 0 (s) or "auto", got 0'),
    ({"setpoint_timeout_s": "fast"}, 'watchdog.setpoint_timeout_s: must be a number > 0 (s) or "auto", got \'fast\''),
    ({"setpoint_timeout_s": -0.1}, 'watchdog.setpoint_timeout_s: must be a number > 0 (s) or "auto", got -0.1'),
    ({"hold_s": -1}, "watchdog.hold_s: must be >= 0, got -1.0"),
    (False, "watchdog: must be an object"),
], ids=["typo", "then", "heartbeat", "setpoint word", "setpoint negative", "hold", "not an object"])
def test_watchdog_errors_name_the_key(watchdog, message):
    with pytest.raises(ScenarioError) as error:
        paper_scenario(watchdog=watchdog)
    assert str(error.value) == message


# the real controller stops ticking -------------------------------------------------------

_channels = itertools.count()


def _applied_now(simulator_: FingerBusSimulator) -> list[np.ndarray]:
    """Every finger's applied force (3,) N at this moment, read under the simulator's lock."""
    with simulator_._lock:
        now = simulator_.clock()
        for finger in simulator_.fingers:
            finger.advance(now)
        return [finger.applied.copy() for finger in simulator_.fingers]


@pytest.mark.parametrize("scenario", ["paper", "controller_loss"])
def test_when_the_controller_stops_every_finger_trips_within_its_timeout_and_holds(scenario):
    """1 s of ticks at 250 Hz, then none, the controller not shut down. On a
    loaded machine a stalled tick may trip a finger mid-run too (and the
    controller take it back); the trip judged here is each finger's last,
    the one after its last setpoint. "paper" holds for good;
    "controller_loss" holds 0.3 s, then ramps down."""
    channel = f"watchdog-test-{next(_channels)}"
    buses = [can.Bus(interface="virtual", channel=channel) for _ in range(3)]
    sim_bus, observer_bus, controller_bus = buses
    observed = can.BufferedReader()
    notifier = can.Notifier(observer_bus, [observed])
    simulator_ = FingerBusSimulator(sim_bus, load_scenario(scenario)).start()
    try:
        session = start(controller_bus, ControllerConfig())
        session.loop.run(250)
        stopped = time.time()  # the clock of the frames' timestamps
        give_up = time.monotonic() + 2.0
        while not all(finger.watchdog.tripped for finger in simulator_.fingers) and time.monotonic() < give_up:
            time.sleep(0.005)
        held = _applied_now(simulator_)       # within the hold
        time.sleep(0.6)
        after = _applied_now(simulator_)      # past the hold
        summary = simulator_.summary()
    finally:
        simulator_.shutdown()
        session.core.close()
        notifier.stop()
        for bus in buses:
            bus.shutdown()
    frames = []
    while (each := observed.get_message(0.0)) is not None:
        frames.append(each)
    last_setpoint, emcys, statuses, heartbeats = {}, {node: [] for node in range(1, 5)}, [], []
    for each in frames:
        message = decode(each.arbitration_id, each.data)
        if isinstance(message, Heartbeat) and message.node == CONTROLLER_NODE:
            heartbeats.append(each.timestamp)
        elif isinstance(message, ForceSetpoint):
            last_setpoint[message.node] = (each.timestamp, np.array([message.normal, message.tangent1,
                                                                     message.tangent2]))
        elif isinstance(message, Emergency):
            emcys[message.node].append((each.timestamp, message))
        elif isinstance(message, ControllerStatus):
            statuses.append(each.timestamp)
    # what the observer saw is what the simulator counted
    assert summary["watchdog_trips_per_finger"] == [len(emcys[node]) for node in range(1, 5)]
    assert summary["frames_sent"]["emergency"] == summary["watchdog_trips"]
    tick = np.diff(statuses[-(TICK_WINDOW + 1):]).max()
    # the setpoint monitor's five ticks come first, unless a stall in the last ticks left it unarmed
    expected = {SETPOINT_TIMEOUT_ERROR: SETPOINT_PERIODS * max(SYNC_PERIOD_S, tick),
                HEARTBEAT_ERROR: HEARTBEAT_PERIODS * max(HEARTBEAT_PERIOD_S, tick)}
    floor = {SETPOINT_TIMEOUT_ERROR: SETPOINT_PERIODS * SYNC_PERIOD_S, HEARTBEAT_ERROR: HEARTBEAT_PERIODS * HEARTBEAT_PERIOD_S}
    assert heartbeats, "the controller sends its heartbeat"
    for node in range(1, 5):
        last_at, last_force = last_setpoint[node]
        final = [(at, message) for at, message in emcys[node] if at > last_at]
        assert len(final) == 1, (node, final)  # one EMCY per trip, and no more while the silence lasts
        at, message = final[0]
        assert message.code in expected and message.register == ERROR_REGISTER
        entry = [entry for entry in summary["watchdog_log"] if entry["finger"] == node][-1]
        assert entry["code"] == message.code
        # "auto": its floor, stretched by the longest of the last tick intervals the finger's own thread saw,
        # which a loaded machine's scheduling bunches or spreads against the observer's (``expected``): the
        # floor, a bound and the trip's timing are what hold either way
        assert floor[message.code] - 1e-9 <= entry["timeout_s"] < 0.5, (node, entry, expected)
        since = last_at if message.code == SETPOINT_TIMEOUT_ERROR else heartbeats[-1]
        assert entry["timeout_s"] - 2e-3 <= at - since <= entry["timeout_s"] + 0.1, (node, at - since)
        assert at - stopped < 0.5
        # it holds the force its last setpoint had brought it to through the lag, then does ``then``
        np.testing.assert_allclose(held[node - 1], last_force, atol=0.01)
        if scenario == "paper":
            np.testing.assert_array_equal(after[node - 1], held[node - 1])
        else:
            assert np.abs(after[node - 1]).max() < 1e-6
    assert summary["node_states"] == {node: "OPERATIONAL" for node in range(1, 5)}
