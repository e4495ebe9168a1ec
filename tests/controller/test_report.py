# `python -m controller report` on a short configuration: valid PNGs with data, and every number from a run.
import contextlib
import copy
import io
import json
import re
import struct
from dataclasses import replace

import numpy as np
import pytest

from controller.bench.reference import reference_solve
from controller.cli import main
from controller.optim import solve
from controller.optim.cone import cone_margin
from controller.optim.costs import make_cost
from controller.results.summary import render

SHORT = ["--runs", "2", "--duration", "0.4", "--points", "13", "--max-fingers", "6", "--repeats", "5"]
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def report_run(tmp_path_factory):
    """The report's folder and what it wrote to stderr, a log here (not a terminal)."""
    out = tmp_path_factory.mktemp("report")
    with contextlib.redirect_stderr(io.StringIO()) as log:
        assert main(["report", "--out", str(out), *SHORT]) == 0
    return out, log.getvalue()


@pytest.fixture(scope="module")
def report_dir(report_run):
    return report_run[0]


def test_in_a_log_the_report_writes_plain_lines(report_run):
    log = report_run[1]
    assert "\r" not in log and "" not in log.splitlines() and log.endswith("\n"), log


@pytest.fixture(scope="module")
def results(report_dir):
    return json.loads((report_dir / "summary.json").read_text())


def test_every_plot_is_a_valid_png_with_data(report_dir, results):
    import matplotlib.image

    summary = (report_dir / "summary.md").read_text()
    assert len(results["plots"]) == 9
    for key, name in results["plots"].items():
        raw = (report_dir / name).read_bytes()
        assert raw[:8] == PNG_SIGNATURE, name
        width, height = struct.unpack(">II", raw[16:24])  # IHDR
        assert width >= 600 and height >= 300, name
        pixels = matplotlib.image.imread(report_dir / name)[..., :3]
        assert pixels.shape[:2] == (height, width)
        coloured = np.abs(pixels - pixels.mean(axis=2, keepdims=True)).max(axis=2) > 0.1
        assert coloured.mean() > 0.002, f"{name}: no coloured curves"
        assert (pixels.min(axis=2) < 0.5).mean() > 0.01, f"{name}: nearly blank"
        if key != "realtime_1khz":
            assert f"]({name})" in summary, f"{name} is not shown in summary.md"


def test_paper_figures_are_the_solvers_own_runs(paper, paper_data, results):
    expected = paper_data["expected"]
    for run in list(results["paper"]["figures"].values()) + list(results["paper"]["flows"].values()):
        again = solve(paper, run["cost"], run["method"])
        assert run["iterations"] == again.iterations
        assert run["cost_values"] == pytest.approx([record.cost for record in again.history], rel=1e-12)
        assert len(run["normal_forces_n"]) == len(run["alpha"]) == again.iterations + 1
        final = np.array(run["normal_forces_n"][-1])
        assert np.max(np.abs(final - np.array(expected[f"{run['cost']}_optimum"])[0::3])) <= expected["abs_tolerance"]
        reached = run["iterations_to_printed_optimum"]
        assert 0 < reached <= run["iterations"]
    flows = results["paper"]["flows"]
    assert {key: flows[key]["paper_steps"] for key in flows} == {
        key[5:]: value for key, value in expected["paper_flow_integration_steps"].items()}


def _least_normal_force_socp(problem, wrench):
    """The exact-cone version of the LP (cvxpy + Clarabel): the LPs' inscribed pyramids can only need more."""
    import cvxpy as cp

    forces = cp.Variable((problem.n_contacts, 3))
    constraints = [problem.grasp_matrix @ cp.reshape(forces, (3 * problem.n_contacts,), order="C") == -wrench]
    constraints += [cp.SOC(problem.mu[i] * forces[i, 0], forces[i, 1:]) for i in range(problem.n_contacts)]
    program = cp.Problem(cp.Minimize(cp.sum(forces[:, 0])), constraints)
    program.solve(solver=cp.CLARABEL)
    return program.value


def _pyramid_lp_with_clarabel(problem, wrench, sides):
    import cvxpy as cp

    forces = cp.Variable((problem.n_contacts, 3))
    constraints = [problem.grasp_matrix @ cp.reshape(forces, (3 * problem.n_contacts,), order="C") == -wrench,
                   forces[:, 0] >= 0]
    for i in range(problem.n_contacts):
        for j in range(sides):
            angle = (2 * j + 1) * np.pi / sides
            constraints.append(np.cos(angle) * forces[i, 1] + np.sin(angle) * forces[i, 2]
                               <= problem.mu[i] * np.cos(np.pi / sides) * forces[i, 0])
    program = cp.Problem(cp.Minimize(cp.sum(forces[:, 0])), constraints)
    program.solve(solver=cp.CLARABEL)
    return program.value


