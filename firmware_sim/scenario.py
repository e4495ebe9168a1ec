# Scenarios: the grasp, actuator model, wrench schedule, events and faults of one simulated run.
"""Scenario files (JSON) for the finger bus.

Keys, all optional but the grasp:

* ``grasp``: a grasp file name (relative to the scenario) or an inline object
  in the format of ``paper_example.json`` (``contacts``, ``external_wrench``).
* ``actuator``: ``time_constant_s`` (first-order lag, s), ``force_limit_n``
  (N, per component), ``noise_n`` (standard deviation of measurement noise,
  N), ``response_delay_s`` (SYNC to contact state, s), ``fault_behaviour``:
  what a finger does after an ``emergency``, ``"hold"`` (default: keeps its
  force) or ``"limp"`` (its force decays to zero through the lag);
  ``fingers``: per finger (its 1-based index as a string) its own
  ``force_limit_n``, ``noise_n`` or ``fault_behaviour``, e.g. ``{"2":
  {"force_limit_n": 4.3}}``; the others keep the values above.
* ``heartbeat_period_s`` (s).
* ``wrench``: a list of segments ``{"at": s, "kind": "constant"|"step"|
  "ramp"|"sine", ...}`` (see :mod:`firmware_sim.wrench`); default: the
  grasp's external wrench, constant.
* ``events``: ``{"at": s, "kind": ..., "finger": 1-based index}`` and the
  kind's own keys: ``contact_change`` a ``contact`` (an object like the
  grasp's) and ``pages_lost`` (true: the change's geometry pages never reach
  the bus; the finger sends them again only when asked), ``dropout`` a ``duration`` (s, silent and holding its force),
  ``reboot`` none, ``emergency`` an optional ``code`` (EMCY error code);
  ``wrench_source_reboot`` (no ``finger``): the wrench source (node 9)
  resets, sends its boot-up heartbeat and waits pre-operational.
* ``faults``: rates in [0, 1] per sent frame for ``drop``, ``delay``,
  ``duplicate``, ``corrupt``, ``bad_crc``, ``wrong_dlc``, ``unknown_id``,
  ``noise_burst``, with ``delay_s``, ``burst_length`` and ``frames`` (which
  frame kinds they hit: ``state``, ``wrench``, ``heartbeat``, ``geometry``).
* ``bus_timing``: ``{"bitrate": bit/s}`` to release frames no faster than
  the bus carries them.
* ``watchdog``: each finger's watchdog over the controller
  (:mod:`firmware_sim.watchdog`): ``heartbeat_timeout_s`` (s without the
  controller's heartbeat, or ``"auto"``, the default: three of its periods,
  100 ms or its tick if longer), ``setpoint_timeout_s`` (s without a
  setpoint, or ``"auto"``, the default: five of the controller's ticks as
  the finger measures them, at least 20 ms), ``hold_s`` (s a tripped
  finger holds its force, default 0.5) and ``then`` (``"hold"``, the
  default, ``"ramp_down"`` or ``"open"``). It arms
  only when a controller shows itself (its heartbeat; its status frames and
  a setpoint taken), so a scenario driven without one never trips;
  ``null`` switches it off.
* ``attacks``: an attacker on the bus (:mod:`firmware_sim.attacker`), a
  list of ``{"at": s after the first setpoint it hears, "kind": "forged_setpoint"|"replayed_setpoint"|
  "forged_wrench"|"replay_log", "count": frames, "finger": 1-based index (setpoint
  kinds), "value": [normal, tangent1, tangent2] N (forged_setpoint) or
  [fx, fy, fz, tx, ty, tz] N, N m (forged_wrench), "log": a python-can log
  file (any can.LogReader format, relative to the scenario) of an earlier
  run, whose frames replay_log sends again at their times from ``at`` (count:
  at most that many of them, default all)}``.
* ``seed``: seeds noise and faults.
* ``name``, ``notes``: documentation.

An unknown key at any level is an error naming its path and the closest
known key (:mod:`hand_protocol.json_keys`).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import can

from hand_protocol.json_keys import CONTACT_KEYS, refuse_unknown_grasp_keys, refuse_unknown_keys

from .attacker import ATTACK_KINDS, Attack
from .errors import ScenarioError
from .watchdog import THEN_BEHAVIOURS, WatchdogConfig
from .wrench import WrenchSchedule

DEFAULT_SCENARIO = Path(__file__).resolve().parent / "scenarios" / "paper.json"
FRAME_KINDS = ("state", "wrench", "heartbeat", "geometry")
FAULT_KINDS = ("drop", "delay", "duplicate", "corrupt", "bad_crc", "wrong_dlc", "unknown_id", "noise_burst")
FAULT_BEHAVIOURS = ("hold", "limp")
SCENARIO_KEYS = ("grasp", "actuator", "heartbeat_period_s", "wrench", "events", "faults", "bus_timing", "watchdog",
                 "attacks", "seed", "name", "notes")
#: Each attack kind's own keys, besides at, kind and count.
ATTACK_KEYS = {"forged_setpoint": ("finger", "value"), "replayed_setpoint": ("finger",), "forged_wrench": ("value",),
               "replay_log": ("log",)}
#: Each event kind's own keys, besides at, kind and finger.
EVENT_KEYS = {"contact_change": ("contact", "pages_lost"), "dropout": ("duration",), "reboot": (), "emergency": ("code",),
              "wrench_source_reboot": ()}
#: Events of the wrench source (node 9), which name no finger.
WRENCH_SOURCE_EVENTS = ("wrench_source_reboot",)
FAULT_KEYS = (*FAULT_KINDS, "delay_s", "burst_length", "frames")
#: The actuator keys a finger may set for itself (``actuator.fingers``); the lag and the delay are the bus's.
FINGER_ACTUATOR_KEYS = ("force_limit_n", "noise_n", "fault_behaviour")


@dataclass(frozen=True)
class Contact:
    """position (m), unit normal/tangent1/tangent2, mu; tangent2 may be
    left-handed (tangent1 x tangent2 = -normal)."""

    position: tuple[float, float, float]
    normal: tuple[float, float, float]
    tangent1: tuple[float, float, float]
    tangent2: tuple[float, float, float]
    mu: float

    @property
    def left_handed(self) -> bool:
        (ax, ay, az), (bx, by, bz) = self.tangent1, self.tangent2
        cross = (ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx)
        return sum(c * n for c, n in zip(cross, self.normal)) < 0


@dataclass(frozen=True)
class Actuator:
    """time_constant_s: s; force_limit_n: N per component; noise_n: N;
    response_delay_s: s from SYNC to the contact state (0: at once);
    fault_behaviour: "hold" (a faulted finger keeps its force) or "limp"
    (it decays to zero through the lag)."""

    time_constant_s: float = 0.005
    force_limit_n: float = 30.0
    noise_n: float = 0.002
    response_delay_s: float = 0.0
    fault_behaviour: str = "hold"


@dataclass(frozen=True)
class Event:
    """A scheduled event at time ``at`` (s from start) on finger ``finger``
    (1-based; None for the wrench source's own); ``data`` holds the kind's
    own fields."""

    at: float
    kind: str
    finger: int | None
    data: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Faults:
    """Per-frame fault rates (0..1) and their parameters."""

    rates: dict = field(default_factory=dict)
    delay_s: float = 0.002
    burst_length: int = 5
    frames: tuple[str, ...] = ("state", "wrench")


@dataclass(frozen=True)
class Scenario:
    """One simulated run."""

    contacts: tuple[Contact, ...]
    external_wrench: tuple[float, ...]
    actuator: Actuator = Actuator()
    heartbeat_period_s: float = 0.1
    wrench: tuple[dict, ...] = ()
    events: tuple[Event, ...] = ()
    faults: Faults = Faults()
    bitrate: int | None = None
    seed: int = 0
    name: str = "scenario"
    watchdog: WatchdogConfig | None = WatchdogConfig()  # None: off
    attacks: tuple[Attack, ...] = ()
    finger_actuators: dict[int, Actuator] = field(default_factory=dict)  # 1-based finger -> its own actuator

    def actuator_of(self, finger: int) -> Actuator:
        """The actuator of finger ``finger`` (1-based): its own, else the scenario's."""
        return self.finger_actuators.get(finger, self.actuator)


def shipped_scenarios() -> list[str]:
    """Names of the scenarios shipped in ``firmware_sim/scenarios`` (the
    files with a ``grasp``; the grasp files beside them are not), sorted."""
    return sorted(path.stem for path in DEFAULT_SCENARIO.parent.glob("*.json")
                  if "grasp" in json.loads(path.read_text()))


def load_scenario(path: str | Path = DEFAULT_SCENARIO) -> Scenario:
    """Read and validate a scenario file, or a shipped scenario by name
    (``lift_hold_shake`` or ``lift_hold_shake.json``; an existing file wins);
    raises ScenarioError, naming the file, or for a name that is neither,
    listing the shipped ones."""
    text = str(path)
    path = Path(path)
    bundled = DEFAULT_SCENARIO.parent / (text if text.endswith(".json") else f"{text}.json")
    if not path.exists() and path.name == text:
        if bundled.stem not in shipped_scenarios():
            raise ScenarioError(f"{text!r}: neither a scenario file nor a shipped scenario name "
                                f"(shipped: {', '.join(shipped_scenarios())})")
        path = bundled
    try:
        data = json.loads(path.read_text())
    except OSError as error:
        raise ScenarioError(f"{path}: cannot read: {error.strerror}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise ScenarioError(f"{path}: not valid JSON: {error}") from None
    try:
        return scenario_from_dict(data, base=path.parent, name=path.stem)
    except ScenarioError as error:
        raise ScenarioError(f"{path}: {error}") from None


def scenario_from_dict(data: Any, base: Path = Path("."), name: str = "scenario") -> Scenario:
    """Validate a decoded scenario; grasp file names resolve against ``base``."""
    if not isinstance(data, dict):
        raise ScenarioError("scenario: must be a JSON object")
    refuse_unknown_keys(data, SCENARIO_KEYS, "", ScenarioError)
    grasp = data.get("grasp")
    if isinstance(grasp, str):
        try:
            grasp = json.loads((base / grasp).read_text())
        except OSError as error:
            raise ScenarioError(f"grasp: cannot read {grasp!r}: {error.strerror}") from None
        except (json.JSONDecodeError, UnicodeDecodeError) as error:
            raise ScenarioError(f"grasp: {grasp!r} is not valid JSON: {error}") from None
    if not isinstance(grasp, dict) or "contacts" not in grasp:
        raise ScenarioError("grasp: must be a grasp file name or an object with 'contacts'")
    refuse_unknown_grasp_keys(grasp, "grasp", ScenarioError)
    contacts = tuple(parse_contact(item, f"grasp.contacts[{index}]")
                     for index, item in enumerate(_list(grasp["contacts"], "grasp.contacts")))
    if not 1 <= len(contacts) <= 8:
        raise ScenarioError(f"grasp.contacts: 1 to 8 fingers, got {len(contacts)}")
    wrench = _vector(grasp.get("external_wrench", [0.0] * 6), "grasp.external_wrench", 6)
    actuator, finger_actuators = _actuators(data.get("actuator", {}), len(contacts))
    heartbeat = _positive(data.get("heartbeat_period_s", 0.1), "heartbeat_period_s")
    segments = tuple(_list(data.get("wrench", []), "wrench"))
    WrenchSchedule(segments, wrench)  # validates the segments
    events = tuple(_event(item, index, len(contacts)) for index, item in enumerate(_list(data.get("events", []), "events")))
    faults = _faults(data.get("faults", {}))
    timing = data.get("bus_timing")
    bitrate = None if timing is None else _bitrate(timing)
    watchdog = _watchdog(data["watchdog"]) if "watchdog" in data else WatchdogConfig()
    seed = data.get("seed", 0)
    if not isinstance(seed, int):
        raise ScenarioError(f"seed: must be an integer, got {seed!r}")
    attacks = tuple(_attack(item, index, len(contacts), base)
                    for index, item in enumerate(_list(data.get("attacks", []), "attacks")))
    return Scenario(contacts, wrench, actuator, heartbeat, segments, events, faults, bitrate, seed,
                    str(data.get("name", name)), watchdog, attacks, finger_actuators)


def parse_contact(raw: Any, field_name: str) -> Contact:
    """One contact object (position, normal, tangent1, tangent2, mu); mu may
    be 0, a frictionless contact, which a finger reports as it is (the
    controller refuses such a geometry)."""
    item = _dict(raw, field_name)
    vectors = {key: _vector(item.get(key), f"{field_name}.{key}", 3)
               for key in ("position", "normal", "tangent1", "tangent2")}
    mu = _non_negative(item.get("mu"), f"{field_name}.mu")
    for key in ("normal", "tangent1", "tangent2"):
        if abs(math.hypot(*vectors[key]) - 1.0) > 1e-6:
            raise ScenarioError(f"{field_name}.{key}: must be a unit vector")
    return Contact(vectors["position"], vectors["normal"], vectors["tangent1"], vectors["tangent2"], mu)


def _actuators(raw: Any, n_fingers: int) -> tuple[Actuator, dict[int, Actuator]]:
    """The scenario's actuator and the fingers' own (``actuator.fingers``)."""
    item = _dict(raw, "actuator")
    refuse_unknown_keys(item, [*(each.name for each in fields(Actuator)), "fingers"], "actuator", ScenarioError)
    actuator = _actuator(item, Actuator(), "actuator")
    own = {}
    for key, changes in _dict(item.get("fingers", {}), "actuator.fingers").items():
        finger = int(key) if key.isdecimal() else 0
        if not 1 <= finger <= n_fingers:
            raise ScenarioError(f"actuator.fingers: a key must be a finger 1..{n_fingers}, got {key!r}")
        field_name = f"actuator.fingers.{key}"
        refuse_unknown_keys(_dict(changes, field_name), FINGER_ACTUATOR_KEYS, field_name, ScenarioError)
        own[finger] = _actuator(changes, actuator, field_name)
    return actuator, own


def _actuator(item: dict, defaults: Actuator, field_name: str) -> Actuator:
    """The actuator of ``item``'s keys, the others from ``defaults``."""
    values = {}
    for key in ("time_constant_s", "force_limit_n", "noise_n", "response_delay_s"):
        value = item.get(key, getattr(defaults, key))
        values[key] = _positive(value, f"{field_name}.{key}") if key in ("time_constant_s", "force_limit_n") \
            else _non_negative(value, f"{field_name}.{key}")
    behaviour = item.get("fault_behaviour", defaults.fault_behaviour)
    if behaviour not in FAULT_BEHAVIOURS:
        raise ScenarioError(f"{field_name}.fault_behaviour: must be one of {FAULT_BEHAVIOURS}, got {behaviour!r}")
    return Actuator(**values, fault_behaviour=behaviour)


def _event(raw: Any, index: int, n_fingers: int) -> Event:
    field_name = f"events[{index}]"
    item = dict(_dict(raw, field_name))
    kind = item.pop("kind", None)
    if kind not in EVENT_KEYS:
        raise ScenarioError(f"{field_name}.kind: must be one of {tuple(EVENT_KEYS)}, got {kind!r}")
    with_finger = kind not in WRENCH_SOURCE_EVENTS
    refuse_unknown_keys(raw, ("at", "kind", *(("finger",) if with_finger else ()), *EVENT_KEYS[kind]), field_name,
                        ScenarioError)
    at = _non_negative(item.pop("at", None), f"{field_name}.at")
    finger = item.pop("finger", None)
    if with_finger and (not isinstance(finger, int) or not 1 <= finger <= n_fingers):
        raise ScenarioError(f"{field_name}.finger: must be 1..{n_fingers}, got {finger!r}")
    if kind == "contact_change":
        contact = _dict(item.get("contact"), f"{field_name}.contact")
        refuse_unknown_keys(contact, CONTACT_KEYS, f"{field_name}.contact", ScenarioError)
        parse_contact(contact, f"{field_name}.contact")
        if not isinstance(item.get("pages_lost", False), bool):
            raise ScenarioError(f"{field_name}.pages_lost: must be true or false, got {item['pages_lost']!r}")
    if kind == "dropout":
        _positive(item.get("duration"), f"{field_name}.duration")
    code = item.get("code", 0x1000)
    if kind == "emergency" and not (isinstance(code, int) and not isinstance(code, bool) and 0 <= code <= 0xFFFF):
        raise ScenarioError(f"{field_name}.code: must be an EMCY error code 0..65535, got {code!r}")
    return Event(at, kind, finger, item)


def _attack(raw: Any, index: int, n_fingers: int, base: Path) -> Attack:
    field_name = f"attacks[{index}]"
    item = _dict(raw, field_name)
    kind = item.get("kind")
    if kind not in ATTACK_KINDS:
        raise ScenarioError(f"{field_name}.kind: must be one of {ATTACK_KINDS}, got {kind!r}")
    refuse_unknown_keys(item, ("at", "kind", "count", *ATTACK_KEYS[kind]), field_name, ScenarioError)
    count = item.get("count", 1 if kind != "replay_log" else None)
    if kind == "replay_log" and count is None:
        pass  # every frame of the log
    elif not isinstance(count, int) or isinstance(count, bool) or count < 1:
        raise ScenarioError(f"{field_name}.count: must be an integer >= 1, got {count!r}")
    finger = item.get("finger")
    if "finger" in ATTACK_KEYS[kind] and (not isinstance(finger, int) or not 1 <= finger <= n_fingers):
        raise ScenarioError(f"{field_name}.finger: must be 1..{n_fingers}, got {finger!r}")
    value = ()
    if "value" in ATTACK_KEYS[kind]:
        value = _vector(item.get("value"), f"{field_name}.value", 3 if kind == "forged_setpoint" else 6)
    at = _non_negative(item.get("at"), f"{field_name}.at")
    if kind == "replay_log":
        frames = _logged_frames(item.get("log"), base, f"{field_name}.log")[:count]
        return Attack(at, kind, len(frames), frames=frames)
    return Attack(at, kind, count, finger, value)


def _logged_frames(raw: Any, base: Path, field_name: str) -> tuple[tuple[float, int, bytes], ...]:
    """(s from the log's first frame, frame id, data) of each standard data frame of a python-can log."""
    if not isinstance(raw, str) or not raw:
        raise ScenarioError(f"{field_name}: must be a log file name, got {raw!r}")
    path = base / raw
    try:
        frames = [frame for frame in can.LogReader(str(path))
                  if not (frame.is_error_frame or frame.is_remote_frame or frame.is_extended_id)]
    except Exception as error:  # python-can's readers raise what their format's parser raises
        raise ScenarioError(f"{field_name}: {path}: not a python-can log ({type(error).__name__}: {error})") from None
    if not frames:
        raise ScenarioError(f"{field_name}: {path}: no data frames")
    start = frames[0].timestamp
    return tuple((frame.timestamp - start, frame.arbitration_id, bytes(frame.data)) for frame in frames)


def _faults(raw: Any) -> Faults:
    item = _dict(raw, "faults")
    refuse_unknown_keys(item, FAULT_KEYS, "faults", ScenarioError)
    rates = {}
    for kind in FAULT_KINDS:
        rate = _non_negative(item.get(kind, 0.0), f"faults.{kind}")
        if rate > 1:
            raise ScenarioError(f"faults.{kind}: a rate must be <= 1, got {rate}")
        rates[kind] = rate
    delay = _non_negative(item.get("delay_s", 0.002), "faults.delay_s")
    burst = item.get("burst_length", 5)
    if not isinstance(burst, int) or burst < 1:
        raise ScenarioError(f"faults.burst_length: must be a positive integer, got {burst!r}")
    frames = tuple(_list(item.get("frames", ["state", "wrench"]), "faults.frames"))
    for kind in frames:
        if kind not in FRAME_KINDS:
            raise ScenarioError(f"faults.frames: unknown frame kind {kind!r}, expected {FRAME_KINDS}")
    return Faults(rates, delay, burst, frames)


def _watchdog(raw: Any) -> WatchdogConfig | None:
    """The ``watchdog`` object, or None for ``null`` (switched off)."""
    if raw is None:
        return None
    item = _dict(raw, "watchdog")
    refuse_unknown_keys(item, [each.name for each in fields(WatchdogConfig)], "watchdog", ScenarioError)
    defaults = WatchdogConfig()
    timeouts = []
    for key in ("heartbeat_timeout_s", "setpoint_timeout_s"):
        value = item.get(key, getattr(defaults, key))
        if value != "auto":
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                    or value <= 0:
                raise ScenarioError(f"watchdog.{key}: must be a number > 0 (s) or \"auto\", got {value!r}")
            value = float(value)
        timeouts.append(value)
    hold = _non_negative(item.get("hold_s", defaults.hold_s), "watchdog.hold_s")
    then = item.get("then", defaults.then)
    if then not in THEN_BEHAVIOURS:
        raise ScenarioError(f"watchdog.then: must be one of {THEN_BEHAVIOURS}, got {then!r}")
    return WatchdogConfig(*timeouts, hold, then)


def _bitrate(raw: Any) -> int:
    """bus_timing.bitrate in bit/s."""
    item = _dict(raw, "bus_timing")
    refuse_unknown_keys(item, ("bitrate",), "bus_timing", ScenarioError)
    return int(_positive(item.get("bitrate"), "bus_timing.bitrate"))


def _dict(raw: Any, field_name: str) -> dict:
    if not isinstance(raw, dict):
        raise ScenarioError(f"{field_name}: must be an object")
    return raw


def _list(raw: Any, field_name: str) -> list:
    if not isinstance(raw, list):
        raise ScenarioError(f"{field_name}: must be a list")
    return raw


def _number(raw: Any, field_name: str) -> float:
    if isinstance(raw, bool) or not isinstance(raw, (int, float)) or not math.isfinite(raw):
        raise ScenarioError(f"{field_name}: must be a finite number, got {raw!r}")
    return float(raw)


def _positive(raw: Any, field_name: str) -> float:
    value = _number(raw, field_name)
    if not value > 0:
        raise ScenarioError(f"{field_name}: must be > 0, got {value}")
    return value


def _non_negative(raw: Any, field_name: str) -> float:
    value = _number(raw, field_name)
    if value < 0:
        raise ScenarioError(f"{field_name}: must be >= 0, got {value}")
    return value


def _vector(raw: Any, field_name: str, length: int) -> tuple[float, ...]:
    if not isinstance(raw, list) or len(raw) != length:
        raise ScenarioError(f"{field_name}: must be a list of {length} numbers")
    return tuple(_number(value, f"{field_name}[{index}]") for index, value in enumerate(raw))
