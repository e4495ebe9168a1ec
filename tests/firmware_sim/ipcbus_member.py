# A process on an ipcbus channel for tests/firmware_sim/test_ipcbus.py, driven by JSON lines on stdin.
"""``python -m tests.firmware_sim.ipcbus_member CHANNEL``: joins CHANNEL (fd=True),
prints ``{"joined": PID}``, then for each line of stdin:

    {"send": [FRAME, ...]}          sends them; prints {"sent": N, "dropped": D}
    {"receive": N, "timeout": S}    receives N frames (at most S s for all); prints {"received": [FRAME, ...]}
    {"pending": true}               the frames already waiting, without waiting; prints {"received": [...]}

A FRAME is :func:`frame_to_dict`'s. Ends at the end of stdin.
"""

import json
import os
import sys
import time

import can


def frame_to_dict(message: can.Message) -> dict:
    """Every field of ``message`` that travels on the bus, plus channel, is_rx and timestamp."""
    return {"arbitration_id": message.arbitration_id, "is_extended_id": message.is_extended_id,
            "is_remote_frame": message.is_remote_frame, "is_error_frame": message.is_error_frame,
            "is_fd": message.is_fd, "bitrate_switch": message.bitrate_switch,
            "error_state_indicator": message.error_state_indicator, "dlc": message.dlc,
            "data": bytes(message.data).hex(), "channel": message.channel, "is_rx": message.is_rx,
            "timestamp": message.timestamp}


def dict_to_frame(frame: dict) -> can.Message:
    fields = {key: value for key, value in frame.items() if key not in ("channel", "is_rx", "timestamp")}
    return can.Message(**{**fields, "data": bytes.fromhex(frame["data"])})


def _receive(bus: can.BusABC, count: int, timeout_s: float) -> list[dict]:
    received, deadline = [], time.monotonic() + timeout_s
    while len(received) < count and (remaining := deadline - time.monotonic()) > 0:
        frame = bus.recv(remaining)
        if frame is not None:
            received.append(frame_to_dict(frame))
    return received


def main(channel: str) -> None:
    with can.Bus(interface="ipcbus", channel=channel, fd=True) as bus:
        print(json.dumps({"joined": os.getpid()}), flush=True)
        for line in sys.stdin:
            command = json.loads(line)
            if "send" in command:
                for frame in command["send"]:
                    bus.send(dict_to_frame(frame))
                answer = {"sent": len(command["send"]), "dropped": bus.dropped}
            elif "receive" in command:
                answer = {"received": _receive(bus, command["receive"], command["timeout"])}
            else:
                answer = {"received": [frame_to_dict(frame) for frame in iter(lambda: bus.recv(0), None)]}
            print(json.dumps(answer), flush=True)


if __name__ == "__main__":
    main(sys.argv[1])
