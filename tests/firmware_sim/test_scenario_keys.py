# Scenario files refuse unknown keys at every level, naming the key's path and the closest known key.
import json

import can
import pytest

from firmware_sim import ScenarioError, load_scenario, scenario_from_dict
from firmware_sim.scenario import DEFAULT_SCENARIO
from tests.conftest import GRASP_FILES

from .conftest import paper_scenario

PAPER_GRASP = json.loads((DEFAULT_SCENARIO.parent / "paper_example.json").read_text())
CONTACT = {"position": [0.12, -0.02, 0.0], "normal": [0.0, 1.0, 0.0], "tangent1": [1.0, 0.0, 0.0],
           "tangent2": [0.0, 0.0, 1.0], "mu": 0.6}
SIX = [0.0] * 6
SCENARIO_FILES = sorted(path for path in DEFAULT_SCENARIO.parent.glob("*.json")
                        if "contacts" not in json.loads(path.read_text()))  # not the grasp files they name


def _grasp(**changes):
    return {**PAPER_GRASP, **changes}


def _contacts(index, **changes):
    contacts = [dict(contact) for contact in PAPER_GRASP["contacts"]]
    contacts[index].update(changes)
    return contacts


TYPOS = {
    "top level": ({"evnts": []}, "evnts: unknown key (did you mean 'events'?)"),
    "grasp": ({"grasp": _grasp(external_wrnch=SIX)},
              "grasp.external_wrnch: unknown key (did you mean 'external_wrench'?)"),
    "grasp contact": ({"grasp": _grasp(contacts=_contacts(2, tangent_1=[1, 0, 0]))},
                      "grasp.contacts[2].tangent_1: unknown key (did you mean 'tangent1'?)"),
    "grasp weights": ({"grasp": _grasp(weights={"Wp": 1.0, "Wii": 1.0})},
                      "grasp.weights.Wii: unknown key (did you mean 'Wi'?)"),
    "actuator": ({"actuator": {"time_constant": 0.5}},
                 "actuator.time_constant: unknown key (did you mean 'time_constant_s'?)"),
    "actuator fault behaviour": ({"actuator": {"fault_behavior": "limp"}},
                                 "actuator.fault_behavior: unknown key (did you mean 'fault_behaviour'?)"),
    "event time": ({"events": [{"t": 0.1, "kind": "reboot", "finger": 1}]},
                   "events[0].t: unknown key (did you mean 'at'?)"),
    "contact_change": ({"events": [{"at": 0.1, "kind": "contact_change", "finger": 2, "contacts": CONTACT}]},
                       "events[0].contacts: unknown key (did you mean 'contact'?)"),
    "contact_change contact": ({"events": [{"at": 0.1, "kind": "contact_change", "finger": 2,
                                            "contact": {**CONTACT, "mu_": 0.6}}]},
                               "events[0].contact.mu_: unknown key (did you mean 'mu'?)"),
    "dropout": ({"events": [{"at": 0.1, "kind": "dropout", "finger": 3, "duration": 0.1, "durration": 0.2}]},
                "events[0].durration: unknown key (did you mean 'duration'?)"),
    "emergency": ({"events": [{"at": 0.1, "kind": "emergency", "finger": 3, "cod": 0x8110}]},
                  "events[0].cod: unknown key (did you mean 'code'?)"),
    "a key of another event kind": ({"events": [{"at": 0.1, "kind": "reboot", "finger": 3, "duration": 0.1}]},
                                    "events[0].duration: unknown key (known keys: at, finger, kind)"),
    "constant segment": ({"wrench": [{"at": 0.0, "kind": "constant", "values": SIX}]},
                         "wrench[0].values: unknown key (did you mean 'value'?)"),
    "ramp segment": ({"wrench": [{"at": 0.0, "kind": "ramp", "to": SIX, "duraton": 1.0}]},
                     "wrench[0].duraton: unknown key (did you mean 'duration'?)"),
    "sine segment": ({"wrench": [{"at": 0.0, "kind": "sine", "amplitude": SIX, "frequency": 1.0}]},
                     "wrench[0].frequency: unknown key (did you mean 'frequency_hz'?)"),
    "a key of another segment kind": ({"wrench": [{"at": 0.0, "kind": "step", "value": SIX, "duration": 1.0}]},
                                      "wrench[0].duration: unknown key (known keys: at, kind, value)"),
    "faults": ({"faults": {"dorp": 0.1}}, "faults.dorp: unknown key (did you mean 'drop'?)"),
    "bus_timing": ({"bus_timing": {"bit_rate": 500000}}, "bus_timing.bit_rate: unknown key (did you mean 'bitrate'?)"),
    "attacks": ({"attacks": [{"at": 1.0, "kind": "forged_wrench", "count": 2, "valu": SIX}]},
                "attacks[0].valu: unknown key (did you mean 'value'?)"),
    "a key of another attack kind": ({"attacks": [{"at": 1.0, "kind": "replayed_setpoint", "finger": 1, "value": SIX}]},
                                     "attacks[0].value: unknown key (known keys: at, count, finger, kind)"),
}


@pytest.mark.parametrize("case", sorted(TYPOS))
def test_a_typo_names_its_path_and_the_closest_key(case):
    changes, message = TYPOS[case]
    with pytest.raises(ScenarioError) as error:
        paper_scenario(**changes)
    assert str(error.value) == message


