# The bus-load budget against hand-computed cases.
import pytest

from hand_protocol import BusLoadConfig, BusLoadError, bus_load, check_bus_load, frame_bits


def test_worst_case_frame_lengths():
    # the Linux can_frame_bits() convention for classic standard-id frames
    assert frame_bits(8) == 135 and frame_bits(0) == 55
    assert frame_bits(2) == 34 + 16 + 12 + 13  # 49 bits to stuff: 12 stuff bits
    assert frame_bits(1) == 34 + 8 + 10 + 13   # the SYNC: 41 bits to stuff, 10 stuff bits
    with pytest.raises(ValueError):
        frame_bits(9)


def test_eight_full_frames_every_3_ms_at_1_mbit_is_36_percent():
    config = BusLoadConfig(8, 1000 / 3, 1_000_000, tick_messages=("FINGER_{node}_STATE",), heartbeats=False)
    assert bus_load(config).load == pytest.approx(0.36)


def test_default_schedule_four_fingers_250_hz():
    """Per tick: SYNC (1 byte, CiA 301's counter: 65 bits), 4 states, 2
    wrench frames, 4 setpoints and the status (8 bytes, 135 bits each): 1550
    bits every 4 ms; heartbeats of 4 fingers, wrench source and controller (3 bytes,
    85 bits) at 10 Hz."""
    load = bus_load(BusLoadConfig(4, 250.0, 1_000_000))
    assert load.bits_per_second == pytest.approx(1550 * 250 + 6 * 85 * 10)
    assert load.load == pytest.approx(0.3926)
    assert check_bus_load(load) is None


def test_warning_and_refusal():
    busy = bus_load(BusLoadConfig(8, 300.0, 1_000_000))
    assert busy.load == pytest.approx((65 + 19 * 135) * 300 / 1e6 + 10 * 85 * 10 / 1e6)  # 80 %
    assert "above 70%" in check_bus_load(busy)
    assert check_bus_load(busy, warn_above=0.95) is None
    with pytest.raises(BusLoadError, match="exceeds the bus"):
        check_bus_load(bus_load(BusLoadConfig(8, 1000.0, 500_000)))


def test_bad_configurations():
    for config in (BusLoadConfig(0, 250.0), BusLoadConfig(9, 250.0), BusLoadConfig(4, 0.0),
                   BusLoadConfig(4, 250.0, 0)):
        with pytest.raises(ValueError):
            bus_load(config)


# --- CAN FD with bit-rate switching --------------------------------------------------------------

