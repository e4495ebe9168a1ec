# Fixtures for the protocol tests: one valid message of every DBC message.
import pytest

from hand_protocol import messages as m


def one_of_each():
    """A valid typed message for every message in the DBC (75 of them: 73 classic, 2 CAN FD)."""
    items = [m.Nmt(m.NmtCommand.START, 0), m.Sync(7), m.WrenchForce(0, 1.0, 1.0, -1.0),
             m.WrenchTorque(0, 0.0, 0.5, 0.5), m.GeometryRequest(0),
             m.ControllerStatus(1, 3, 0, 0, 27.94),
             m.Heartbeat(9, m.NodeState.OPERATIONAL), m.Heartbeat(16, m.NodeState.PRE_OPERATIONAL),
             m.Emergency(9, 0x5000, 1, 0), m.Wrench(17, 1.0, 1.0, -1.0, 0.0, 0.5, 0.5),
             m.AllSetpoints.of(9, {1: (4.0, 0.5, -0.5), 2: (3.0, 0.0, 0.25), 4: (2.5, -0.1, 0.0)})]
    for node in range(1, 9):
        items += [m.ContactState(node, 1, 3.0, 0.1, -0.2), m.ForceSetpoint(node, 2, 4.0, 0.5, -0.5),
                  m.PositionPage(node, 1, -0.1, -0.02, 0.0, counter=3), m.NormalPage(node, 1, 0.0, 0.0, 1.0, counter=3),
                  m.TangentPage(node, 1, 1.0, 0.0, 0.0, counter=3), m.FrictionPage(node, 1, 0.4, True, counter=3),
                  m.Heartbeat(node, m.NodeState.BOOT),
                  m.Emergency(node, 0x8110, 1, 42)]
    return items


@pytest.fixture
def every_message():
    return one_of_each()
