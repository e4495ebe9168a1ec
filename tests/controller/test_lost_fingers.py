# A finger lost, the object still held: the core moves its load to the others within the tick (no bus here).
"""ControllerCore.update against a small plant: every finger applies the
setpoint it was sent at once; a lost finger holds its force or goes limp
(its force decays as the simulator's first-order lag does, 5 ms at 4 ms
ticks) and reports what it applies. The object's residual
``|W c_applied + f_ext|`` is computed from the plant's forces, never from
the controller's model, and every output passes the same validity check as
in test_core_faults. The sub-grasps' feasibility is checked against
Clarabel's best common cone margin.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from controller.core import ControllerCore, TickOutputs
from controller.grasp_model import contact_of
from controller.optim.grasp import build_grasp_matrix
from controller.port import TickInputs
from controller.safety import Fault, wire_resolution_n
from hand_protocol import ContactGeometry, ContactState, Emergency, NodeState
from tests.controller.test_core_faults import NO_DEADLINE, NODES, _wire, make_core, wrench  # noqa: F401 (fixtures)

#: Per-tick decay of a limp finger's force: exp(-4 ms / 5 ms).
LIMP_DECAY = math.exp(-0.004 / 0.005)
#: The simulator's contact threshold: below this normal force a finger reports no contact (N).
CONTACT_N = 0.05


class Plant:
    """Fingers that apply their setpoints at once; ``lost``: node -> "hold"
    or "limp" (in fault: it ignores setpoints and reports the fault bit);
    ``silent``: fingers that neither answer nor take setpoints (a dropout);
    ``limits``: node -> N, a finger whose actuator clamps every force
    component there and reports ``saturated`` while its last setpoint was
    clamped; ``slipping``: fingers whose state frames report ``slip``;
    ``geometries``: where each touches the object (the last geometry
    handed in for it: a finger that moved re-reads its force there at once);
    ``versions``: the geometry version each reports (that of the last
    geometry handed in for it, else 0)."""

    def __init__(self, core: ControllerCore, wrench: np.ndarray):
        self.core = core
        self.wrench = wrench
        self.applied = {node: np.array(core.last_valid[node]) for node in NODES}
        self.lost: dict[int, str] = {}
        self.silent: set[int] = set()
        self.limits: dict[int, float] = {}
        self.saturated: set[int] = set()
        self.slipping: set[int] = set()
        self.geometries = dict(core.geometries)
        self.versions = {node: 0 for node in NODES}

    def inputs(self, **fields) -> TickInputs:
        self.geometries |= {geometry.node: geometry for geometry in fields.get("geometries", ())}
        self.versions |= {geometry.node: geometry.version for geometry in fields.get("geometries", ())}
        states = {node: ContactState(node, 0, *(float(v) for v in force), in_contact=bool(force[0] > CONTACT_N),
                                     fault=node in self.lost, geometry_version=self.versions[node],
                                     saturated=node in self.saturated, slip=node in self.slipping)
                  for node, force in self.applied.items() if node not in self.silent}
        return TickInputs(**({"states": states, "wrench": self.wrench.copy(), "wrench_wire": _wire(self.wrench)}
                             | fields))

    def tick(self, **fields) -> TickOutputs:
        out = self.core.update(self.inputs(**fields), NO_DEADLINE)
        for node, force in out.setpoints.items():
            if node not in self.lost and node not in self.silent:
                limit = self.limits.get(node, math.inf)
                self.applied[node] = np.clip(force, [0.0, -limit, -limit], limit)
                self.saturated.discard(node)
                if np.any(self.applied[node] != force):
                    self.saturated.add(node)
        for node, behaviour in self.lost.items():
            if behaviour == "limp":
                self.applied[node] = self.applied[node] * LIMP_DECAY
        return out

    def residual(self) -> float:
        """What the object feels now: |W c_applied + f_ext|, W of the fingers' own contacts."""
        grasp_matrix = build_grasp_matrix([contact_of(self.geometries[node]) for node in NODES])
        return float(np.linalg.norm(grasp_matrix @ np.concatenate([self.applied[n] for n in NODES]) + self.wrench))


