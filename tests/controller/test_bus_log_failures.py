# A --log that fails or falls behind: the run goes on, the frames it misses are counted, nothing claims them written.
import errno
import io
import os
import threading

import can
import pytest

from controller.buslog import BusLog
from tests.controller.test_controller_bus import run_hand


class FullDisk(io.StringIO):
    """A text file on a disk with room for ``capacity`` characters: a write past it raises ENOSPC, as the OS does;
    ``full_at_close``: every write fits, the close's flush fails."""

    def __init__(self, capacity: int, full_at_close: bool = False):
        super().__init__()
        self.capacity, self.full_at_close = capacity, full_at_close
        self.held = ""

    def write(self, text: str) -> int:
        if not self.full_at_close and len(self.held) + len(text) > self.capacity:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        self.held += text
        return len(text)

    def close(self) -> None:
        if self.full_at_close and not self.closed:
            super().close()
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        super().close()


class BlockedWriter(can.Listener):
    """A writer on a disk that hangs until ``release`` is set; ``entered`` once it holds the first frame."""

    def __init__(self):
        self.entered, self.release = threading.Event(), threading.Event()
        self.frames = 0

    def on_message_received(self, msg: can.Message) -> None:
        self.entered.set()
        self.release.wait()
        self.frames += 1

    def stop(self) -> None:
        pass


def _frames(count: int) -> list[can.Message]:
    return [can.Message(timestamp=1.0 + index / 1000, arbitration_id=0x181, data=bytes([index % 256] * 8),
                        is_extended_id=False) for index in range(count)]


def _logging_to(monkeypatch, writers: dict) -> None:
    """can.Logger hands out ``writers[path name]`` (the real one for any other path)."""
    real = can.Logger
    monkeypatch.setattr(can, "Logger", lambda path: writers[path.name] if path.name in writers else real(path))


@pytest.mark.parametrize("capacity", [0, 2_000])
def test_a_full_disk_ends_that_file_only_and_its_frames_are_counted_as_it_holds_them(monkeypatch, tmp_path,
                                                                                     capacity):
    disk = FullDisk(capacity)
    _logging_to(monkeypatch, {"full.log": can.CanutilsLogWriter(disk)})
    errors = []
    with BusLog([tmp_path / "full.log", tmp_path / "good.log"], on_error=errors.append) as log:
        for frame in _frames(100):
            log.record(frame)
    full, good = log.files
    assert full.error == os.strerror(errno.ENOSPC) and good.error is None and not log.complete
    assert full.written == disk.held.count("\n") and (0 < full.written < 100 if capacity else full.written == 0)
    assert good.written == log.recorded == len(list(can.LogReader(tmp_path / "good.log"))) == 100
    assert errors == [f"--log {full.path}: No space left on device; the run goes on without this file"]
    assert log.problem(full) == f"No space left on device; the file holds at most {full.written} of 100 frames"
    assert log.problem(good) is None
    assert log.summary()["files"][0] == {"path": str(full.path), "frames": full.written,
                                         "error": "No space left on device"}


def test_a_disk_that_fills_when_the_file_is_closed_is_not_a_written_log(monkeypatch, tmp_path):
    _logging_to(monkeypatch, {"full.log": can.CanutilsLogWriter(FullDisk(0, full_at_close=True))})
    errors = []
    log = BusLog([tmp_path / "full.log"], on_error=errors.append)
    for frame in _frames(10):
        log.record(frame)
    log.close()
    log.close()  # safe twice: the file is closed once
    assert not log.complete and log.files[0].error == "No space left on device" and len(errors) == 1
    assert log.problem(log.files[0]) == "No space left on device; the file holds at most 10 of 10 frames"


def test_dev_full_in_a_run_costs_the_log_not_the_run(tmp_path):
    """The OS's own full disk (/dev/full under a name with the format's extension) beside a file that works:
    the controller ticks on, the good file holds every frame the run handled."""
    (tmp_path / "full.log").symlink_to("/dev/full")
    report, session, _, _ = run_hand(60, log_paths=[tmp_path / "full.log", tmp_path / "good.log"])
    log = session.port.log
    assert report["ticks"] == 60 and report["setpoints"]["count"] >= 50 * len(report["fingers"])
    full, good = log.files
    assert full.error == "No space left on device" and not log.complete
    assert good.error is None and good.written == log.recorded == len(list(can.LogReader(good.path)))
    assert log.dropped == 0 and report["log"]["queue_frames"] == log.queue_frames


def test_a_writer_that_falls_behind_drops_frames_counted_and_the_tick_never_waits(monkeypatch, tmp_path):
    writer = BlockedWriter()
    _logging_to(monkeypatch, {"slow.log": writer})
    errors = []
    log = BusLog([tmp_path / "slow.log"], queue_frames=8, on_error=errors.append)
    frames = _frames(20)
    log.record(frames[0])
    assert writer.entered.wait(60)  # the writer holds frame 0: the queue is empty, 8 places
    for frame in frames[1:]:
        log.record(frame)  # returns at once although the writer hangs
    assert (log.recorded, log.dropped) == (20, 11)
    writer.release.set()
    log.close()
    assert writer.frames == log.files[0].written == 9 and not log.complete and log.files[0].error is None
    assert log.problem(log.files[0]) == "9 of 20 frames written, 11 dropped when the writer was 8 frames behind"
    assert errors == ["--log: the writer is 8 frames behind; frames are dropped (counted in the report's log.dropped)"]
    assert log.summary() | {"files": None} == {"frames": 20, "dropped": 11, "queue_frames": 8, "complete": False,
                                               "files": None}


def test_a_writer_still_hanging_when_the_run_ends_is_an_error_not_a_wait_without_end(monkeypatch, tmp_path):
    writer = BlockedWriter()
    _logging_to(monkeypatch, {"hung.log": writer})
    log = BusLog([tmp_path / "hung.log"])
    for frame in _frames(3):
        log.record(frame)
    assert writer.entered.wait(60)
    log.close(timeout_s=0.1)  # the writer hangs until released: close gives up whatever the machine's speed
    writer.release.set()
    assert log.files[0].error == "the writer was still busy 0.1 s after the run" and not log.complete
