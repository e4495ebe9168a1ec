# The attacker's replay_log: an earlier run's frames at their times from the attack's, with an injected clock.
from firmware_sim.attacker import Attack, BusAttacker
from hand_protocol import ForceSetpoint, encode

LOGGED = ((0.0, 0x7F, bytes(48)), (0.004, 0x221, bytes(16)), (0.010, 0x701, b"\x05"))


def test_replay_log_sends_each_logged_frame_once_its_time_from_at_has_come():
    """``at`` counts from the first setpoint heard (t = 1.0 s here); a logged frame goes out with the
    first frame heard at or after at + its time in the log, as it was in the log, and each only once."""
    attacker = BusAttacker([Attack(0.5, "replay_log", len(LOGGED), frames=LOGGED)])
    heard = encode(ForceSetpoint(1, 0, 2.0, 0.0, 0.0))
    sent_at = {t: attacker.hear(*heard, True, t) for t in (1.0, 1.2, 1.5, 1.503, 1.505, 1.6, 1.7)}
    assert sent_at == {1.0: [], 1.2: [], 1.5: [(0x7F, bytes(48), "replay_log")], 1.503: [],
                       1.505: [(0x221, bytes(16), "replay_log")], 1.6: [(0x701, b"\x05", "replay_log")], 1.7: []}
    assert attacker.sent == {"replay_log": 3} and attacker.started == [(1.5, "replay_log", None)]


def test_replay_log_waits_for_a_controller_holding_the_object():
    """Before any setpoint is heard nothing is replayed, however late it is."""
    attacker = BusAttacker([Attack(0.0, "replay_log", len(LOGGED), frames=LOGGED)])
    assert attacker.hear(0x701, b"\x05", True, 100.0) == [] and not attacker.sent