def rounding_bound(core: ControllerCore) -> float:
    """The largest |W c + f_ext| that rounding every setpoint to the wire can leave."""
    return float(np.linalg.norm(np.abs(core.sub_grasps.full.grasp_matrix).sum(axis=1) * wire_resolution_n() / 2))


def lose(plant: Plant, node: int, behaviour: str) -> TickOutputs:
    """Finger ``node`` sends an EMCY and goes to FAULT: one tick."""
    plant.lost[node] = behaviour
    return plant.tick(emergencies=[Emergency(node, 0x1000, 1, 0)])


@pytest.fixture
def lost_core(make_core):
    def make(**changes) -> ControllerCore:
        return make_core(**({"max_lost": 1, "hold_ticks": 10} | changes))
    return make


def best_common_margin(grasp_matrix: np.ndarray, mu: np.ndarray, wrench: np.ndarray, limit: float) -> float:
    """max t with W c = -f_ext, mu c1 - |(c2, c3)| >= t for every finger and
    every component within ``limit`` N (Clarabel)."""
    import cvxpy as cp

    n = len(mu)
    forces, margin = cp.Variable((n, 3)), cp.Variable()
    constraints = [grasp_matrix @ cp.reshape(forces, (3 * n,), order="C") == -wrench, cp.abs(forces) <= limit]
    constraints += [cp.SOC(mu[i] * forces[i, 0] - margin, forces[i, 1:]) for i in range(n)]
    problem = cp.Problem(cp.Maximize(margin), constraints)
    problem.solve(solver=cp.CLARABEL)
    return float(margin.value)


# sub-grasps at start-up ----------------------------------------------------------

def test_sub_grasps_without_one_finger_are_prepared_and_their_feasibility_matches_clarabel(lost_core, paper):
    core = lost_core()
    summary = core.sub_grasps.summary()
    assert summary["count"] == 4 and summary["setup_s"] > 0 and summary["memory_bytes"] > 0
    for node in NODES:
        keep = [index for index in range(4) if index + 1 != node]
        columns = [3 * index + k for index in keep for k in range(3)]
        margin = best_common_margin(paper.grasp_matrix[:, columns], paper.mu[keep], paper.external_wrench,
                                    core.config.max_normal_n)
        assert summary["without"][str(node)]["can_balance"] == (margin > 0), (node, margin)
        if node in (1, 2):  # the figures for the two that cannot go (any force limit)
            assert margin == pytest.approx({1: -3.2, 2: -6.1}[node], abs=0.02)


def test_max_lost_two_prepares_every_pair_and_zero_none(lost_core):
    assert lost_core(max_lost=2).sub_grasps.summary()["count"] == 4 + 6
    assert lost_core(max_lost=0).sub_grasps.summary()["count"] == 0


# losing a finger that holds its force ---------------------------------------------

@pytest.mark.parametrize("node", NODES)
def test_a_finger_in_fault_that_holds_is_balanced_by_the_others_within_the_tick(lost_core, wrench, node):
    core = lost_core()
    plant = Plant(core, wrench)
    for _ in range(3):
        plant.tick()
    out = lose(plant, node, "hold")
    bound = rounding_bound(core)
    assert out.lost == {node} and node not in out.setpoints and out.iterations > 0
    assert out.faults == Fault.NODE_FAULT and plant.residual() <= bound
    for _ in range(3 * core.config.hold_ticks):     # long past hold_ticks: no safe state, the iterate goes on
        out = plant.tick()
        assert out.faults == Fault.NODE_FAULT and out.iterations > 0 and plant.residual() <= bound
    degraded = core.degraded.summary()
    assert degraded["held"] and degraded["ticks_to_rebalance"] == [0] and degraded["lost_fingers"] == [node]
    assert degraded["events"][0]["reasons"] == {str(node): "fault"}
    assert core.fault_ticks.get("SAFE_STATE", 0) == 0


