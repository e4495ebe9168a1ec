# The simulated finger bus: finger nodes and a wrench source that answer the controller over CAN.
"""Simulated finger bus.

:class:`FingerBusSimulator` runs N finger nodes and a wrench source on any
``can.BusABC`` handed in, speaking :mod:`hand_protocol`. It never imports
the controller. Each finger watches the controller's heartbeat and its own
setpoints, and holds, then ramps down or opens when they stop
(:mod:`firmware_sim.watchdog`).

The simulator's names load on first use (PEP 562), so python-can's loader of
the ``ipcbus`` interface (:mod:`firmware_sim.ipcbus`) and ``python -m
firmware_sim --help`` do not wait for the codec and the scenario parser.
"""

from importlib import import_module

from .errors import ScenarioError, SimulatorError

#: The public names of the heavier modules, each imported from its module on first use.
_LAZY = {"DEFAULT_SCENARIO": ".scenario", "Scenario": ".scenario", "load_scenario": ".scenario",
         "scenario_from_dict": ".scenario", "FingerBusSimulator": ".simulator"}

__all__ = ["DEFAULT_SCENARIO", "FingerBusSimulator", "Scenario", "ScenarioError", "SimulatorError",
           "load_scenario", "scenario_from_dict"]


def __getattr__(name: str):
    """A name of :data:`_LAZY`, imported from its module on first use."""
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    value = getattr(import_module(module, __name__), name)
    globals()[name] = value
    return value