def test_a_scenario_file_s_error_names_the_file(tmp_path):
    path = tmp_path / "scenario.json"
    path.write_text(json.dumps({"grasp": str(DEFAULT_SCENARIO.parent / "paper_example.json"),
                                "actuator": {"time_constant": 0.5}}))
    with pytest.raises(ScenarioError) as error:
        load_scenario(path)
    assert str(error.value) == f"{path}: actuator.time_constant: unknown key (did you mean 'time_constant_s'?)"


@pytest.mark.parametrize("path", SCENARIO_FILES, ids=lambda path: path.name)
def test_every_shipped_scenario_loads(path):
    assert load_scenario(path).contacts


@pytest.mark.parametrize("path", GRASP_FILES)
def test_every_grasp_file_loads_as_a_scenario_s_grasp(path):
    assert scenario_from_dict({"grasp": str(path)}).contacts


def test_the_new_keys_are_known():
    scenario = paper_scenario(actuator={"fault_behaviour": "limp"}, notes="documentation")
    assert scenario.actuator.fault_behaviour == "limp"
    with pytest.raises(ScenarioError, match=r"^actuator.fault_behaviour: must be one of \('hold', 'limp'\)"):
        paper_scenario(actuator={"fault_behaviour": "floppy"})


@pytest.mark.parametrize("code", ["abc", -1, 0x10000, True, 1.5])
def test_an_emergency_code_must_be_an_emcy_error_code(code):
    data = {"grasp": PAPER_GRASP, "events": [{"at": 0.1, "kind": "emergency", "finger": 3, "code": code}]}
    with pytest.raises(ScenarioError, match=r"^events\[0\]\.code: must be an EMCY error code 0\.\.65535"):
        scenario_from_dict(data)


@pytest.mark.parametrize("attack, message", [
    ({"at": 1.0, "kind": "flood"}, r"^attacks\[0\]\.kind: must be one of \('forged_setpoint'"),
    ({"at": 1.0, "kind": "forged_setpoint", "finger": 5, "value": [1, 0, 0]}, r"^attacks\[0\]\.finger: must be 1\.\.4"),
    ({"at": 1.0, "kind": "forged_setpoint", "finger": 1, "value": SIX}, r"^attacks\[0\]\.value: must be a list of 3"),
    ({"at": 1.0, "kind": "forged_wrench", "value": [1, 0, 0]}, r"^attacks\[0\]\.value: must be a list of 6"),
    ({"at": 1.0, "kind": "forged_wrench", "count": 0, "value": SIX}, r"^attacks\[0\]\.count: must be an integer >= 1"),
    ({"at": -1.0, "kind": "replayed_setpoint", "finger": 1}, r"^attacks\[0\]\.at: must be >= 0"),
    ({"at": 1.0, "kind": "replay_log"}, r"^attacks\[0\]\.log: must be a log file name, got None"),
    ({"at": 1.0, "kind": "replay_log", "log": "absent.blf"}, r"^attacks\[0\]\.log: absent\.blf: not a python-can log"),
    ({"at": 1.0, "kind": "replay_log", "log": "A.blf", "finger": 1},
     r"^attacks\[0\]\.finger: unknown key \(known keys: at, count, kind, log\)"),
])
def test_an_attack_is_refused_naming_its_field(attack, message):
    with pytest.raises(ScenarioError, match=message):
        scenario_from_dict({"grasp": PAPER_GRASP, "attacks": [attack]})


def test_the_shipped_attacks_scenario_reads_as_written():
    attacks = load_scenario("attacks").attacks
    assert [(attack.at, attack.kind, attack.count, attack.finger) for attack in attacks] == [
        (1.0, "forged_setpoint", 25, 1), (1.5, "replayed_setpoint", 25, 2), (2.0, "forged_wrench", 25, None)]
    assert attacks[0].value == (1.0, 6.0, 0.0) and attacks[2].value == (0.0, 0.0, 30.0, 0.0, 0.0, 0.0)


def _log(path, frames):
    """A python-can log of (s, frame id, data) frames, CAN FD."""
    with can.Logger(str(path)) as logger:
        for t, frame_id, data in frames:
            logger(can.Message(timestamp=1000.0 + t, arbitration_id=frame_id, data=data, is_extended_id=False,
                               is_fd=True))


def test_a_replay_log_attack_holds_the_logs_frames_at_their_times_from_its_first(tmp_path):
    _log(tmp_path / "A.blf", [(0.0, 0x7F, bytes(48)), (0.004, 0x221, bytes(16)), (0.010, 0x701, b"\x05")])
    data = {"grasp": PAPER_GRASP, "attacks": [{"at": 0.5, "kind": "replay_log", "log": "A.blf", "count": 2}]}
    (tmp_path / "scenario.json").write_text(json.dumps(data))
    [attack] = load_scenario(tmp_path / "scenario.json").attacks
    assert (attack.at, attack.kind, attack.count) == (0.5, "replay_log", 2)
    assert [(round(t, 6), frame_id, data) for t, frame_id, data in attack.frames] == [
        (0.0, 0x7F, bytes(48)), (0.004, 0x221, bytes(16))]
