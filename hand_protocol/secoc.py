# AUTOSAR SecOC-style authentication of CAN FD frames: truncated AES-128 CMAC and freshness per link; no bus I/O.
"""Secured frames: an authentic frame, a truncated freshness value and MACs.

With ``--auth`` the frames that command or measure forces, and the
geometry pages and EMCYs that decide how the controller plans them, travel
as the DBC's ``*_SECURED`` CAN FD messages (attribute ``SecOCAuthenticId``: the
frame id of the authentic message they carry). A secured payload is

    authentic payload | freshness value, low 8 bits | MAC slot(s) | zero padding

and each MAC is AES-128 CMAC (``cryptography``'s) over

    SecOCDataId (2 bytes, big-endian) | authentic payload | full freshness value (8 bytes, big-endian)

truncated to its first 4 bytes (32 bits), as SecOC truncates. So cantools
still decodes every signal of a secured message: the authentic ones where
they are in the authentic message, then ``FreshnessValue`` and ``Mac`` (or
``Mac_n``).

Keys are per link, not per group: node n (fingers 1-8, the wrench source 9)
shares one 128-bit key with the controller, and nobody else holds it. A
frame between the controller and node n carries one MAC under that key. A
frame the controller broadcasts (SYNC, NMT) carries one MAC per receiver,
``Mac_n`` under node n's key, and each receiver checks its own. CMAC is
symmetric: whoever can check a MAC can make one, so a "verification key"
shared by all fingers would let any finger forge the controller's frames;
per-link keys are what keep a finger from forging another finger's
setpoints or the controller's SYNC and NMT.

Freshness: each secured message has one 64-bit counter at its sender,
which starts at 0 and counts every frame sent (the first carries 1). A
receiver keeps the last value it accepted per secured message (and, for a
broadcast, per receiving node) and rebuilds the full value from the 8 bits
in the frame as the smallest value above the last accepted one with those
low bits. When the MAC does not verify there, the next ``resync_epochs`` - 1
epochs of 256 are tried (a receiver that missed up to 256 *
``resync_epochs`` frames still follows; every candidate is newer than the
last accepted, so none lets an old frame in). A frame whose MAC verifies
only one epoch back, at a value not newer than the last accepted, is a
replayed or delayed frame: ``stale_freshness``. Anything else:
``bad_mac``. A refused frame changes no state.

The freshness never goes back for a key file's keys: :func:`load_key_file`
gives them their freshness store (:mod:`hand_protocol.freshness`, beside the
file), from which a holder's senders start above every value used before
(they reserve blocks ahead, so a crash skips forward) and its receivers at
the last values accepted. A restarted controller, finger bus or wrench
source is then within the receivers' look-ahead, and a frame recorded in an
earlier run under the same keys is old. Ephemeral keys (``demo --auth``'s
default) need no store: nobody else holds them, and each run's are new.
The simulator keeps its nodes' counters across a simulated reboot too.
"""

from __future__ import annotations

import json
import os
import re
import stat
from collections import Counter
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Iterable, Mapping

from cryptography.hazmat.primitives.ciphers import algorithms
from cryptography.hazmat.primitives.cmac import CMAC

from .freshness import RESERVE_BLOCK, Freshness, FreshnessStore, FreshnessStoreError
from .database import MAX_FINGERS, WRENCH_NODE, database, secoc_authentic_id, secoc_data_id
from .errors import DecodeError, EncodeError, LengthError

