# What the object felt after each scenario event: SYNCs until its residual wrench settled, and how large it was.
"""The simulator's own account of rebalancing, from the object's side.

Per SYNC the simulator records the residual ``|W c_applied + f_ext|`` (N,
N m) of the forces the fingers really apply. After each event (up to the
next event or the end of the run; a wrench ``step`` counts as an event,
``wrench_step``) :func:`after_events` says how many SYNCs
passed before the residual came under SETTLED for good, and the largest
residual before and after that. This is what a controller's own report is
checked against. :func:`after_startup` gives the same figures for the whole
run once the controller holds the object.
"""

from __future__ import annotations

#: A residual (N, N m) at or below this counts as settled.
SETTLED = 0.01
#: max_residual_after_n looks at the SYNCs this many after the event and later.
AFTER_SYNCS = 5


def after_events(events: list[tuple[float, str, int]], residuals: list[tuple[float, float]],
                 margins: list[float] | None = None) -> list[dict]:
    """events: (s from start, kind, finger) in time order; residuals: (s, residual) per SYNC;
    margins: the smallest applied cone margin (N) at the same SYNCs.
    Per event: syncs_to_settle (None when the residual had not settled by
    the next event or the end), max_residual, max_residual_after_n (n =
    AFTER_SYNCS), syncs in its window and, with ``margins``, min_cone_margin."""
    summaries = []
    for index, (at, kind, finger) in enumerate(events):
        until = events[index + 1][0] if index + 1 < len(events) else float("inf")
        inside = [position for position, (time, _) in enumerate(residuals) if at <= time < until]
        window = [residuals[position][1] for position in inside]
        unsettled = [position for position, residual in enumerate(window) if residual > SETTLED]
        settled_at = unsettled[-1] + 1 if unsettled else 0
        summaries.append({"at_s": at, "kind": kind, "finger": finger, "syncs": len(window),
                          "syncs_to_settle": settled_at if window and settled_at < len(window) else None,
                          "max_residual": max(window, default=None),
                          "max_residual_after_n": {"n": AFTER_SYNCS,
                                                   "residual": max(window[AFTER_SYNCS:], default=None)}})
        if margins is not None:
            summaries[-1]["min_cone_margin"] = min((margins[position] for position in inside), default=None)
    return summaries


#: Start-up ends this many actuator time constants after every finger took its first setpoint.
STARTUP_TIME_CONSTANTS = 5


def after_startup(residuals: list[tuple[float, float]], margins: list[float], controlled_at: float | None,
                  settle_s: float) -> dict:
    """The object after start-up: the SYNCs from ``settle_s`` after
    ``controlled_at`` (s from start; None: never controlled) on, their
    largest residual (N, N m) and smallest applied cone margin (N)."""
    if controlled_at is None:
        return {"syncs": 0, "max_residual": None, "min_cone_margin": None}
    kept = [(residual, margin) for (time, residual), margin in zip(residuals, margins)
            if time >= controlled_at + settle_s]
    return {"syncs": len(kept), "max_residual": max((residual for residual, _ in kept), default=None),
            "min_cone_margin": min((margin for _, margin in kept), default=None)}
