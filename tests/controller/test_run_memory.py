# A long run on a simulated clock keeps fixed memory: the Python heap does not grow with the ticks.
"""TickLoop over BusPort on a bus that answers every SYNC at once, with time
that passes only when the loop sleeps: 100 000 ticks (400 s at 250 Hz) in
well under a minute of wall time. The Python heap is sampled as
``sys.getallocatedblocks()`` (the interpreter's live memory blocks: every
object a tick keeps, its records' floats and tuples, a NumPy array's
header, costs at least one; reading it costs nothing, where tracemalloc
would slow the run fourfold) at tick ``FIRST_SAMPLE``, when the rings are
full, and at the end. Keeping every tick (a TickRecord and its floats, a
tuple and an array of normal setpoints: 9.0 blocks and 513 bytes a tick,
measured on this run) would add some 810 000 blocks here; fixed memory adds
none but what a cache or the allocator keeps now and then: ``GROWTH_BOUND``.
"""

from __future__ import annotations

import sys
from collections import deque

import can

from controller.config import ControllerConfig
from controller.loop import TickLoop
from controller.port import BusPort, TickInputs
from controller.session import prepare_core
from hand_protocol import ContactState, Sync, WrenchForce, WrenchTorque, decode, encode

SERIES_TICKS = 1_000
FIRST_SAMPLE = 10_000
TICKS = 100_000
GROWTH_BOUND = 1_000  # memory blocks: under 0.012 a tick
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
    it was sent."""

    def __init__(self, clock: SimulatedClock, nodes: list[int], wrench):
        super().__init__(channel="answering")
        self.clock = clock
        force, torque = [float(value) for value in wrench[:3]], [float(value) for value in wrench[3:]]
        self.answers = [[can.Message(arbitration_id=frame_id, data=data, is_extended_id=False) for frame_id, data in
                         map(encode, [*(ContactState(node, counter, 1.0, 0.0, 0.0) for node in nodes),
                                      WrenchForce(counter, *force), WrenchTorque(counter, *torque)])]
                        for counter in range(16)]
        self._queue: deque = deque()

    def send(self, msg: can.Message, timeout=None) -> None:
        if msg.arbitration_id == SYNC_ID:
            self._queue.extend(self.answers[decode(msg.arbitration_id, msg.data).count % 16])

    def _recv_internal(self, timeout):
        if self._queue:
            return self._queue.popleft(), False
        self.clock.now += timeout or 0.0
        return None, False


def test_a_long_run_keeps_its_memory_flat(paper, paper_geometries):
    clock = SimulatedClock()
    config = ControllerConfig(max_iterations=1, kernel="compiled", initial_forces=tuple(paper.initial_forces),
                              series_ticks=SERIES_TICKS)
    core = prepare_core(config, paper_geometries, TickInputs(wrench=paper.external_wrench.copy()), clock)
    bus = AnsweringBus(clock, core.nodes, paper.external_wrench)
    loop = TickLoop(BusPort(bus, clock), core, config, clock=clock, sleep=clock.sleep)
    blocks = {}

    def sample(record) -> None:
        if record.tick == FIRST_SAMPLE:
            blocks["first"] = sys.getallocatedblocks()

    try:
        loop.run(TICKS, progress=sample)
        blocks["last"] = sys.getallocatedblocks()
    finally:
        core.close()
        bus.shutdown()
    assert loop.ticks == TICKS and loop.counts.overruns == 0 and not any(record.faults for record in loop.records)
    assert loop.stats.count == TICKS * len(core.nodes)  # every tick sent every finger's setpoint
    assert len(loop.records) == len(loop.stats.normals) == SERIES_TICKS
    assert loop.latencies.groups["tick"].count == TICKS
    growth = blocks["last"] - blocks["first"]
    assert growth < GROWTH_BOUND, f"{growth} memory blocks more at tick {TICKS} than at tick {FIRST_SAMPLE}"
