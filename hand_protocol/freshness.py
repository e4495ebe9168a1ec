# A holder's SecOC freshness values, and their store beside a key file: never back across runs, crashes, processes.
"""Freshness: one holder's values; FreshnessStore: where a key file keeps them.

AUTOSAR SecOC needs the freshness value of a key to be monotonic over the
key's lifetime; its single-counter Freshness Value Manager keeps the counter
in non-volatile memory. This store is that memory for every holder of one
key file (``KEYS.json`` -> ``KEYS.json.freshness``, mode 0600), a JSON object::

    {"sent": {"127": 4096, ...}, "accepted": {"127/1": 3001, ...}}

* ``sent``: per secured frame id, the last value reserved, above every value
  a sender of it used. A sender *reserves* a block of :data:`RESERVE_BLOCK`
  values before it uses them (the mark moves on, the file is written), so a
  process killed at any moment has used less than its mark, and the next
  one starts above it: a crash skips forward (less than 1.5 blocks, as the
  next block is reserved when half of one is left), never back.
* ``accepted``: per secured frame id and receiving node, the last value a
  receiver accepted. It is written with each reservation and when the
  holder closes; after a crash it lags by less than one block.

Every write is a read-modify-write under an exclusive lock (``flock`` on
``KEYS.json.freshness.lock``) that keeps, per entry, the larger of the file's
value and the holder's: two processes that start together under one key
file (a controller and its finger bus, two controllers) reserve disjoint
blocks, and no write undoes another. The file is replaced atomically: written
to a temporary file, fsync'd, renamed over the old one, the folder fsync'd.

A write takes milliseconds (7 ms median on this machine's ext4, more than a
4 ms tick), so :class:`Freshness` writes from a thread of its own: it
reserves a message's next block once half of the current one is used, and a
send waits for the disk only if the block runs out before that write ended.
"""

from __future__ import annotations

import fcntl
import json
import os
from concurrent.futures import Future, ThreadPoolExecutor
from pathlib import Path
from typing import Mapping

#: Freshness values a sender reserves at once (per secured frame id).
RESERVE_BLOCK = 1024
#: The store's name beside its key file: ``KEYS.json`` + this.
SUFFIX = ".freshness"


class FreshnessStoreError(ValueError):
    """A freshness store that cannot be read or written (the message names its path)."""


