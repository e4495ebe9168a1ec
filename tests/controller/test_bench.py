# The solver benchmark runs end to end and reports figures from its own runs.
import json

import pytest

from controller.bench.solver import run_solver_bench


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


def test_bench_arith_counts_what_the_fixed_path_does(tmp_path, capsys, paper):
    from controller.bench.arith import run_arith_bench, run_fixed
    from controller.fixedpoint import parse_q_format
    from controller.fixedpoint.targets import MC68040
    from controller.optim import solve, starting_point
    from controller.optim.projection import AffineSet

    out = tmp_path / "arith.json"
    assert run_arith_bench(out=str(out), max_iterations=200) == 0
    report = json.loads(out.read_text())
    assert set(report["cases"]) == {"paper", "random-N2", "random-N4", "random-N8"}
    case = report["cases"]["paper"]
    assert case["float"]["iterations_to_tolerance"] == solve(paper, "phi", "rec17").iterations
    again = run_fixed(paper, parse_q_format("Q16.16"), starting_point(paper, AffineSet(paper)), 200)
    steps = len(again["times"])
    assert case["fixed"]["operations"]["multiplies"] == again["counts"].multiplies / steps
    assert case["fixed"]["operations"]["divides"] == again["counts"].divides / steps > 0
    assert case["fixed"]["error_n"] <= 1e-3 and case["fixed"]["overflows"] == 0
    expected = (again["counts"].multiplies * 20 + again["counts"].divides * 44 + again["counts"].adds) / steps / 25e6
    assert case["fixed"]["modelled_s"][MC68040.name] == pytest.approx(expected, rel=1e-12)
    assert "Cortex-M4" in capsys.readouterr().out
