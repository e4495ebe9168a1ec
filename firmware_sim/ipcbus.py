# ipcbus: a python-can interface that joins processes of one machine on a simulated CAN bus, over Unix sockets.
"""A CAN bus between processes on one machine, as a python-can interface.

    can.Bus(interface="ipcbus", channel="hand")          # in any process
    python -m can.logger -i ipcbus -c hand                # python-can's tools find it by name

Registered through python-can's ``can.interface`` entry point (pyproject.toml).
Every frame a member sends reaches every other member of its channel (and the
sender itself only with ``receive_own_messages``), classic and CAN FD frames
alike, timestamped (time.time(), s) when the receiver takes them.

Design: the kernel's own AF_UNIX sockets in the Linux *abstract* namespace, no
broker, nothing off this machine. Each member listens on a SOCK_SEQPACKET
socket named ``\\0ipcbus/<uid>/<channel>/<pid>-<random>``; an abstract name
vanishes when its process dies, even by SIGKILL, so nothing stale can block
the next member. The members of a channel are the listening sockets of that
prefix in /proc/net/unix. A newcomer, holding the channel's join lock (the
abstract name ``\\0ipcbus/<uid>/<channel>/join``, bound for the join only),
starts listening and connects to every member already there; each member
accepts pending connections before each send and while it waits for frames.
So once ``__init__`` returns, every pair of members has exactly one
connection: a frame the newcomer sends then reaches every member (queued on
the connection until it is accepted), and a frame a member sends then reaches
the newcomer. A member that leaves closes its connections; the others stop sending
to it (EPIPE) and read what it sent to the end before they forget it.

Why SOCK_SEQPACKET connections, not one SOCK_DGRAM socket per member: the
kernel queues at most net.unix.max_dgram_qlen (10 here) datagrams for an
unconnected datagram socket whatever its SO_RCVBUF, so a receiver descheduled
for a millisecond of a 1 kHz run would lose frames. On a connection only the
sender's SO_SNDBUF bounds the queue (the receiver's SO_RCVBUF plays no part
for AF_UNIX); :data:`SEND_BUFFER_BYTES` holds about 2700 frames (a queued frame
costs about 770 bytes of buffer). A 1 kHz CAN FD run with 6 members carries
about 8 kframes/s: the finger bus sends 5 frames a tick (5 kframes/s) plus the
heartbeats, the controller 3 a tick; so each connection rides out a stall of
its receiver of about half a second, and a member's connections cost at most
5 x 2 MiB of kernel memory, only while their receivers stall.

Sends never block: a member whose queue is full (a stalled process) loses that
frame, counted in :attr:`IpcBus.dropped`; the others get it. Each member sees
each sender's frames in the order sent; when several senders' frames wait, the
receiver takes the one sent first (the send time travels in the frame).
Frames of different senders can still reach two members in different orders
(a sender preempted between its sends to them), unlike on a real CAN bus.

A frame on the wire, little-endian (:data:`FRAME`, 16 bytes, then the data)::

    offset size  field
    0      1     layout version (1)
    1      1     flags: 1 extended id, 2 remote, 4 error frame, 8 CAN FD,
                 16 bit-rate switch, 32 error state indicator
    2      1     dlc (python-can's Message.dlc)
    3      1     number of data bytes that follow (0..64)
    4      4     arbitration id
    8      8     send time, CLOCK_MONOTONIC ns (orders several senders' frames)
    16     n     data
"""

from __future__ import annotations

import errno
import fcntl
import os
import re
import secrets
import select
import socket
import struct
import termios
import threading
import time
from dataclasses import dataclass
from typing import Any

import can
from can.bus import BusABC, CanProtocol

#: Layout of a frame's header (see the module docstring).
FRAME = struct.Struct("<BBBBIQ")
LAYOUT_VERSION = 1
EXTENDED, REMOTE, ERROR, FD, BITRATE_SWITCH, ERROR_STATE = 1, 2, 4, 8, 16, 32
MAX_DATA = 64
#: SO_SNDBUF asked for each connection (bytes; the kernel doubles it): about 2700 queued frames.
SEND_BUFFER_BYTES = 1 << 20
#: How long a newcomer waits for another's join to finish (s).
JOIN_TIMEOUT_S = 10.0
JOIN_RETRY_S = 0.001
PREFIX = "ipcbus"
CHANNEL_NAME = re.compile(r"[A-Za-z0-9._-]{1,64}")
#: /proc/net/unix: flags of a listening socket (__SO_ACCEPTCON), type of SOCK_SEQPACKET.
ACCEPTING, SEQPACKET_TYPE = 0x10000, 5
PROC_NET_UNIX = "/proc/net/unix"
SEND_FLAGS = int(socket.MSG_DONTWAIT | socket.MSG_NOSIGNAL)
RECV_FLAGS = int(socket.MSG_DONTWAIT)  # plain ints: an IntFlag's "|" costs microseconds per frame
_DISCONNECTED = (errno.EPIPE, errno.ECONNRESET, errno.ECONNREFUSED, errno.ENOENT, errno.ENOTCONN)


