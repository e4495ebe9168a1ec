# Runs many command lines as processes forked from one that has loaded them: a process each, without the imports.
"""``python -m PACKAGE ARGS`` as a user runs it, less the second of imports:
the parent imports the three command lines once, then each case is a child
forked from it that sets its folder, environment and ``sys.argv``, runs the
package's ``__main__`` path (:func:`hand_protocol.launch.run_command_line`),
and leaves with its exit code. Its stdout and stderr are its own files, read
back as a :class:`subprocess.CompletedProcess`; an exception nothing caught
prints its traceback and exits 1, as the interpreter does.

Children are forked from the calling thread only (a fork from a thread pool
could copy a lock another thread holds) and run ``parallel`` at a time.
"""

from __future__ import annotations

import importlib
import os
import signal
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path
from typing import Mapping, Sequence

PACKAGES = ("controller", "firmware_sim", "hand_protocol")


def _child(argv: Sequence[str], cwd: Path, environment: Mapping[str, str], out: Path, err: Path) -> None:
    """In the forked child: run ``python -m argv[0] argv[1:]``; never returns."""
    code = 1
    try:
        os.chdir(cwd)
        os.environ.clear()
        os.environ.update(environment)
        for fd, path in ((1, out), (2, err)):
            handle = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            os.dup2(handle, fd)
            os.close(handle)
        # new streams on the new descriptors, as the interpreter opens them (pytest's capture replaced the old)
        sys.stdout = sys.__stdout__ = open(1, "w", encoding="utf-8", closefd=False)
        sys.stderr = sys.__stderr__ = open(2, "w", encoding="utf-8", errors="backslashreplace", closefd=False,
                                           buffering=1)
        package = argv[0]
        sys.argv = [str(Path(importlib.import_module(package).__file__).with_name("__main__.py")), *argv[1:]]
        from hand_protocol.launch import run_command_line

        code = run_command_line(f"{package}.cli")
    except SystemExit as exit_:
        code = exit_.code if isinstance(exit_.code, int) else (0 if exit_.code is None else 1)
        if not isinstance(exit_.code, int) and exit_.code is not None:
            print(exit_.code, file=sys.stderr)
    except BaseException:  # what the interpreter would print for an uncaught exception
        traceback.print_exc()
        code = 1
    finally:
        try:
            sys.stdout.flush()
            sys.stderr.flush()
        finally:
            os._exit(code if isinstance(code, int) else 1)


def _wait_for_one(running: Mapping[int, tuple[str, float, Path, Path]], timeout_s: float) -> tuple[int, int]:
    """The pid and wait status of the next child to end; kills those past ``timeout_s`` s meanwhile."""
    while True:
        pid, status = os.waitpid(-1, os.WNOHANG)
        if pid != 0:
            return pid, status
        for child, (_, started, _, _) in running.items():
            if time.monotonic() - started > timeout_s:
                os.kill(child, signal.SIGKILL)
        time.sleep(0.005)


def run_all(runs: Mapping[str, Sequence[str]], cwd: Path, environment: Mapping[str, str], *, parallel: int = 4,
            timeout_s: float = 60.0) -> dict[str, subprocess.CompletedProcess]:
    """Each ``name -> argv after python -m`` as a forked process in ``cwd``
    with ``environment``; a case still running after ``timeout_s`` s is killed
    and gets returncode None and a "timed out" stderr, as the subprocess
    runner gives."""
    for package in PACKAGES:
        importlib.import_module(f"{package}.cli")
    results: dict[str, subprocess.CompletedProcess] = {}
    pending = list(runs.items())
    running: dict[int, tuple[str, float, Path, Path]] = {}
    with tempfile.TemporaryDirectory(prefix="forked-") as folder:
        while pending or running:
            while pending and len(running) < parallel:
                name, argv = pending.pop(0)
                out, err = Path(folder) / f"{len(pending)}.out", Path(folder) / f"{len(pending)}.err"
                sys.stdout.flush()
                sys.stderr.flush()
                pid = os.fork()
                if pid == 0:
                    _child(argv, cwd, environment, out, err)
                running[pid] = (name, time.monotonic(), out, err)
            pid, status = _wait_for_one(running, timeout_s)
            name, started, out, err = running.pop(pid)
            timed_out = os.WIFSIGNALED(status) and time.monotonic() - started > timeout_s
            code = None if timed_out else os.waitstatus_to_exitcode(status)
            stderr = err.read_text(errors="replace") + (f"timed out after {timeout_s:g} s" if timed_out else "")
            results[name] = subprocess.CompletedProcess(list(runs[name]), code, out.read_text(errors="replace"),
                                                        stderr)
    return results
