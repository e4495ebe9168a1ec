# The benchmarks run end to end; the fixed path's operation counts against counts worked out by hand.
import json
from collections import Counter

import numpy as np
import pytest

from controller.bench.loop import LOW_SWITCH_INTERVAL_S, PROFILES, run_loop_bench
from controller.bench.solver import run_solver_bench
from controller.fixedpoint import FixedALU, FixedPointRecursion, parse_q_format
from controller.fixedpoint.targets import CORTEX_M4

Q16 = parse_q_format("Q16.16")


def test_bench_solver_writes_a_report(tmp_path, capsys):
    out = tmp_path / "bench.json"
    assert run_solver_bench(runs=2, out=str(out)) == 0
    report = json.loads(out.read_text())
    printed = capsys.readouterr().out
    assert set(report["cases"]) == {"paper", "random-N2", "random-N4", "random-N8", "random-N16"}
    paper = report["cases"]["paper"]
    assert paper["methods"]["dikin/psi"]["iterations"]["median"] >= 3
    assert paper["clarabel"]["phi"]["solver_s"]["median"] > 0
    literal, reduced = report["iteration"]["N4/literal"], report["iteration"]["N4/reduced"]
    assert literal["projector_bytes"] == (9 * 16) ** 2 * 8 and reduced["projector_bytes"] == 12 * 12 * 8
    assert report["paper_step_counts"]["flow14/phi"] == "46"
    assert "target: warm (17) iteration" in printed and "JSON report" in printed
    # Psi's strongest peer is on cones; every solve's iterations are part of its whole time
    assert report["targets"]["solves"]["newton/psi"]["peer"] == "clarabel/psi_cones"
    for name in ("dikin/phi", "dikin/psi", "newton/phi", "newton/psi"):
        entry = paper["methods"][name]
        assert 0 < entry["iterate_s"]["median"] < entry["time_s"]["median"], name


def test_bench_codec_prints_the_three_paths_and_writes_a_report(tmp_path, capsys):
    from controller.cli import main

    out = tmp_path / "codec.json"
    assert main(["bench", "codec", "--runs", "5", "--out", str(out)]) == 0
    report = json.loads(out.read_text())
    printed = capsys.readouterr().out
    assert report["runs"] == 5 and report["tick"]["frames"] == 12
    assert {"ContactState", "ForceSetpoint", "Sync", "WrenchForce", "ControllerStatus"} <= set(report["kinds"])
    for entry in [*report["kinds"].values(), report["tick"]]:
        for operation in ("encode", "decode"):
            cells = entry[operation]
            assert all(cells[path]["p99_us"] >= cells[path]["median_us"] > 0 for path in ("compiled", "reference",
                                                                                         "cantools"))
            assert cells["compiled_over_cantools"] == cells["compiled"]["median_us"] / cells["cantools"]["median_us"]
    assert "tick (12 frames)" in printed and "x cantools' strict path" in printed and "JSON report" in printed
    secured = report["secured"]
    assert secured["cmac_us"] > 0 and {name: (entry["bytes"], entry["macs"]) for name, entry in
                                       secured["kinds"].items()} == {"setpoint": (16, 1), "state": (16, 1),
                                                                     "wrench": (24, 1), "sync": (48, 9)}
    tick = secured["controller_tick"]
    assert (tick["frames_fd"], tick["frames_fd_auth"]) == (8, 11)
    assert tick["auth_over_fd"] == tick["fd_auth"]["median_us"] / tick["fd"]["median_us"]
    assert "secured frames (--auth)" in printed and "controller's side of one FD tick" in printed


def test_bench_codec_baselines_do_the_codecs_work():
    """The cantools path encodes each benchmarked message to the codec's own
    bytes and decodes them to its signals, so the ratios compare like work."""
    import hand_protocol
    from controller.bench.codec import calls, kinds, tick_messages

    for message in [*kinds().values(), *tick_messages()]:
        frame_id, data = hand_protocol.encode(message)
        paths = calls(message)
        assert bytes(paths["encode"]["cantools"]()) == data
        values = paths["decode"]["cantools"]()
        decoded = hand_protocol.decode(frame_id, data)
        assert {signal: values[signal] for signal in type(message).SIGNALS.values()} == {
            signal: getattr(decoded, field) for field, signal in type(message).SIGNALS.items()}, message


