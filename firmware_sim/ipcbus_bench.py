# Benchmark of ipcbus between two processes: one-way latency and throughput, classic 8-byte and CAN FD 64-byte frames.
"""Prints figures, asserts nothing (speed belongs here, not in the tests).

    python -m firmware_sim.ipcbus_bench [--frames N] [--burst N]

Latency: this process sends ``--frames`` frames at 1 kHz, each carrying its
CLOCK_MONOTONIC send time (ns, shared by all processes of the machine); a
second process blocks in ``recv`` and takes the time each frame reaches it.
Throughput: this process sends ``--burst`` frames as fast as it can; the
second one counts what it receives until the bus has been quiet for
QUIET_S, and the rate is frames received over the time from the first to
the last (frames the full queue refused are counted as dropped).
"""

from __future__ import annotations

import argparse
import json
import os
import struct
import subprocess
import sys
import time
import uuid

import can
import numpy as np

from .ipcbus import members

PACE_S = 0.001
QUIET_S = 0.5
READY_TIMEOUT_S = 30.0
STAMP = struct.Struct("<Q")
KINDS = {"classic 8 B": {"is_fd": False, "size": 8}, "CAN FD 64 B": {"is_fd": True, "size": 64}}


def _receive(channel: str, fd: bool) -> None:
    """The second process: latencies (µs) of stamped frames until the bus is quiet, as JSON on stdout."""
    latencies_us, first, last = [], None, None
    with can.Bus(interface="ipcbus", channel=channel, fd=fd) as bus:
        print("ready", flush=True)
        while (frame := bus.recv(QUIET_S if first is not None else READY_TIMEOUT_S)) is not None:
            now = time.monotonic_ns()
            first, last = first or now, now
            latencies_us.append((now - STAMP.unpack_from(frame.data)[0]) / 1000)
    print(json.dumps({"latencies_us": latencies_us, "span_s": ((last or 0) - (first or 0)) / 1e9}))


def _run(kind: dict, frames: int, paced: bool) -> dict:
    channel = f"bench-{uuid.uuid4().hex[:12]}"
    receiver = subprocess.Popen([sys.executable, "-m", "firmware_sim.ipcbus_bench", "--receiver", channel,
                                 *(["--fd"] if kind["is_fd"] else [])], stdout=subprocess.PIPE, text=True)
    try:
        assert receiver.stdout.readline().strip() == "ready"
        with can.Bus(interface="ipcbus", channel=channel, fd=kind["is_fd"]) as bus:
            assert any(member.pid == receiver.pid for member in members(channel))
            padding = bytes(kind["size"] - STAMP.size)
            due = time.monotonic()
            for _ in range(frames):
                if paced:
                    due += PACE_S
                    time.sleep(max(0.0, due - time.monotonic()))
                bus.send(can.Message(arbitration_id=0x123, is_extended_id=False, is_fd=kind["is_fd"],
                                     bitrate_switch=kind["is_fd"], data=STAMP.pack(time.monotonic_ns()) + padding))
            dropped = bus.dropped
        result = json.loads(receiver.communicate(timeout=READY_TIMEOUT_S + frames * PACE_S + 60)[0])
    finally:
        if receiver.poll() is None:
            receiver.kill()
            receiver.wait()
    result["dropped"] = dropped
    return result


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m firmware_sim.ipcbus_bench", description=__doc__.splitlines()[0])
    parser.add_argument("--frames", type=int, default=5000, help="frames of the latency run, at 1 kHz")
    parser.add_argument("--burst", type=int, default=100000, help="frames of the throughput run")
    parser.add_argument("--receiver", metavar="CHANNEL", help=argparse.SUPPRESS)
    parser.add_argument("--fd", action="store_true", help=argparse.SUPPRESS)
    arguments = parser.parse_args(argv)
    if arguments.receiver:
        _receive(arguments.receiver, arguments.fd)
        return 0
    print(f"ipcbus between two processes, {os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.2f}")
    for name, kind in KINDS.items():
        paced = _run(kind, arguments.frames, paced=True)
        latency = np.array(paced["latencies_us"])
        burst = _run(kind, arguments.burst, paced=False)
        received = len(burst["latencies_us"])
        rate = (received - 1) / burst["span_s"] if burst["span_s"] > 0 else float("nan")
        print(f"{name:12s} one-way latency p50 {np.percentile(latency, 50):6.1f} us, p99 "
              f"{np.percentile(latency, 99):6.1f} us, max {latency.max():7.1f} us ({len(latency)} of "
              f"{arguments.frames} frames at 1 kHz, {paced['dropped']} dropped); throughput {rate:8.0f} frames/s "
              f"({received} of {arguments.burst} received, {burst['dropped']} dropped)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