@dataclass(frozen=True)
class Member:
    """A bus member found in /proc/net/unix: its channel, process id and socket name."""

    channel: str
    pid: int
    name: str


def _root() -> str:
    return f"{PREFIX}/{os.getuid()}/"


def check_channel(channel: Any) -> str:
    """The channel name, or ValueError: 1-64 of letters, digits, ``.``, ``_``, ``-``."""
    if not isinstance(channel, str) or not CHANNEL_NAME.fullmatch(channel):
        raise ValueError(f"ipcbus channel must be 1-64 letters, digits, '.', '_' or '-', got {channel!r}")
    return channel


def members(channel: str | None = None) -> list[Member]:
    """This user's ipcbus members now (of ``channel``, or of every channel), by channel and pid."""
    root, found = "@" + _root(), []
    with open(PROC_NET_UNIX) as table:
        next(table)
        for line in table:
            fields = line.split()
            if len(fields) < 8 or not fields[7].startswith(root):
                continue
            if int(fields[3], 16) & ACCEPTING == 0 or int(fields[4], 16) != SEQPACKET_TYPE:
                continue
            name_channel, _, member = fields[7][len(root):].partition("/")
            pid = member.partition("-")[0]
            if pid.isdigit() and (channel is None or name_channel == channel):
                found.append(Member(name_channel, int(pid), "\0" + fields[7][1:]))
    return sorted(found, key=lambda found_member: (found_member.channel, found_member.pid, found_member.name))


def encode_frame(message: can.Message) -> bytes:
    """``message`` as one datagram (the layout of the module docstring), stamped now."""
    data = message.data or b""
    if len(data) > MAX_DATA:
        raise ValueError(f"ipcbus: a frame carries at most {MAX_DATA} data bytes, got {len(data)}")
    flags = (EXTENDED * message.is_extended_id | REMOTE * message.is_remote_frame | ERROR * message.is_error_frame
             | FD * message.is_fd | BITRATE_SWITCH * message.bitrate_switch
             | ERROR_STATE * message.error_state_indicator)
    return FRAME.pack(LAYOUT_VERSION, flags, message.dlc, len(data), message.arbitration_id,
                      time.monotonic_ns()) + data


#: flags -> (extended, remote, error frame, CAN FD, bit-rate switch, error state indicator), one lookup a frame.
FLAG_BITS = tuple(tuple(bool(flags & bit) for bit in (EXTENDED, REMOTE, ERROR, FD, BITRATE_SWITCH, ERROR_STATE))
                  for flags in range(256))


def decode_frame(datagram: bytes, channel: str, is_rx: bool = True) -> can.Message:
    """The message a datagram carries, timestamped now (time.time(), s)."""
    version, flags, dlc, length, arbitration_id, _ = FRAME.unpack_from(datagram)
    if version != LAYOUT_VERSION or len(datagram) != FRAME.size + length:
        raise can.CanOperationError(f"ipcbus: a datagram of layout {version}, {len(datagram)} bytes: not a frame")
    extended, remote, error, fd, bitrate_switch, error_state = FLAG_BITS[flags]
    return can.Message(timestamp=time.time(), arbitration_id=arbitration_id, is_extended_id=extended,
                       is_remote_frame=remote, is_error_frame=error, is_fd=fd, bitrate_switch=bitrate_switch,
                       error_state_indicator=error_state, dlc=dlc, data=datagram[FRAME.size:], channel=channel,
                       is_rx=is_rx)


#: Where a frame's send time sits in its header.
SENT_AT = struct.Struct("<8xQ")


def _sent_at(datagram: bytes) -> int:
    return SENT_AT.unpack_from(datagram)[0]