#: Bytes of each truncated MAC (32 bits).
MAC_BYTES = 4
#: Bits of the freshness value that travel in the frame.
FRESHNESS_BITS = 8
#: Epochs of 2**FRESHNESS_BITS frames a receiver looks ahead before it refuses a frame.
RESYNC_EPOCHS = 16
#: A restart skips less than 1.5 reserved blocks (one is reserved ahead), its receivers lag less than one:
#: together within the look-ahead.
assert 5 * RESERVE_BLOCK // 2 < RESYNC_EPOCHS << FRESHNESS_BITS
#: Bytes of an AES-128 key.
KEY_BYTES = 16
#: Nodes that share a key with the controller: fingers 1-8 and the wrench source.
KEYED_NODES = (*range(1, MAX_FINGERS + 1), WRENCH_NODE)
#: The other messages that carry forces: with authentication they are never
#: sent (setpoints go per finger, secured; the wrench whole, secured) and
#: always refused as ``unauthenticated``.
REFUSED_PLAIN = ("SETPOINT_ALL", "WRENCH_FORCE", "WRENCH_TORQUE")
#: The EMCY error code (CiA 301's device-specific range) a node sends once
#: per burst of refused frames; its ErrorDetail is the refused frame's id.
AUTH_EMCY_CODE = 0xFF10
#: A node's refusals less than this apart (s) are one burst: one EMCY.
AUTH_BURST_S = 0.5
#: Decode error counter names of the refusals (the controller's report and fault bit).
AUTH_ERRORS = ("bad_mac", "stale_freshness", "unauthenticated", "impersonated")


class AuthError(DecodeError):
    """A secured frame refused, or an authentic one that should have come
    secured. kind: ``bad_mac`` (the MAC does not verify at any acceptable
    freshness), ``stale_freshness`` (it verifies at a value not newer than
    the last accepted: replayed or delayed), ``unauthenticated`` (the plain
    frame of a message that travels secured), ``no_key`` (no key for the
    link)."""

    def __init__(self, frame_id: int | None, kind: str, detail: str):
        super().__init__(frame_id, f"{kind}: {detail}")
        self.kind = kind


class KeyFileError(ValueError):
    """A key file refused: its permissions, its JSON or its keys (the message names the path, never a key)."""


def node_name(node: int) -> str:
    """The DBC node name of a keyed node (``FINGER_n``, ``WRENCH_SOURCE``)."""
    return "WRENCH_SOURCE" if node == WRENCH_NODE else f"FINGER_{node}"


def _node_of(name: str) -> int | None:
    if name == "WRENCH_SOURCE":
        return WRENCH_NODE
    match = re.fullmatch(r"FINGER_([1-8])", name)
    return int(match.group(1)) if match else None


class Keys:
    """Node -> 128-bit key. Its repr and str name the nodes only. ``source``:
    the key file they came from (None: ephemeral keys), beside which their
    freshness store is."""

    def __init__(self, keys: Mapping[int, bytes], source: str | os.PathLike | None = None):
        for node, key in keys.items():
            if node not in KEYED_NODES or len(key) != KEY_BYTES:
                raise ValueError(f"a key is {KEY_BYTES} bytes for a node in {KEYED_NODES}; got node {node}")
        self._keys = dict(keys)
        self.source = None if source is None else Path(source)

    @property
    def store(self) -> FreshnessStore | None:
        """The freshness store of their key file (None for ephemeral keys)."""
        return None if self.source is None else FreshnessStore.beside(self.source)

    @classmethod
    def ephemeral(cls, nodes: Iterable[int] = KEYED_NODES) -> "Keys":
        """Fresh random keys, in memory only (``demo --auth``)."""
        return cls({node: os.urandom(KEY_BYTES) for node in nodes})

    def only(self, nodes: Iterable[int]) -> "Keys":
        """The keys of ``nodes`` (those this holder has)."""
        return Keys({node: self._keys[node] for node in nodes if node in self._keys}, self.source)

    def nodes(self) -> list[int]:
        return sorted(self._keys)

    def key(self, node: int) -> bytes:
        return self._keys[node]

    def missing(self, nodes: Iterable[int]) -> list[int]:
        """Of ``nodes``, those without a key."""
        return [node for node in nodes if node not in self._keys]

    def __repr__(self) -> str:
        return f"Keys(nodes={[node_name(node) for node in self.nodes()]})"

    __str__ = __repr__