def test_the_iterate_on_the_sub_grasp_reaches_that_grasp_s_optimum(lost_core, wrench):
    from controller.optim import solve

    core = lost_core()
    plant = Plant(core, wrench)
    lose(plant, 3, "hold")
    for _ in range(400):
        plant.tick()
    offline = solve(core.grasp.current_problem(), "phi", "dikin")
    assert core.grasp.cost_value() == pytest.approx(offline.cost, rel=1e-6)
    np.testing.assert_allclose(core.grasp.current_problem().external_wrench,
                               wrench + core.sub_grasps.full.columns(3) @ plant.applied[3], atol=1e-12)


# losing a finger that goes limp ----------------------------------------------------

@pytest.mark.parametrize("node", [3, 4])
def test_a_limp_finger_s_load_moves_to_the_others_as_it_decays(lost_core, wrench, node):
    core = lost_core()
    plant = Plant(core, wrench)
    plant.tick()
    lose(plant, node, "limp")
    residuals = []
    for _ in range(60):
        out = plant.tick()
        assert not out.faults & (Fault.INFEASIBLE_WRENCH | Fault.SAFE_STATE), out.faults
        residuals.append(plant.residual())
    settled = next(index for index, value in enumerate(residuals) if value <= 0.01)
    assert settled <= 12 and max(residuals[settled:]) <= 0.01      # back within a few ticks, and stays
    assert plant.applied[node][0] <= CONTACT_N and plant.residual() <= rounding_bound(core)
    assert core.degraded.summary()["held"]


@pytest.mark.parametrize("node", [1, 2])
def test_a_limp_finger_the_others_cannot_replace_is_a_fault_then_the_safe_state(lost_core, wrench, node):
    core = lost_core(hold_ticks=5)
    plant = Plant(core, wrench)
    plant.tick()
    lose(plant, node, "limp")
    outputs = [plant.tick() for _ in range(40)]
    faults = [out.faults for out in outputs]
    first = next(index for index, flags in enumerate(faults) if flags & Fault.INFEASIBLE_WRENCH)
    assert all(flags & Fault.SAFE_STATE for flags in faults[first + core.config.hold_ticks + 1:])
    assert all(sorted(out.setpoints) == [n for n in NODES if n != node] for out in outputs)
    degraded = core.degraded.summary()
    assert not degraded["held"] and degraded["events"][0]["load_lost_at_tick"] is not None
    assert core.fault_ticks["SAFE_STATE"] >= 1


# returning, rebooting and silent fingers -------------------------------------------

def test_a_silent_finger_is_lost_with_its_last_force_held_and_comes_back_through_the_full_grasp(lost_core, wrench):
    core = lost_core(stale_ticks=3)
    plant = Plant(core, wrench)
    plant.tick()
    plant.silent.add(2)             # finger 2 stops answering and holds its force
    outputs, residuals = [], []
    for _ in range(8):
        outputs.append(plant.tick())
        residuals.append(plant.residual())
    assert [out.lost for out in outputs] == [frozenset()] * 3 + [frozenset({2})] * 5
    # silent but not yet stale, it missed three setpoints; once lost, its force is the one it last took
    assert all(2 not in out.setpoints for out in outputs[3:]) and max(residuals[3:]) <= rounding_bound(core)
    assert core.degraded.summary()["events"][0]["reasons"] == {"2": "stale"}
    plant.silent.clear()
    back = plant.tick()
    assert back.lost == frozenset() and sorted(back.setpoints) == NODES and back.faults == Fault(0)
    assert plant.residual() <= rounding_bound(core)
    assert core.degraded.summary()["events"][1]["returned"] == [2]


