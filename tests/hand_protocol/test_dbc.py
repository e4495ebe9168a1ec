# The DBC itself: CANopen id plan, arbitration order, cycle times, E2E ids, cantools' own tools.
import subprocess
import sys

from hand_protocol import database, dbc_path
from hand_protocol.database import e2e_data_ids
from tests.conftest import REPOSITORY


def _id(name):
    return database().get_message_by_name(name).frame_id


#: CAN FD data lengths (DLC 9..15 code 12, 16, 20, 24, 32, 48, 64 bytes)
FD_LENGTHS = (*range(9), 12, 16, 20, 24, 32, 48, 64)


def test_every_message_is_classic_can_but_the_fd_profiles_two():
    fd = set()
    for message in database().messages:
        assert not message.is_extended_frame and message.frame_id <= 0x7FF
        if message.is_fd:
            fd.add(message.name)
            assert message.length in FD_LENGTHS and message.length > 8, message.name
        else:
            assert message.length <= 8, message.name
    assert fd == {"SETPOINT_ALL", "WRENCH"} | {message.name for message in database().messages
                                               if message.name.endswith("_SECURED")}


def test_fd_messages_are_e2e_profile_5():
    from hand_protocol.database import e2e_profile5_data_id

    data_ids = {}
    for name in ("SETPOINT_ALL", "WRENCH"):
        message = database().get_message_by_name(name)
        signals = {signal.name: signal for signal in message.signals}
        assert (signals["Crc"].start, signals["Crc"].length) == (0, 16)
        assert (signals["Counter"].start, signals["Counter"].length) == (16, 8)
        data_ids[name] = e2e_profile5_data_id(message)
        assert e2e_data_ids(message) is None
    assert len(set(data_ids.values())) == 2 and all(0 <= value <= 0xFFFF for value in data_ids.values())
    assert _id("SETPOINT_ALL") == 0x200 and _id("WRENCH") == 0x18B


def test_canopen_id_plan():
    assert _id("NMT") == 0x000 and _id("SYNC") == 0x080
    for node in range(1, 9):
        assert _id(f"FINGER_{node}_EMERGENCY") == 0x080 + node
        assert _id(f"FINGER_{node}_HEARTBEAT") == 0x700 + node
        assert _id(f"FINGER_{node}_STATE") == 0x180 + node      # TPDO1
        assert _id(f"FINGER_{node}_SETPOINT") == 0x200 + node   # RPDO1
        for page, kind in enumerate(("POSITION", "NORMAL", "TANGENT", "FRICTION")):  # TPDO2 and above
            assert _id(f"FINGER_{node}_GEOMETRY_{kind}") == 0x280 + 0x10 * page + node
    assert _id("WRENCH_EMERGENCY") == 0x089 and _id("WRENCH_HEARTBEAT") == 0x709
    assert _id("CONTROLLER_HEARTBEAT") == 0x710


def test_more_urgent_frames_win_arbitration():
    """Lower id wins: NMT, SYNC, emergencies, then the tick's inputs
    (states, wrench), the tick's outputs (setpoints), geometry, status,
    heartbeats."""
    order = ["NMT", "SYNC", "FINGER_8_EMERGENCY", "FINGER_1_STATE", "WRENCH_TORQUE", "FINGER_1_SETPOINT",
             "FINGER_8_SETPOINT", "FINGER_1_GEOMETRY_POSITION", "FINGER_8_GEOMETRY_FRICTION", "CONTROLLER_STATUS",
             "FINGER_1_HEARTBEAT"]
    ids = [_id(name) for name in order]
    assert ids == sorted(ids) and len(set(ids)) == len(ids)


def test_periodic_messages_have_a_cycle_time_and_others_do_not():
    periodic = {"SYNC", "WRENCH_FORCE", "WRENCH_TORQUE", "WRENCH", "SETPOINT_ALL", "CONTROLLER_STATUS"}
    for message in database().messages:
        name = message.name.removesuffix("_SECURED")  # a secured message has its authentic message's cycle
        expected = (name in periodic or name.endswith(("_STATE", "_SETPOINT", "_HEARTBEAT")))
        assert bool(message.cycle_time) == expected, message.name


def test_e2e_protection_and_data_id_lists():
    protected = {message.name: e2e_data_ids(message) for message in database().messages
                 if e2e_data_ids(message) is not None}
    kinds = ("STATE", "SETPOINT", "GEOMETRY_POSITION", "GEOMETRY_NORMAL", "GEOMETRY_TANGENT", "GEOMETRY_FRICTION")
    assert set(protected) == ({f"FINGER_{n}_{kind}" for n in range(1, 9) for kind in kinds}
                              | {"WRENCH_FORCE", "WRENCH_TORQUE"})
    for counter in range(16):  # no two messages share a data id at the same counter: no masquerading
        assert len({data_ids[counter] for data_ids in protected.values()}) == len(protected)
    assert all(len(set(data_ids)) == 16 for data_ids in protected.values())       # one per counter value
    assert len({data_ids[0] for data_ids in protected.values()}) == len(protected)  # no two lists alike
    for name in protected:
        signals = {signal.name: signal for signal in database().get_message_by_name(name).signals}
        assert (signals["Crc"].start, signals["Crc"].length) == (0, 8)
        assert (signals["Counter"].start, signals["Counter"].length) == (8, 4)


def test_physical_signals_have_units():
    for message in database().messages:
        for signal in message.signals:
            if signal.name.startswith(("Measured", "Setpoint", "WrenchF", "Position")):
                assert signal.unit in ("N", "m"), (message.name, signal.name)
            if signal.name.startswith("WrenchT"):
                assert signal.unit == "N.m"


def test_cantools_dump_runs_clean():
    completed = subprocess.run([sys.executable, "-m", "cantools", "dump", dbc_path()],
                               capture_output=True, text=True, timeout=60)
    assert completed.returncode == 0 and completed.stderr == ""
    assert "FINGER_8_SETPOINT" in completed.stdout


def test_protocol_table_in_the_docs_matches_the_dbc():
    from hand_protocol.table import protocol_table

    assert (REPOSITORY / "docs" / "protocol.md").read_text() == protocol_table(), \
        "docs/protocol.md is stale: run python -m hand_protocol table --out docs/protocol.md"
