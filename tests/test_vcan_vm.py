# Where the kernel has no vcan0 (CI here), the system tests needing a real SocketCAN run inside scripts/vcan-vm.
"""Only the vcan0 cases marked ``vcan`` run there (``-m vcan``): candump observing the classic and
the CAN FD two-process runs, the CAN FD fault run (the kernel's handling of bad and classic frames
on an FD socket) and vcan0 down and up; every system test also runs natively on ipcbus in the
normal run (tests/system/conftest.py, docs/testing.md). The VM measures how much slower it runs
than this machine (VCAN_VM_SLOWDOWN, with this interpreter as the speed probe's), and the tests
scale their tick rate and waits by it (tests/system/conftest.py, VcanTiming)."""
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.conftest import REPOSITORY

#: Set-up (apt, kernel download, initramfs) and boot must be done by then, s.
BOOT_DEADLINE_S = 300
RUN_DEADLINE_S = 1500
ATTEMPTS = 3


def _kill(process):
    try:
        os.killpg(process.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    process.wait()


@pytest.mark.skipif(Path("/sys/class/net/vcan0").exists(), reason="vcan0 exists: the system tests run natively")
def test_system_tests_pass_inside_the_vcan_vm(tmp_path):
    if not (shutil.which("qemu-system-x86_64") or os.geteuid() == 0):
        if os.environ.get("CI"):
            pytest.fail("CI has neither vcan0 nor a way to boot the vcan VM (qemu, or root to install it)")
        pytest.skip("LOUD SKIP: neither vcan0 nor qemu (or root to install it): the vcan system tests did not run")
    for attempt in range(1, ATTEMPTS + 1):
        out = tmp_path / f"attempt-{attempt}"
        log = tmp_path / f"attempt-{attempt}.log"
        with log.open("w") as sink:
            process = subprocess.Popen(
                [str(REPOSITORY / "scripts" / "vcan-vm"), "--out", str(out), "--", sys.executable, "-m", "pytest",
                 "-q", "-p", "no:cacheprovider", "--color=no", "-m", "vcan", "tests/system"],
                cwd=REPOSITORY, stdout=sink, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                start_new_session=True, env={**os.environ, "VCAN_VM_PYTHON": sys.executable})
            started = time.monotonic()
            while process.poll() is None and not (out / ".vcan-vm-booted").exists() \
                    and time.monotonic() - started < BOOT_DEADLINE_S:
                time.sleep(1.0)
            if process.poll() is None and not (out / ".vcan-vm-booted").exists():
                _kill(process)
                print(f"attempt {attempt}: the VM did not boot within {BOOT_DEADLINE_S} s; retrying")
                continue
            try:
                process.wait(timeout=RUN_DEADLINE_S)
            except subprocess.TimeoutExpired:
                _kill(process)
                pytest.fail(f"the VM run did not finish within {RUN_DEADLINE_S} s:\n{log.read_text()[-4000:]}")
        break
    else:
        pytest.fail(f"the VM did not boot in {ATTEMPTS} attempts:\n{log.read_text()[-4000:]}")
    output = log.read_text()
    print(output[-4000:])
    slowdown = out / ".vcan-vm-slowdown"
    print(f"VCAN_VM_SLOWDOWN {slowdown.read_text().strip() if slowdown.exists() else 'not written'}")
    assert process.returncode == 0, output[-6000:]
    assert " passed" in output and " skipped" not in output
    assert "vcan timing: slowdown" in output  # the tests ran at the rates and waits scaled to the VM's speed
