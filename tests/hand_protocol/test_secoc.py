# SecOC-style secured frames: DBC layout, MACs against an RFC 4493 CMAC built here, freshness, per-link keys, key files.
import json
import stat

import pytest
from cryptography.hazmat.primitives.ciphers import Cipher, algorithms, modes

from hand_protocol import (AllSetpoints, ContactState, Emergency, ForceSetpoint, FrictionPage, Nmt, NmtCommand, Sync,
                           Wrench, database, encode)
from hand_protocol.bus_load import fd_length
from hand_protocol.errors import EncodeError, LengthError
from hand_protocol.secoc import (FRESHNESS_BITS, MAC_BYTES, RESYNC_EPOCHS, AuthError, KeyFileError, Keys, SecOC,
                                 layouts, load_key_file, secured_ids, write_key_file)

DBC = database()
SECURED = [message for message in DBC.messages if message.name.endswith("_SECURED")]
KEYS = Keys({node: bytes([node]) * 16 for node in (1, 2, 3, 4, 9)})


# --- an independent AES-CMAC (RFC 4493) from the AES block cipher alone ------------------------------

def _aes(key: bytes, block: bytes) -> bytes:
    encryptor = Cipher(algorithms.AES(key), modes.ECB()).encryptor()
    return encryptor.update(block) + encryptor.finalize()


def _double(block: bytes) -> bytes:
    value = int.from_bytes(block, "big") << 1
    if value >> 128:
        value = (value & ((1 << 128) - 1)) ^ 0x87
    return value.to_bytes(16, "big")


def rfc4493_cmac(key: bytes, message: bytes) -> bytes:
    k1 = _double(_aes(key, bytes(16)))
    k2 = _double(k1)
    blocks = [message[i:i + 16] for i in range(0, len(message), 16)] or [b""]
    last = blocks[-1]
    if len(last) == 16:
        last = bytes(a ^ b for a, b in zip(last, k1))
    else:
        padded = last + b"\x80" + bytes(15 - len(last))
        last = bytes(a ^ b for a, b in zip(padded, k2))
    state = bytes(16)
    for block in blocks[:-1] + [last]:
        state = _aes(key, bytes(a ^ b for a, b in zip(state, block)))
    return state


def test_the_reference_cmac_gives_rfc_4493s_examples():
    key = bytes.fromhex("2b7e151628aed2a6abf7158809cf4f3c")
    assert rfc4493_cmac(key, b"").hex() == "bb1d6929e95937287fa37d129b756746"
    assert rfc4493_cmac(key, bytes.fromhex("6bc1bee22e409f96e93d7e117393172a")).hex() == \
        "070a16b46b4d4144f79bdd9dd04a287c"
    message = bytes.fromhex("6bc1bee22e409f96e93d7e117393172aae2d8a571e03ac9c9eb76fac45af8e5130c81c46a35ce411")
    assert rfc4493_cmac(key, message).hex() == "dfa66747de9ae63030ca32611497c827"


# --- the DBC's secured messages -----------------------------------------------------------------------

