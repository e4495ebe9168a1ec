# SYNC answers and their timing, the actuator's lag and limit, slip, the object's residual.
import json
import math

import numpy as np
import pytest

from hand_protocol import ContactState, ForceSetpoint, WrenchForce, WrenchTorque

from .client import messages_of

PAPER_PHI = [3.8719, 0.1222, 1.2195, 5.6597, 0.4146, -1.7195, 4.5026, 0.1677, -1.3271, 4.0291, 0.2955, 0.8271]


def _started(simulated, **changes):
    simulator, client = simulated(**changes)
    client.start_all()
    client.collect(0.03)
    return simulator, client


def test_every_sync_is_answered_after_the_response_delay(simulated):
    delay = 0.004
    simulator, client = _started(simulated, actuator={"response_delay_s": delay})
    counters = []
    for _ in range(20):
        sent, items = client.sync_and_collect(0.04)
        states = [item for item in items if isinstance(item.message, ContactState)]
        assert sorted(item.message.node for item in states) == [1, 2, 3, 4]
        assert all(item.time - sent >= delay for item in states)  # no upper bound: wall clock is noisy here
        counters.append(states[0].message.counter)
        assert len(messages_of(items, WrenchForce)) == 1 and len(messages_of(items, WrenchTorque)) == 1
    assert all((b - a) % 16 == 1 for a, b in zip(counters, counters[1:]))
    assert not [item for item in client.log if item.error is not None]
    assert simulator.summary()["ticks_served"] == 20


def test_first_order_lag_towards_the_setpoint(simulated):
    tau = 0.05
    simulator, client = _started(simulated, actuator={"time_constant_s": tau, "noise_n": 0.0})
    start = client.send(ForceSetpoint(2, 0, 10.0, 1.0, -1.0))
    samples = []
    for _ in range(12):
        sent, items = client.sync_and_collect(0.012)
        state = next((s for s in messages_of(items, ContactState) if s.node == 2), None)
        if state is not None:  # a slow wake-up may push one past the window
            samples.append((sent - start, state.normal, state.tangent1))
    assert len(samples) >= 9
    for elapsed, normal, tangent1 in samples:
        expected = 10.0 * (1 - math.exp(-elapsed / tau))
        assert normal == pytest.approx(expected, abs=10.0 * 0.006 / tau + 0.002)  # 6 ms of timing slack
        assert tangent1 == pytest.approx(normal / 10.0, abs=0.01)
    assert samples[-1][1] > 9.0


def test_force_limit_and_saturation_bit(simulated):
    simulator, client = _started(simulated, actuator={"time_constant_s": 0.001, "force_limit_n": 8.0, "noise_n": 0.0})
    client.send(ForceSetpoint(1, 0, 20.0, -12.0, 3.0))
    client.collect(0.02)
    _, items = client.sync_and_collect()
    state = next(s for s in messages_of(items, ContactState) if s.node == 1)
    assert state.normal == pytest.approx(8.0, abs=1e-3) and state.tangent1 == pytest.approx(-8.0, abs=1e-3)
    assert state.tangent2 == pytest.approx(3.0, abs=1e-3) and state.saturated


def test_a_finger_s_own_force_limit_clamps_only_that_finger(simulated):
    actuator = {"time_constant_s": 0.001, "noise_n": 0.0, "fingers": {"2": {"force_limit_n": 4.3}}}
    simulator, client = _started(simulated, actuator=actuator)
    for node in (1, 2):
        client.send(ForceSetpoint(node, 0, 5.66, 0.4, -1.7))
    client.collect(0.02)
    _, items = client.sync_and_collect()
    states = {s.node: s for s in messages_of(items, ContactState)}
    assert states[2].normal == pytest.approx(4.3, abs=1e-3) and states[2].saturated
    assert states[1].normal == pytest.approx(5.66, abs=1e-3) and not states[1].saturated
    assert states[2].tangent2 == pytest.approx(-1.7, abs=1e-3)   # inside the limit: as commanded


def test_measurement_noise_is_seeded_with_the_configured_spread(simulated):
    simulator, client = _started(simulated, actuator={"time_constant_s": 0.001, "noise_n": 0.01})
    client.send(ForceSetpoint(4, 0, 5.0, 0.0, 0.0))
    client.collect(0.02)
    normals = []
    for _ in range(60):
        _, items = client.sync_and_collect(0.006)
        normals += [s.normal for s in messages_of(items, ContactState) if s.node == 4]
    assert np.std(normals) == pytest.approx(0.01, rel=0.4) and np.mean(normals) == pytest.approx(5.0, abs=0.005)


def test_slip_when_the_applied_force_leaves_the_cone(simulated):
    simulator, client = _started(simulated, actuator={"time_constant_s": 0.001, "noise_n": 0.0})
    client.send(ForceSetpoint(3, 0, 2.0, 0.5, 0.5))   # |t| = 0.71 < 0.4 * 2 = 0.8: inside
    client.collect(0.02)
    _, items = client.sync_and_collect()
    assert not next(s for s in messages_of(items, ContactState) if s.node == 3).slip
    client.send(ForceSetpoint(3, 1, 2.0, 1.0, 0.0))   # |t| = 1.0 > 0.8: slips
    client.collect(0.02)
    for _ in range(3):
        _, items = client.sync_and_collect()
        assert next(s for s in messages_of(items, ContactState) if s.node == 3).slip
    summary = simulator.summary()
    assert summary["slip_events"] == 1 and summary["slip_events_per_finger"] == [0, 0, 1, 0]


def test_the_object_balances_under_the_optimal_forces(simulated, tmp_path):
    simulator, client = _started(simulated, actuator={"time_constant_s": 0.002, "noise_n": 0.0})
    client.sync_and_collect()
    for node in range(1, 5):
        client.send(ForceSetpoint(node, 0, *PAPER_PHI[3 * node - 3:3 * node]))
    client.collect(0.03)
    client.sync_and_collect()
    summary = simulator.summary()
    assert summary["last_residual"] < 2e-3          # wire quantisation: 1 mN per component
    assert summary["max_residual"] > 1.0            # before the setpoints, the wrench was unbalanced
    assert summary["min_cone_margin"] <= 0.0        # the unloaded start point is on the cone's tip
    simulator.summary_path = tmp_path / "summary.json"
    simulator.shutdown()
    simulator.shutdown()
    written = json.loads((tmp_path / "summary.json").read_text())
    assert written["ticks_served"] == summary["ticks_served"] and written["frames_sent"]["state"] >= 4


def test_frame_counts_agree_with_an_outside_observer(simulated):
    simulator, client = _started(simulated)
    for _ in range(10):
        client.sync_and_collect(0.01)
    client.collect(0.05)
    summary = simulator.summary()
    seen_states = len(messages_of(client.log, ContactState))
    assert summary["frames_sent"]["state"] == seen_states == 40
    assert summary["frames_sent"]["wrench"] == 20
    assert summary["frames_received"]["Sync"] == 10 and summary["frames_received"]["Nmt"] == 1
