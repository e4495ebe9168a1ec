# The run's record of lost and returned fingers: when, why, whether the others took the load, how fast.
"""DegradedLog: what the report's ``degraded`` section says.

The residual here is the controller's: ``|W c + f_ext|`` of the sent
setpoints plus the lost fingers' measured forces (N, N m). What the object
felt is the simulator's to say (its summary's residuals); the tests hold the
two side by side. The events kept are the last
:data:`~controller.tick_stats.EVENTS_KEPT`, the older ones counted in
``events_dropped``; ``held`` covers every loss of the run.
"""

from __future__ import annotations

from collections import deque

from .tick_stats import EVENTS_KEPT, EventRing

#: A residual (N, N m) at or below this counts as rebalanced.
REBALANCED = 0.01
#: max_residual_after_n looks at the ticks this many after each switch and later.
SETTLE_TICKS = 5


class DegradedLog:
    """Switch events and per-tick residuals of one run."""

    def __init__(self, events_kept: int = EVENTS_KEPT):
        self.events = EventRing(events_kept)
        self.ticks_degraded = 0
        self.lost: frozenset = frozenset()
        self.max_residual_after_n = 0.0
        self.losses_not_held = 0  # of the whole run
        self._last_loss: dict | None = None
        self._last_switch: int | None = None
        self._waiting: deque[dict] = deque(maxlen=events_kept)  # older ones have left the ring too

    def note_switch(self, tick: int, lost: frozenset, returned: frozenset, held: bool,
                    reasons: dict[int, str]) -> None:
        """Fingers ``lost`` (why: ``reasons``) and ``returned`` at ``tick``;
        ``held``: the controlled fingers took the load."""
        event = {"tick": tick, "lost": sorted(lost), "returned": sorted(returned), "held": held,
                 "reasons": {str(node): reason for node, reason in sorted(reasons.items())},
                 "ticks_to_rebalance": None, "load_lost_at_tick": None if held else tick}
        self.events.append(event)
        self._waiting.append(event)
        self._last_switch = tick
        if lost:
            self._last_loss = event
            self.losses_not_held += not held

    def note_tick(self, tick: int, lost: frozenset, holding: bool, residual: float | None) -> None:
        """The tick's lost fingers, whether the others held their load (the
        sub-grasp balanced the wrench), and the residual of what it sent
        (None: nothing sent). A loss whose load is dropped later is not held."""
        self.lost = lost
        self.ticks_degraded += bool(lost)
        last = self._last_loss
        if lost and not holding and last is not None and last["held"]:
            last["held"] = False
            last["load_lost_at_tick"] = tick
            self.losses_not_held += 1
        if residual is None:
            return
        if residual <= REBALANCED:
            for event in self._waiting:
                event["ticks_to_rebalance"] = tick - event["tick"]
            self._waiting.clear()
        if self._last_switch is not None and tick - self._last_switch >= SETTLE_TICKS:
            self.max_residual_after_n = max(self.max_residual_after_n, residual)

    def summary(self) -> dict:
        """JSON-ready: the events kept and how many older ones were dropped,
        the fingers lost at the end, whether the others held every loss of
        the run to the end (or the finger's return), ticks to rebalance per
        loss kept, the largest residual SETTLE_TICKS or more after a switch,
        and the ticks with lost fingers."""
        losses = [event for event in self.events if event["lost"]]
        return {"events": list(self.events), "events_dropped": self.events.dropped, "lost_fingers": sorted(self.lost),
                "held": not self.losses_not_held,
                "ticks_to_rebalance": [event["ticks_to_rebalance"] for event in losses],
                "max_residual_after_n": {"n": SETTLE_TICKS, "residual": self.max_residual_after_n},
                "ticks_degraded": self.ticks_degraded}
