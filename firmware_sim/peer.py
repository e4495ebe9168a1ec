# The simulator as a bus peer plug-in: how `python -m controller demo` starts it without importing it.
"""Entry point ``grasp_force.bus_peers: firmware_sim`` (see pyproject.toml).

The controller finds bus peers through this entry-point group, as python-can
finds its interfaces, so it never imports this package by name.
"""

from __future__ import annotations

import can

from hand_protocol.secoc import Keys

from .scenario import DEFAULT_SCENARIO, load_scenario
from .simulator import FingerBusSimulator


def start_peer(bus: can.BusABC, scenario: str | None = None, *, fd: bool = False,
               keys: Keys | None = None) -> FingerBusSimulator:
    """Start the finger bus on ``bus`` (scenario file or bundled name, default
    the paper's; ``fd``: in the CAN FD bus profile; ``keys``: its frames
    secured, of which it keeps its own nodes'); the caller calls
    ``shutdown()`` and may read ``summary()``. A bad scenario raises
    ScenarioError, a ValueError, before anything starts."""
    return FingerBusSimulator(bus, load_scenario(scenario or DEFAULT_SCENARIO), fd=fd, keys=keys).start()
