# The DBC file, loaded once, and the id plan derived from it.
"""Access to ``hand.dbc``, the single source of truth for ids, scaling and units.

Node ids follow CANopen: fingers 1 to 8, the wrench source 9, the controller
16. Frame ids are the DBC's; this module only finds them by kind and node.
"""

from __future__ import annotations

from functools import lru_cache
from importlib import resources

DBC_FILE = "hand.dbc"
MAX_FINGERS = 8
WRENCH_NODE = 9
CONTROLLER_NODE = 16


@lru_cache(maxsize=1)
def database() -> cantools.database.can.Database:
    """The protocol's cantools database (loaded once, strict; cantools is
    imported here, not with this module, which the light modules import)."""
    import cantools

    text = resources.files(__package__).joinpath(DBC_FILE).read_text()
    return cantools.database.load_string(text, database_format="dbc", strict=True)


def dbc_path() -> str:
    """Filesystem path of the shipped DBC (for cantools' command line)."""
    return str(resources.files(__package__).joinpath(DBC_FILE))


def finger_message(kind: str, node: int) -> cantools.database.can.Message:
    """The message ``FINGER_<node>_<KIND>`` (kind: STATE, SETPOINT,
    GEOMETRY_POSITION, GEOMETRY_NORMAL, GEOMETRY_TANGENT, GEOMETRY_FRICTION,
    HEARTBEAT, EMERGENCY) of finger ``node`` in 1..MAX_FINGERS."""
    return database().get_message_by_name(f"FINGER_{node}_{kind}")


#: E2E profile 2: one data id per counter value (its DataIDList).
DATA_IDS_PER_MESSAGE = 16


def e2e_data_ids(message: cantools.database.can.Message) -> tuple[int, ...] | None:
    """The E2E profile 2 DataIDList of a protected message: 16 data ids,
    the one for counter value k at index k (DBC attribute
    ``E2EDataIdList``, comma-separated), or None for an unprotected one."""
    attribute = message.dbc.attributes.get("E2EDataIdList") if message.dbc else None
    if attribute is None:
        return None
    data_ids = tuple(int(item) for item in attribute.value.split(","))
    if len(data_ids) != DATA_IDS_PER_MESSAGE or not all(0 <= item <= 255 for item in data_ids):
        raise ValueError(f"{message.name}: E2EDataIdList must hold {DATA_IDS_PER_MESSAGE} ids in 0..255, "
                         f"got {attribute.value!r}")
    return data_ids


def cycle_time_s(message: cantools.database.can.Message) -> float | None:
    """The message's ``GenMsgCycleTime`` in s, or None if it is not periodic."""
    return message.cycle_time / 1000.0 if message.cycle_time else None


def e2e_profile5_data_id(message: cantools.database.can.Message) -> int | None:
    """The E2E profile 5 data id (16 bits, DBC attribute ``E2EProfile5DataId``)
    of a CAN FD message protected by profile 5, or None."""
    attribute = message.dbc.attributes.get("E2EProfile5DataId") if message.dbc else None
    if attribute is None:
        return None
    if not 0 <= int(attribute.value) <= 0xFFFF:
        raise ValueError(f"{message.name}: E2EProfile5DataId must be in 0..65535, got {attribute.value!r}")
    return int(attribute.value)


def secoc_authentic_id(message: cantools.database.can.Message) -> int | None:
    """The frame id of the authentic message that a SecOC secured message
    carries (DBC attribute ``SecOCAuthenticId``), or None for a message that
    is not a secured one."""
    attribute = message.dbc.attributes.get("SecOCAuthenticId") if message.dbc else None
    return None if attribute is None else int(attribute.value)


def secoc_data_id(message: cantools.database.can.Message) -> int:
    """The 16-bit data id of a secured message in its MAC's input (DBC attribute ``SecOCDataId``)."""
    return int(message.dbc.attributes["SecOCDataId"].value)


def counter_modulus(message: cantools.database.can.Message) -> tuple[int, int] | None:
    """(lowest value, number of values) of a protected message's ``Counter``
    from its DBC range: (0, 16) for profile 2's 4-bit counter, (0, 256) for
    profile 5's rolling 8-bit one, (1, 240) for the FD wrench's SYNC counter;
    None without a Counter signal."""
    signal = next((signal for signal in message.signals if signal.name == "Counter"), None)
    if signal is None:
        return None
    return int(signal.minimum), int(signal.maximum) - int(signal.minimum) + 1