def load_key_file(path: str | os.PathLike) -> Keys:
    """The keys of a JSON key file ``{"FINGER_1": "<32 hex digits>", ...,
    "WRENCH_SOURCE": "..."}``, with the freshness store beside it. Refused
    with KeyFileError, as ssh refuses a private key, when group or others may
    read or write it, when it is not such a map, and when its store cannot
    be read; no message contains a key."""
    path = Path(path)
    try:
        mode = path.stat().st_mode
        if mode & (stat.S_IRWXG | stat.S_IRWXO):
            raise KeyFileError(f"{path}: permissions {stat.S_IMODE(mode):04o} are too open: group and others "
                               "must have no access (chmod 600)")
        text = path.read_text()
    except OSError as error:
        raise KeyFileError(f"{path}: {error.strerror or error}") from None
    try:
        document = json.loads(text)
    except ValueError:
        raise KeyFileError(f"{path}: not JSON") from None
    if not isinstance(document, dict) or not document:
        raise KeyFileError(f"{path}: expected a JSON object of node name to key")
    keys = {}
    for name, value in document.items():
        node = _node_of(name)
        if node is None:
            raise KeyFileError(f"{path}: {name!r} is not a keyed node (FINGER_1..FINGER_8, WRENCH_SOURCE)")
        if not isinstance(value, str) or not re.fullmatch(r"[0-9a-fA-F]{32}", value):
            raise KeyFileError(f"{path}: the key of {name} is not 32 hex digits (128 bits)")
        keys[node] = bytes.fromhex(value)
    try:
        FreshnessStore.beside(path).load()
    except FreshnessStoreError as error:
        raise KeyFileError(str(error)) from None
    return Keys(keys, path)


def write_key_file(path: str | os.PathLike, keys: Keys) -> None:
    """Write ``keys`` as a key file only its owner may read (mode 0600)."""
    descriptor = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(descriptor, "w") as file:
        json.dump({node_name(node): keys.key(node).hex() for node in keys.nodes()}, file, indent=2)


@dataclass(frozen=True)
class SecuredLayout:
    """One secured message: its id, the authentic message's id and length,
    its own length, its MAC data id, and the node of each MAC slot (one
    slot: the link's node; a broadcast: every keyed node)."""

    name: str
    secured_id: int
    authentic_id: int
    authentic_length: int
    length: int
    data_id: int
    slots: tuple[int, ...]

    def mac_offset(self, slot: int) -> int:
        """Byte offset of MAC slot ``slot`` (0, 1, ...)."""
        return self.authentic_length + 1 + MAC_BYTES * slot


def _link_node(name: str) -> int:
    return WRENCH_NODE if name.startswith("WRENCH") else int(name.split("_")[1])


@lru_cache(maxsize=1)
def layouts() -> dict[int, SecuredLayout]:
    """Secured frame id -> layout, from the DBC."""
    found = {}
    for message in database().messages:
        authentic_id = secoc_authentic_id(message)
        if authentic_id is None:
            continue
        authentic = database().get_message_by_frame_id(authentic_id)
        macs = [signal.name for signal in message.signals if signal.name.startswith("Mac")]
        slots = tuple(int(name.split("_")[1]) for name in macs) if macs != ["Mac"] else (_link_node(message.name),)
        found[message.frame_id] = SecuredLayout(message.name, message.frame_id, authentic_id, authentic.length,
                                                message.length, secoc_data_id(message), slots)
    return found


@lru_cache(maxsize=1)
def secured_ids() -> dict[int, int]:
    """Authentic frame id -> the id of the secured message that carries it."""
    return {layout.authentic_id: layout.secured_id for layout in layouts().values()}


@lru_cache(maxsize=1)
def controller_secured_ids() -> frozenset[int]:
    """The secured messages the controller sends (SYNC, NMT, setpoints)."""
    return frozenset(secured_id for secured_id in layouts()
                     if "CONTROLLER" in database().get_message_by_frame_id(secured_id).senders)


