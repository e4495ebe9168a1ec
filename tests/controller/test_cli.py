# The `solve` command's contract: table, exactly-keyed JSON, exit code 2 with a one-line reason.
import json
import subprocess
import sys

import numpy as np
import pytest

from tests.conftest import REPOSITORY

JSON_KEYS = {"forces", "cost", "iterations", "converged", "stop_reason", "start", "method", "cost_function", "residual",
             "min_cone_margin", "time_s"}


def _run(*arguments):
    return subprocess.run([sys.executable, "-m", "controller", *arguments], cwd=REPOSITORY,
                          capture_output=True, text=True, timeout=120)


@pytest.mark.parametrize("cost", ["phi", "psi"])
def test_json_output(paper_path, paper_data, cost):
    completed = _run("solve", str(paper_path), "--cost", cost, "--json")
    assert completed.returncode == 0, completed.stderr
    report = json.loads(completed.stdout)
    assert set(report) == JSON_KEYS
    assert report["method"] == "dikin" and report["cost_function"] == cost and report["converged"]
    assert report["stop_reason"] == "converged"
    assert len(report["forces"]) == 12
    assert np.max(np.abs(np.array(report["forces"]) - paper_data["expected"][f"{cost}_optimum"])) <= 2e-4
    assert report["residual"] < 1e-9 and report["min_cone_margin"] > 0


def test_table_output(paper_path):
    completed = _run("solve", str(paper_path), "--method", "rec17", "--tol", "1e-7")
    assert completed.returncode == 0, completed.stderr
    assert "3.8719" in completed.stdout and "min cone margin" in completed.stdout
    assert "method rec17" in completed.stdout


@pytest.mark.parametrize("limit,reason", [(["--max-iter", "3"], "max_iterations"),
                                          (["--time-limit", "1e-9"], "time_limit")])
def test_a_run_that_stops_early_exits_1_and_still_prints_its_result(paper_path, limit, reason):
    completed = _run("solve", str(paper_path), "--method", "rec17", "--json", *limit)
    assert completed.returncode == 1, completed.stderr
    report = json.loads(completed.stdout)
    assert set(report) == JSON_KEYS and not report["converged"] and report["stop_reason"] == reason
    assert report["residual"] < 1e-9 and report["min_cone_margin"] > 0
    table = _run("solve", str(paper_path), "--method", "rec17", *limit)
    assert table.returncode == 1 and f"({reason})" in table.stdout


@pytest.mark.parametrize("json_flag", [[], ["--json"]])
def test_bad_input_exits_2_with_one_line(tmp_path, paper_data, json_flag):
    paper_data = json.loads(json.dumps(paper_data))
    paper_data["contacts"][1]["mu"] = -0.3
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(paper_data))
    completed = _run("solve", str(bad), *json_flag)
    assert completed.returncode == 2
    assert completed.stderr.count("\n") == 1 and "contacts[1].mu" in completed.stderr
    if json_flag:
        assert json.loads(completed.stdout) == {"error": completed.stderr.strip().removeprefix("error: ")}
    else:
        assert completed.stdout == ""


def test_infeasible_and_mismatched_requests_exit_2(tmp_path, paper_path, paper_data):
    completed = _run("solve", str(paper_path), "--cost", "phi", "--method", "flow16", "--json")
    assert completed.returncode == 2 and "flow16" in json.loads(completed.stdout)["error"]
    one_sided = {"contacts": [{"position": [x, -0.02, z], "normal": [0, 1, 0], "tangent1": [1, 0, 0],
                               "tangent2": [0, 0, 1], "mu": 0.5}
                              for x, z in ((-0.05, 0.0), (0.05, 0.03), (0.0, -0.04))],
                 "external_wrench": [0, 3, 0, 0, 0, 0]}
    infeasible = tmp_path / "pull.json"
    infeasible.write_text(json.dumps(one_sided))
    completed = _run("solve", str(infeasible), "--json")
    assert completed.returncode == 2 and "cannot be balanced" in json.loads(completed.stdout)["error"]
    assert _run("solve", str(paper_path), "--tol", "-1").returncode == 2
    assert _run("solve", str(tmp_path / "absent.json")).returncode == 2


def test_solve_takes_a_shipped_grasp_by_name_from_any_folder(tmp_path, monkeypatch, capsys):
    from controller.cli import SHIPPED_GRASPS, grasp_path, main, shipped_grasps
    from tests.conftest import PACKAGED_PAPER_EXAMPLE

    monkeypatch.chdir(tmp_path)
    assert "paper_example" in shipped_grasps()
    assert grasp_path("paper_example") == grasp_path("paper_example.json") == PACKAGED_PAPER_EXAMPLE
    own = tmp_path / "paper_example.json"
    own.write_text(PACKAGED_PAPER_EXAMPLE.read_text())
    assert grasp_path("paper_example.json").resolve() == own  # an existing file wins over a name
    assert main(["solve", "paper_example", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["converged"]
    for unknown in ("no_such_grasp", "grasps/paper_example", str(SHIPPED_GRASPS)):
        assert main(["solve", unknown]) == 2
        captured = capsys.readouterr()
        assert captured.out == "" and captured.err.count("\n") == 1
        assert repr(unknown) in captured.err and f"(shipped: {', '.join(shipped_grasps())})" in captured.err
