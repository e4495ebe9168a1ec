# Scenarios: the grasp, actuator model, wrench schedule, events and faults of one simulated run.
"""Scenario files (JSON) for the finger bus.

Keys, all optional but the grasp:

* ``grasp``: a grasp file name (relative to the scenario) or an inline object
  in the format of ``paper_example.json`` (``contacts``, ``external_wrench``).
* ``actuator``: ``time_constant_s`` (first-order lag, s), ``force_limit_n``
  (N, per component), ``noise_n`` (standard deviation of measurement noise,
  N), ``response_delay_s`` (SYNC to contact state, s).
* ``heartbeat_period_s`` (s).
* ``wrench``: a list of segments ``{"at": s, "kind": "constant"|"step"|
  "ramp"|"sine", ...}`` (see :mod:`firmware_sim.wrench`); default: the
  grasp's external wrench, constant.
* ``events``: ``{"at": s, "kind": "contact_change"|"dropout"|"reboot"|
  "emergency", "finger": 1-based index, ...}``.
* ``faults``: rates in [0, 1] per sent frame for ``drop``, ``delay``,
  ``duplicate``, ``corrupt``, ``bad_crc``, ``wrong_dlc``, ``unknown_id``,
  ``noise_burst``, with ``delay_s``, ``burst_length`` and ``frames`` (which
  frame kinds they hit: ``state``, ``wrench``, ``heartbeat``, ``geometry``).
* ``bus_timing``: ``{"bitrate": bit/s}`` to release frames no faster than
  the bus carries them.
* ``seed``: seeds noise and faults.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .errors import ScenarioError
from .wrench import WrenchSchedule

DEFAULT_SCENARIO = Path(__file__).resolve().parent / "scenarios" / "paper.json"
FRAME_KINDS = ("state", "wrench", "heartbeat", "geometry")
FAULT_KINDS = ("drop", "delay", "duplicate", "corrupt", "bad_crc", "wrong_dlc", "unknown_id", "noise_burst")
EVENT_KINDS = ("contact_change", "dropout", "reboot", "emergency")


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
    response_delay_s: s from SYNC to the contact state (0: at once)."""

    time_constant_s: float = 0.005
    force_limit_n: float = 30.0
    noise_n: float = 0.002
    response_delay_s: float = 0.0


@dataclass(frozen=True)
class Event:
    """A scheduled event at time ``at`` (s from start) on finger ``finger``
    (1-based); ``data`` holds the kind's own fields."""

    at: float
    kind: str
    finger: int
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


