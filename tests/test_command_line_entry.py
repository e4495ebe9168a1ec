# How each command line starts and ends: --version, the console scripts' names, Ctrl-C while loading, SIGTERM.
"""Subprocesses, as a user or a service manager runs them."""

from __future__ import annotations

import signal
import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import pytest

from tests.conftest import REPOSITORY

PACKAGES = ("controller", "firmware_sim", "hand_protocol")
SCRIPTS = {"grasp-controller": "controller", "grasp-firmware-sim": "firmware_sim",
           "grasp-hand-protocol": "hand_protocol"}
BIN = Path(sys.executable).parent
#: Runs a command line with a Ctrl-C (a KeyboardInterrupt, as SIGINT's default handler raises) at the moment
#: module ``sys.argv[2]`` is first imported: ``python -m PACKAGE --help``, or the console script's file (argv[1]).
CTRL_C_WHILE_LOADING = """
import runpy, sys
target, module = sys.argv[1], sys.argv[2]


class CtrlC:
    def find_spec(self, name, path=None, target=None):
        if name == module:
            raise KeyboardInterrupt


sys.meta_path.insert(0, CtrlC())
if target.startswith("/"):
    sys.argv = [target, "--help"]
    runpy.run_path(target, run_name="__main__")
else:
    sys.argv = [target, "--help"]
    runpy.run_module(target, run_name="__main__", alter_sys=True)
"""
#: A module each command line loads on its way to main(): its own cli, and the heaviest library it imports.
LOADED_ON_THE_WAY = {"controller": ("controller.cli", "numba"), "firmware_sim": ("firmware_sim.cli", "cantools"),
                     "hand_protocol": ("hand_protocol.cli", "argparse")}


def _run(argv: list[str], **options) -> subprocess.CompletedProcess:
    return subprocess.run(argv, cwd=REPOSITORY, capture_output=True, text=True, timeout=120, **options)


@pytest.mark.parametrize("package", PACKAGES)
def test_version_is_the_distribution_s(package):
    completed = _run([sys.executable, "-m", package, "--version"])
    assert completed.returncode == 0, completed.stderr
    assert completed.stdout == f"python -m {package} (grasp-force-can) {version('grasp-force-can')}\n"


@pytest.mark.parametrize("script", sorted(SCRIPTS))
def test_a_console_script_calls_itself_by_its_name(script):
    path = BIN / script
    assert path.exists(), f"{path} missing: reinstall with pip install -e . (pyproject.toml's [project.scripts])"
    assert _run([str(path), "--version"]).stdout == f"{script} (grasp-force-can) {version('grasp-force-can')}\n"
    refused = _run([str(path), "fly"])
    assert refused.returncode == 2 and refused.stderr.startswith(f"usage: {script} "), refused.stderr
    assert f"{script}: error: argument command" in refused.stderr


@pytest.mark.parametrize("package, module", [(package, module) for package, modules in LOADED_ON_THE_WAY.items()
                                             for module in modules])
def test_ctrl_c_while_the_command_line_loads_is_one_line_and_exit_130(package, module):
    completed = _run([sys.executable, "-c", CTRL_C_WHILE_LOADING, package, module])
    assert (completed.returncode, completed.stderr) == (130, "interrupted by SIGINT\n")


@pytest.mark.parametrize("script", sorted(SCRIPTS))
def test_ctrl_c_while_a_console_script_loads_is_one_line_and_exit_130(script):
    for module in LOADED_ON_THE_WAY[SCRIPTS[script]]:
        completed = _run([sys.executable, "-c", CTRL_C_WHILE_LOADING, str(BIN / script), module])
        assert (completed.returncode, completed.stderr) == (130, "interrupted by SIGINT\n"), module


def test_sigterm_ends_bench_loop_with_one_line_and_exit_143():
    process = subprocess.Popen([sys.executable, "-m", "controller", "bench", "loop", "--duration", "600",
                                "--profile", "250 Hz classic"], cwd=REPOSITORY, stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
    try:
        first = process.stderr.readline()  # written once main() runs, with SIGTERM's handler in place
        process.send_signal(signal.SIGTERM)
        out, err = process.communicate(timeout=60)
    finally:
        process.kill()
    assert first.startswith("bench loop: 250 Hz classic"), first + err
    assert process.returncode == 143 and err.splitlines()[-1] == "interrupted by SIGTERM", err
    assert "Traceback" not in err
    assert out == ""