class Freshness:
    """The freshness values of one holder (a SecOC): the last sent per
    secured id, ``accepted`` per (secured id, node); with a ``store``, kept
    there as the module says. ``store_errors`` counts writes that failed
    (a send then fails only once its block has run out)."""

    def __init__(self, store: FreshnessStore | None = None):
        self.store = store
        self.accepted: dict[tuple[int, int], int] = {} if store is None else store.load()[1]
        self.store_errors = 0
        self._sent: dict[int, int] = {}  # secured id -> the last value sent
        self._reserved: dict[int, int] = {}  # secured id -> the last value of the block in use
        self._ahead: dict[int, tuple[int, int]] = {}  # secured id -> (first, last) of the block reserved next
        self._saved = dict(self.accepted)  # the accepted values as last handed to the store
        self._writer: ThreadPoolExecutor | None = None
        self._reserving: Future | None = None  # of a reservation: id -> (first, last)
        self._saving: Future | None = None  # of a save of the accepted values

    def next_sent(self, secured_id: int, together: frozenset[int] = frozenset()) -> int:
        """The value for the next frame of ``secured_id`` (counted as sent);
        FreshnessStoreError when its block ran out and none could be reserved.
        ``together``: the ids the same sender sends, whose first blocks the
        first reservation takes too (one write at start-up, not one each)."""
        value = self._sent.get(secured_id, 0) + 1
        if self.store is not None:
            value = self._reserved_for(secured_id, value, together)
        self._sent[secured_id] = value
        return value

    def accept(self, key: tuple[int, int], value: int) -> None:
        """``value`` accepted for (secured id, node) ``key``; saved in the background once a block ahead of the store."""
        self.accepted[key] = value
        if self.store is not None and value - self._saved.get(key, 0) >= RESERVE_BLOCK and self._idle(self._saving):
            self._saved = dict(self.accepted)
            self._saving = self._submit(self.store.save_accepted, self._saved)

    def wait_for_writes(self) -> None:
        """Wait until the writes under way have landed (or failed, counted):
        what a process killed next leaves in the store."""
        self._collect(wait=True)
        if self._saving is not None and self._saving.exception() is not None:
            self.store_errors += 1
        self._saving = None

    def close(self) -> None:
        """Wait for the writes under way, save the accepted values, stop the writer; safe twice."""
        if self.store is None:
            return
        self.wait_for_writes()
        self.store.save_accepted(self.accepted)
        self._saved = dict(self.accepted)
        if self._writer is not None:
            self._writer.shutdown()
            self._writer = None

    def _reserved_for(self, secured_id: int, value: int, together: frozenset[int]) -> int:
        """``value``, or the first of the next block when the one in use ran out (waiting for it then)."""
        self._collect(wait=False)
        if value > self._reserved.get(secured_id, 0):
            if secured_id not in self._ahead:
                self._collect(wait=True)
                if secured_id not in self._ahead:
                    self._reserve_ahead(secured_id, together)
                self._collect(wait=True, fail=True)
            first, last = self._ahead.pop(secured_id)
            value, self._reserved[secured_id] = max(value, first), last
        elif self._reserved[secured_id] - value < RESERVE_BLOCK // 2 and secured_id not in self._ahead \
                and self._idle(self._reserving):
            self._reserve_ahead(secured_id)
        return value

    def _reserve_ahead(self, secured_id: int, together: frozenset[int] = frozenset()) -> None:
        """Reserve the next block of ``secured_id``, the first of each id of
        ``together`` without one, and the next of every message this holder
        sends past half its block (they run at one rate: one write)."""
        due = {secured_id} | {each for each in together if each not in self._ahead and each not in self._reserved}
        due |= {each for each, used in self._sent.items()
                if each not in self._ahead and self._reserved.get(each, 0) - used < RESERVE_BLOCK // 2}
        self._saved = dict(self.accepted)
        self._reserving = self._submit(self.store.reserve, {each: self._reserved.get(each, 0) for each in due},
                                       self._saved)

    def _collect(self, wait: bool, fail: bool = False) -> None:
        """Take a finished reservation's blocks (``wait``: wait for it); a
        failed one is counted, and raised with ``fail``."""
        if self._reserving is None or not (wait or self._reserving.done()):
            return
        reserving, self._reserving = self._reserving, None
        try:
            self._ahead |= reserving.result()
        except FreshnessStoreError:
            self.store_errors += 1
            if fail:
                raise

    def _submit(self, write, *arguments) -> Future:
        if self._writer is None:
            self._writer = ThreadPoolExecutor(1, thread_name_prefix="freshness-store")
        return self._writer.submit(write, *arguments)

    @staticmethod
    def _idle(future: Future | None) -> bool:
        return future is None or future.done()


class FreshnessStore:
    """The freshness store at ``path`` (created on the first write)."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)
        self._lock_path = self.path.with_name(self.path.name + ".lock")

    @classmethod
    def beside(cls, key_file: str | os.PathLike) -> "FreshnessStore":
        """The store of ``key_file``: its path with :data:`SUFFIX` appended."""
        key_file = Path(key_file)
        return cls(key_file.with_name(key_file.name + SUFFIX))

    def load(self) -> tuple[dict[int, int], dict[tuple[int, int], int]]:
        """(sent: secured id -> the last value any holder reserved, accepted:
        (secured id, node) -> the last value accepted); empty before the first write."""
        with self._locked():
            return self._read()

    def save_accepted(self, accepted: Mapping[tuple[int, int], int]) -> None:
        """Raise the file's accepted values to ``accepted`` where they are
        larger (never lower one), durably, before returning."""
        with self._locked():
            sent, on_disk = self._read()
            self._write(sent, _raised(on_disk, accepted))

    def reserve(self, own_marks: Mapping[int, int],
                accepted: Mapping[tuple[int, int], int]) -> dict[int, tuple[int, int]]:
        """Reserve the next block of each secured id of ``own_marks`` (id ->
        the last value this holder reserved, 0 for none). Where the file's
        mark is still this holder's, the block follows on (first = own mark +
        1); where another holder reserved since, it starts above theirs.
        Writes ``accepted`` too (raising only). Returns id -> (first, last):
        this holder may use the values first..last, and none below first
        that it has not reserved itself."""
        with self._locked():
            sent, on_disk = self._read()
            blocks = {}
            for frame_id, own in own_marks.items():
                first = max(own, sent.get(frame_id, 0)) + 1
                blocks[frame_id] = (first, first + RESERVE_BLOCK - 1)
                sent[frame_id] = first + RESERVE_BLOCK - 1
            self._write(sent, _raised(on_disk, accepted))
        return blocks

    def _locked(self):
        try:
            descriptor = os.open(self._lock_path, os.O_RDWR | os.O_CREAT, 0o600)
        except OSError as error:
            raise FreshnessStoreError(f"{self.path}: {error.strerror or error}") from None
        return _Lock(descriptor)

    def _read(self) -> tuple[dict[int, int], dict[tuple[int, int], int]]:
        try:
            text = self.path.read_text()
        except FileNotFoundError:
            return {}, {}
        except OSError as error:
            raise FreshnessStoreError(f"{self.path}: {error.strerror or error}") from None
        try:
            document = json.loads(text)
            sent = {int(frame_id): _count(value) for frame_id, value in document["sent"].items()}
            accepted = {}
            for key, value in document["accepted"].items():
                frame_id, node = key.split("/")
                accepted[(int(frame_id), int(node))] = _count(value)
        except (ValueError, KeyError, TypeError, AttributeError):
            raise FreshnessStoreError(f"{self.path}: not a freshness store (expected JSON with \"sent\" and "
                                      "\"accepted\" objects of counts); remove it only together with its key "
                                      "file's keys (new keys, new freshness)") from None
        return sent, accepted

    def _write(self, sent: Mapping[int, int], accepted: Mapping[tuple[int, int], int]) -> None:
        document = {"sent": {str(frame_id): value for frame_id, value in sorted(sent.items())},
                    "accepted": {f"{frame_id}/{node}": value for (frame_id, node), value in sorted(accepted.items())}}
        temporary = self.path.with_name(f"{self.path.name}.{os.getpid()}.tmp")
        try:
            descriptor = os.open(temporary, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            with os.fdopen(descriptor, "w") as file:
                json.dump(document, file)
                file.flush()
                os.fsync(file.fileno())
            os.replace(temporary, self.path)
            folder = os.open(self.path.parent, os.O_RDONLY)
            try:
                os.fsync(folder)
            finally:
                os.close(folder)
        except OSError as error:
            raise FreshnessStoreError(f"{self.path}: {error.strerror or error}") from None


def _raised(values: dict, by: Mapping) -> dict:
    """``values`` with each entry of ``by`` that is larger taken over."""
    for key, value in by.items():
        values[key] = max(value, values.get(key, 0))
    return values


def _count(value) -> int:
    if not isinstance(value, int) or isinstance(value, bool) or not 0 <= value < 1 << 64:
        raise ValueError(value)
    return value


class _Lock:
    """An exclusive flock on an open lock file, released and closed on exit."""

    def __init__(self, descriptor: int):
        self.descriptor = descriptor

    def __enter__(self) -> None:
        fcntl.flock(self.descriptor, fcntl.LOCK_EX)

    def __exit__(self, *exception) -> None:
        fcntl.flock(self.descriptor, fcntl.LOCK_UN)
        os.close(self.descriptor)
