# ipcbus between real processes: every frame to every other member, exactly; joins, kills, stalls, can.logger, listing.
"""Members are processes (tests/firmware_sim/ipcbus_member.py) or buses in this
process; every wait is for a condition with a bounded timeout, and nothing is
asserted about timing. Frames are compared field by field with what was sent."""

import json
import os
import select
import signal
import subprocess
import sys
import time
import uuid

import can
import pytest

from firmware_sim.ipcbus import SEND_BUFFER_BYTES, _JoinLock, members
from tests.conftest import REPOSITORY
from tests.firmware_sim.ipcbus_member import dict_to_frame, frame_to_dict

WAIT_S = 30.0
#: Frames of every kind a CAN bus carries, as python-can Message fields.
KINDS = [
    {"arbitration_id": 0x123, "is_extended_id": False, "data": "0102030405060708", "dlc": 8},
    {"arbitration_id": 0x1ABCDEF0, "is_extended_id": True, "data": "aa55", "dlc": 2},
    {"arbitration_id": 0x7FF, "is_extended_id": False, "data": "", "dlc": 0},
    {"arbitration_id": 0x321, "is_extended_id": False, "is_remote_frame": True, "data": "", "dlc": 6},
    {"arbitration_id": 0x0A0, "is_extended_id": False, "is_error_frame": True, "data": "0004000000000000", "dlc": 8},
    {"arbitration_id": 0x18B, "is_extended_id": False, "is_fd": True, "bitrate_switch": True,
     "data": bytes(range(64)).hex(), "dlc": 64},
    {"arbitration_id": 0x10000200, "is_extended_id": True, "is_fd": True, "error_state_indicator": True,
     "data": bytes(range(100, 112)).hex(), "dlc": 12},
]
FIELDS = ["arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame", "is_fd", "bitrate_switch",
          "error_state_indicator", "dlc", "data"]


def _frame(kind: dict) -> dict:
    """A frame dict of ipcbus_member with python-can's defaults for the fields ``kind`` leaves out."""
    return {key: value for key, value in frame_to_dict(dict_to_frame({**kind, "channel": None})).items()
            if key in FIELDS}


def _taggable(frame: dict) -> bool:
    return len(frame["data"]) >= 8 and not frame["is_error_frame"]


def _tagged(sender: int, count: int) -> list[dict]:
    """``count`` frames of every kind in turn, each carrying (sender, index) where its data allows."""
    frames = []
    for index in range(count):
        frame = _frame(KINDS[index % len(KINDS)])
        if _taggable(frame):
            frame["data"] = bytes([sender, index >> 8, index & 0xFF]).hex() + frame["data"][6:]
        frames.append(frame)
    return frames


@pytest.fixture
def channel():
    return f"t-{uuid.uuid4().hex[:16]}"


class MemberProcess:
    """tests/firmware_sim/ipcbus_member.py as a child process; ``ask`` sends a command and returns its answer."""

    def __init__(self, channel: str):
        self.process = subprocess.Popen([sys.executable, "-m", "tests.firmware_sim.ipcbus_member", channel],
                                        cwd=REPOSITORY, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
                                        start_new_session=True)
        self.pid = self.process.pid

    def answer(self) -> dict:
        ready, _, _ = select.select([self.process.stdout], [], [], WAIT_S)
        assert ready, f"member {self.pid}: no answer within {WAIT_S:g} s"
        line = self.process.stdout.readline()
        assert line, f"member {self.pid} exited with {self.process.wait()}"
        return json.loads(line)

    def joined(self) -> "MemberProcess":
        assert self.answer() == {"joined": self.pid}
        return self

    def ask(self, **command) -> dict:
        self.process.stdin.write(json.dumps(command) + "\n")
        self.process.stdin.flush()
        return self.answer()

    def close(self) -> None:
        if self.process.poll() is None:
            self.process.stdin.close()
            try:
                self.process.wait(timeout=WAIT_S)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait()
        self.process.stdout.close()


@pytest.fixture
def spawn():
    started = []

    def make(channel: str) -> MemberProcess:
        started.append(MemberProcess(channel))
        return started[-1]

    yield make
    for member in started:
        if member.process.poll() is None:
            os.killpg(member.pid, signal.SIGKILL)
        member.close()


@pytest.fixture
def buses():
    """ipcbus buses in this process, shut down after the test."""
    made = []

    def make(channel: str, **options) -> can.BusABC:
        made.append(can.Bus(interface="ipcbus", channel=channel, **options))
        return made[-1]

    yield make
    for bus in made:
        bus.shutdown()


