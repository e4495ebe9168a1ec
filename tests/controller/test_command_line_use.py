# `python -m controller` as a new user meets it: extras refused up front, files only where asked, a run until stopped.
import io
import json
import os
import signal
import sys
import threading
import time

import can
import pytest

from controller.cli import build_parser, main
from firmware_sim import FingerBusSimulator, load_scenario
from hand_protocol.progress import LOG_EVERY_S, Progress

STATUS_ID = 0x490  # ControllerStatus, one per tick


@pytest.mark.parametrize("argv,blocked,extra", [
    (["demo", "--duration", "0.2", "--plots", "{tmp}"], "matplotlib", "plots"),
    (["bench", "solver", "--runs", "1", "--out", "{tmp}/bench.json"], "cvxpy", "bench"),
    (["report", "--out", "{tmp}", "--runs", "1", "--points", "2"], "clarabel", "report"),
])
def test_a_missing_extra_is_refused_in_one_line_before_any_work(argv, blocked, extra, tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, blocked, None)  # not installed: neither import nor find_spec finds it
    assert main([part.format(tmp=tmp_path) for part in argv]) == 2
    captured = capsys.readouterr()
    assert captured.err.count("\n") == 1 and blocked in captured.err, captured.err
    assert captured.err.rstrip().endswith(f"pip install -e '.[{extra}]'"), captured.err
    assert captured.out == "" and list(tmp_path.iterdir()) == []  # nothing ran, nothing written


@pytest.mark.parametrize("argv", [["bench", "codec", "--runs", "3"],
                                  ["bench", "loop", "--duration", "0.05", "--profile", "250 Hz classic"]])
def test_bench_writes_no_file_unless_asked(argv, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 0
    assert list(tmp_path.iterdir()) == [] and "JSON report" not in capsys.readouterr().out
    assert main(argv + ["--out", "asked.json"]) == 0
    assert json.loads((tmp_path / "asked.json").read_text()) and "JSON report: asked.json" in capsys.readouterr().out


def test_in_a_log_a_bench_writes_plain_lines(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["bench", "codec", "--runs", "3"]) == 0
    log = capsys.readouterr().err  # not a terminal
    assert "\r" not in log and log.endswith("\n") and "" not in log.splitlines(), log


class Clock:
    """Seconds, moved by hand."""

    def __init__(self):
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def _label(step: int) -> str:
    """Step labels whose shown ones alternate long and short."""
    return f"step {step:03d}" + (" of a longer label" if (step - 1) // 2 % 2 == 0 else "")


@pytest.mark.parametrize("terminal", [False, True])
def test_steps_show_at_most_once_a_period(terminal):
    stream, clock = io.StringIO(), Clock()
    stream.isatty = lambda: terminal
    progress = Progress(0.25, stream=stream, clock=clock)
    for step in range(1, 101):  # a step every 0.125 s, 12.5 s in all
        clock.now += 0.125
        progress.step(_label(step))
    progress.end()
    text = stream.getvalue()
    if terminal:  # every other step, each redraw blanking what the longer one before it left
        shown = text.removesuffix("\n").split("\r")[1:]
        assert [line.rstrip() for line in shown] == [_label(step) for step in range(2, 101, 2)]
        assert {len(line) for line in shown} == {len(_label(2))} and text.count("\n") == 1
    else:  # a plain line every LOG_EVERY_S
        assert "\r" not in text and text.splitlines() == [_label(round(n / 0.125)) for n in (LOG_EVERY_S, 2 * LOG_EVERY_S)]


def test_run_has_no_default_duration_and_demo_keeps_its_own():
    parser = build_parser()
    assert parser.parse_args(["run"]).duration is None
    assert parser.parse_args(["demo"]).duration == 5.0


def _terminate_after(bus: can.BusABC, ticks: int) -> None:
    """SIGTERM to this process once ``ticks`` status frames were on the bus (the loop is running)."""
    seen, deadline = 0, time.monotonic() + 120  # a bound, never reached on a working run
    while seen < ticks and time.monotonic() < deadline:
        frame = bus.recv(timeout=0.5)
        seen += frame is not None and frame.arbitration_id == STATUS_ID
    os.kill(os.getpid(), signal.SIGTERM)


def test_a_run_without_duration_ends_on_sigterm_at_a_tick_with_its_report_and_exit_0(tmp_path, capsys):
    channel, report_path = "run-until-stopped", tmp_path / "report.json"
    handler = signal.getsignal(signal.SIGTERM)
    with can.Bus(interface="virtual", channel=channel) as sim_bus, \
            can.Bus(interface="virtual", channel=channel) as watcher:
        simulator = FingerBusSimulator(sim_bus, load_scenario()).start()
        stopper = threading.Thread(target=_terminate_after, args=(watcher, 100))
        stopper.start()
        try:
            code = main(["run", "-i", "virtual", "-c", channel, "--report", str(report_path)])
        finally:
            stopper.join()
            simulator.shutdown()
    assert code == 0
    report = json.loads(report_path.read_text())
    assert report["stopped_by_signal"]["signal"] == "SIGTERM" and report["ticks"] >= 100
    assert report["ticks"] == report["stopped_by_signal"]["after_ticks"]
    assert f"SIGTERM after {report['ticks']} ticks" in capsys.readouterr().err
    assert signal.getsignal(signal.SIGTERM) == handler  # main() put back the handler it found


def test_run_refuses_a_cpu_this_process_cannot_use(capsys):
    absent = max(os.sched_getaffinity(0)) + 1
    with pytest.raises(SystemExit) as exit_code:
        main(["run", "-i", "virtual", "--cpus", f"0,{absent}"])
    assert exit_code.value.code == 2
    error = capsys.readouterr().err.splitlines()[-1]
    assert "--cpus" in error and f"CPU {absent} not available" in error
