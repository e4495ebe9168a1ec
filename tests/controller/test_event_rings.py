# Per-event records in fixed memory: the last events kept, the older counted, whole-run verdicts over all of them.
from controller.degraded import DegradedLog
from controller.tick_stats import EventRing


def test_a_ring_keeps_the_last_events_in_order_and_counts_the_dropped():
    ring = EventRing(3)
    for tick in range(7):
        ring.append(tick)
    assert list(ring) == [4, 5, 6] and len(ring) == 3 and ring.dropped == 4


def test_a_loss_the_others_did_not_hold_counts_after_its_event_left_the_ring():
    log = DegradedLog(events_kept=4)
    log.note_switch(0, frozenset({3}), frozenset(), True, {3: "stale"})
    log.note_tick(1, frozenset({3}), False, 0.5)  # the others dropped the load: this loss was not held
    for tick in range(2, 22, 2):
        log.note_switch(tick, frozenset(), frozenset({3}), True, {})
        log.note_switch(tick + 1, frozenset({3}), frozenset(), True, {3: "stale"})
        log.note_tick(tick + 1, frozenset({3}), True, 0.001)
    summary = log.summary()
    assert summary["events_dropped"] == 17 and len(summary["events"]) == 4
    assert all(event["held"] for event in summary["events"]) and summary["held"] is False
    assert summary["ticks_to_rebalance"] == [0, 0]  # the losses kept, each rebalanced in its tick
    assert summary["ticks_degraded"] == 11
