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
# product is a multiply, a 64/32 quotient a divide, an add, subtract or compare
# of words an add; rounding shifts and saturation are free). N contacts, r =
# rank W constraint rows. Each entry is (multiplies, divides, adds) of one event.
def stage_counts(n: int, r: int) -> dict[str, tuple[int, int, int]]:
    m = 3 * n  # force coordinates
    return {
        # every step: the gradient Wp - P^-1 Wi P^-1 and the direction -Q-bar (g - C' L g)
        "steps": (
            # per contact: a = mu c1 rounded down (1 multiply); a^2, x^2, y^2, xy, ax, ay (6);
            # adj_00 = a^2 - y^2, adj_11 = a^2 - x^2, s = adj_00 - x^2 (3 adds); P^-1 = (adj / s) / a
            # (9 + 9 divides); P^-1 Wi P^-1, two 3x3 products (2 x 27 multiplies, 2 x 18 adds);
            # Wp - that (9 adds); to forces mu (g00 + g11 + g22) (1 multiply, 2 adds), g02 + g20 and
            # g12 + g21 (2 adds): 62 N multiplies, 18 N divides, 52 N adds
            62 * n + (
                # L g, (r x 3N) by 3N: 3N r; C' (L g), (3N x r) by r: 3N r; Q-bar (...): (3N)^2
                m * r + m * r + m * m),
            18 * n,
            52 * n + (
                # r (3N - 1) + 3N (r - 1), then g - C' L g (3N), then Q-bar's 3N (3N - 1)
                r * (m - 1) + m * (r - 1) + m + m * (m - 1))),
        # the line's coefficients, once per step with a nonzero direction: v and dv (mu c1
        # rounded down, mu dc1: 2 N multiplies); q0, q1, q2 with J = diag(1, -1, -1) (3 products
        # each: 9 N); n0, n1, n2 with K_i (K_i times a vector, 9 multiplies and 6 adds, then 3
        # products: 36 N multiplies, 18 N adds); 2 adds in each of the 6 forms (12 N); the slope
        # Tr(Wp D), a 3N dot product (3N multiplies, 3N - 1 adds)
        "lines": (2 * n + 9 * n + 36 * n + m, 0, 18 * n + 12 * n + m - 1),
        # a probe of phi', phi'' at alpha: a(alpha) (1 multiply, 1 add), q(alpha) (2, 2); then
        # 1/det = (1/a)(1/q) (2 divides, 1 multiply), n(alpha) (2, 2), n' and q' (1 multiply and
        # 1 add each), t = n / det (1), det' = da q + a q' (2, 1), det''/2 = da q' + a q2 (2, 1),
        # phi' term (n' - t det') / det (2, 1), phi''/2 term (n2 - t det''/2) / det - (det' / det)
        # phi' (4, 2), phi'' = 2 x (1 add), the sums over contacts (2 adds):
        "probes full": (19 * n, 2 * n, 15 * n),
        # ... one that stops after a(alpha) and q(alpha) (too small, or saturated)
        "probes early": (3 * n, 0, 3 * n),
        # the model slope -d' M d: M d (3N multiplies), d' (M d) (3N multiplies, 3N - 1 adds)
        "norms": (2 * m, 0, m - 1),
        # alpha d into the carry (3N multiplies, 3N adds)
        "advances": (m, 0, m),
        # c + alpha d (3N adds), then the balance: W c, 6 x 3N (18 N multiplies, 6 (3N - 1) adds),
        # + f_ext (6 adds), S (W c + f_ext), 3N x 6 (18 N multiplies, 3N x 5 adds), c + that (3N adds)
        "moves": (6 * m + m * 6, 0, m + 6 * (m - 1) + 6 + m * 5 + m),
        # the cone test: a = mu c1 rounded down (N multiplies), a - margin (N adds) ...
        "insides": (n, 0, n),
        # ... and when every a - margin > 0: (a - m)^2, x^2, y^2 (3 N multiplies), 2 N adds
        "insides full": (3 * n, 0, 2 * n),
    }


def hand_counts(n: int, r: int, path: Counter) -> dict[str, int]:
    """Multiplies, divides and adds of the events in ``path``."""
    totals = np.zeros(3, np.int64)
    for event, counts in stage_counts(n, r).items():
        totals += path[event] * np.array(counts, np.int64)
    return dict(zip(("multiplies", "divides", "adds"), totals.tolist()))


