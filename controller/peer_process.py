# The finger bus as a process of its own: `python -m firmware_sim run` started, awaited and stopped by command line.
"""PeerProcess: the bus peer of ``demo --peer process`` and ``bench loop``.

The controller never imports firmware_sim: it starts the finger bus as
``sys.executable -m firmware_sim run`` with that command's own bus options,
scenario, profile (``--fd``) and keys (``--auth --key-file``, a file only its
owner reads, in a private folder removed at the end), in a process group of
its own (a Ctrl-C at the terminal reaches the controller, which stops the
finger bus after its safe state) that the kernel ends with SIGTERM should the
controller die first. Ready means heard: the wrench source's heartbeat on the
controller's bus (its boot-up heartbeat follows every finger's). Stopped
with SIGINT, as at a terminal, then killed after STOP_TIMEOUT_S; the
summary is the JSON ``firmware_sim run --summary`` writes as it ends.
"""

from __future__ import annotations

import ctypes
import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Callable, Sequence

import can

from hand_protocol import WRENCH_NODE, DecodeError, Heartbeat, decode
from hand_protocol.secoc import Keys, write_key_file

#: s the finger bus process gets to be heard on the bus (its interpreter, numpy and the codec load first).
STARTUP_TIMEOUT_S = 60.0
#: s the finger bus process gets to write its summary and exit after SIGINT, before it is killed.
STOP_TIMEOUT_S = 10.0
#: Linux prctl option: the signal a child gets when its parent dies (linux/prctl.h).
PR_SET_PDEATHSIG = 1


class PeerProcessError(RuntimeError):
    """The finger bus process did not start, died, or left no summary."""


def _ending_with_this_process() -> Callable[[], None]:
    """What a child runs before exec so that it gets SIGTERM when this process
    dies, even by SIGKILL (prctl, resolved here: the child only calls it), or
    ends at once should this process have died already."""
    prctl, parent = ctypes.CDLL(None, use_errno=True).prctl, os.getpid()

    def end_with_parent() -> None:
        prctl(PR_SET_PDEATHSIG, signal.SIGTERM)
        if os.getppid() != parent:
            os._exit(1)

    return end_with_parent


class PeerProcess:
    """``firmware_sim run`` on the bus of ``bus_arguments`` (its ``-i``,
    ``-c``, ... options) with ``scenario`` (file or bundled name; None: the
    simulator's default), in the CAN FD profile with ``fd``, its force frames
    secured under ``keys`` (needs ``fd``): their key file, whose freshness
    store both processes share, or a copy of ephemeral ones.

    Use as a context manager, or call :meth:`start` and :meth:`shutdown`
    (safe twice); :meth:`summary` after shutdown."""

    def __init__(self, bus_arguments: Sequence[str], scenario: str | None = None, *, fd: bool = False,
                 keys: Keys | None = None):
        self.folder = Path(tempfile.mkdtemp(prefix="grasp-peer-"))  # mode 0700: the key file's home
        self.summary_path = self.folder / "summary.json"
        self.errors_path = self.folder / "stderr.txt"
        self.command = [sys.executable, "-m", "firmware_sim", "run", *bus_arguments,
                        "--summary", str(self.summary_path)]
        self.command += ["--fd"] if fd else []
        self.command += ["--scenario", scenario] if scenario else []
        if keys is not None and keys.source is None:  # ephemeral keys: a copy only this user can read
            write_key_file(self.folder / "keys.json", keys)
        if keys is not None:
            self.command += ["--auth", "--key-file", str(keys.source or self.folder / "keys.json")]
        self.process: subprocess.Popen | None = None
        self._summary: dict | None = None
        self._failure: str | None = None
        self._stopped = False

    def __enter__(self) -> "PeerProcess":
        return self

    def __exit__(self, *exception) -> None:
        self.shutdown()

    def start(self, bus: can.BusABC, timeout_s: float = STARTUP_TIMEOUT_S) -> "PeerProcess":
        """Start the process and return once the wrench source's heartbeat is
        heard on ``bus`` (the controller's); raises PeerProcessError when the
        process exits first or is not heard within ``timeout_s`` s."""
        with open(self.errors_path, "w") as errors:
            self.process = subprocess.Popen(self.command, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                            stderr=errors, process_group=0, preexec_fn=_ending_with_this_process())
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise PeerProcessError(f"the finger bus process ended at start-up ({self._ending()}): "
                                       f"{self._last_error_line()}")
            frame = bus.recv(timeout=0.05)
            if frame is not None and _is_wrench_heartbeat(frame):
                return self
        raise PeerProcessError(f"the finger bus process was not heard on the bus within {timeout_s:g} s")

    def shutdown(self) -> None:
        """SIGINT, the summary once it exits, a kill after STOP_TIMEOUT_S; idempotent."""
        if self._stopped:
            return
        self._stopped = True
        try:
            if self.process is not None:
                self._stop()
        finally:
            if self.process is not None and self.process.poll() is None:
                self.process.kill()
                self.process.wait()
            shutil.rmtree(self.folder, ignore_errors=True)

    def summary(self) -> dict:
        """The finger bus's summary (``firmware_sim run --summary``, with its
        run identity: bus, start, host, version); PeerProcessError when the
        process failed or left none."""
        if self._summary is None:
            raise PeerProcessError(self._failure or "the finger bus process has not stopped yet")
        return self._summary

    def _stop(self) -> None:
        """SIGINT to a running process, then its summary; a process that ended on its own failed unless it exited 0."""
        if self.process.poll() is None:
            self.process.send_signal(signal.SIGINT)
            try:
                self.process.wait(STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self._failure = f"the finger bus process did not stop within {STOP_TIMEOUT_S:g} s of SIGINT"
                return
        elif self.process.returncode != 0:
            self._failure = (f"the finger bus process died during the run ({self._ending()}): "
                             f"{self._last_error_line()}")
            return
        try:
            self._summary = json.loads(self.summary_path.read_text())
        except (OSError, ValueError) as error:
            self._failure = f"the finger bus process left no summary ({error})"

    def _ending(self) -> str:
        """How the process ended: its exit status, or the signal that killed it."""
        code = self.process.returncode
        return f"exit {code}" if code >= 0 else f"killed by {signal.Signals(-code).name}"

    def _last_error_line(self) -> str:
        """The process's last line on stderr (its error), or a note that it printed none."""
        lines = self.errors_path.read_text(errors="replace").strip().splitlines()
        return lines[-1].removeprefix("error: ") if lines else "(nothing on stderr)"


def _is_wrench_heartbeat(frame: can.Message) -> bool:
    try:
        message = decode(frame.arbitration_id, frame.data, extended=frame.is_extended_id, remote=frame.is_remote_frame)
    except DecodeError:
        return False
    return isinstance(message, Heartbeat) and message.node == WRENCH_NODE
