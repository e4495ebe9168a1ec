# Errors of the finger bus simulator.
"""Typed errors of :mod:`firmware_sim`."""


class SimulatorError(Exception):
    """Base class of the simulator's errors."""


class ScenarioError(SimulatorError, ValueError):
    """A scenario file is malformed; the message names the field. A
    ValueError too, so a caller that does not import this package (the
    controller's demo starts the peer through an entry point) can catch it."""