def _wait_for(condition, what: str) -> None:
    deadline = time.monotonic() + WAIT_S
    while not condition():
        assert time.monotonic() < deadline, f"{what} not within {WAIT_S:g} s"
        time.sleep(0.01)


def _fields(frames: list[dict]) -> list[dict]:
    return [{key: frame[key] for key in FIELDS} for frame in frames]


def test_two_processes_exchange_every_kind_of_frame_exactly(channel, spawn):
    first, second = spawn(channel).joined(), spawn(channel).joined()
    sent = [_frame(kind) for kind in KINDS]
    before = time.time()
    assert first.ask(send=sent) == {"sent": len(sent), "dropped": 0}
    received = second.ask(receive=len(sent), timeout=WAIT_S)["received"]
    assert _fields(received) == sent
    assert all(frame["channel"] == channel and frame["is_rx"] for frame in received)
    assert all(before <= frame["timestamp"] <= time.time() for frame in received)  # stamped when received
    assert first.ask(pending=True) == {"received": []}                           # not back to the sender
    back = list(reversed(sent))
    assert second.ask(send=back)["dropped"] == 0
    assert _fields(first.ask(receive=len(back), timeout=WAIT_S)["received"]) == back


def test_every_member_gets_every_frame_of_every_other_after_joining_together(channel, spawn):
    """Four processes join at once (the join lock orders them): each pair has exactly one connection, so every
    member gets each frame of the three others once, in each sender's order, and never its own."""
    started = [spawn(channel) for _ in range(4)]
    processes = [member.joined() for member in started]
    assert sorted(member.pid for member in members(channel)) == sorted(member.pid for member in processes)
    frames = {index: _tagged(index, 60) for index in range(len(processes))}
    for index, member in enumerate(processes):
        assert member.ask(send=frames[index]) == {"sent": 60, "dropped": 0}
    for index, member in enumerate(processes):
        received = member.ask(receive=3 * 60, timeout=WAIT_S)["received"]
        others = [frame for other, sent in frames.items() if other != index for frame in sent]
        assert sorted(map(json.dumps, _fields(received))) == sorted(map(json.dumps, others))
        for sent in (sent for other, sent in frames.items() if other != index):  # each sender's, in order sent
            tagged = [frame for frame in sent if _taggable(frame)]  # unique: (sender, index) in their data
            assert [frame for frame in _fields(received) if frame in tagged] == tagged
        assert member.ask(pending=True) == {"received": []}


def test_a_frame_sent_right_after_a_join_reaches_the_newcomer_and_back(channel, spawn, buses):
    old = buses(channel)
    for round_ in range(5):
        newcomer = spawn(channel).joined()
        old.send(can.Message(arbitration_id=0x100 + round_, is_extended_id=False, data=[round_]))
        assert _fields(newcomer.ask(receive=1, timeout=WAIT_S)["received"]) == \
            [_frame({"arbitration_id": 0x100 + round_, "is_extended_id": False, "data": f"{round_:02x}", "dlc": 1})]
        newcomer.ask(send=[_frame(KINDS[0])])
        frame = old.recv(WAIT_S)
        assert frame is not None and frame.arbitration_id == KINDS[0]["arbitration_id"]
        newcomer.close()
    assert old.recv(0) is None and old.dropped == 0


def test_receive_own_messages_and_classic_members(channel, buses):
    """``receive_own_messages`` gives the sender its own frames (is_rx False); a member opened without fd=True
    neither sends nor receives CAN FD frames, as on SocketCAN."""
    own, classic = buses(channel, receive_own_messages=True, fd=True), buses(channel)
    fd_frame = dict_to_frame(_frame(KINDS[5]))
    own.send(fd_frame)
    own.send(dict_to_frame(_frame(KINDS[0])))
    echoed = [own.recv(WAIT_S), own.recv(WAIT_S)]
    assert [frame.arbitration_id for frame in echoed] == [KINDS[5]["arbitration_id"], KINDS[0]["arbitration_id"]]
    assert not any(frame.is_rx for frame in echoed) and own.recv(0) is None
    received = classic.recv(WAIT_S)
    assert received.arbitration_id == KINDS[0]["arbitration_id"] and classic.recv(0) is None
    with pytest.raises(can.CanOperationError, match="fd=True"):
        classic.send(fd_frame)