def test_a_rebooted_finger_counts_as_releasing_its_force_and_returns_from_zero(lost_core, wrench):
    core = lost_core()
    plant = Plant(core, wrench)
    plant.tick()
    plant.applied[4] = np.zeros(3)  # a reboot releases the force
    out = plant.tick(heartbeats={4: NodeState.PRE_OPERATIONAL})
    assert out.start_nodes == [4] and out.lost == {4} and out.faults == Fault.NODE_FAULT
    assert plant.residual() <= rounding_bound(core)   # the others took the whole load at once
    back = plant.tick(heartbeats={4: NodeState.OPERATIONAL})
    assert back.lost == frozenset() and sorted(back.setpoints) == NODES
    assert back.setpoints[4][0] > 0 and plant.residual() <= rounding_bound(core)


def test_two_lost_fingers_beyond_max_lost_are_a_fault_as_without_sub_grasps(lost_core, wrench):
    core = lost_core(hold_ticks=3)
    plant = Plant(core, wrench)
    plant.tick()
    plant.lost.update({3: "hold", 4: "hold"})
    outputs = [plant.tick(emergencies=[Emergency(3, 0x1000, 1, 0), Emergency(4, 0x1000, 1, 0)])]
    outputs += [plant.tick() for _ in range(5)]
    assert all(out.lost == frozenset() and out.faults & Fault.NODE_FAULT and out.iterations == 0 for out in outputs)
    assert outputs[-1].faults & Fault.SAFE_STATE


@pytest.mark.parametrize("behaviour", ["hold", "limp"])
def test_with_max_lost_two_a_pair_is_held_while_it_holds_and_a_fault_once_it_goes_limp(lost_core, wrench, behaviour):
    core = lost_core(max_lost=2, hold_ticks=3)
    plant = Plant(core, wrench)
    plant.tick()
    plant.lost.update({3: behaviour, 4: behaviour})
    outputs, residuals = [plant.tick(emergencies=[Emergency(3, 0x1000, 1, 0), Emergency(4, 0x1000, 1, 0)])], []
    for _ in range(30):
        outputs.append(plant.tick())
        residuals.append(plant.residual())
    assert all(out.lost == {3, 4} and sorted(out.setpoints) == [1, 2] for out in outputs)
    if behaviour == "hold":         # fingers 1 and 2 balance what 3 and 4 leave: their own forces do
        assert max(residuals) <= rounding_bound(core) and core.degraded.summary()["held"]
        assert not any(out.faults & (Fault.INFEASIBLE_WRENCH | Fault.SAFE_STATE) for out in outputs)
    else:                           # two fingers on one face cannot hold the paper's wrench alone
        assert outputs[-1].faults & Fault.INFEASIBLE_WRENCH and outputs[-1].faults & Fault.SAFE_STATE
        assert not core.degraded.summary()["held"]


def _six_fingers(paper_geometries) -> dict[int, ContactGeometry]:
    """The paper's four contacts and two more, one on each face near the middle."""
    bottom, top = paper_geometries[1], paper_geometries[3]
    return paper_geometries | {5: ContactGeometry(5, 0, (0.02, -0.02, 0.0), bottom.normal, bottom.tangent1, 0.4,
                                                  bottom.left_handed),
                               6: ContactGeometry(6, 0, (-0.01, 0.02, 0.0), top.normal, top.tangent1, 0.4,
                                                  top.left_handed)}


