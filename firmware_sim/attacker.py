# An attacker on the bus: a node without the links' keys that forges and replays force frames.
"""BusAttacker: the scenario's ``attacks``, played by a bus peer that is not a finger.

It listens to every frame and learns what a well-formed attack needs: the
E2E counter of each finger's setpoints (or SETPOINT_ALL's), the freshness
value's low bits of each secured message, the SYNC counter, and whether the
bus runs classic CAN, CAN FD or secured frames. It records the genuine
setpoint frames it hears. Attack frames go out right after a SYNC, one
per SYNC per attack, from ``at`` s after the first setpoint it heard (a
controller holding the object, however long its start-up took) until
``count`` are sent:

* ``forged_setpoint``: finger ``finger``'s setpoint ``value`` (N, contact
  frame) with the next E2E counter and a good CRC; on a secured bus with
  the next freshness value and a MAC under a key of its own (it has none
  of the links').
* ``replayed_setpoint``: a genuine setpoint frame for ``finger`` recorded
  earlier, sent again as it was (the oldest of those it holds first).
* ``forged_wrench``: the wrench ``value`` (N, N m) answering the SYNC just
  heard, before the wrench source does, as forged as the setpoints.
* ``replay_log``: every frame of an earlier run's log (``frames``), sent
  again as it was, each once the attacker hears a frame at or after its
  time in the log counted from ``at`` (a bus carries frames every tick, so
  the replay follows the log within one tick).

It does no bus I/O itself: :meth:`hear` takes a frame and returns the attack
frames to send then, which the simulator (in process) or ``python -m
firmware_sim attack`` (its own process) puts on the bus.
"""

from __future__ import annotations

from collections import Counter, deque
from dataclasses import dataclass

from hand_protocol import (AllSetpoints, DecodeError, ForceSetpoint, Sync, Wrench, WrenchForce, WrenchTorque,
                           decode, encode)
from hand_protocol.secoc import Keys, SecOC, layouts, secured_ids

#: Attack kinds of a scenario's ``attacks``.
ATTACK_KINDS = ("forged_setpoint", "replayed_setpoint", "forged_wrench", "replay_log")
#: Genuine setpoint frames kept per finger for replay.
RECORDED_FRAMES = 64


@dataclass(frozen=True)
class Attack:
    """One entry of ``attacks``: from ``at`` s after the first setpoint heard, ``count``
    frames of ``kind`` against ``finger`` (setpoint kinds), forging
    ``value`` (3 N for a setpoint; fx, fy, fz N and tx, ty, tz N m for a
    wrench); ``frames``: replay_log's (s from the log's first frame, frame
    id, data), ``count`` of them."""

    at: float
    kind: str
    count: int
    finger: int | None = None
    value: tuple[float, ...] = ()
    frames: tuple[tuple[float, int, bytes], ...] = ()


