# The wrench source's schedule: f_ext over time from constant, step, ramp and sine segments.
"""External wrench f_ext(t) (6,), N and N m, from a list of segments.

Each segment starts at ``at`` (s) and lasts until the next one starts:

* ``constant`` / ``step``: ``value`` (6 numbers) from ``at`` on;
* ``ramp``: from the wrench held when it starts to ``to`` over ``duration``
  s, then holds ``to``;
* ``sine``: ``amplitude`` (6) times sin(2 pi ``frequency_hz`` (t - at)) on
  top of the held wrench, for ``duration`` s (default: until the next
  segment).

Before the first segment the wrench is the grasp's external wrench. A key
a segment's kind does not read is an error.
"""

from __future__ import annotations

import math
from typing import Sequence

from hand_protocol.json_keys import refuse_unknown_keys

from .errors import ScenarioError

#: Each segment kind's own keys, besides at and kind.
KIND_KEYS = {"constant": ("value",), "step": ("value",), "ramp": ("to", "duration"),
             "sine": ("amplitude", "frequency_hz", "duration")}


def _six(raw, field: str) -> tuple[float, ...]:
    if not isinstance(raw, list) or len(raw) != 6 or not all(
            isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) for v in raw):
        raise ScenarioError(f"{field}: must be a list of 6 finite numbers")
    return tuple(float(v) for v in raw)


def _seconds(raw, field: str, default: float | None = None) -> float | None:
    if raw is None:
        return default
    if isinstance(raw, bool) or not isinstance(raw, (int, float)) or not math.isfinite(raw) or raw < 0:
        raise ScenarioError(f"{field}: must be a number >= 0, got {raw!r}")
    return float(raw)


class WrenchSchedule:
    """segments: scenario segment objects; base: (6,) wrench before them."""

    def __init__(self, segments: Sequence[dict], base: Sequence[float]):
        parsed = []
        for index, segment in enumerate(segments):
            field = f"wrench[{index}]"
            if not isinstance(segment, dict) or segment.get("kind") not in KIND_KEYS:
                raise ScenarioError(f"{field}.kind: must be one of {tuple(KIND_KEYS)}")
            kind = segment["kind"]
            refuse_unknown_keys(segment, ("at", "kind", *KIND_KEYS[kind]), field, ScenarioError)
            at = _seconds(segment.get("at"), f"{field}.at")
            if at is None:
                raise ScenarioError(f"{field}.at: required")
            if kind in ("constant", "step"):
                parsed.append((at, kind, _six(segment.get("value"), f"{field}.value"), None, None))
            elif kind == "ramp":
                duration = _seconds(segment.get("duration"), f"{field}.duration")
                if not duration:
                    raise ScenarioError(f"{field}.duration: a ramp needs a duration > 0")
                parsed.append((at, kind, _six(segment.get("to"), f"{field}.to"), duration, None))
            else:
                frequency = _seconds(segment.get("frequency_hz"), f"{field}.frequency_hz")
                if not frequency:
                    raise ScenarioError(f"{field}.frequency_hz: must be > 0")
                parsed.append((at, kind, _six(segment.get("amplitude"), f"{field}.amplitude"),
                               _seconds(segment.get("duration"), f"{field}.duration", math.inf), frequency))
        self.segments = sorted(parsed, key=lambda item: item[0])
        self.base = tuple(float(v) for v in base)

    def step_times(self) -> list[float]:
        """When (s from the start) a ``step`` segment changes the load at once."""
        return [start for start, kind, *_ in self.segments if kind == "step" and start > 0]

    def at(self, time_s: float) -> tuple[float, ...]:
        """f_ext at ``time_s`` s from the start."""
        held = self.base
        offset = (0.0,) * 6
        for index, (start, kind, values, duration, frequency) in enumerate(self.segments):
            if start > time_s:
                break
            following = self.segments[index + 1][0] if index + 1 < len(self.segments) else math.inf
            until = min(time_s, following)
            offset = (0.0,) * 6
            if kind in ("constant", "step"):
                held = values
            elif kind == "ramp":
                fraction = min(1.0, (until - start) / duration)
                held = tuple(h + fraction * (v - h) for h, v in zip(held, values))
            elif time_s - start <= duration and time_s < following:
                phase = math.sin(2 * math.pi * frequency * (time_s - start))
                offset = tuple(a * phase for a in values)
        return tuple(h + o for h, o in zip(held, offset))