def test_lp_comparison_against_independent_solvers(paper, results):
    comparison = results["lp_comparison"]
    methods = comparison["methods"]
    for index in (0, 4, 9):
        wrench = np.array(comparison["wrenches"][index])
        moved = replace(paper, external_wrench=wrench, initial_forces=None)
        exact = _least_normal_force_socp(paper, wrench)
        for sides in (4, 8):
            total = methods[f"lp{sides}"]["total_normal_n"][index]
            assert total == pytest.approx(_pyramid_lp_with_clarabel(paper, wrench, sides), rel=1e-6)
            forces = np.array(methods[f"lp{sides}"]["forces"][index])
            assert np.allclose(paper.grasp_matrix @ forces.ravel(), -wrench, atol=1e-7)
            assert cone_margin(forces, paper.mu).min() == pytest.approx(0.0, abs=1e-7)  # on the boundary
        assert exact <= methods["lp8"]["total_normal_n"][index] + 1e-6
        assert methods["lp8"]["total_normal_n"][index] <= methods["lp4"]["total_normal_n"][index] + 1e-6
        reference = reference_solve(moved, "phi")
        barrier = np.array(methods["phi"]["forces"][index])
        # at 20 N the Phi optimum is flat: Clarabel lands 4e-4 N off at a cost 1e-9 higher
        assert make_cost("phi", moved).value(barrier) <= reference.cost * (1 + 1e-8)
        assert np.max(np.abs(barrier.ravel() - reference.forces)) <= 1e-4 * np.max(np.abs(barrier))
        assert methods["phi"]["min_cone_margin_n"][index] > 0.05
    assert len(comparison["angles_rad"]) == 13


def test_tick_loop_numbers_match_their_series(results):
    assert set(results["loops"]) == set(results["loop_series"]) == {"250 Hz classic", "1 kHz FD"}
    for profile, series in results["loop_series"].items():
        demo, rate = results["loops"][profile]["demo"], results["loops"][profile]["tick_hz"]
        assert demo["ticks"] == len(series["tick"]) == int(0.4 * rate)
        period_us = 1e6 / float(rate)
        # an overrun is a tick whose setpoints left after due + period (compared in s by the loop; the series
        # holds (sent - due) in µs, so a tick within float rounding of the period may fall either way)
        response = series["response_us"]
        assert sum(value > period_us + 1e-3 for value in response) <= demo["overruns"]
        assert demo["overruns"] <= sum(value > period_us - 1e-3 for value in response)
        assert max(series["iterations"]) <= demo["iterations_per_tick"]


def test_scaling_memory_and_bus_load_from_first_principles(results):
    import cantools

    scaled = results["scaling"]
    counts = scaled["contact_counts"]
    assert counts == [2, 3, 4, 6]
    assert scaled["variants"]["rec17 literal"]["projector_bytes"] == [8 * (9 * n * n) ** 2 for n in counts]
    assert scaled["variants"]["rec17 reduced"]["projector_bytes"] == [8 * (3 * n) ** 2 for n in counts]
    assert all(value > 0 for series in scaled["variants"].values() for value in series["iteration_s"])
    db = cantools.database.load_file("hand_protocol/hand.dbc")

    def bits(name):  # worst-case stuffed length of a classic standard frame
        unstuffed = 34 + 8 * db.get_message_by_name(name).length
        return unstuffed + (unstuffed - 1) // 4 + 13

    sweep = results["bus_load"]
    curve = sweep["curves"]["4@1000000"]
    per_tick = bits("SYNC") + bits("WRENCH_FORCE") + bits("WRENCH_TORQUE") + bits("CONTROLLER_STATUS") + sum(
        bits(f"FINGER_{node}_STATE") + bits(f"FINGER_{node}_SETPOINT") for node in range(1, 5))
    beats = [f"FINGER_{node}_HEARTBEAT" for node in range(1, 5)] + ["WRENCH_HEARTBEAT", "CONTROLLER_HEARTBEAT"]
    heartbeat = sum(bits(name) * 1000.0 / db.get_message_by_name(name).cycle_time for name in beats)
    for rate, load in zip(sweep["tick_rates_hz"], curve["load"]):
        assert load == pytest.approx((per_tick * rate + heartbeat) / 1e6, rel=1e-12)
    assert (per_tick * curve["rate_at_100_percent_hz"] + heartbeat) / 1e6 == pytest.approx(1.0)