def test_with_max_lost_two_six_fingers_hold_the_object_when_two_are_lost(paper, paper_geometries):
    from controller.config import ControllerConfig
    from controller.session import prepare_core
    from tests.controller.test_core_faults import FakeClock, assert_valid_outputs

    geometries = _six_fingers(paper_geometries)
    config = ControllerConfig(max_iterations=3, max_lost=2, hold_ticks=5)
    core = prepare_core(config, geometries, TickInputs(wrench=paper.external_wrench.copy()), FakeClock())
    try:
        pairs = [lost for lost, ok in core.sub_grasps.can_balance.items() if len(lost) == 2 and ok]
        assert len(core.sub_grasps.plans) == 1 + 6 + 15 and pairs
        lost = min(pairs, key=sorted)
        applied = {node: core.last_valid[node] for node in geometries}
        for tick in range(30):
            states = {node: ContactState(node, 0, *map(float, force), in_contact=True, fault=node in lost)
                      for node, force in applied.items()}
            out = core.update(TickInputs(states=states, wrench=paper.external_wrench.copy()), NO_DEADLINE)
            assert_valid_outputs(core, out)
            applied |= out.setpoints
            if tick >= 1:
                assert out.lost == lost and not out.faults & (Fault.INFEASIBLE_WRENCH | Fault.SAFE_STATE)
        grasp_matrix = core.sub_grasps.full.grasp_matrix
        residual = grasp_matrix @ np.concatenate([applied[node] for node in sorted(geometries)]) + paper.external_wrench
        assert np.linalg.norm(residual) <= 1e-2
    finally:
        core.close()


# the safe grip of a sub-grasp, fixed point -----------------------------------------

def test_the_safe_grip_on_a_sub_grasp_squeezes_only_the_controlled_fingers(lost_core, wrench):
    core = lost_core(hold_ticks=2)
    plant = Plant(core, wrench)
    lose(plant, 3, "hold")
    held = plant.tick()
    outputs = [plant.tick(wrench=None) for _ in range(8)]     # the wrench goes stale: hold, then grip
    squeezed = outputs[-1]
    assert squeezed.faults & Fault.SAFE_STATE and sorted(squeezed.setpoints) == [1, 2, 4]
    plan = core.plan
    change = np.concatenate([squeezed.setpoints[n] - held.setpoints[n] for n in plan.nodes])
    assert np.mean(change[0::3]) == pytest.approx(core.config.safe_squeeze_n, abs=0.01)
    assert np.linalg.norm(plan.grasp_matrix @ change) <= 2 * rounding_bound(core)   # internal: W_S e_S = 0


def test_fixed_point_arithmetic_moves_the_load_too(lost_core, wrench):
    core = lost_core(arith="fixed", q_format="Q12.20")
    plant = Plant(core, wrench)
    plant.tick()
    out = lose(plant, 4, "hold")
    assert out.lost == {4} and out.faults == Fault.NODE_FAULT
    for _ in range(20):
        out = plant.tick()
        assert out.faults == Fault.NODE_FAULT and plant.residual() <= 4 * rounding_bound(core)


def test_a_regrasp_prepares_the_new_grasp_s_sub_grasps_and_a_later_loss_uses_them(lost_core, wrench,
                                                                                  paper_geometries):
    from tests.controller.test_core_faults import _moved

    core = lost_core()
    plant = Plant(core, wrench)
    plant.tick()
    moved = _moved(paper_geometries[2])
    plant.tick(geometries=[moved])      # the regrasp's plan is ready at once here; it submits its sub-grasps
    # until they are taken only the plan without finger 2 (its new geometry unused) is kept
    assert set(core.sub_grasps.plans) == {frozenset(), frozenset({2})}
    plant.tick()                        # taken (the replay executor ran them at once)
    assert core.sub_grasps.full.versions[2] == 1 and core.sub_grasps.summary()["count"] == 4
    assert all(plan.geometries[2] == moved for lost, plan in core.sub_grasps.plans.items() if 2 not in lost)
    out = lose(plant, 3, "hold")
    assert out.lost == {3} and out.faults == Fault.NODE_FAULT
    np.testing.assert_array_equal(core.plan.grasp_matrix, core.sub_grasps.full.without(frozenset({3})).grasp_matrix)


