# Authenticated frames on ipcbus or vcan0: controller, finger bus and an attacker as three processes.
import json

import numpy as np
import pytest

from hand_protocol import ForceSetpoint, database, decode
from hand_protocol.secoc import AuthError, Keys, SecOC, layouts, write_key_file
from tests.conftest import REPOSITORY
from tests.system.conftest import buses
from tests.system.test_vcan import LIMITS, run_on_bus

#: The attacks of the third process, from its first SYNCs on: each kind a few times.
ATTACKS = [{"at": 0.0, "kind": "forged_setpoint", "finger": 1, "count": 5, "value": [1.0, 6.0, 0.0]},
           {"at": 0.0, "kind": "replayed_setpoint", "finger": 2, "count": 5},
           {"at": 0.0, "kind": "forged_wrench", "count": 5, "value": [0.0, 0.0, 30.0, 0.0, 0.0, 0.0]}]
SETPOINTS_SECURED = {layout.secured_id for layout in layouts().values() if layout.name.endswith("_SETPOINT_SECURED")}
PAPER_MU = 0.4


@pytest.mark.parametrize("bus", buses(), indirect=True)
def test_an_attacker_process_is_refused_by_the_fingers_and_the_controller(fd_bus, out_dir):
    """``--fd --auth`` on both sides under one key file; ``firmware_sim
    attack`` forges and replays setpoints and forges the wrench from a
    process of its own: every attack frame is refused where it lands, and
    the observer's genuine setpoints all verify and are valid."""
    keys = Keys.ephemeral()
    key_file = out_dir / "keys.json"
    write_key_file(key_file, keys)
    attacks = out_dir / "attacks.json"
    attacks.write_text(json.dumps({"grasp": str(REPOSITORY / "firmware_sim" / "scenarios" / "paper_example.json"),
                                   "attacks": ATTACKS}))
    report, frames, _, summary = run_on_bus(fd_bus, out_dir, fd=True, key_file=key_file, attacks=attacks)
    sent = json.loads((out_dir / "attack.json").read_text())["attacks_sent"]
    assert sent == {"forged_setpoint": 5, "replayed_setpoint": 5, "forged_wrench": 5}
    assert summary["auth"] and summary["forged_applied"] == 0 and summary["slip_events"] == 0
    assert summary["auth_rejected"] == 10 == report["frames"]["impersonated"]
    assert report["frames"]["bad_mac"] == 5
    verifier, genuine, refused = SecOC(keys), [], 0
    for frame in frames:
        if frame.arbitration_id in SETPOINTS_SECURED:
            try:
                genuine.append(decode(*verifier.verify(frame.arbitration_id, bytes(frame.data))))
            except AuthError:
                refused += 1
    assert refused == 10 and genuine and all(isinstance(message, ForceSetpoint) for message in genuine)
    forces = np.array([[message.normal, message.tangent1, message.tangent2] for message in genuine])
    assert (PAPER_MU * forces[:, 0] - np.hypot(forces[:, 1], forces[:, 2]) >= LIMITS.cone_margin_n).all()
    assert all(database().get_message_by_frame_id(frame.arbitration_id).name not in ("SETPOINT_ALL", "WRENCH")
               for frame in frames)
