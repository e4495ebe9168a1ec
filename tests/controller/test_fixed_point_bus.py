# The tick loop with --arith fixed over a virtual bus: valid setpoints, tracking, the same optimum as float.
import numpy as np
import pytest

from controller.config import ControllerConfig
from controller.optim import solve

from .test_controller_bus import assert_all_setpoints_valid, observed_setpoints, run_hand

RAMPS = [{"at": 0.0, "kind": "constant", "value": [-1.0, -1.0, 1.0, 0.0, -0.5, -0.5]},
         {"at": 0.3, "kind": "step", "value": [0.5, -1.5, -1.0, 0.0, 0.3, -0.4]},
         {"at": 0.6, "kind": "ramp", "to": [1.0, -2.0, -2.0, 0.05, 0.2, -0.5], "duration": 0.4}]


def test_fixed_point_loop_tracks_wrench_steps_and_ramps_with_valid_setpoints():
    config = ControllerConfig(tick_hz=100.0, arith="fixed", max_iterations=2)
    report, session, summary, frames = run_hand(160, config, wrench=RAMPS)
    setpoints = assert_all_setpoints_valid(frames)
    assert report["arith"] == "fixed" and report["q_format"] == "Q16.16"
    assert report["fixed_overflow_steps"] == 0
    assert report["setpoints"]["max_residual"] < 5e-3
    flags = report["fixed_point_flags"]
    # every step's gradient (30 N products) and projection (3N + 3N (3N - 1) / 2) at N = 4: 198, two steps a tick
    assert flags["overflows"] == 0 and flags["multiplies"] > 2 * 198 * 150 and flags["divides"] > 0
    assert report["faults"]["ticks_with"].get("INFEASIBLE_WRENCH", 0) == 0
    # the wrench ends at the ramp's end: the last setpoints are near the float optimum for it
    last = {node: force for _, node, force in setpoints}
    sent = np.concatenate([last[node] for node in sorted(last)])
    offline = solve(session.core.grasp.current_problem(), "phi", "dikin")
    assert np.max(np.abs(sent - offline.forces)) <= 5e-3
    assert summary["last_residual"] < 0.05
    assert len(observed_setpoints(frames)) >= 4 * 150


def test_a_wrench_beyond_the_q_range_is_refused_each_tick_and_the_setpoints_stay_valid():
    """Q6.26 holds +-32 N; a wrench that needs more is refused (counted) until it passes."""
    wrench = [{"at": 0.0, "kind": "constant", "value": [-1.0, -1.0, 1.0, 0.0, -0.5, -0.5]},
              {"at": 0.3, "kind": "step", "value": [-30.0, -30.0, 30.0, 0.0, -3.0, -3.0]},
              {"at": 0.7, "kind": "step", "value": [-1.0, -1.0, 1.0, 0.0, -0.5, -0.5]}]
    config = ControllerConfig(tick_hz=100.0, arith="fixed", q_format="Q6.26", max_iterations=2)
    report, session, summary, frames = run_hand(120, config, wrench=wrench)
    assert_all_setpoints_valid(frames)
    refused = report["faults"]["ticks_with"].get("INFEASIBLE_WRENCH", 0)
    assert refused >= 10 and report["fixed_overflow_steps"] == refused
    records = session.loop.records
    assert not records[-1].faults and np.max(np.abs(session.core.grasp.wrench[:3])) == 1.0  # the small one again


def test_demo_and_bench_take_the_arithmetic_options(capsys):
    from controller.cli import main

    assert main(["demo", "--duration", "0.3", "--tick-hz", "100", "--arith", "fixed", "--q-format", "Q16.16"]) == 0
    assert "arithmetic fixed Q16.16" in capsys.readouterr().out
    with pytest.raises(SystemExit) as refused:  # argparse refuses the format before anything runs
        main(["bench", "arith", "--q-format", "Q40.1"])
    assert refused.value.code == 2 and "Q40.1" in capsys.readouterr().err
    assert main(["bench", "solver", "--arith", "fixed"]) == 2
    assert "bench arith" in capsys.readouterr().err