def load_scenario(path: str | Path = DEFAULT_SCENARIO) -> Scenario:
    """Read and validate a scenario file, or a bundled scenario by name
    (e.g. "lift_hold_shake"); raises ScenarioError."""
    path = Path(path)
    bundled = DEFAULT_SCENARIO.parent / f"{path}.json"
    if not path.exists() and path.suffix == "" and bundled.exists():
        path = bundled
    try:
        data = json.loads(path.read_text())
    except OSError as error:
        raise ScenarioError(f"{path}: cannot read: {error.strerror}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as error:
        raise ScenarioError(f"{path}: not valid JSON: {error}") from None
    return scenario_from_dict(data, base=path.parent, name=path.stem)


def scenario_from_dict(data: Any, base: Path = Path("."), name: str = "scenario") -> Scenario:
    """Validate a decoded scenario; grasp file names resolve against ``base``."""
    if not isinstance(data, dict):
        raise ScenarioError("scenario: must be a JSON object")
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
    contacts = tuple(parse_contact(item, f"grasp.contacts[{index}]")
                     for index, item in enumerate(_list(grasp["contacts"], "grasp.contacts")))
    if not 1 <= len(contacts) <= 8:
        raise ScenarioError(f"grasp.contacts: 1 to 8 fingers, got {len(contacts)}")
    wrench = _vector(grasp.get("external_wrench", [0.0] * 6), "grasp.external_wrench", 6)
    actuator = _actuator(data.get("actuator", {}))
    heartbeat = _positive(data.get("heartbeat_period_s", 0.1), "heartbeat_period_s")
    segments = tuple(_list(data.get("wrench", []), "wrench"))
    WrenchSchedule(segments, wrench)  # validates the segments
    events = tuple(_event(item, index, len(contacts)) for index, item in enumerate(_list(data.get("events", []), "events")))
    faults = _faults(data.get("faults", {}))
    timing = data.get("bus_timing")
    bitrate = None if timing is None else int(_positive(_dict(timing, "bus_timing").get("bitrate"), "bus_timing.bitrate"))
    seed = data.get("seed", 0)
    if not isinstance(seed, int):
        raise ScenarioError(f"seed: must be an integer, got {seed!r}")
    return Scenario(contacts, wrench, actuator, heartbeat, segments, events, faults, bitrate, seed,
                    str(data.get("name", name)))


def parse_contact(raw: Any, field_name: str) -> Contact:
    """One contact object (position, normal, tangent1, tangent2, mu)."""
    item = _dict(raw, field_name)
    vectors = {key: _vector(item.get(key), f"{field_name}.{key}", 3)
               for key in ("position", "normal", "tangent1", "tangent2")}
    mu = _positive(item.get("mu"), f"{field_name}.mu")
    for key in ("normal", "tangent1", "tangent2"):
        if abs(math.hypot(*vectors[key]) - 1.0) > 1e-6:
            raise ScenarioError(f"{field_name}.{key}: must be a unit vector")
    return Contact(vectors["position"], vectors["normal"], vectors["tangent1"], vectors["tangent2"], mu)


def _actuator(raw: Any) -> Actuator:
    item = _dict(raw, "actuator")
    defaults = Actuator()
    values = {}
    for key in ("time_constant_s", "force_limit_n", "noise_n", "response_delay_s"):
        value = item.get(key, getattr(defaults, key))
        values[key] = _positive(value, f"actuator.{key}") if key in ("time_constant_s", "force_limit_n") \
            else _non_negative(value, f"actuator.{key}")
    return Actuator(**values)


def _event(raw: Any, index: int, n_fingers: int) -> Event:
    item = dict(_dict(raw, f"events[{index}]"))
    at = _non_negative(item.pop("at", None), f"events[{index}].at")
    kind = item.pop("kind", None)
    if kind not in EVENT_KINDS:
        raise ScenarioError(f"events[{index}].kind: must be one of {EVENT_KINDS}, got {kind!r}")
    finger = item.pop("finger", None)
    if not isinstance(finger, int) or not 1 <= finger <= n_fingers:
        raise ScenarioError(f"events[{index}].finger: must be 1..{n_fingers}, got {finger!r}")
    if kind == "contact_change":
        parse_contact(item.get("contact"), f"events[{index}].contact")
    if kind == "dropout":
        _positive(item.get("duration"), f"events[{index}].duration")
    return Event(at, kind, finger, item)


def _faults(raw: Any) -> Faults:
    item = dict(_dict(raw, "faults"))
    rates = {}
    for kind in FAULT_KINDS:
        rate = _non_negative(item.pop(kind, 0.0), f"faults.{kind}")
        if rate > 1:
            raise ScenarioError(f"faults.{kind}: a rate must be <= 1, got {rate}")
        rates[kind] = rate
    delay = _non_negative(item.pop("delay_s", 0.002), "faults.delay_s")
    burst = item.pop("burst_length", 5)
    if not isinstance(burst, int) or burst < 1:
        raise ScenarioError(f"faults.burst_length: must be a positive integer, got {burst!r}")
    frames = tuple(_list(item.pop("frames", ["state", "wrench"]), "faults.frames"))
    for kind in frames:
        if kind not in FRAME_KINDS:
            raise ScenarioError(f"faults.frames: unknown frame kind {kind!r}, expected {FRAME_KINDS}")
    if item:
        raise ScenarioError(f"faults: unknown keys {sorted(item)}")
    return Faults(rates, delay, burst, frames)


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