def test_fd_frame_lengths_by_hand():
    """Nominal rate: SOF 1, id 11, RRS, IDE, FDF, res, BRS (17) with at most 4
    stuff bits, CRC delimiter 1, ACK 2, EOF 7, intermission 3: 34. Data rate:
    ESI 1 + DLC 4, the data, the dynamic stuff bits of SOF..data past the
    arbitration's 4, stuff count 4, CRC and its fixed stuff bits."""
    from hand_protocol import fd_frame_bits, fd_length

    # 8 bytes: 17 + 5 + 64 = 86 stuffed bits, (86 - 1) // 4 = 21 stuff bits, 17 of them in the data phase;
    # CRC-17 with 6 fixed stuff bits (before the stuff count, then after every 4 of the 21 bits)
    assert fd_frame_bits(8) == (34, 5 + 64 + 17 + 4 + 17 + 6) == (34, 113)
    # 1 byte (SYNC): 30 stuffed bits, 7 stuff bits, 3 in the data phase
    assert fd_frame_bits(1) == (34, 5 + 8 + 3 + 4 + 17 + 6)
    # 16 bytes (WRENCH): 150 stuffed bits, 37 stuff bits, 33 in the data phase, still CRC-17
    assert fd_frame_bits(16) == (34, 5 + 128 + 33 + 4 + 17 + 6) == (34, 193)
    # 20 bytes: CRC-21 with 7 fixed stuff bits
    assert fd_frame_bits(20) == (34, 5 + 160 + (182 - 1) // 4 - 4 + 4 + 21 + 7)
    # 64 bytes (SETPOINT_ALL): 534 stuffed bits, 133 stuff bits, 129 in the data phase
    assert fd_frame_bits(64) == (34, 5 + 512 + 129 + 4 + 21 + 7) == (34, 678)
    assert [fd_length(n) for n in (0, 8, 9, 15, 16, 17, 51, 64)] == [0, 8, 12, 16, 16, 20, 64, 64]
    for bad in (9, 13, 65, -1):
        with pytest.raises(ValueError):
            fd_frame_bits(bad)


def test_fd_default_schedule_four_fingers_1_khz_is_under_70_percent():
    """Per tick at 1 / 5 Mbit/s (µs = nominal bits / 1 + data bits / 5):
    SYNC 34 + 43/5 = 42.6, 4 states and the status 34 + 113/5 = 56.6 each,
    WRENCH 34 + 193/5 = 72.6, SETPOINT_ALL 34 + 678/5 = 169.6: 567.8 µs per
    ms; 6 heartbeats (3 bytes: 34 + 63/5 = 46.6 µs) at 10 Hz: 2.796 µs per ms."""
    load = bus_load(BusLoadConfig(4, 1000.0, 1_000_000, fd=True, data_bitrate=5_000_000))
    assert load.load == pytest.approx((42.6 + 5 * 56.6 + 72.6 + 169.6) / 1000 + 6 * 46.6 * 10 / 1e6)
    assert load.load < 0.70 and check_bus_load(load) is None
    frames = {name: bits for name, _, bits in load.frames}
    assert frames["SETPOINT_ALL"] == pytest.approx(169.6) and "FINGER_1_SETPOINT" not in frames
    assert frames["WRENCH"] == pytest.approx(72.6) and "WRENCH_FORCE" not in frames


def test_fd_without_bit_rate_switching_is_all_nominal():
    load = bus_load(BusLoadConfig(1, 100.0, 500_000, tick_messages=("WRENCH",), heartbeats=False, fd=True,
                                  bitrate_switch=False))
    assert load.load == pytest.approx(100 * (34 + 193) / 500_000)


def test_fd_refuses_what_does_not_fit_and_classic_refuses_fd_frames():
    with pytest.raises(BusLoadError, match="exceeds the bus"):
        check_bus_load(bus_load(BusLoadConfig(8, 1000.0, 1_000_000, fd=True, data_bitrate=2_000_000)))
    assert "above 70%" in check_bus_load(bus_load(BusLoadConfig(8, 1000.0, fd=True)))
    with pytest.raises(ValueError, match="CAN FD frame"):
        bus_load(BusLoadConfig(4, 250.0, tick_messages=("SETPOINT_ALL",)))
    with pytest.raises(ValueError, match="below the nominal"):
        bus_load(BusLoadConfig(4, 250.0, 1_000_000, fd=True, data_bitrate=500_000))


def test_budget_table_reports_both_buses():
    from hand_protocol.bus_load import budget_rows, budget_table

    rows = {(row["fingers"], row["tick_hz"], row["bus"]): row for row in budget_rows()}
    assert len(rows) == 18
    assert rows[(4, 1000.0, "fd")]["verdict"] == "ok" and rows[(4, 1000.0, "classic")]["verdict"] == "refused"
    assert rows[(4, 1000.0, "fd_auth")]["verdict"] == "warn" and rows[(8, 1000.0, "fd_auth")]["verdict"] == "refused"
    assert rows[(4, 250.0, "classic")]["load"] == pytest.approx(0.393, abs=5e-4)
    assert rows[(8, 1000.0, "fd")]["verdict"] == "warn"
    table = budget_table()
    assert "| 4 | 1000 Hz | 155.5% refused | 57.1% | 86.7% (above 70 %) |" in table