OPEN, CLOSE = "\u27e6", "\u27e7"  # ⟦ and ⟧: around every number the summary formats from a run value
MARKED = re.compile(f"{OPEN}[^{CLOSE}]*{CLOSE}")


class _Traced:
    """A run value that stays marked through arithmetic and prints as ⟦text⟧."""

    _plain: type

    def __format__(self, spec):
        return f"{OPEN}{self._plain.__format__(self._plain(self), spec)}{CLOSE}"

    def __str__(self):
        return format(self, "")


def _keep_mark(name):
    def operation(self, *others):
        value = getattr(self._plain, name)(self, *others)
        if value is NotImplemented:  # an int with a float: the float's arithmetic, still marked
            value = getattr(float, name)(float(self), *others)
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            return value
        return (_TracedInt if isinstance(value, int) else _TracedFloat)(value)
    return operation


class _TracedFloat(_Traced, float):
    _plain = float


class _TracedInt(_Traced, int):
    _plain = int


for _name in ("add", "sub", "mul", "truediv", "floordiv", "mod", "pow"):
    for _prefix in ("", "r"):
        for _class in (_TracedFloat, _TracedInt):
            setattr(_class, f"__{_prefix}{_name}__", _keep_mark(f"__{_prefix}{_name}__"))
for _name in ("__neg__", "__pos__", "__abs__"):
    for _class in (_TracedFloat, _TracedInt):
        setattr(_class, _name, _keep_mark(_name))


def _traced(value):
    """The run's JSON with every number (not bools) a traced one."""
    if isinstance(value, dict):
        return {key: _traced(item) for key, item in value.items()}
    if isinstance(value, list):
        return [_traced(item) for item in value]
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return value
    return (_TracedInt if isinstance(value, int) else _TracedFloat)(value)


NUMBER = re.compile(r"-?\d+(?:\.\d+)?(?:e[-+]?\d+)?")
LABELS = re.compile(r"p99|1e-6|N\^|rec17|Mbit/s|[µK]?i?B\b")


def _cells(markdown: str):
    """(row, column, text) of every data cell of every table."""
    for row, line in enumerate(markdown.splitlines()):
        if line.startswith("|") and not line.startswith("| ---") and not line.startswith("| measure") \
                and not line.startswith("| method") and not line.startswith("| variant") \
                and not line.startswith("| fingers"):
            cells = line.strip("|").split("|")
            results_row = len(cells) == 4 and "`" in cells[3]
            for column, cell in enumerate(cells[1:2] if results_row else cells[1:], start=1):
                yield row, column, cell


def test_every_number_in_the_summary_comes_from_the_run(results):
    """Rendered from the run's JSON with every number traced, every number in
    every table cell (labels such as p99 aside) must be printed from a run
    value or arithmetic on run values: none is written into the summary's
    code. Exact, unlike comparing renderings of moved copies of the data,
    where a ratio of two numbers moved alike keeps its printed digits."""
    plain = render(results, results["command"], results["plots"])
    traced = render(_traced(copy.deepcopy(results)), results["command"], results["plots"])
    assert traced.replace(OPEN, "").replace(CLOSE, "") == plain, "tracing changed the summary"
    checked = 0
    for row, column, cell in _cells(traced):
        written = NUMBER.findall(LABELS.sub("", MARKED.sub(" ", cell)))
        assert not written, f"row {row} column {column}: {written} in {cell.strip()!r} did not come from the run"
        for marked in MARKED.findall(cell):
            assert NUMBER.search(marked), f"row {row} column {column}: {marked} is not a number"
        checked += len(NUMBER.findall(LABELS.sub("", cell.replace(OPEN, "").replace(CLOSE, ""))))
    assert checked > 100


def test_report_refuses_bad_options(tmp_path, capsys):
    with pytest.raises(SystemExit) as refused:  # argparse's refusal, before anything runs
        main(["report", "--out", str(tmp_path), "--points", "1"])
    assert refused.value.code == 2
    assert "--points" in capsys.readouterr().err


def test_the_emulated_68040_s_cycles_are_in_the_summary(report_dir, results):
    m68k = results["m68k"]
    assert m68k["identical_to_fixed"] is True and m68k["paper"]["cycles_per_iteration"] > 0
    summary = (report_dir / "summary.md").read_text()
    assert f"{m68k['paper']['cycles_per_iteration']:.0f} cycles" in summary and "Musashi" in summary