@pytest.fixture
def recorded_paths(monkeypatch):
    """Every FixedPointRecursion made while the test runs, in order, each with
    ``path``: the events of its steps (:func:`stage_counts`), seen by wrapping
    its methods. The counts themselves are never read from the ALU."""
    made = []
    original = {name: getattr(FixedPointRecursion, name)
                for name in ("__init__", "step", "_line", "_derivatives", "_advance", "rebalance", "inside")}
    probe_failed = FixedALU.probe_failed

    def init(self, problem, *args, **kwargs):
        original["__init__"](self, problem, *args, **kwargs)
        self.path, self.in_step = Counter(), False
        self.n_contacts, self.rank = problem.n_contacts, int(np.linalg.matrix_rank(problem.grasp_matrix))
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

    def checked(self, overflows_before):
        self.checks = getattr(self, "checks", 0) + 1
        return probe_failed(self, overflows_before)

    def derivatives(self, line, alpha):
        checks = getattr(self.alu, "checks", 0)
        result = original["_derivatives"](self, line, alpha)
        # a probe checks for saturation once after a(alpha), q(alpha) and once at its end
        full = result is not None or self.alu.checks - checks == 2
        self.path["probes full" if full else "probes early"] += 1
        if alpha == 0 and result is not None and result[1] > 0:
            self.path["norms"] += 1  # the step goes on to the model slope
        return result

    def inside(self, forces, margin=0):
        if self.in_step:
            a = (self.mu * forces[:, 0]) >> self.q.fraction_bits  # mu c1 rounded down, as the test forms it
            self.path["insides"] += 1
            self.path["insides full"] += int(np.all(a - margin > 0))
        return original["inside"](self, forces, margin)

    monkeypatch.setattr(FixedPointRecursion, "__init__", init)
    monkeypatch.setattr(FixedPointRecursion, "step", step)
    monkeypatch.setattr(FixedPointRecursion, "_line", counted("_line", "lines"))
    monkeypatch.setattr(FixedPointRecursion, "_derivatives", derivatives)
    monkeypatch.setattr(FixedPointRecursion, "_advance", counted("_advance", "advances"))
    monkeypatch.setattr(FixedPointRecursion, "rebalance", counted("rebalance", "moves"))
    monkeypatch.setattr(FixedPointRecursion, "inside", inside)
    monkeypatch.setattr(FixedALU, "probe_failed", checked)
    return made


def _one_fixed_iteration(problem):
    from controller.bench.arith import run_fixed
    from controller.optim import starting_point
    from controller.optim.projection import AffineSet

    return run_fixed(problem, Q16, starting_point(problem, AffineSet(problem)), max_iterations=1)


def test_one_contact_iteration_counts_by_hand(recorded_paths):
    """N = 1: W (6 x 3) has rank 3, the affine set is one point, Q-bar = 0, so
    the step ends after the direction (zero) with the gradient and projection:
    multiplies 62 + (9 + 9 + 9) = 89, divides 18, adds 52 + (6 + 6 + 3 + 6) = 73."""
    from controller.optim.random_grasp import random_grasp

    run = _one_fixed_iteration(random_grasp(np.random.default_rng(0), 1))
    (fixed,) = recorded_paths
    assert (fixed.n_contacts, fixed.rank) == (1, 3)
    assert run["status"] == "converged" and fixed.path == Counter(steps=1)
    counts = run["counts"]
    assert (counts.multiplies, counts.divides, counts.adds) == (89, 18, 73)
    assert hand_counts(1, 3, fixed.path) == {"multiplies": 89, "divides": 18, "adds": 73}


def test_two_contact_iteration_counts_by_hand(recorded_paths):
    """N = 2: rank W = 5 (no torque about the line through the contacts), one
    free direction (the squeeze). This first step probes at 0, at Newton's step
    from 0 (outside the domain: an early return, then half of it), then 7 more,
    and is taken at the first try:
    multiplies  62 N + (3N r + 3N r + 9 N^2) = 124 + 96, line 50 N = 100, model slope 12,
                8 x 19 N = 304, early probe 6, advance 6, balance 72, cone test 8: 728;
    divides     18 N = 36, 8 x 2 N = 32: 68;
    adds        52 N + (25 + 24 + 6 + 30) = 104 + 85, line 33 N - 1 = 65, model slope 5,
                8 x 15 N = 240, early probe 6, advance 6, balance 78, cone test 6: 595."""
    from controller.optim.random_grasp import random_grasp

    run = _one_fixed_iteration(random_grasp(np.random.default_rng(2), 2))
    (fixed,) = recorded_paths
    assert (fixed.n_contacts, fixed.rank) == (2, 5)
    assert run["status"] == "max_iterations"  # the one step was taken
    assert fixed.path == Counter({"steps": 1, "lines": 1, "probes full": 8, "probes early": 1, "norms": 1,
                                  "advances": 1, "moves": 1, "insides": 1, "insides full": 1})
    counts = run["counts"]
    assert (counts.multiplies, counts.divides, counts.adds) == (728, 68, 595)
    assert hand_counts(2, 5, fixed.path) == {"multiplies": 728, "divides": 68, "adds": 595}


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
        assert fixed.path["probes full"] >= fixed.path["lines"] and case["fixed"]["overflows"] == 0, label
        expected = {kind: value / steps for kind, value in hand_counts(fixed.n_contacts, fixed.rank, fixed.path).items()}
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
    assert "calibration" not in summary  # the MFLOPS model is gone: the cycles are counted
    written = json.loads(out.read_text())
    assert written["cycles_per_iteration"] == cycles and all(case["identical"] for case in written["cases"].values())
