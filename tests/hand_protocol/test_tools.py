# Outside tools on the shipped DBC: cantools decode of a candump log, and C sources that compile.
import shutil
import subprocess
import sys

import can
import pytest

from hand_protocol import dbc_path, encode
from hand_protocol import messages as m


def test_candump_log_decodes_with_cantools(tmp_path):
    log = tmp_path / "traffic.log"
    frames = [encode(m.Sync(12)), encode(m.ContactState(3, 5, 1.234, -0.5, 0.25)),
              encode(m.ForceSetpoint(2, 1, 4.5, -1.0, 1.0)), encode(m.WrenchTorque(0, 0.0, 0.5, -0.5))]
    with can.Logger(str(log)) as writer:  # candump -L format, chosen by the .log suffix
        for timestamp, (frame_id, data) in enumerate(frames):
            writer.on_message_received(can.Message(timestamp=1.0 + timestamp, arbitration_id=frame_id,
                                                   data=data, is_extended_id=False, channel="vcan0"))
    completed = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line", dbc_path()],
                               stdin=log.open(), capture_output=True, text=True, timeout=60)
    assert completed.returncode == 0, completed.stderr
    out = completed.stdout
    assert "SYNC(SyncCounter: 12)" in out
    assert "FINGER_3_STATE(" in out and "MeasuredNormal: 1.234 N" in out
    assert "FINGER_2_SETPOINT(" in out and "SetpointTangent1: -1.0 N" in out
    assert "WrenchTy: 0.5 N.m" in out


@pytest.mark.skipif(shutil.which("gcc") is None, reason="no C compiler on this machine")
def test_c_sources_generate_and_compile(tmp_path):
    completed = subprocess.run([sys.executable, "-m", "cantools", "generate_c_source", dbc_path(),
                                "--output-directory", str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert completed.returncode == 0, completed.stderr
    assert (tmp_path / "hand.h").exists() and (tmp_path / "hand.c").exists()
    compiled = subprocess.run(["gcc", "-std=c99", "-Wall", "-Werror", "-c", "hand.c", "-o", "hand.o"],
                              cwd=tmp_path, capture_output=True, text=True, timeout=120)
    assert compiled.returncode == 0, compiled.stderr
    assert "hand_finger_1_setpoint_pack" in (tmp_path / "hand.h").read_text()


def test_an_fd_candump_log_decodes_with_cantools(tmp_path):
    log = tmp_path / "fd.log"
    frames = [encode(m.Sync(12)), encode(m.ContactState(3, 12, 1.234, -0.5, 0.25)),
              encode(m.Wrench(12, 1.0, -2.0, 3.0, 0.1, -0.2, 0.3)),
              encode(m.AllSetpoints.of(200, {1: (4.5, -1.0, 1.0), 4: (2.0, 0.0, 0.5)}))]
    with can.Logger(str(log)) as writer:  # candump -L: CAN FD frames as ID##<flags><data>
        for timestamp, (frame_id, data) in enumerate(frames):
            writer.on_message_received(can.Message(timestamp=1.0 + timestamp, arbitration_id=frame_id, data=data,
                                                   is_extended_id=False, is_fd=True, bitrate_switch=True,
                                                   channel="vcan0"))
    text = log.read_text()
    assert text.count("##1") == 4 and " 200##1" in text
    completed = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line", dbc_path()],
                               stdin=log.open(), capture_output=True, text=True, timeout=60)
    assert completed.returncode == 0, completed.stderr
    out = completed.stdout
    assert "SYNC(SyncCounter: 12)" in out and "FINGER_3_STATE(" in out
    assert "WRENCH(" in out and "Counter: 12" in out and "WrenchFy: -2.0 N" in out and "WrenchTz: 0.3 N.m" in out
    assert "SETPOINT_ALL(" in out and "FingerMask: 9" in out and "SetpointNormal_4: 2.0 N" in out


@pytest.mark.skipif(shutil.which("gcc") is None, reason="no C compiler on this machine")
def test_c_sources_carry_the_fd_messages(tmp_path):
    completed = subprocess.run([sys.executable, "-m", "cantools", "generate_c_source", dbc_path(),
                                "--output-directory", str(tmp_path)], capture_output=True, text=True, timeout=60)
    assert completed.returncode == 0, completed.stderr
    header = (tmp_path / "hand.h").read_text()
    assert "#define HAND_SETPOINT_ALL_LENGTH (64u)" in header and "#define HAND_WRENCH_LENGTH (16u)" in header
    assert "#define HAND_SETPOINT_ALL_IS_EXTENDED (0)" in header and "hand_setpoint_all_pack" in header
