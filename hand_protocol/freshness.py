# A freshness store beside a key file: SecOC freshness that never goes back across runs, crashes and processes.
"""FreshnessStore: each holder's freshness state, kept beside its key file.

AUTOSAR SecOC needs the freshness value of a key to be monotonic over the
key's lifetime; its single-counter Freshness Value Manager keeps the counter
in non-volatile memory. This store is that memory for every holder of one
key file (``KEYS.json`` -> ``KEYS.json.freshness``, mode 0600), a JSON object::

    {"sent": {"127": 4096, ...}, "accepted": {"127/1": 3001, ...}}

* ``sent``: per secured frame id, a value no sender of it has used and above
  every value one used. A sender *reserves* a block of :data:`RESERVE_BLOCK`
  values before it uses them (the mark moves on, the file is written), so a
  process killed at any moment has used less than its mark, and the next
  one starts above it: a crash skips up to one block forward, never back.
* ``accepted``: per secured frame id and receiving node, the last value a
  receiver accepted. It is written with each reservation and when the
  holder closes; after a crash it lags by less than one block.

Every write is a read-modify-write under an exclusive lock (``flock`` on
``KEYS.json.freshness.lock``) that keeps, per entry, the larger of the file's
value and the holder's: two processes that start together under one key
file (a controller and its finger bus, two controllers) reserve disjoint
blocks, and no write undoes another. The file is replaced atomically: written
to a temporary file, fsync'd, renamed over the old one, the folder fsync'd.
"""

from __future__ import annotations

import fcntl
import json
import os
from pathlib import Path
from typing import Mapping

#: Freshness values a sender reserves at once (per secured frame id).
RESERVE_BLOCK = 1024
#: The store's name beside its key file: ``KEYS.json`` + this.
SUFFIX = ".freshness"


class FreshnessStoreError(ValueError):
    """A freshness store that cannot be read or written (the message names its path)."""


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