class _JoinLock:
    """The channel's join lock: an abstract name bound while held; it vanishes with its process."""

    def __init__(self, channel: str):
        self.name = f"\0{_root()}{channel}/join"
        self.socket = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)

    def __enter__(self) -> "_JoinLock":
        deadline = time.monotonic() + JOIN_TIMEOUT_S
        while True:
            try:
                self.socket.bind(self.name)
                return self
            except OSError as error:
                if error.errno != errno.EADDRINUSE:
                    self.socket.close()
                    raise
            if time.monotonic() > deadline:
                self.socket.close()
                raise can.CanInitializationError(f"ipcbus: another member's join held {self.name[1:]!r} "
                                                 f"for over {JOIN_TIMEOUT_S:g} s")
            time.sleep(JOIN_RETRY_S)

    def __exit__(self, *exception) -> None:
        self.socket.close()


class IpcBus(BusABC):
    """A member of an ipcbus channel (see the module docstring).

    channel: the channel's name; receive_own_messages: also receive what this
    member sends; fd: send and receive CAN FD frames too (without it, as on
    SocketCAN, FD frames are refused to send and not received). Bit rates
    (``bitrate``, ``data_bitrate``) are accepted and ignored: the frames travel
    as fast as the processes take them.
    """

    def __init__(self, channel: Any = None, can_filters=None, receive_own_messages: bool = False, fd: bool = False,
                 **kwargs: Any):
        self.channel = check_channel(channel)
        self.channel_info = f"ipcbus channel {self.channel!r}"
        self.receive_own_messages, self.fd = receive_own_messages, bool(fd)
        self._can_protocol = CanProtocol.CAN_FD if self.fd else CanProtocol.CAN_20
        #: Frames not delivered to a member whose queue was full (a stalled process), since this member joined.
        self.dropped = 0
        self._lock = threading.Lock()
        self._connections: dict[int, socket.socket] = {}
        self._departed: set[int] = set()  # connections of members that left: no longer sent to, read to their end
        # connection -> (send time, connection, datagram) of its first frame not yet received (read, held)
        self._heads: dict[int, tuple[int, int, bytes]] = {}
        self._own: list[bytes] = []  # own frames for receive_own_messages, not yet received
        self._epoll = select.epoll()
        self._name = f"\0{_root()}{self.channel}/{os.getpid()}-{secrets.token_hex(4)}"
        self._listener = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        try:
            with _JoinLock(self.channel):
                self._listener.bind(self._name)
                self._listener.listen(socket.SOMAXCONN)
                self._listener.setblocking(False)
                for member in members(self.channel):
                    if member.name != self._name:
                        self._connect(member.name)
        except OSError as error:
            self._close_sockets()
            raise can.CanInitializationError(f"ipcbus: cannot join channel {self.channel!r}: {error}") from error
        except BaseException:
            self._close_sockets()
            raise
        self._epoll.register(self._listener, select.EPOLLIN)
        self._newcomers = select.poll()
        self._newcomers.register(self._listener, select.POLLIN)
        super().__init__(channel=self.channel, can_filters=can_filters, **kwargs)

    def _connect(self, name: str) -> None:
        connection = socket.socket(socket.AF_UNIX, socket.SOCK_SEQPACKET)
        connection.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER_BYTES)
        try:
            connection.connect(name)
        except OSError as error:
            connection.close()
            if error.errno in _DISCONNECTED:  # it left between the listing and now
                return
            raise
        self._add(connection)

    def _add(self, connection: socket.socket) -> None:
        connection.setblocking(False)
        self._connections[connection.fileno()] = connection
        self._epoll.register(connection, select.EPOLLIN)

    def _forget(self, connection: socket.socket) -> None:
        self._connections.pop(connection.fileno(), None)
        self._departed.discard(connection.fileno())
        self._heads.pop(connection.fileno(), None)
        self._epoll.unregister(connection)
        connection.close()

    def _accept_pending(self) -> None:
        """Take the connections of members that joined since (each its own, queued in the listener)."""
        while self._newcomers.poll(0):  # cheaper than a refused accept()
            try:
                connection, _ = self._listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            connection.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER_BYTES)
            self._add(connection)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        """Send ``msg`` to every other member without waiting (``timeout`` is not used): a member whose queue is
        full does not get it, counted in :attr:`dropped`."""
        if self._is_shutdown:
            raise can.CanOperationError("ipcbus: send on a bus that was shut down")
        if msg.is_fd and not self.fd:
            raise can.CanOperationError("ipcbus: a CAN FD frame on a bus opened without fd=True")
        try:
            datagram = encode_frame(msg)
        except (ValueError, struct.error) as error:
            raise can.CanOperationError(f"ipcbus: cannot send {msg}: {error}") from None
        with self._lock:
            self._accept_pending()
            for fd, connection in self._connections.items():
                if fd in self._departed:
                    continue
                try:
                    connection.send(datagram, SEND_FLAGS)
                except (BlockingIOError, InterruptedError):
                    self.dropped += 1
                except OSError as error:
                    if error.errno not in _DISCONNECTED:
                        raise can.CanOperationError(f"ipcbus: send failed: {error}") from error
                    self._departed.add(fd)  # what it sent before leaving is still read
            if self.receive_own_messages:
                self._own.append(datagram)

    def queued_bytes(self) -> int:
        """Bytes of this member's frames the others have not taken yet (the kernel's count, SIOCOUTQ): 0 once
        every member read everything this one sent."""
        with self._lock:
            self._accept_pending()
            return sum(struct.unpack("i", fcntl.ioctl(connection, termios.TIOCOUTQ, b"\0" * 4))[0]
                       for connection in self._connections.values())

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        """The next frame (the one sent first of those waiting), or None after ``timeout`` s (None: wait)."""
        deadline = None if timeout is None else time.monotonic() + timeout
        ready = None  # what the last wait found ready (None: look now)
        while True:
            with self._lock:
                if self._is_shutdown:
                    raise can.CanOperationError("ipcbus: receive on a bus that was shut down")
                taken = self._take(dict(self._epoll.poll(0) if ready is None else ready))
            ready = None
            if taken is not None:
                datagram, own = taken
                message = decode_frame(datagram, self.channel, is_rx=not own)
                if message.is_fd and not self.fd:
                    continue  # as SocketCAN without CAN_RAW_FD_FRAMES: not for a classic member
                return message, False
            remaining = None if deadline is None else deadline - time.monotonic()
            if remaining is not None and remaining <= 0:
                return None, False
            try:
                ready = self._epoll.poll(-1 if remaining is None else remaining)
            except (OSError, ValueError):  # shut down by another thread meanwhile
                if self._is_shutdown:
                    raise can.CanOperationError("ipcbus: the bus was shut down while receiving") from None
                raise

    def _take(self, ready: dict[int, int]) -> tuple[bytes, bool] | None:
        """Of the frames waiting (the first of each connection, and own ones), take the earliest sent; ``ready``:
        descriptor -> epoll events of a look just now."""
        heads = self._heads
        if self._listener.fileno() in ready:  # newcomers first: their frames may wait already
            self._accept_pending()
            ready = dict(self._epoll.poll(0))
        for fd in ready:
            if fd not in heads and fd in self._connections:
                datagram = self._read(self._connections[fd])
                if datagram is not None:
                    heads[fd] = (_sent_at(datagram), fd, datagram)
        earliest = min(heads.values()) if heads else None
        if self._own and (earliest is None or _sent_at(self._own[0]) <= earliest[0]):
            return self._own.pop(0), True
        if earliest is None:
            return None
        del heads[earliest[1]]
        return earliest[2], False

    def _read(self, connection: socket.socket) -> bytes | None:
        """The next datagram of ``connection``, or None when none waits; a member that left is forgotten once its
        last frame was read. Its leaving with frames of ours unread makes the kernel report ECONNRESET once,
        before the frames it sent us: those are read on."""
        for _ in range(2):
            try:
                datagram = connection.recv(FRAME.size + MAX_DATA, RECV_FLAGS)
            except (BlockingIOError, InterruptedError):
                return None
            except OSError as error:
                if error.errno == errno.ECONNRESET:
                    continue
                if error.errno not in _DISCONNECTED:
                    raise can.CanOperationError(f"ipcbus: receive failed: {error}") from error
                break
            if datagram:
                return datagram
            break  # end of file: that member left, and everything it sent was read
        self._forget(connection)
        return None

    def fileno(self) -> int:
        """An epoll descriptor, readable when a frame (or a newcomer's connection) waits."""
        return self._epoll.fileno()

    def shutdown(self) -> None:
        """Leave the channel (safe to call twice)."""
        if self._is_shutdown:
            return
        super().shutdown()
        with self._lock:
            self._close_sockets()

    def _close_sockets(self) -> None:
        self._listener.close()
        for connection in self._connections.values():
            connection.close()
        self._connections.clear()
        self._departed.clear()
        self._heads.clear()
        self._epoll.close()

    @staticmethod
    def _detect_available_configs() -> list[dict[str, Any]]:
        return [{"interface": "ipcbus", "channel": channel}
                for channel in sorted({member.channel for member in members()})]
