# The tick loop's progress line: redrawn in place on a terminal, separate lines at most every 5 s in a log.
import io

import pytest

from controller.demo import ProgressLine
from controller.loop import TickRecord

TICK_S = 1 / 256  # exact in binary, so the fake clock's sums are exact


class Stream(io.StringIO):
    """A captured stderr that is a terminal, or not (a CI log, ``| tee``)."""

    def __init__(self, terminal: bool):
        super().__init__()
        self.terminal = terminal

    def isatty(self) -> bool:
        return self.terminal


class Clock:
    """Seconds, moved by hand."""

    def __init__(self):
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def _record(index: int) -> TickRecord:
    return TickRecord(index, 0.0, 0.0, 0.0, 0.0, 0.0, 0.001, 2, 0, 1.0, 0)


@pytest.mark.parametrize("every_s,expected", [(0.0, ["1/4", "2/4", "3/4", "4/4"]), (1e9, ["4/4"])])
def test_progress_counts_ticks_run_when_cycles_are_skipped(every_s, expected):
    stream = Stream(terminal=True)
    progress = ProgressLine(4, every_s=every_s, stream=stream, clock=Clock())
    for index in (0, 1, 3, 6):  # cycles 2, 4 and 5 skipped: four ticks run
        progress(_record(index))
    progress.end()
    text = stream.getvalue()
    assert [line.split()[1] for line in text.split("\r")[1:]] == expected  # the last one always
    assert text.count("\n") == 1 and text.endswith("\n")  # one live line, ended once


def test_in_a_log_progress_is_separate_lines_every_5_s_and_the_last():
    stream, clock = Stream(terminal=False), Clock()
    progress = ProgressLine(3000, stream=stream, clock=clock)
    for index in range(3000):
        clock.now += TICK_S
        progress(_record(index))
    progress.end()
    text = stream.getvalue()
    assert "\r" not in text and text.endswith("µs\n")
    assert [line.split()[1] for line in text.splitlines()] == ["1280/3000", "2560/3000", "3000/3000"]


def test_a_live_line_is_redrawn_at_most_every_half_second():
    stream, clock = Stream(terminal=True), Clock()
    progress = ProgressLine(300, stream=stream, clock=clock)
    for index in range(300):
        clock.now += TICK_S
        progress(_record(index))
    shown = [line.split()[1] for line in stream.getvalue().split("\r")[1:]]
    assert shown == ["128/300", "256/300", "300/300"] and "\n" not in stream.getvalue()