class BusAttacker:
    """The attacks of a scenario. ``hear(frame_id, data, is_fd, t)`` with
    ``t`` s from the start returns ``[(frame_id, data, kind), ...]`` to
    send; ``sent`` counts the attack frames by kind; ``started`` lists
    (t, kind, finger) of each attack's first frame."""

    def __init__(self, attacks: list[Attack] | tuple[Attack, ...]):
        self.attacks = list(attacks)
        self.sent: Counter = Counter()
        self.started: list[tuple[float, str, int | None]] = []
        self._left = [attack.count for attack in self.attacks]
        self._own = SecOC(Keys.ephemeral())  # its own keys: a MAC that looks right and is not
        self._counters: dict[int, int] = {}  # authentic frame id -> the last E2E counter heard
        self._freshness: dict[int, int] = {}  # secured frame id -> the low freshness bits last heard
        self._recorded: dict[int, deque] = {}  # finger -> genuine setpoint frames (id, data)
        self.secured = False
        self.fd = False
        self._origin: float | None = None  # t of the first setpoint heard

    def hear(self, frame_id: int, data: bytes, is_fd: bool, t: float) -> list[tuple[int, bytes, str]]:
        """Learn from a frame on the bus; after a SYNC, the attack frames due."""
        self.fd |= is_fd
        layout = layouts().get(frame_id)
        if layout is not None:
            self.secured = True
            self._freshness[frame_id] = data[layout.authentic_length] if len(data) == layout.length else 0
            authentic_id, authentic = SecOC.strip(frame_id, data)
        else:
            authentic_id, authentic = frame_id, bytes(data)
        try:
            message = decode(authentic_id, authentic)
        except DecodeError:
            return [] if self._origin is None else self._replayed(t)
        counter = getattr(message, "counter", None)
        if counter is not None:
            self._counters[authentic_id] = counter
        if isinstance(message, (ForceSetpoint, AllSetpoints)):
            if self._origin is None:
                self._origin = t
            nodes = [message.node] if isinstance(message, ForceSetpoint) else list(message.forces())
            for node in nodes:
                self._recorded.setdefault(node, deque(maxlen=RECORDED_FRAMES)).append((frame_id, bytes(data)))
        if self._origin is None:
            return []
        replayed = self._replayed(t)
        if not isinstance(message, Sync) or message.count is None:
            return replayed
        return replayed + self._due(message, t)

    def _replayed(self, t: float) -> list[tuple[int, bytes, str]]:
        """replay_log's frames whose time from ``at`` has come by ``t`` s."""
        frames = []
        for index, attack in enumerate(self.attacks):
            if attack.kind != "replay_log" or not self._left[index]:
                continue
            while self._left[index] and attack.frames[attack.count - self._left[index]][0] <= t - self._origin - attack.at:
                if self._left[index] == attack.count:
                    self.started.append((t, attack.kind, None))
                _, frame_id, data = attack.frames[attack.count - self._left[index]]
                self._left[index] -= 1
                self.sent[attack.kind] += 1
                frames.append((frame_id, data, attack.kind))
        return frames

    def _due(self, sync: Sync, t: float) -> list[tuple[int, bytes, str]]:
        frames = []
        for index, attack in enumerate(self.attacks):
            if t - self._origin < attack.at or not self._left[index] or attack.kind == "replay_log":
                continue
            made = self._frames(attack, sync)
            if made:
                if self._left[index] == attack.count:
                    self.started.append((t, attack.kind, attack.finger))
                self._left[index] -= 1
                self.sent[attack.kind] += 1
                frames += [(frame_id, data, attack.kind) for frame_id, data in made]
        return frames

    def _frames(self, attack: Attack, sync: Sync) -> list[tuple[int, bytes]]:
        if attack.kind == "replayed_setpoint":
            recorded = self._recorded.get(attack.finger)
            return [recorded.popleft()] if recorded else []
        if attack.kind == "forged_setpoint":
            if self.fd and not self.secured:
                all_id = encode(AllSetpoints.of(0, {}))[0]
                message = AllSetpoints.of((self._counters.get(all_id, 0) + 1) % 256, {attack.finger: attack.value})
            else:
                plain_id = encode(ForceSetpoint(attack.finger, 0, 0.0, 0.0, 0.0))[0]
                message = ForceSetpoint(attack.finger, (self._counters.get(plain_id, 0) + 1) % 16, *attack.value)
            return [self._forged(*encode(message))]
        if self.fd:
            return [self._forged(*encode(Wrench(sync.count, *attack.value)))]
        counter = sync.answer_counter(0)
        return [encode(WrenchForce(counter, *attack.value[:3])), encode(WrenchTorque(counter, *attack.value[3:]))]

    def _forged(self, frame_id: int, data: bytes) -> tuple[int, bytes]:
        """The frame as the bus carries it: on a secured bus the secured
        message, at the next freshness value heard, with its own MACs."""
        secured_id = secured_ids().get(frame_id)
        if not self.secured or secured_id is None:
            return frame_id, data
        return self._own.seal(frame_id, data, (self._freshness.get(secured_id, 0) + 1) % 256)
