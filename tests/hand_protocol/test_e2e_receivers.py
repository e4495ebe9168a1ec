# The Decoder's E2E profile 2 and 5 receivers on frames that autosar-e2e protects, cycle by cycle.
"""The sender is autosar-e2e (``e2e_p02_protect`` / ``e2e_p05_protect``: it
steps the counter and writes the CRC), so the counters and CRCs are an
independent party's; the expected verdicts are those of the AUTOSAR E2E
profiles' check state machines (E2E_P02Check, E2E_P05Check), worked by hand
in each test's comment. A cycle is one SYNC period: the receiver's
``cycle()`` ends it.
"""

from __future__ import annotations

import numpy as np
import pytest

e2e = pytest.importorskip("e2e")
from e2e.p02 import e2e_p02_check, e2e_p02_protect  # noqa: E402
from e2e.p05 import e2e_p05_check, e2e_p05_protect  # noqa: E402
from hypothesis import given  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from hand_protocol import CounterError, CrcError, Decoder, database, encode  # noqa: E402
from hand_protocol import messages as m  # noqa: E402
from hand_protocol.database import e2e_data_ids, e2e_profile5_data_id  # noqa: E402


class Profile2Sender:
    """A finger's state frames, protected by autosar-e2e: each ``next()`` steps the counter."""

    def __init__(self, node: int = 2, counter: int = 15):
        self.frame_id, data = encode(m.ContactState(node, counter, 1.25, 0.1, -0.2))
        self.data = bytearray(data)
        self.data_ids = bytes(e2e_data_ids(database().get_message_by_frame_id(self.frame_id)))

    def next(self) -> bytes:
        e2e_p02_protect(self.data, self.data_ids)
        return bytes(self.data)

    def crc_ok(self, data: bytes) -> bool:
        return e2e_p02_check(data, self.data_ids)


class Profile5Sender:
    """The CAN FD SETPOINT_ALL frame, protected by autosar-e2e's profile 5."""

    def __init__(self, counter: int = 255):
        self.frame_id, data = encode(m.AllSetpoints.of(counter, {1: (2.0, 0.1, 0.0)}))
        self.data = bytearray(data)
        self.data_id = e2e_profile5_data_id(database().get_message_by_frame_id(self.frame_id))

    def next(self) -> bytes:
        e2e_p05_protect(self.data, self.data_id)
        return bytes(self.data)


def verdict(decoder: Decoder, frame_id: int, data: bytes) -> str:
    try:
        decoder.decode(frame_id, data)
        return "ok"
    except CounterError as error:
        return error.kind


def run_cycles(decoder: Decoder, sender, plan: str) -> list[str]:
    """Feed one cycle per character of ``plan``: "s" the sender's next frame, "-" a frame lost (the
    sender steps, nothing arrives), "r" the last frame again (a repeat), "b" the frame before the last
    (an older one); the decoder's verdict per frame that arrived."""
    verdicts, sent = [], []
    for step in plan:
        if step in "s-":
            sent.append(sender.next())
        if step == "s":
            verdicts.append(verdict(decoder, sender.frame_id, sent[-1]))
        elif step == "r":
            verdicts.append(verdict(decoder, sender.frame_id, sent[-1]))
        elif step == "b":
            verdicts.append(verdict(decoder, sender.frame_id, sent[-2]))
        decoder.cycle()
    return verdicts


@pytest.mark.parametrize("lost", range(6))
def test_profile2_takes_the_frame_after_up_to_five_lost_cycles(lost):
    # after a good frame MaxDeltaCounter is 1; each lost cycle adds one, the call with data one more:
    # the frame after `lost` lost ones steps lost + 1 <= 1 + lost + 1, so it is OKSOMELOST (OK for 0)
    decoder = Decoder()
    assert run_cycles(decoder, Profile2Sender(), "ss" + "-" * lost + "ss") == ["ok"] * 4
    assert decoder.summary()["widest_step_accepted"] == lost + 1
    assert decoder.summary()["statuses"].get("ok_some_lost", 0) == (lost > 0)


def test_profile2_resynchronises_after_more_lost_cycles_than_max_no_new_data():
    # 6 cycles without data > MaxNoNewOrRepeatedData 5: the next frame in sequence starts a
    # resynchronisation (SYNC, SyncCounter = 1), the one after it counts SyncCounter down (SYNC), then OK
    assert run_cycles(Decoder(), Profile2Sender(), "ss------sss") == ["ok", "ok", "sync", "sync", "ok"]
    # with MaxNoNewOrRepeatedData 6 the same frame is taken
    assert run_cycles(Decoder(max_no_new_data=6), Profile2Sender(), "ss------sss") == ["ok"] * 5


def test_profile2_window_is_the_specification_s_example():
    # "receiver gets counter 1, MaxDeltaCounterInit 1: at the next reception it accepts 2 and 3, not 4;
    # without new data at a read, the tolerance grows by one": one call per frame, no cycle
    sender = Profile2Sender(counter=0)
    frames = {counter: sender.next() for counter in range(1, 16)}
    for counters, expected in (((1, 2), "ok"), ((1, 3), "ok"), ((1, 4), "skip")):
        decoder = Decoder()
        assert [verdict(decoder, sender.frame_id, frames[c]) for c in counters] == ["ok", expected]
    decoder = Decoder()
    assert verdict(decoder, sender.frame_id, frames[1]) == "ok"
    decoder.cycle()  # the end of frame 1's cycle
    decoder.cycle()  # a cycle without new data
    assert verdict(decoder, sender.frame_id, frames[4]) == "ok"