def test_a_retried_loss_after_a_return_in_a_blocked_tick_starts_from_what_the_fingers_measure(lost_core, wrench):
    """Finger 4 comes back in a tick whose wrench is bad (no iteration): the point it enters on gives it
    a valid setpoint at once. Then finger 2 reboots and the others cannot take its load: every retry
    of that loss starts from the fingers' setpoints or measured forces and never crashes (the soak
    test found a retry that looked up finger 4's setpoint where there was none)."""
    core = lost_core()
    plant = Plant(core, wrench)
    plant.tick()
    lose(plant, 4, "hold")
    plant.lost.pop(4)
    back = plant.tick(heartbeats={4: NodeState.OPERATIONAL}, wrench=np.full(6, np.nan))
    assert back.lost == frozenset() and back.faults & Fault.INFEASIBLE_WRENCH and sorted(back.setpoints) == NODES
    plant.applied[2] = np.zeros(3)      # finger 2 reboots: its force is gone, and the others cannot replace it
    plant.silent.add(2)                 # pre-operational: it does not answer SYNC
    outputs = [plant.tick(heartbeats={2: NodeState.PRE_OPERATIONAL})] + [plant.tick() for _ in range(3)]
    assert all(out.lost == {2} and out.faults & Fault.INFEASIBLE_WRENCH for out in outputs)
    assert all(2 not in out.setpoints for out in outputs)


def test_a_regrasp_while_a_finger_is_lost_keeps_it_lost_and_plans_the_new_grasp_without_it(lost_core, wrench,
                                                                                          paper_geometries):
    """Finger 3 falls silent (holding its force) and is lost; then finger 2 moves. The regrasp's plan
    comes two ticks later and its sub-grasps three ticks after that (the worker is slow): from the
    tick the plan is taken on, the new grasp is planned without finger 3, which never gets a setpoint,
    and the object (its residual from the fingers' own contacts and forces) stays balanced. Before,
    the regrasp put the silent finger back into the full grasp for those three ticks: 0.35 N."""
    from controller.replay import LoggedRegrasps
    from tests.controller.test_core_faults import _moved

    regrasps = LoggedRegrasps()
    core = lost_core(executor=regrasps)
    plant = Plant(core, wrench)
    plant.tick()
    plant.silent.add(3)
    before = [plant.tick() for _ in range(core.config.stale_ticks + 1)]
    assert before[-1].lost == {3}
    regrasps.finished = False
    pending = [plant.tick(geometries=[_moved(paper_geometries[2])]), plant.tick()]
    assert all(out.lost == {3} and out.faults & Fault.REGRASP and sorted(out.setpoints) == [1, 4] for out in pending)
    regrasps.finish()                   # the plan is ready; its sub-grasps wait in the worker
    residuals = []
    for tick in range(6):
        if tick == 3:
            regrasps.finish()
        out = plant.tick()
        assert out.lost == {3} and sorted(out.setpoints) == [1, 2, 4]
        assert core.plan.nodes == [1, 2, 4] and core.plan.versions[2] == 1
        residuals.append(plant.residual())
    assert max(residuals) <= 0.05, residuals
    assert core.sub_grasps.summary()["count"] == 4   # the new grasp's own sub-grasps taken


