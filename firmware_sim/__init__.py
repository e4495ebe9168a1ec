# The simulated finger bus: finger nodes and a wrench source that answer the controller over CAN.
"""Simulated finger bus.

:class:`FingerBusSimulator` runs N finger nodes and a wrench source on any
``can.BusABC`` handed in, speaking :mod:`hand_protocol`. It never imports
the controller. Each finger watches the controller's heartbeat and its own
setpoints, and holds, then ramps down or opens when they stop
(:mod:`firmware_sim.watchdog`).
"""

from .errors import ScenarioError, SimulatorError
from .scenario import DEFAULT_SCENARIO, Scenario, load_scenario, scenario_from_dict
from .simulator import FingerBusSimulator

__all__ = ["DEFAULT_SCENARIO", "FingerBusSimulator", "Scenario", "ScenarioError", "SimulatorError",
           "load_scenario", "scenario_from_dict"]