def test_profile2_a_step_beyond_the_window_is_a_wrong_sequence_then_one_sync_frame():
    # two lost frames in one cycle (no cycle between): step 3 > MaxDeltaCounter 2: WRONGSEQUENCE, and
    # with SyncCounterInit 1 its counter is the reference and the next frame in sequence is SYNC
    decoder, sender = Decoder(), Profile2Sender()
    frames = [sender.next() for _ in range(7)]
    assert [verdict(decoder, sender.frame_id, frames[i]) for i in (0, 1, 4, 5, 6)] == [
        "ok", "ok", "skip", "sync", "ok"]


def test_profile2_repeats_and_older_frames():
    # a repeat is REPEATED and changes no reference; an older frame (step 15) is WRONGSEQUENCE
    # "behind" and becomes the reference, so the fresh frame after it is SYNC, then OK
    assert run_cycles(Decoder(), Profile2Sender(), "ssrss") == ["ok", "ok", "repeat", "ok", "ok"]
    assert run_cycles(Decoder(), Profile2Sender(), "ssbsss") == ["ok", "ok", "behind", "sync", "ok", "ok"]


def test_profile2_without_sync_frames_the_reference_stays():
    # SyncCounterInit 0: a WRONGSEQUENCE leaves LastValidCounter and MaxDeltaCounter, which grows on
    decoder, sender = Decoder(sync_frames=0), Profile2Sender()
    frames = [sender.next() for _ in range(8)]
    assert [verdict(decoder, sender.frame_id, frames[i]) for i in (0, 1, 6, 7, 2)] == [
        "ok", "ok", "skip", "skip", "ok"]


def test_profile2_counters_wrap_through_fifteen():
    decoder = Decoder()
    assert run_cycles(decoder, Profile2Sender(), "s" * 40 + "-" + "s" * 20) == ["ok"] * 60


@given(lost=st.lists(st.booleans(), min_size=10, max_size=80), repeats=st.lists(st.booleans(), max_size=80))
def test_profile2_frames_in_order_with_short_losses_are_all_taken_and_repeats_refused(lost, repeats):
    """Whatever the pattern of losses and repeats, every frame that arrives in order is taken and every
    repeat is refused as one, while repeats and lost cycles since the last frame taken stay within
    MaxNoNewOrRepeatedData 5 (both count: runs of at most 4 lost cycles after at most one repeat)."""
    plan, run = [], 0
    for index, dropped in enumerate(lost):
        run = run + 1 if dropped and run < 4 else 0
        plan.append("-" if run else "s")
        if not run and index < len(repeats) and repeats[index]:
            plan.append("r")
    plan = "s" + "".join(plan) + "s"
    verdicts = run_cycles(Decoder(), Profile2Sender(), plan)
    arrived = [step for step in plan if step != "-"]
    assert verdicts == ["repeat" if step == "r" else "ok" for step in arrived]


@given(bit=st.integers(0, 63))
def test_profile2_crc_verdict_is_autosar_e2e_s(bit):
    sender = Profile2Sender()
    data = bytearray(sender.next())
    data[bit // 8] ^= 1 << (bit % 8)
    try:
        Decoder().decode(sender.frame_id, bytes(data))
        refused = False
    except CrcError:
        refused = True
    except Exception:  # a flipped bit that breaks a range first: autosar-e2e must still see a bad CRC
        refused = None
    assert sender.crc_ok(bytes(data)) is False and refused in (True, None)


def test_five_percent_of_state_frames_lost_costs_no_good_frame_and_at_most_one_finger():
    """The issue's measured case on the receiver alone: 4 fingers, 5 s at 250 Hz, 5 % of the state frames
    lost (seeded); a finger is lost when stale_ticks 3 pass without data it may use. No frame that
    arrives is refused, and at most one finger is lost once."""
    rng = np.random.default_rng(31)
    decoder = Decoder()
    senders = [Profile2Sender(node) for node in (1, 2, 3, 4)]
    refused, losses, silent = 0, 0, [0] * 4
    for _ in range(1250):
        for index, sender in enumerate(senders):
            data = sender.next()
            if rng.random() < 0.05:
                silent[index] += 1
                losses += silent[index] == 4
                continue
            refused += verdict(decoder, sender.frame_id, data) != "ok"
            silent[index] = 0
        decoder.cycle()
    assert refused == 0 and losses <= 1, (refused, losses)


@pytest.mark.parametrize("lost,expected", [(0, "ok"), (5, "ok"), (6, "ok"), (7, "skip"), (20, "skip")])
def test_profile5_window_is_fixed_and_every_good_crc_sets_the_reference(lost, expected):
    # E2E_P05Check: MaxDeltaCounter 7 (1 + 5 + 1) whatever the cycles; the counter of every frame with a
    # good CRC is the reference, so after a WRONGSEQUENCE the next in sequence is OK (no SYNC in profile 5)
    sender = Profile5Sender()
    decoder = Decoder()
    assert run_cycles(decoder, sender, "ss" + "-" * lost + "ss") == ["ok", "ok", expected, "ok"]
    assert e2e_p05_check(bytes(sender.data), sender.data_id)