def test_a_finger_that_saturates_for_n_ticks_is_lost_with_its_measured_force_held_until_the_bit_clears(
        lost_core, wrench):
    """Finger 3's actuator stops at 4.0 N (its setpoint's normal is 4.50 N): the state frames after
    its setpoints say ``saturated``. The actuator_fault_ticks-th of them makes it lost in that tick
    with ACTUATOR_LIMIT; the others take what it cannot give, with its clamped force as measured,
    and the object (from the plant's forces) is balanced again; no setpoint goes to it. When its
    actuator is no longer at its limit (the bit clears) it comes back through the full grasp."""
    core = lost_core()
    plant = Plant(core, wrench)
    plant.tick()
    plant.limits[3] = 4.0
    saturating = [plant.tick() for _ in range(core.config.actuator_fault_ticks)]
    assert all(out.lost == frozenset() and not out.faults for out in saturating)
    assert 3 in plant.saturated and plant.applied[3][0] == 4.0
    outputs = [plant.tick() for _ in range(10)]
    for out in outputs:
        assert out.lost == {3} and out.faults == Fault.ACTUATOR_LIMIT and sorted(out.setpoints) == [1, 2, 4]
        assert out.iterations > 0 and plant.residual() <= rounding_bound(core)
    (loss,) = [event for event in core.degraded.events if event["lost"]]
    assert loss["reasons"] == {"3": "saturated"} and loss["held"]
    np.testing.assert_allclose(core.known[3].force, plant.applied[3])    # its measured force, held
    plant.saturated.discard(3)          # at its limit no more (the clamp gone)
    del plant.limits[3]
    back = [plant.tick() for _ in range(5)]
    assert all(out.lost == frozenset() and not out.faults and sorted(out.setpoints) == NODES for out in back)
    assert [3] in [event["returned"] for event in core.degraded.events]
    assert plant.residual() <= rounding_bound(core)


def test_a_finger_that_keeps_slipping_is_lost_and_a_slip_that_stops_in_time_is_not(lost_core, wrench):
    """Finger 4 reports ``slip`` for one tick fewer than actuator_fault_ticks, then not: it stays
    controlled. Then it keeps slipping: the actuator_fault_ticks-th report makes it lost, named
    "slipping", with ACTUATOR_LIMIT; every report is counted."""
    core = lost_core()
    plant = Plant(core, wrench)
    plant.tick()
    ticks = core.config.actuator_fault_ticks
    plant.slipping.add(4)
    brief = [plant.tick() for _ in range(ticks - 1)]
    plant.slipping.discard(4)
    brief.append(plant.tick())
    assert all(out.lost == frozenset() and not out.faults for out in brief)
    plant.slipping.add(4)
    kept = [plant.tick() for _ in range(ticks)]
    assert [out.lost for out in kept] == [frozenset()] * (ticks - 1) + [{4}]
    assert kept[-1].faults == Fault.ACTUATOR_LIMIT and 4 not in kept[-1].setpoints
    assert [event["reasons"] for event in core.degraded.events if event["lost"]] == [{"4": "slipping"}]
    assert core.slip_reports == 2 * ticks - 1 and core.events["fingers_slipping"] == 1


def test_a_finger_that_slips_while_it_is_told_nothing_is_not_held_out_for_it(lost_core, wrench, paper_geometries):
    """Finger 2 moves and slips in its new contact while its regrasp is prepared (it gets no setpoint,
    for more than actuator_fault_ticks ticks): its slip reports are counted, not held against it, and
    it comes back through the new grasp when the plan is ready (else it would wait, untold, for a
    slip to stop that only its setpoints can stop)."""
    from controller.replay import LoggedRegrasps
    from tests.controller.test_core_faults import _moved

    regrasps = LoggedRegrasps()
    core = lost_core(executor=regrasps)
    plant = Plant(core, wrench)
    plant.tick()
    regrasps.finished = False
    plant.slipping.add(2)
    pending = [plant.tick(geometries=[_moved(paper_geometries[2])])]
    pending += [plant.tick() for _ in range(core.config.actuator_fault_ticks + 1)]
    assert all(out.lost == {2} and 2 not in out.setpoints for out in pending)
    regrasps.finished = True
    regrasps.finish()
    back = [plant.tick()]               # still slipping: it has had no setpoint yet
    plant.slipping.discard(2)           # its new setpoint is inside its cone
    back += [plant.tick() for _ in range(2)]
    assert all(out.lost == frozenset() and not out.faults & Fault.ACTUATOR_LIMIT for out in back)
    assert core.slip_reports == len(pending) + 1 and "fingers_slipping" not in core.events