def test_a_member_killed_by_sigkill_leaves_nothing_that_blocks_the_next(channel, spawn, buses):
    sender = buses(channel)
    victim = spawn(channel).joined()
    with _JoinLock(channel):  # also killed while it held the join lock (mid-join)
        pass
    holder = subprocess.Popen([sys.executable, "-c", "import socket, sys, time; s = socket.socket(socket.AF_UNIX, "
                               "socket.SOCK_SEQPACKET); s.bind(sys.argv[1].encode().replace(b'@', b'\\0', 1)); "
                               "print('held', flush=True); time.sleep(600)", "@" + _JoinLock(channel).name[1:]],
                              stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline() == "held\n"
    for process in (victim.process, holder):
        process.send_signal(signal.SIGKILL)
        process.wait()
    holder.stdout.close()
    assert [member.pid for member in members(channel)] == [os.getpid()]
    sender.send(can.Message(arbitration_id=0x42, is_extended_id=False))  # to the dead one: forgotten, not an error
    assert sender.dropped == 0
    newcomer = spawn(channel).joined()
    assert sorted(member.pid for member in members(channel)) == sorted([os.getpid(), newcomer.pid])
    sender.send(can.Message(arbitration_id=0x43, is_extended_id=False, data=[1]))
    assert [frame["arbitration_id"] for frame in newcomer.ask(receive=1, timeout=WAIT_S)["received"]] == [0x43]


def test_a_stalled_member_loses_frames_counted_and_blocks_no_one(channel, spawn, buses):
    """A member that does not read fills its queue: the sender goes on without waiting, the frames that did not
    fit are counted in ``dropped``; a live member gets all of them, and the stalled one, reading at last, the
    first ones in order, exactly those that fit."""
    stalled = spawn(channel).joined()
    sender, live = buses(channel), buses(channel)
    total, received_live = 3 * SEND_BUFFER_BYTES // 500, []   # more than the queue holds (~770 bytes a frame)
    for index in range(total):
        sender.send(can.Message(arbitration_id=0x55, is_extended_id=False, data=index.to_bytes(4, "little")))
        received_live += iter(lambda: live.recv(0), None)
    while len(received_live) < total and (frame := live.recv(WAIT_S)) is not None:
        received_live.append(frame)
    assert [int.from_bytes(frame.data, "little") for frame in received_live] == list(range(total))
    assert 0 < sender.dropped < total
    kept = stalled.ask(pending=True)["received"]
    assert [int.from_bytes(bytes.fromhex(frame["data"]), "little") for frame in kept] == \
        list(range(total - sender.dropped))


def test_can_logger_records_the_frames_of_another_process(channel, buses, tmp_path):
    """``python -m can.logger -i ipcbus`` finds the interface by its entry point and records what this process
    sends; it is stopped once it has taken a last frame after them (so it handed them all to its writer)."""
    log = tmp_path / "bus.log"
    logger = subprocess.Popen([sys.executable, "-m", "can.logger", "-i", "ipcbus", "-c", channel, "--fd",
                               "-f", str(log)], cwd=REPOSITORY, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                              text=True, start_new_session=True)
    try:
        _wait_for(lambda: any(member.pid == logger.pid for member in members(channel)) or logger.poll() is not None,
                  "can.logger on the channel")
        assert logger.poll() is None, logger.stderr.read()
        sender = buses(channel, fd=True)
        sent = [_frame(kind) for kind in KINDS if not kind.get("is_error_frame")] * 3
        for frame in sent + [_frame({"arbitration_id": 0x7FE, "data": "", "dlc": 0})]:  # the last one: taken
            sender.send(dict_to_frame(frame))
        _wait_for(lambda: sender.queued_bytes() == 0, "can.logger taking the frames")
        sender.send(dict_to_frame(_frame({"arbitration_id": 0x7FE, "data": "", "dlc": 0})))
        _wait_for(lambda: sender.queued_bytes() == 0, "can.logger taking the last frame")
    finally:
        os.killpg(logger.pid, signal.SIGINT)
        assert logger.wait(timeout=WAIT_S) == 0, logger.stderr.read()
        logger.stderr.close()
    logged = [frame for frame in can.LogReader(str(log)) if frame.arbitration_id != 0x7FE]
    # a candump log keeps no dlc of a remote frame, nor the error state indicator of a frame that has none
    assert [{**{key: getattr(frame, key) for key in FIELDS if key != "dlc"}, "data": bytes(frame.data).hex()}
            for frame in logged] == [{key: frame[key] for key in FIELDS if key != "dlc"} for frame in sent]


def test_frames_of_several_senders_come_in_the_order_sent_and_a_newcomer_s_at_once(channel, buses):
    """A receiver holding one sender's next frame still takes another's that was sent before it; a member that
    joined and sent since the receiver last looked is taken by a receive that does not wait."""
    receiver, first, second = buses(channel), buses(channel), buses(channel)
    for sender, arbitration_id in ((first, 0x1), (second, 0x2), (first, 0x3), (first, 0x4), (second, 0x5)):
        sender.send(can.Message(arbitration_id=arbitration_id, is_extended_id=False))
    assert [receiver.recv(0).arbitration_id for _ in range(5)] == [0x1, 0x2, 0x3, 0x4, 0x5]
    newcomer = buses(channel)
    newcomer.send(can.Message(arbitration_id=0x6, is_extended_id=False))
    assert receiver.recv(0).arbitration_id == 0x6 and receiver.recv(0) is None


def test_channels_are_separate(channel, buses):
    sender_a, receiver_b = buses(channel + "-a"), buses(channel + "-b")
    sender_b = buses(channel + "-b")
    sender_a.send(can.Message(arbitration_id=0x1, is_extended_id=False))
    sender_b.send(can.Message(arbitration_id=0x2, is_extended_id=False))  # sent after: taken after any leak
    assert receiver_b.recv(WAIT_S).arbitration_id == 0x2 and receiver_b.recv(0) is None
    assert {member.channel for member in members() if member.pid == os.getpid()} >= {channel + "-a", channel + "-b"}
    assert len(members(channel + "-a")) == 1 and len(members(channel + "-b")) == 2


def test_firmware_sim_bus_lists_the_members_of_a_channel_and_the_channels(channel, spawn):
    processes = [spawn(channel).joined() for _ in range(2)]
    listing = subprocess.run([sys.executable, "-m", "firmware_sim", "bus", channel], cwd=REPOSITORY,
                             capture_output=True, text=True, timeout=WAIT_S)
    assert listing.returncode == 0, listing.stderr
    lines = listing.stdout.splitlines()
    assert lines[0] == f"ipcbus channel {channel}: 2 members"
    assert sorted(lines[1:]) == sorted(f"{member.pid:>8}  {sys.executable} -m tests.firmware_sim.ipcbus_member "
                                       f"{channel}" for member in processes)
    channels = subprocess.run([sys.executable, "-m", "firmware_sim", "bus"], cwd=REPOSITORY, capture_output=True,
                              text=True, timeout=WAIT_S)
    assert f"{channel}  2 members" in channels.stdout.splitlines()
    for member in processes:
        member.close()
    down = subprocess.run([sys.executable, "-m", "firmware_sim", "bus", channel], cwd=REPOSITORY,
                          capture_output=True, text=True, timeout=WAIT_S)
    assert down.stdout == f"ipcbus channel {channel}: no member, the channel is down\n"
    refused = subprocess.run([sys.executable, "-m", "firmware_sim", "bus", "no/slash"], cwd=REPOSITORY,
                             capture_output=True, text=True, timeout=WAIT_S)
    assert refused.returncode == 2 and refused.stderr.startswith("error: ipcbus channel must be")
    assert "Traceback" not in refused.stderr


def test_a_member_that_leaves_with_frames_unread_costs_no_frame_and_no_error(channel, spawn, buses):
    """A member that exits with frames of ours it never read makes the kernel report a reset once (ECONNRESET)
    on our end of its connection, and a send to it fails (EPIPE): the frames it sent before leaving are still
    received, then nothing, no error."""
    receiver = buses(channel)
    leaver = spawn(channel).joined()
    for index in range(3):
        receiver.send(can.Message(arbitration_id=0x60 + index, is_extended_id=False))
    sent = [_frame(KINDS[0]) for _ in range(3)]
    assert leaver.ask(send=sent)["sent"] == 3
    leaver.close()
    _wait_for(lambda: [member.pid for member in members(channel)] == [os.getpid()], "the member's leaving")
    receiver.send(can.Message(arbitration_id=0x70, is_extended_id=False))
    received = []
    while (frame := receiver.recv(0.2)) is not None:
        received.append(frame_to_dict(frame))
    assert _fields(received) == _fields(sent) and receiver.dropped == 0