# Integer operations of the fixed-point recursion (17) on Phi, counted by hand
# from controller/fixedpoint/recursion.py with the ALU's rules (a 32x32->64
# product is a multiply, a 64/32 division a divide, an add or subtract of words
# or of an exact sum's terms an add; rounding shifts and saturation are free).
# N contacts, m = 3N force coordinates. Each entry is (multiplies, divides, adds) of one event.
def stage_counts(n: int) -> dict[str, tuple[int, int, int]]:
    m = 3 * n
    pairs = m * (m - 1) // 2
    return {
        # every step: the gradient and the direction -Q-bar g
        "steps": (
            # per contact: a = mu c1 rounded down (1); a^2, x^2, y^2, ax, ay (5), D = a q (1), K v (9 and
            # 6 adds), n = v . K v (3), the numerators (2 + 2 + 2), mu (1), w^2 (1), times w^2 (3);
            # adds: q (2), n (2), the numerators (2 + 1 + 1) and the weight gradient (3): 30 N, 17 N
            30 * n + (
                # Q-bar g by pairs: one product per pair i < j and one per row (its diagonal word)
                m + pairs),
            n,  # the reciprocal of D
            17 * n + 3 * pairs),  # per pair g_i + g_j and the two rows' sums
        # the model slope -d' M d: d^2 rounded, times M (2 m multiplies, m adds)
        "slopes": (2 * m, 0, m),
        # the line's coefficients: mu dc1 (1), q1, q2, n1 (3 each), K D (9 and 6 adds), n2 (3): 22 N
        # multiplies; adds q1, q2, n1, n2 (2 each): 14 N
        "lines": (22 * n, 0, 14 * n),
        # T'/sigma per contact: D' (2), A (2), A w w (2): 6 N multiplies; adds: D', A, the sum: 3 N
        "slope terms": (6 * n, 0, 3 * n),
        # T''/sigma per contact: D'' (2), the inner term (2), B (2), B w w w (3): 9 N multiplies; adds: D'',
        # inner, B, the sum: 4 N
        "curvature terms": (9 * n, 0, 4 * n),
        # a probe at beta > 0: a, q (2), n (2), dq and dn from the same products (1 more for a): 5 N
        # multiplies, 8 N adds; inside the cones also D = a q (N) and its reciprocal (N divides),
        # then the slope terms, and the curvature terms past the minimum (counted as such)
        "probes": (6 * n, n, 8 * n),
        "probes outside": (5 * n, 0, 8 * n),
        # beta d into the carry (m multiplies, m adds)
        "advances": (m, 0, m),
        # c + beta d (m adds) and the cone test: a = mu c1 rounded down, (a - m)^2, x^2, y^2 (4 N
        # multiplies), a - margin and the two adds (3 N)
        "insides": (4 * n, 0, 3 * n + m),
    }


def hand_counts(n: int, path: Counter) -> dict[str, int]:
    """Multiplies, divides and adds of the events in ``path``."""
    totals = np.zeros(3, np.int64)
    for event, counts in stage_counts(n).items():
        totals += path[event] * np.array(counts, np.int64)
    return dict(zip(("multiplies", "divides", "adds"), totals.tolist()))