def test_every_force_geometry_and_emergency_frame_has_a_secured_message_that_mirrors_it():
    names = {message.name for message in SECURED}
    kinds = ("STATE", "SETPOINT", "EMERGENCY", "GEOMETRY_POSITION", "GEOMETRY_NORMAL", "GEOMETRY_TANGENT",
             "GEOMETRY_FRICTION")
    assert names == {"NMT_SECURED", "SYNC_SECURED", "WRENCH_SECURED", "WRENCH_EMERGENCY_SECURED",
                     *(f"FINGER_{n}_{kind}_SECURED" for n in range(1, 9) for kind in kinds)}
    data_ids = set()
    for message in SECURED:
        layout = layouts()[message.frame_id]
        authentic = DBC.get_message_by_frame_id(layout.authentic_id)
        assert message.name == authentic.name + "_SECURED" and message.is_fd
        assert DBC.get_message_by_name(message.name).senders == authentic.senders
        mirrored = [(s.name, s.start, s.length, s.byte_order, s.is_signed, s.scale, s.offset, s.minimum, s.maximum)
                    for s in message.signals[:len(authentic.signals)]]
        assert mirrored == [(s.name, s.start, s.length, s.byte_order, s.is_signed, s.scale, s.offset, s.minimum,
                             s.maximum) for s in authentic.signals]
        rest = message.signals[len(authentic.signals):]
        assert (rest[0].name, rest[0].start, rest[0].length) == ("FreshnessValue", 8 * authentic.length, FRESHNESS_BITS)
        macs = rest[1:]
        assert all(mac.length == 8 * MAC_BYTES for mac in macs)
        assert [mac.start for mac in macs] == [8 * (authentic.length + 1 + MAC_BYTES * i) for i in range(len(macs))]
        assert len(macs) == (9 if message.name in ("NMT_SECURED", "SYNC_SECURED") else 1)
        assert message.length == fd_length(authentic.length + 1 + MAC_BYTES * len(macs))
        data_ids.add(layout.data_id)
    assert len(data_ids) == len(SECURED)  # no two secured messages share a MAC input


MESSAGES = [ForceSetpoint(2, 5, 3.25, -0.5, 0.125), ContactState(3, 7, 2.0, 0.1, -0.2, geometry_version=2),
            FrictionPage(4, 3, 0.4, True, counter=6), Emergency(9, 0x8130, 0x11, 7),
            Wrench(17, 0.5, -1.0, 9.81, 0.01, -0.02, 0.003), Sync(200), Nmt(NmtCommand.START, 4)]


@pytest.mark.parametrize("message", MESSAGES, ids=lambda message: message.message_name())
def test_a_secured_frame_decodes_with_cantools_and_its_macs_are_rfc_4493_cmacs(message):
    sender, receiver = SecOC(KEYS), SecOC(KEYS)
    frame_id, data = encode(message)
    for freshness in (1, 2):
        secured_id, secured = sender.protect(frame_id, data)
        layout = layouts()[secured_id]
        assert secured_id == secured_ids()[frame_id] and len(secured) == layout.length
        values = DBC.decode_message(secured_id, secured, decode_choices=False)
        assert {name: values[name] for name in DBC.decode_message(frame_id, data, decode_choices=False)} == \
            DBC.decode_message(frame_id, data, decode_choices=False)
        assert values["FreshnessValue"] == freshness
        text = layout.data_id.to_bytes(2, "big") + data + freshness.to_bytes(8, "big")
        for slot, node in enumerate(layout.slots):
            name = "Mac" if len(layout.slots) == 1 else f"Mac_{node}"
            expected = rfc4493_cmac(KEYS.key(node), text)[:MAC_BYTES] if node in KEYS.nodes() else bytes(MAC_BYTES)
            assert values[name].to_bytes(MAC_BYTES, "little") == expected
        for node in [node for node in layout.slots if node in KEYS.nodes()]:
            assert receiver.verify(secured_id, secured, node) == (frame_id, data)


