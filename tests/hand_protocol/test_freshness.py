# The freshness store beside a key file: restarts and crashes never reuse a value, receivers remember, holders share.
import json
import multiprocessing
import stat

import pytest

from hand_protocol import ForceSetpoint, encode
from hand_protocol.freshness import RESERVE_BLOCK, FreshnessStore
from hand_protocol.secoc import (AuthError, KeyFileError, Keys, SecOC, controller_secured_ids, layouts, load_key_file,
                                 secured_ids, write_key_file)

KEYS = Keys({node: bytes([node]) * 16 for node in (1, 2, 3, 4, 9)})
#: One authentic setpoint, sent again and again: two secured frames of it are equal only at one freshness value.
SETPOINT = encode(ForceSetpoint(1, 0, 2.0, 0.25, -0.25))
#: More frames than a block, so that every run below reserves at least twice.
FRAMES = RESERVE_BLOCK + RESERVE_BLOCK // 2 + 1


def _key_file(folder):
    folder.mkdir(exist_ok=True)
    write_key_file(folder / "keys.json", KEYS)
    return folder / "keys.json"


def _sent(sender: SecOC, count: int = FRAMES) -> list[tuple[int, bytes]]:
    return [sender.protect(*SETPOINT) for _ in range(count)]


def test_without_a_store_two_runs_under_the_same_keys_send_the_same_frames():
    """What the store prevents: the counters start at 0 in each run, so run B's frames are run A's again."""
    assert _sent(SecOC(KEYS)) == _sent(SecOC(KEYS))


@pytest.mark.parametrize("closed", [True, False], ids=["closed", "killed"])
def test_a_sender_restarted_under_its_key_file_never_sends_a_frame_of_an_earlier_run_and_is_followed(tmp_path, closed):
    """Run A sends 1.5 blocks and ends (closed, or killed without a word); run B under the same key
    file sends 1.5 blocks more. No frame of B equals one of A (one payload: equal frames would mean one
    freshness value used twice), and a receiver that took all of A's takes all of B's, without a refusal."""
    sender_file, receiver_file = _key_file(tmp_path / "sender"), _key_file(tmp_path / "receiver")
    receiver = SecOC(load_key_file(receiver_file))
    first = SecOC(load_key_file(sender_file))
    run_a = _sent(first)
    if closed:
        first.close()
    else:
        first.freshness.wait_for_writes()  # killed at any moment: the values it used were reserved before
    run_b = _sent(SecOC(load_key_file(sender_file)))
    assert not set(run_a) & set(run_b) and len(set(run_a + run_b)) == 2 * FRAMES
    for frame in run_a + run_b:
        receiver.verify(*frame)
    assert receiver.counts["verified"] == 2 * FRAMES and not receiver.counts["bad_mac"]


@pytest.mark.parametrize("closed", [True, False], ids=["closed", "killed"])
def test_a_receiver_restarted_under_its_key_file_refuses_the_frames_of_an_earlier_run(tmp_path, closed):
    """The receiver of run A took 1.5 blocks and ends. Run B's receiver, from the same key file, refuses
    every frame of A it would have taken had it started at 0 (closed: all of them; killed: all but
    those after its last save, less than a block), and takes the sender's next frames."""
    sender = SecOC(load_key_file(_key_file(tmp_path / "sender")))
    receiver_file = _key_file(tmp_path / "receiver")
    receiver = SecOC(load_key_file(receiver_file))
    recorded = _sent(sender)
    for frame in recorded:
        receiver.verify(*frame)
    if closed:
        receiver.close()
    else:  # killed at the worst moment after its last write landed: while it writes, the one before holds
        receiver.freshness.wait_for_writes()
    restarted, taken = SecOC(load_key_file(receiver_file)), 0
    for frame in recorded:
        try:
            restarted.verify(*frame)
            taken += 1
        except AuthError:
            pass
    assert taken == 0 if closed else 0 < taken < RESERVE_BLOCK
    for frame in _sent(sender, 10):
        restarted.verify(*frame)
    assert restarted.counts["verified"] == taken + 10


def _protect_into(key_file, queue):
    queue.put(_sent(SecOC(load_key_file(key_file)), 3 * RESERVE_BLOCK))


def test_two_processes_that_start_together_under_one_key_file_never_use_the_same_value(tmp_path):
    """Two processes (two controllers on one key file) send 3 blocks each at the same time: the
    store's lock and merge give them disjoint blocks, so no frame of one equals a frame of the other."""
    key_file = _key_file(tmp_path / "shared")
    context = multiprocessing.get_context("fork")
    queue = context.Queue()
    processes = [context.Process(target=_protect_into, args=(key_file, queue)) for _ in range(2)]
    for process in processes:
        process.start()
    frames = [queue.get(timeout=120) for _ in processes]
    for process in processes:
        process.join(timeout=120)
        assert process.exitcode == 0
    assert not set(frames[0]) & set(frames[1])
    assert len(set(frames[0] + frames[1])) == 6 * RESERVE_BLOCK


def test_the_first_frame_reserves_a_block_for_every_message_of_its_sender_in_one_owner_only_file(tmp_path):
    """The controller's first setpoint reserves the first block of SYNC, NMT and the setpoints of the
    fingers it has keys for (1-4 here), not the others' (a finger's states): one write at start-up."""
    key_file = _key_file(tmp_path / "keys")
    sender = SecOC(load_key_file(key_file))
    _sent(sender, 1)
    store = tmp_path / "keys" / "keys.json.freshness"
    assert stat.S_IMODE(store.stat().st_mode) == 0o600
    expected = {frame_id for frame_id in controller_secured_ids() if set(layouts()[frame_id].slots) & set(KEYS.nodes())}
    assert secured_ids()[SETPOINT[0]] in expected and len(expected) == 6  # SYNC, NMT, 4 setpoints
    document = json.loads(store.read_text())
    assert document["sent"] == {str(frame_id): RESERVE_BLOCK for frame_id in sorted(expected)}
    assert document["accepted"] == {} and all(KEYS.key(node).hex() not in store.read_text() for node in KEYS.nodes())
    assert FreshnessStore(store).load() == ({frame_id: RESERVE_BLOCK for frame_id in expected}, {})


@pytest.mark.parametrize("text", ["not json", "[]", '{"sent": {"x": 1}, "accepted": {}}',
                                  '{"sent": {}, "accepted": {"1/1": -1}}'])
def test_a_store_that_is_not_one_refuses_its_key_file_naming_the_path(tmp_path, text):
    key_file = _key_file(tmp_path / "keys")
    (tmp_path / "keys" / "keys.json.freshness").write_text(text)
    with pytest.raises(KeyFileError, match="keys.json.freshness: not a freshness store") as refused:
        load_key_file(key_file)
    assert all(KEYS.key(node).hex() not in str(refused.value) for node in KEYS.nodes())
