# Dependency rules: the optimizer imports no CAN and no test-only solver; the packages stay apart.
import subprocess
import sys

import pytest

from tests.conftest import REPOSITORY

FORBIDDEN = {
    "controller.optim": ["can", "cantools", "cvxpy", "clarabel", "firmware_sim", "hand_protocol"],
    "controller.fixedpoint": ["can", "cantools", "cvxpy", "clarabel", "firmware_sim", "hand_protocol"],
    "controller.results.collect": ["firmware_sim"],
    "controller.cli": ["cvxpy", "clarabel", "firmware_sim"],
    "controller.demo": ["firmware_sim", "cvxpy"],
    "controller.session": ["firmware_sim", "cvxpy"],
    "controller.bench.loop": ["firmware_sim"],
    "hand_protocol": ["controller", "firmware_sim"],
    "firmware_sim": ["controller"],
}


@pytest.mark.parametrize("module", sorted(FORBIDDEN))
def test_module_does_not_import(module):
    probe = (f"import sys, {module}; "
             f"print(','.join(m for m in {FORBIDDEN[module]!r} if m in sys.modules))")
    completed = subprocess.run([sys.executable, "-c", probe], cwd=REPOSITORY, capture_output=True,
                               text=True, check=True)
    assert completed.stdout.strip() == "", f"{module} imports {completed.stdout.strip()}"


def test_controller_source_never_names_the_simulator_module():
    """The demo reaches firmware_sim only through the bus-peer entry point."""
    for path in (REPOSITORY / "controller").rglob("*.py"):
        text = path.read_text()
        assert "import firmware_sim" not in text and "from firmware_sim" not in text, path


#: The one module of hand_protocol that opens a bus: the command lines' choice of it, which the controller's and the
#: simulator's share because they may not import each other.
COMMAND_LINE_BUS = "bus_config.py"


def test_protocol_package_does_no_bus_io():
    """cantools imports python-can itself, so look at the source: no module
    of hand_protocol but the command lines' bus imports can or opens a bus."""
    for path in (REPOSITORY / "hand_protocol").glob("*.py"):
        text = path.read_text()
        if path.name == COMMAND_LINE_BUS:
            continue
        assert "import can\n" not in text and "from can " not in text and "can.Bus" not in text, path.name