@pytest.fixture
def recorded_paths(monkeypatch):
    """Every FixedPointRecursion made while the test runs, in order, each with
    ``path``: the events of its steps (:func:`stage_counts`), seen by wrapping
    its methods. The counts themselves are never read from the ALU."""
    made = []
    original = {name: getattr(FixedPointRecursion, name)
                for name in ("__init__", "step", "_slope", "_line", "_slope_terms", "_curvature_terms", "_probe",
                             "_advance", "inside")}

    def init(self, problem, *args, **kwargs):
        original["__init__"](self, problem, *args, **kwargs)
        self.path, self.in_step = Counter(), False
        self.n_contacts = problem.n_contacts
        made.append(self)

    def step(self, *args, **kwargs):
        self.path["steps"] += 1
        self.in_step = True
        try:
            return original["step"](self, *args, **kwargs)
        finally:
            self.in_step = False

    def counted(name, event):
        def wrapper(self, *args, **kwargs):
            if self.in_step:
                self.path[event] += 1
            return original[name](self, *args, **kwargs)
        return wrapper

    def probe(self, line, beta):
        result = original["_probe"](self, line, beta)
        self.path["probes" if result is not None else "probes outside"] += 1
        return result

    monkeypatch.setattr(FixedPointRecursion, "__init__", init)
    monkeypatch.setattr(FixedPointRecursion, "step", step)
    for name, event in (("_slope", "slopes"), ("_line", "lines"), ("_slope_terms", "slope terms"),
                        ("_curvature_terms", "curvature terms"), ("_advance", "advances"), ("inside", "insides")):
        monkeypatch.setattr(FixedPointRecursion, name, counted(name, event))
    monkeypatch.setattr(FixedPointRecursion, "_probe", probe)
    return made


def _one_fixed_iteration(problem):
    from controller.bench.arith import run_fixed
    from controller.optim import starting_point
    from controller.optim.projection import AffineSet

    return run_fixed(problem, Q16, starting_point(problem, AffineSet(problem)), max_iterations=1)


def test_one_contact_iteration_counts_by_hand(recorded_paths):
    """N = 1: W (6 x 3) has rank 3, the affine set is one point, Q-bar = 0, so
    the step ends after the direction (zero) with the gradient and projection:
    multiplies 30 + (3 + 3) = 36, divides 1, adds 17 + 3 x 3 = 26."""
    from controller.optim.random_grasp import random_grasp

    run = _one_fixed_iteration(random_grasp(np.random.default_rng(0), 1))
    (fixed,) = recorded_paths
    assert fixed.n_contacts == 1
    assert run["status"] == "converged" and fixed.path == Counter(steps=1)
    counts = run["counts"]
    assert (counts.multiplies, counts.divides, counts.adds) == (36, 1, 26)
    assert hand_counts(1, fixed.path) == {"multiplies": 36, "divides": 1, "adds": 26}


def test_two_contact_iteration_counts_by_hand(recorded_paths):
    """N = 2: rank W = 5 (no torque about the line through the contacts), one
    free direction (the squeeze). This first step takes the slope and curvature
    terms at 0, probes once at Newton's beta, lands short of the minimum there
    (so no curvature terms at the probe), and is taken at the first cone test:
    multiplies  30 N + (3N + 15 pairs) = 60 + 21, model slope 12, line 22 N = 44,
                2 x 6 N = 24 of slope terms, 9 N = 18 of curvature terms, 6 N = 12 of the probe,
                advance 6, cone test 8: 205;
    divides     N = 2, N = 2: 4;
    adds        17 N + 3 x 15 = 34 + 45, model slope 6, line 14 N = 28, 2 x 3 N = 12 of slope terms,
                4 N = 8 of curvature terms, 8 N = 16 of the probe, advance 6, the move and the cone
                test 6 + 6: 167."""
    from controller.optim.random_grasp import random_grasp

    run = _one_fixed_iteration(random_grasp(np.random.default_rng(2), 2))
    (fixed,) = recorded_paths
    assert fixed.n_contacts == 2
    assert run["status"] == "max_iterations"  # the one step was taken
    assert fixed.path == Counter({"steps": 1, "slopes": 1, "lines": 1, "slope terms": 2, "curvature terms": 1,
                                  "probes": 1, "advances": 1, "insides": 1})
    counts = run["counts"]
    assert (counts.multiplies, counts.divides, counts.adds) == (205, 4, 167)
    assert hand_counts(2, fixed.path) == {"multiplies": 205, "divides": 4, "adds": 167}


