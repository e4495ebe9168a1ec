# Worst-case bus load against tick rate for several finger counts and bitrates (hand_protocol's budget).
"""Bus load of the default tick schedule (SYNC, states, wrench, setpoints,
status, heartbeats) over a range of tick rates, per finger count and
bitrate, with the rate at which each crosses 70 % and 100 % of the bus."""

from __future__ import annotations

import numpy as np

from hand_protocol import BusLoadConfig, bus_load

FINGER_COUNTS = (3, 4, 5)
BITRATES = (500_000, 1_000_000)
TICK_RATES_HZ = tuple(float(rate) for rate in np.linspace(50.0, 1500.0, 59))
LINES = (0.70, 1.00)


def _crossing(rates: list[float], loads: list[float], level: float) -> float | None:
    """The tick rate (Hz) where the load reaches ``level``; load is affine
    in the rate, so two points give it exactly."""
    slope = (loads[-1] - loads[0]) / (rates[-1] - rates[0])
    return (level - loads[0]) / slope + rates[0] if slope > 0 else None


def bus_load_sweep(rates=TICK_RATES_HZ, fingers=FINGER_COUNTS, bitrates=BITRATES) -> dict:
    """Loads (fraction of the bitrate) per ``"{fingers}@{bitrate}"`` over ``rates`` (Hz)."""
    curves = {}
    for bitrate in bitrates:
        for count in fingers:
            loads = [bus_load(BusLoadConfig(count, rate, bitrate)).load for rate in rates]
            curves[f"{count}@{bitrate}"] = {
                "fingers": count, "bitrate": bitrate, "load": loads,
                "rate_at_70_percent_hz": _crossing(list(rates), loads, LINES[0]),
                "rate_at_100_percent_hz": _crossing(list(rates), loads, LINES[1])}
    return {"tick_rates_hz": list(rates), "curves": curves, "lines": list(LINES)}
