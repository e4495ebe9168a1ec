# The receiver side of AUTOSAR E2E profiles 2 and 5: the counter check's state and status per frame id.
"""One :class:`Profile2Check` or :class:`Profile5Check` per protected frame
id; :class:`hand_protocol.codec.Decoder` keeps them and calls ``check`` for
each frame whose CRC was good and ``no_new_data`` once per check cycle (a
SYNC period) in which the id got no frame.

Profile 2 (E2E_P02Check): MaxDeltaCounter starts at MaxDeltaCounterInit,
grows by one on every call (with data or without, at most 15) and is set
back to MaxDeltaCounterInit by a frame within it, so a receiver called
once per cycle accepts a step of MaxDeltaCounterInit + the cycles it went
without new data. Statuses: INITIAL (the first frame), OK, OKSOMELOST,
REPEATED, WRONGSEQUENCE, SYNC (a frame in sequence while the receiver
resynchronises: SyncCounterInit frames after a WRONGSEQUENCE, or after
more than MaxNoNewOrRepeatedData cycles without new data or with repeats),
NONEWDATA. A frame is used only in INITIAL, OK and OKSOMELOST (the
profile's legacy mapping, in which SYNC is not yet valid data).

Profile 5 (E2E_P05Check): a fixed MaxDeltaCounter; every frame with a good
CRC becomes the reference, whatever its status (REPEATED, OK, OKSOMELOST,
WRONGSEQUENCE). The first frame after initialisation is taken as INITIAL
(the profile's check, which starts from counter 0xFF, leaves that first
judgement to the E2E state machine).
"""

from __future__ import annotations

import enum

#: profile 2's MaxDeltaCounter and counter ceiling (a 4-bit counter)
P02_MAX_COUNTER = 15
#: profile 2's ceiling of NoNewOrRepeatedDataCounter
P02_MAX_NO_NEW_OR_REPEATED = 14


class Status(enum.Enum):
    """A check's verdict on one call (the profiles' E2E_P0xCheckStatusType)."""

    INITIAL = "initial"
    OK = "ok"
    OK_SOME_LOST = "ok_some_lost"
    REPEATED = "repeated"
    WRONG_SEQUENCE = "wrong_sequence"
    SYNC = "sync"
    NO_NEW_DATA = "no_new_data"

    @property
    def usable(self) -> bool:
        """Whether the frame's data may be used."""
        return self in (Status.INITIAL, Status.OK, Status.OK_SOME_LOST)


class Profile2Check:
    """E2E_P02Check's state for one frame id. max_delta_counter_init: 1..14;
    sync_counter_init: frames in sequence needed after a WRONGSEQUENCE
    (0..15); max_no_new_or_repeated_data: cycles without new data (or with
    repeats) tolerated before the receiver resynchronises (0..14)."""

    def __init__(self, max_delta_counter_init: int, sync_counter_init: int, max_no_new_or_repeated_data: int,
                 first_counter: int):
        self.max_delta_counter_init = max_delta_counter_init
        self.sync_counter_init = sync_counter_init
        self.max_no_new_or_repeated_data = max_no_new_or_repeated_data
        self.last_valid_counter = first_counter
        self.max_delta_counter = max_delta_counter_init
        self.sync_counter = 0
        self.no_new_or_repeated = 0

    @property
    def reference(self) -> int:
        """The counter the next step is measured from (LastValidCounter)."""
        return self.last_valid_counter

    def check(self, counter: int, resync_behind: bool = True) -> tuple[Status, int]:
        """The status of a frame carrying ``counter`` (0..15, CRC good) and its
        step from the last valid counter. ``resync_behind`` False: a
        WRONGSEQUENCE half the cycle or more back leaves the state as it was
        (for a frame the receiver knows is an old, delayed one)."""
        self.max_delta_counter = min(self.max_delta_counter + 1, P02_MAX_COUNTER)
        delta = (counter - self.last_valid_counter) % (P02_MAX_COUNTER + 1)
        if delta == 0:
            self.no_new_or_repeated = min(self.no_new_or_repeated + 1, P02_MAX_NO_NEW_OR_REPEATED)
            return Status.REPEATED, delta
        if delta <= self.max_delta_counter:
            self.max_delta_counter = self.max_delta_counter_init
            self.last_valid_counter = counter
            return (self._synchronising() or (Status.OK if delta == 1 else Status.OK_SOME_LOST)), delta
        if resync_behind or delta < (P02_MAX_COUNTER + 1) // 2:
            self.no_new_or_repeated = 0
            self.sync_counter = self.sync_counter_init
            if self.sync_counter > 0:
                self.max_delta_counter = self.max_delta_counter_init
                self.last_valid_counter = counter
        return Status.WRONG_SEQUENCE, delta

    def no_new_data(self) -> Status:
        """A check cycle without a frame."""
        self.max_delta_counter = min(self.max_delta_counter + 1, P02_MAX_COUNTER)
        self.no_new_or_repeated = min(self.no_new_or_repeated + 1, P02_MAX_NO_NEW_OR_REPEATED)
        return Status.NO_NEW_DATA

    def _synchronising(self) -> Status | None:
        """SYNC while the receiver resynchronises, else None; resets NoNewOrRepeatedDataCounter."""
        quiet_too_long = self.no_new_or_repeated > self.max_no_new_or_repeated_data
        self.no_new_or_repeated = 0
        if quiet_too_long:
            self.sync_counter = self.sync_counter_init
            return Status.SYNC
        if self.sync_counter > 0:
            self.sync_counter -= 1
            return Status.SYNC
        return None


class Profile5Check:
    """E2E_P05Check's state for one frame id: the last counter, whose steps
    run modulo ``cycle`` (256, or 240 for the FD wrench's SYNC counter
    1..240); max_delta_counter: the largest step accepted."""

    def __init__(self, max_delta_counter: int, first_counter: int, cycle: int = 256):
        self.max_delta_counter = max_delta_counter
        self.counter = first_counter
        self.cycle = cycle

    @property
    def reference(self) -> int:
        """The counter the next step is measured from."""
        return self.counter

    def check(self, counter: int, resync_behind: bool = True) -> tuple[Status, int]:
        """The status of a frame carrying ``counter`` (CRC good) and its step;
        the frame's counter becomes the reference (unless ``resync_behind``
        is False and the frame is half the cycle or more back)."""
        delta = (counter - self.counter) % self.cycle
        if delta == 0:
            status = Status.REPEATED
        elif delta <= self.max_delta_counter:
            status = Status.OK if delta == 1 else Status.OK_SOME_LOST
        else:
            status = Status.WRONG_SEQUENCE
        if resync_behind or delta < self.cycle // 2:
            self.counter = counter
        return status, delta

    def no_new_data(self) -> Status:
        """A check cycle without a frame: profile 5 keeps its state."""
        return Status.NO_NEW_DATA