def test_bench_arith_counts_what_the_fixed_path_does(tmp_path, capsys, paper, recorded_paths):
    """The report's operations per iteration are the hand counts of the events
    its own fixed-point runs went through, case by case."""
    from controller.bench.arith import run_arith_bench
    from controller.optim import solve

    out = tmp_path / "arith.json"
    assert run_arith_bench(out=str(out), max_iterations=200) == 0
    report = json.loads(out.read_text())
    assert list(report["cases"]) == ["paper", "random-N2", "random-N4", "random-N8"]
    assert report["cases"]["paper"]["float"]["iterations_to_tolerance"] == solve(paper, "phi", "rec17").iterations
    assert len(recorded_paths) == 4  # one fixed path per case, in the report's order
    for (label, case), fixed in zip(report["cases"].items(), recorded_paths):
        assert fixed.n_contacts == case["n_contacts"], label
        steps = fixed.path["steps"]
        assert steps == case["fixed"]["iterations_until_stop"] + (case["fixed"]["stop"] != "max_iterations"), label
        assert fixed.path["slope terms"] >= fixed.path["lines"] and case["fixed"]["overflows"] == 0, label
        expected = {kind: value / steps for kind, value in hand_counts(fixed.n_contacts, fixed.path).items()}
        assert case["fixed"]["operations"] == expected, label
        modelled = (expected["multiplies"] + 40 * expected["divides"] + expected["adds"]) / 168e6
        assert case["fixed"]["modelled_s"][CORTEX_M4.name] == pytest.approx(modelled, rel=1e-12), label
    paper_case = report["cases"]["paper"]
    assert paper_case["fixed"]["error_n"] <= 1e-3 and paper_case["fixed"]["operations"]["divides"] > 0
    assert "Cortex-M4" in capsys.readouterr().out


def test_bench_loop_reports_every_profile_against_its_empty_loop(tmp_path, capsys):
    out = tmp_path / "loop.json"
    assert run_loop_bench(duration_s=0.2, out=str(out)) == 0
    report = json.loads(out.read_text())
    profiles = report["profiles"]
    assert list(profiles) == [profile.name for profile in PROFILES]
    for profile in PROFILES:
        entry = profiles[profile.name]
        assert entry["empty"]["ticks"] == int(0.2 * profile.tick_hz)
        if "refused" in entry:  # only what the bus-load budget cannot carry: 4 fingers at 2 kHz
            assert profile.tick_hz == 2000 and "bus load" in entry["refused"]
            continue
        demo, low = entry["demo"], entry["demo_low_switch_interval"]
        assert demo["ticks"] == low["ticks"] == int(0.2 * profile.tick_hz)
        assert low["switch_interval_s"] == LOW_SWITCH_INTERVAL_S and demo["switch_interval_s"] == 0.005
        assert 0 <= demo["missed_frames"] <= 1 and demo["data_bitrate"] == (5_000_000 if profile.fd else None)
        goals = entry["goals"]
        assert goals["compute_met"] == (goals["compute_p99_share"] < 0.10)
    printed = capsys.readouterr().out
    assert "250 Hz classic: overruns" in printed and "tick p50 by stage" in printed


def test_bench_m68k_json_gives_cycles_by_n_and_k_bit_identical_to_fixed_point(tmp_path, capsys):
    from controller.cli import main

    out = tmp_path / "bench_m68k.json"
    assert main(["bench", "m68k", "--json", "--out", str(out)]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["identical_to_fixed"] is True and summary["cases"] == 13
    cycles, um_cycles = summary["cycles_per_iteration"], summary["um_cycles_per_iteration"]
    assert list(cycles) == list(um_cycles) == ["2", "4", "6", "8", "paper"]
    assert cycles["2"] < cycles["4"] < cycles["6"] < cycles["8"] and um_cycles["2"] < um_cycles["8"]
    assert all(0 < um_cycles[key] < cycles[key] for key in cycles) and summary["um_unpriced_instructions"] == {}
    assert all(misses > 0 for misses in summary["icache_misses_per_iteration"].values())
    ticks = summary["tick_ms_at_25mhz"]
    assert 0 < ticks["1"] < ticks["2"] < ticks["4"]
    paper = summary["paper"]
    assert paper["iterations_in_5_ms"] == int(5e-3 * 25e6 // paper["cycles_per_iteration"])
    assert paper["um_iterations_in_5_ms"] == int(5e-3 * 25e6 // paper["um_cycles_per_iteration"])
    assert "calibration" not in summary  # the MFLOPS model is gone: the cycles are counted
    written = json.loads(out.read_text())
    assert written["cycles_per_iteration"] == cycles and all(case["identical"] for case in written["cases"].values())