def test_every_flipped_bit_of_the_mac_freshness_or_payload_is_refused_and_changes_nothing():
    sender, receiver = SecOC(KEYS), SecOC(KEYS)
    frame_id, data = encode(ForceSetpoint(1, 3, 2.0, 0.25, -0.25))
    secured_id, genuine = sender.protect(frame_id, data)
    layout = layouts()[secured_id]
    covered = 8 * (layout.authentic_length + 1 + MAC_BYTES)
    for bit in range(covered):
        flipped = bytearray(genuine)
        flipped[bit // 8] ^= 1 << bit % 8
        with pytest.raises(AuthError) as refused:
            receiver.verify(secured_id, bytes(flipped))
        assert refused.value.kind in ("bad_mac", "stale_freshness")
    assert receiver.counts["bad_mac"] + receiver.counts["stale_freshness"] == covered
    assert receiver.verify(secured_id, genuine) == (frame_id, data)  # the refusals moved no freshness


def test_a_replayed_reordered_or_delayed_frame_is_refused():
    sender, receiver = SecOC(KEYS), SecOC(KEYS)
    frames = [sender.protect(*encode(ForceSetpoint(1, k % 16, 1.0 + k / 100, 0.0, 0.0))) for k in range(300)]
    receiver.verify(*frames[0])
    with pytest.raises(AuthError, match="stale_freshness"):
        receiver.verify(*frames[0])  # replayed at once
    receiver.verify(*frames[2])
    with pytest.raises(AuthError, match="stale_freshness"):
        receiver.verify(*frames[1])  # reordered: the older one comes after a newer one
    for frame in frames[3:299]:
        receiver.verify(*frame)
    with pytest.raises(AuthError, match="stale_freshness"):
        receiver.verify(*frames[290])  # delayed behind 8 newer ones
    with pytest.raises(AuthError, match="bad_mac"):
        receiver.verify(*frames[40])  # delayed beyond an epoch (256 frames): no different from a forged one
    assert receiver.verify(*frames[299])[0] == encode(ForceSetpoint(1, 0, 1.0, 0.0, 0.0))[0]


def test_a_receiver_follows_a_sender_across_missed_frames_within_the_window_and_not_beyond():
    sender, receiver = SecOC(KEYS), SecOC(KEYS)
    frame_id, data = encode(Sync(1))
    receiver.verify(*sender.protect(frame_id, data), 1)
    for _ in range(1000):
        sender.protect(frame_id, data)  # 1000 frames this receiver did not hear
    assert receiver.verify(*sender.protect(frame_id, data), 1) == (frame_id, data)
    for _ in range(RESYNC_EPOCHS << FRESHNESS_BITS):
        sender.protect(frame_id, data)
    with pytest.raises(AuthError, match="bad_mac"):
        receiver.verify(*sender.protect(frame_id, data), 1)


def test_a_verifier_s_first_frame_look_ahead_finds_a_link_that_started_far_into_its_freshness():
    """A log replayed from freshness 0: with the default look-ahead the first frame of a run that started
    100 000 values in is refused; with a first-frame look-ahead of 4096 epochs it is found, and the next
    frames follow with the usual window."""
    frame_id, data = encode(Sync(1))
    start = 100_000
    with pytest.raises(AuthError, match="bad_mac"):
        SecOC(KEYS, persistent=False).verify(*SecOC(KEYS, persistent=False).seal(frame_id, data, start), 1)
    receiver = SecOC(KEYS, persistent=False, first_resync_epochs=4096)
    sender = SecOC(KEYS, persistent=False)
    assert receiver.verify(*sender.seal(frame_id, data, start), 1) == (frame_id, data)
    assert receiver.verify(*sender.seal(frame_id, data, start + 3), 1) == (frame_id, data)
    with pytest.raises(AuthError):  # once a value is accepted on the link the usual window holds
        receiver.verify(*sender.seal(frame_id, data, start + 3 + (RESYNC_EPOCHS + 1) * (1 << FRESHNESS_BITS)), 1)
    with pytest.raises(ValueError, match="first_resync_epochs"):
        SecOC(KEYS, persistent=False, first_resync_epochs=0)


def test_a_finger_with_its_own_key_cannot_forge_another_fingers_setpoint_or_the_controllers_sync():
    controller, finger_1 = SecOC(KEYS), SecOC(KEYS.only([1]))
    finger_2 = SecOC(KEYS.only([2]))
    with pytest.raises(EncodeError):
        finger_2.protect(*encode(ForceSetpoint(1, 1, 9.0, 0.0, 0.0)))  # no key of finger 1's link
    secured_id, forged = finger_2.protect(*encode(Sync(5)))  # finger 2 signs what it can: only its own slot
    with pytest.raises(AuthError, match="bad_mac"):
        finger_1.verify(secured_id, forged, 1)
    layout = layouts()[secured_ids()[encode(ForceSetpoint(1, 0, 0.0, 0.0, 0.0))[0]]]
    frame_id, data = encode(ForceSetpoint(1, 1, 9.0, 0.0, 0.0))
    text = layout.data_id.to_bytes(2, "big") + data + (1).to_bytes(8, "big")
    under_key_2 = data + b"\x01" + rfc4493_cmac(KEYS.key(2), text)[:MAC_BYTES]
    with pytest.raises(AuthError, match="bad_mac"):
        finger_1.verify(layout.secured_id, under_key_2.ljust(layout.length, b"\0"))
    assert finger_1.verify(*controller.protect(frame_id, data)) == (frame_id, data)
    with pytest.raises(AuthError, match="no_key"):
        finger_1.verify(*controller.protect(*encode(Sync(6))), 2)


def test_plain_force_frames_are_refused_and_other_frames_pass_as_they_are():
    receiver = SecOC(KEYS)
    for message in (ForceSetpoint(1, 1, 1.0, 0.0, 0.0), AllSetpoints.of(1, {1: (1.0, 0.0, 0.0)}), Sync(3),
                    Wrench(3, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0), Nmt(NmtCommand.STOP, 0)):
        with pytest.raises(AuthError, match="unauthenticated"):
            receiver.verify(*encode(message))
    status = (0x490, bytes(8))
    assert receiver.verify(*status) == status and receiver.protect(*status) == status
    secured_id, data = SecOC(KEYS).protect(*encode(Sync(3)))
    with pytest.raises(LengthError):
        receiver.verify(secured_id, data[:-16], 1)


# --- key files -------------------------------------------------------------------------------------------

def _key_file(tmp_path, document, mode=0o600):
    path = tmp_path / "keys.json"
    path.write_text(document if isinstance(document, str) else json.dumps(document))
    path.chmod(mode)
    return path


def test_a_key_file_round_trips_with_owner_only_permissions(tmp_path):
    keys = Keys.ephemeral()
    path = tmp_path / "written.json"
    write_key_file(path, keys)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    loaded = load_key_file(path)
    assert loaded.nodes() == keys.nodes() and all(loaded.key(n) == keys.key(n) for n in keys.nodes())
    assert keys.key(1).hex() not in repr(loaded) and keys.key(1).hex() not in str(loaded)


SECRET = "00112233445566778899aabbccddeeff"


@pytest.mark.parametrize("document, mode, reason", [
    ({"FINGER_1": SECRET}, 0o644, "too open"),
    ({"FINGER_1": SECRET}, 0o640, "too open"),
    ({"FINGER_1": SECRET}, 0o602, "too open"),
    ("{not json", 0o600, "not JSON"),
    ([SECRET], 0o600, "JSON object"),
    ({}, 0o600, "JSON object"),
    ({"FINGER_9": SECRET}, 0o600, "not a keyed node"),
    ({"CONTROLLER": SECRET}, 0o600, "not a keyed node"),
    ({"FINGER_1": SECRET[:-2]}, 0o600, "32 hex digits"),
    ({"FINGER_1": SECRET[:-1] + "g"}, 0o600, "32 hex digits"),
    ({"FINGER_1": int(SECRET, 16)}, 0o600, "32 hex digits"),
])
def test_a_key_file_is_refused_naming_the_path_and_never_a_key(tmp_path, document, mode, reason):
    path = _key_file(tmp_path, document, mode)
    with pytest.raises(KeyFileError) as refused:
        load_key_file(path)
    assert str(path) in str(refused.value) and reason in str(refused.value)
    assert SECRET[:16] not in str(refused.value) and str(int(SECRET, 16))[:12] not in str(refused.value)


def test_a_missing_key_file_is_refused(tmp_path):
    with pytest.raises(KeyFileError, match="missing.json"):
        load_key_file(tmp_path / "missing.json")


def test_ephemeral_keys_differ_per_call():
    assert Keys.ephemeral().key(1) != Keys.ephemeral().key(1)
