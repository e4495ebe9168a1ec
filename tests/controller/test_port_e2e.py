# BusPort's receive side as E2E profile 2 specifies: refused counters are not used, wrench halves pair within one window.
import can
import pytest

from controller.port import BusPort
from hand_protocol import WrenchForce, WrenchTorque, encode


class NoBus:
    """A bus that is never read: the tests hand frames to ``gathered``/``drained``."""

    def send(self, frame, timeout=None):
        pass


def frames(*messages) -> list[can.Message]:
    return [can.Message(arbitration_id=frame_id, data=data, is_extended_id=False)
            for frame_id, data in map(encode, messages)]


def wrench(counter: int, fz: float, tz: float = 0.0) -> list:
    return [WrenchForce(counter, 0.0, 0.0, fz), WrenchTorque(counter, 0.0, 0.0, tz)]


def gather(port: BusPort, *messages):
    return port.gathered(iter(frames(*messages)), [], port.drained([]))


def test_an_old_delayed_wrench_does_not_win_over_the_newer_one():
    port = BusPort(NoBus())
    assert gather(port, *wrench(4, 9.0)).wrench[2] == pytest.approx(9.0)
    assert gather(port, *wrench(5, 2.0)).wrench[2] == pytest.approx(2.0)
    delayed = port.drained(frames(*wrench(4, 9.0)))            # counters 4, 5, 4: the old pair again, delayed
    assert delayed.late_wrench is None                         # not taken as a skip of 15 with fresh data
    assert port.frames["bad_counter"] == 2 and delayed.errors["bad_counter"] == 2


def test_a_counter_beyond_the_max_delta_is_refused_and_its_data_not_used():
    port = BusPort(NoBus())
    gather(port, *wrench(4, 5.0))
    skipped = gather(port, *wrench(7, 3.0))                   # two ticks lost: beyond MaxDeltaCounter 1
    assert skipped.wrench is None and port.frames["bad_counter"] == 2
    syncing = gather(port, *wrench(8, 3.5))                   # in sequence again: profile 2's SYNC
    assert syncing.wrench is None and port.frames["bad_counter"] == 4
    assert gather(port, *wrench(9, 4.0)).wrench[2] == pytest.approx(4.0)


def test_wrench_halves_pair_only_within_one_sync_s_answer():
    port = BusPort(NoBus())
    force, torque = wrench(0, 1.0, 0.25)
    tick_0 = gather(port, torque)                             # tick 0's force half lost
    assert tick_0.wrench is None
    for _ in range(15):                                       # ticks 1-15: the wrench source stalls
        gather(port)
    port.decoder.reset()                                      # 16 periods on, its counter is 0 again
    force_16, torque_16 = wrench(0, 3.0, -0.5)
    tick_16 = port.drained(frames(force_16))                  # tick 16's force half, its torque half lost
    assert tick_16.late_wrench is None                        # not paired with tick 0's torque half
    assert port.frames["unpaired_wrench"] == 1
    gather(port)
    assert port.frames["unpaired_wrench"] == 2


def test_a_pair_split_by_the_end_of_its_window_is_still_one_answer():
    port = BusPort(NoBus())
    force, torque = wrench(0, 1.0, 0.25)
    assert gather(port, force).wrench is None                 # the torque half came after the window
    late = port.drained(frames(torque))                       # the next tick's drain: the same SYNC's answer
    assert late.late_wrench[2] == pytest.approx(1.0) and port.frames["unpaired_wrench"] == 0


class Clock:
    def __init__(self):
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def test_an_incomplete_geometry_version_is_asked_for_again_after_the_retry_time():
    from hand_protocol import ContactGeometry, geometry_pages

    clock = Clock()
    port = BusPort(NoBus(), clock)
    pages = geometry_pages(ContactGeometry(3, 1, (0.05, 0.02, 0.0), (0.0, -1.0, 0.0), (1.0, 0.0, 0.0), 0.4, False))
    port.drained(frames(*pages[:2], pages[3]))                # page 2 (the tangent) lost
    assert port.geometry_requests(0.05, 10.0) == []            # not yet: the pages may still be coming
    clock.now = 0.05
    assert port.geometry_requests(0.05, 10.0) == [3]
    clock.now = 0.07
    assert port.geometry_requests(0.05, 10.0) == []            # asked 20 ms ago
    clock.now = 0.10
    assert port.geometry_requests(0.05, 10.0) == [3]
    assert port.frames["geometry_requests"] == 2
    clock.now = 10.0
    assert port.geometry_requests(0.05, 10.0) == [0]           # the slow poll asks everyone

