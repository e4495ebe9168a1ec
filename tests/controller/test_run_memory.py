# A long run on a simulated clock keeps fixed memory: neither the Python heap nor the resident memory grows with ticks.
"""TickLoop over BusPort on a bus that answers every SYNC at once, with time
that passes only when the loop sleeps: 45 000 ticks (180 s at 250 Hz) in
well under a minute of wall time, once steady and once with a finger lost
and back every 40 ticks (2 250 events). The Python heap is sampled as
``sys.getallocatedblocks()`` (the interpreter's live memory blocks: every
object a tick keeps, its records' floats and tuples, a NumPy array's
header, an event's dict and lists, costs at least one; reading it costs
nothing, where tracemalloc would slow the run fourfold), and the resident
memory from /proc, once the rings are full (``FIRST_SAMPLE``,
``FAULTY_FIRST_SAMPLE`` ticks) and at the end. Keeping every tick (a
TickRecord and its floats, a tuple and an array of normal setpoints: 9.0
blocks and 513 bytes a tick, measured on this run) would add some 405 000
blocks and 23 MB here, keeping every event some 18 000 blocks more; fixed
memory adds none but what a cache or the allocator keeps now and then:
``GROWTH_BOUND`` blocks, ``RSS_GROWTH_BOUND`` bytes.
"""

from __future__ import annotations

import os
import sys
from collections import deque
from pathlib import Path

import can

from controller.config import ControllerConfig
from controller.loop import TickLoop
from controller.port import BusPort, TickInputs
from controller.session import prepare_core
from controller.tick_stats import EVENTS_KEPT
from hand_protocol import ContactState, Sync, WrenchForce, WrenchTorque, decode, encode

SERIES_TICKS = 1_000
FIRST_SAMPLE = 10_000
TICKS = 45_000
GROWTH_BOUND = 1_000  # memory blocks: under 0.012 a tick
RSS_GROWTH_BOUND = 8 * 2 ** 20  # bytes: under half the 18 MB that 513 bytes a tick add over 35 000 ticks
#: The faulty run's first sample: its ring of EVENTS_KEPT events is full from tick 20 000 (2 switches per 40 ticks).
FAULTY_FIRST_SAMPLE = 25_000
SYNC_ID = encode(Sync(1))[0]


class SimulatedClock:
    """Seconds that pass only when slept through."""

    def __init__(self):
        self.now = 100.0

    def __call__(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.now += seconds


class AnsweringBus(can.BusABC):
    """Answers every SYNC at once with each finger's contact state (1 N
    normal) and the wrench, frames made once per E2E counter; keeps nothing
    it was sent. ``silent``: (finger, ticks, every) that finger sends no
    state in the last ``ticks`` SYNCs of each ``every``, lost and back again."""

    def __init__(self, clock: SimulatedClock, nodes: list[int], wrench, silent: tuple[int, int, int] | None = None):
        super().__init__(channel="answering")
        self.clock = clock
        self.silent = silent
        force, torque = [float(value) for value in wrench[:3]], [float(value) for value in wrench[3:]]

        def answers(answering: list[int]) -> list[list[can.Message]]:
            return [[can.Message(arbitration_id=frame_id, data=data, is_extended_id=False) for frame_id, data in
                     map(encode, [*(ContactState(node, counter, 1.0, 0.0, 0.0) for node in answering),
                                  WrenchForce(counter, *force), WrenchTorque(counter, *torque)])]
                    for counter in range(16)]
        self.answers = answers(nodes)
        self.quiet_answers = answers([node for node in nodes if silent is None or node != silent[0]])
        self.syncs = 0
        self._queue: deque = deque()

    def send(self, msg: can.Message, timeout=None) -> None:
        if msg.arbitration_id == SYNC_ID:
            quiet = self.silent is not None and self.syncs % self.silent[2] >= self.silent[2] - self.silent[1]
            self.syncs += 1
            self._queue.extend((self.quiet_answers if quiet else self.answers)[decode(msg.arbitration_id,
                                                                                        msg.data).count % 16])

    def _recv_internal(self, timeout):
        if self._queue:
            return self._queue.popleft(), False
        self.clock.now += timeout or 0.0
        return None, False


def _rss_bytes() -> int:
    """The process's resident memory (bytes), from /proc/self/statm."""
    return int(Path("/proc/self/statm").read_text().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def _run(paper, paper_geometries, silent=None, first_sample=FIRST_SAMPLE):
    """TICKS ticks on the simulated clock; (loop, core, memory blocks and RSS at ``first_sample`` and the end)."""
    clock = SimulatedClock()
    config = ControllerConfig(max_iterations=1, kernel="compiled", initial_forces=tuple(paper.initial_forces),
                              series_ticks=SERIES_TICKS)
    core = prepare_core(config, paper_geometries, TickInputs(wrench=paper.external_wrench.copy()), clock)
    bus = AnsweringBus(clock, core.nodes, paper.external_wrench, silent)
    loop = TickLoop(BusPort(bus, clock), core, config, clock=clock, sleep=clock.sleep)
    samples = {}

    def sample(record) -> None:
        if loop.ticks == first_sample:  # ticks run: the schedule's index skips a missed cycle
            samples["first"] = (sys.getallocatedblocks(), _rss_bytes())

    try:
        loop.run(TICKS, progress=sample)
        samples["last"] = (sys.getallocatedblocks(), _rss_bytes())
    finally:
        core.close()
        bus.shutdown()
    return loop, core, samples


def _assert_flat(samples) -> None:
    blocks, rss = (last - first for first, last in zip(samples["first"], samples["last"]))
    assert blocks < GROWTH_BOUND, f"{blocks} memory blocks more at the end than at the first sample"
    assert rss < RSS_GROWTH_BOUND, f"{rss / 2 ** 20:.1f} MiB more resident memory at the end than at the first sample"


def test_a_long_run_keeps_its_memory_flat(paper, paper_geometries):
    loop, core, samples = _run(paper, paper_geometries)
    assert loop.ticks == TICKS and loop.counts.overruns == 0 and not any(record.faults for record in loop.records)
    assert loop.stats.count == TICKS * len(core.nodes)  # every tick sent every finger's setpoint
    assert len(loop.records) == len(loop.stats.normals) == SERIES_TICKS
    assert loop.latencies.groups["tick"].count == TICKS
    print(f"memory blocks, RSS (bytes) after {FIRST_SAMPLE} ticks and at the end: {samples}")
    _assert_flat(samples)


def test_a_long_run_that_keeps_losing_a_finger_keeps_its_memory_flat(paper, paper_geometries):
    """Finger 3 silent for 5 SYNCs in every 40: lost (stale) and back some 1 125 times; the ring of events is full
    (EVENTS_KEPT) from tick FAULTY_FIRST_SAMPLE on, and the whole run's counts go on."""
    silent = (3, 5, 40)
    loop, core, samples = _run(paper, paper_geometries, silent, FAULTY_FIRST_SAMPLE)
    degraded = core.degraded.summary()
    switches = len(degraded["events"]) + degraded["events_dropped"]
    cycles = TICKS // silent[2]
    assert loop.ticks == TICKS and 2 * cycles - 2 <= switches <= 2 * cycles
    assert len(degraded["events"]) == EVENTS_KEPT and degraded["held"] and core.degraded.losses_not_held == 0
    assert {tuple(event["lost"]) for event in degraded["events"] if event["lost"]} == {(3,)}
    assert degraded["ticks_degraded"] >= cycles  # at least a tick of each silence
    print(f"memory blocks, RSS (bytes) after {FAULTY_FIRST_SAMPLE} ticks and at the end: {samples}")
    _assert_flat(samples)