@lru_cache(maxsize=None)
def _same_senders(secured_id: int) -> frozenset[int]:
    """The secured messages whose DBC senders are ``secured_id``'s."""
    senders = set(database().get_message_by_frame_id(secured_id).senders)
    return frozenset(each for each in layouts() if set(database().get_message_by_frame_id(each).senders) == senders)


@lru_cache(maxsize=1)
def refused_plain_ids() -> frozenset[int]:
    """Frame ids refused as ``unauthenticated`` when frames travel secured:
    the authentic messages of the secured ones, and :data:`REFUSED_PLAIN`."""
    return frozenset(secured_ids()) | {database().get_message_by_name(name).frame_id for name in REFUSED_PLAIN}


class SecOC:
    """The authentication of one holder of ``keys`` (a process: the
    controller with every link's key, the simulator with its nodes').

    protect() turns an outgoing authentic frame into its secured frame;
    verify() turns a received secured frame back into its authentic frame
    or raises AuthError. ``counts`` has protected, verified and each refusal
    kind; ``freshness`` holds the values (:class:`~hand_protocol.freshness.Freshness`). ``persistent``: keep the
    freshness in the keys' store (False: in memory only, as for a log
    replayed, whose values are the run's, not the store's); :meth:`close`
    saves the values accepted.
    """

    def __init__(self, keys: Keys, resync_epochs: int = RESYNC_EPOCHS, persistent: bool = True,
                 first_resync_epochs: int | None = None):
        if not 1 <= resync_epochs <= 256:
            raise ValueError(f"resync_epochs must be in 1..256, got {resync_epochs}")
        if first_resync_epochs is not None and first_resync_epochs < 1:
            raise ValueError(f"first_resync_epochs must be at least 1, got {first_resync_epochs}")
        self.resync_epochs = resync_epochs
        #: The look-ahead (epochs) for a link's first frame, before any value was accepted on it: a log
        #: replayed from freshness 0 finds where its run started (``resync_epochs`` when None).
        self.first_resync_epochs = resync_epochs if first_resync_epochs is None else first_resync_epochs
        self._macs = {node: CMAC(algorithms.AES(keys.key(node))) for node in keys.nodes()}
        self.freshness = Freshness(keys.store if persistent else None)
        self.counts: Counter = Counter()

    def close(self) -> None:
        """Keep the last values accepted in the freshness store (none: nothing to do); safe twice."""
        self.freshness.close()

    def nodes(self) -> list[int]:
        """The nodes whose key this holder has."""
        return sorted(self._macs)

    @staticmethod
    def is_secured(frame_id: int) -> bool:
        """Whether ``frame_id`` is a secured message's."""
        return frame_id in layouts()

    def mac(self, node: int, layout: SecuredLayout, authentic: bytes, freshness: int) -> bytes:
        """The truncated MAC of ``authentic`` at ``freshness`` under node ``node``'s key."""
        cmac = self._macs[node].copy()
        cmac.update(layout.data_id.to_bytes(2, "big") + authentic + freshness.to_bytes(8, "big"))
        return cmac.finalize()[:MAC_BYTES]

    def protect(self, frame_id: int, data: bytes) -> tuple[int, bytes]:
        """The secured frame of authentic ``(frame_id, data)``, at the next
        freshness value of its message; a frame that does not travel secured
        comes back as it is. Broadcast slots of nodes without a key stay 0;
        EncodeError when this holder has no key for any slot."""
        secured_id = secured_ids().get(frame_id)
        if secured_id is None:
            return frame_id, data
        try:
            freshness = self.freshness.next_sent(secured_id, self._sent_together(secured_id))
        except FreshnessStoreError as error:  # no value that is sure to be new: nothing is sent
            raise EncodeError(frame_id, f"freshness: {error}") from None
        frame = self.seal(frame_id, data, freshness)
        self.counts["protected"] += 1
        return frame

    def _sent_together(self, secured_id: int) -> frozenset[int]:
        """The secured ids of ``secured_id``'s DBC senders that this holder has a key for."""
        return frozenset(each for each in _same_senders(secured_id)
                         if any(node in self._macs for node in layouts()[each].slots))

    def seal(self, frame_id: int, data: bytes, freshness: int) -> tuple[int, bytes]:
        """The secured frame of authentic ``(frame_id, data)`` (a message
        that travels secured) at ``freshness``, without counting it as sent:
        :meth:`protect`'s payload, for a holder that picks the freshness."""
        layout = layouts()[secured_ids()[frame_id]]
        if not any(node in self._macs for node in layout.slots):
            raise EncodeError(frame_id, f"{layout.name}: no key for {', '.join(map(node_name, layout.slots))}")
        authentic = bytes(data).ljust(layout.authentic_length, b"\0")
        macs = b"".join(self.mac(node, layout, authentic, freshness) if node in self._macs else bytes(MAC_BYTES)
                        for node in layout.slots)
        payload = authentic + bytes([freshness & 0xFF]) + macs
        return layout.secured_id, payload.ljust(layout.length, b"\0")

    def verify(self, frame_id: int, data: bytes, node: int | None = None) -> tuple[int, bytes]:
        """The authentic ``(frame_id, data)`` of a received secured frame,
        checked with node ``node``'s slot and key (default: the link's node
        of a one-slot message); raises LengthError or AuthError (counted)
        and changes nothing then. A plain frame of a secured message raises
        AuthError ``unauthenticated``; any other frame comes back as it is."""
        layout = layouts().get(frame_id)
        if layout is None:
            if frame_id in refused_plain_ids():
                return self._refuse(frame_id, "unauthenticated", "this message travels secured")
            return frame_id, data
        node = layout.slots[0] if node is None else node
        if node not in layout.slots or node not in self._macs:
            return self._refuse(frame_id, "no_key", f"{layout.name}: no key for {node_name(node)} here")
        if len(data) != layout.length:
            self.counts["bad_length"] += 1
            raise LengthError(frame_id, f"{layout.name}: {len(data)} data bytes, expected {layout.length}")
        authentic = bytes(data[:layout.authentic_length])
        start = layout.mac_offset(layout.slots.index(node))
        received = bytes(data[start:start + MAC_BYTES])
        low = data[layout.authentic_length]
        accepted = self.freshness.accepted.get((frame_id, node))
        last = accepted or 0
        epoch = 1 << FRESHNESS_BITS
        candidate = (last & ~(epoch - 1)) | low
        if candidate <= last:
            candidate += epoch
        look_ahead = self.resync_epochs if accepted is not None else self.first_resync_epochs
        for _ in range(look_ahead):
            if self.mac(node, layout, authentic, candidate) == received:
                self.freshness.accept((frame_id, node), candidate)
                self.counts["verified"] += 1
                return layout.authentic_id, authentic
            candidate += epoch
        older = candidate - (look_ahead + 1) * epoch
        if older > 0 and self.mac(node, layout, authentic, older) == received:
            return self._refuse(frame_id, "stale_freshness", f"{layout.name}: freshness {older} is not newer "
                                                             f"than {last}, the last accepted")
        return self._refuse(frame_id, "bad_mac", f"{layout.name}: the MAC of {node_name(node)} does not verify")

    def impersonated(self, frame_id: int) -> None:
        """Refuse a secured frame that only this holder sends, received from
        the bus: another node sent it (AuthError ``impersonated``)."""
        self._refuse(frame_id, "impersonated", f"{layouts()[frame_id].name}: sent by another node than its sender")

    @staticmethod
    def strip(frame_id: int, data: bytes) -> tuple[int, bytes]:
        """The authentic frame inside a secured one, unverified (a log
        replayed: its MACs were checked when it was live)."""
        layout = layouts().get(frame_id)
        if layout is None or len(data) != layout.length:
            return frame_id, data
        return layout.authentic_id, bytes(data[:layout.authentic_length])

    def _refuse(self, frame_id: int, kind: str, detail: str):
        self.counts[kind] += 1
        raise AuthError(frame_id, kind, detail)
