# `bench codec`: µs per frame of the compiled codec against the cantools reference and cantools' own strict path.
"""Codec benchmark.

Three paths on the same frames, interleaved call by call in one run:

- compiled: ``hand_protocol.encode`` / ``decode`` (frame plans, table CRC);
- reference: ``hand_protocol.reference.encode`` / ``decode``, the same
  contract through cantools, as the codec was before it was compiled;
- cantools: cantools' own strict path and nothing else, the message object
  and data ids looked up beforehand: ``Message.encode(signals, strict=True)``
  then ``apply_profile2_crc`` (``apply_profile5_crc`` for the CAN FD
  messages); ``check_profile2_crc`` (``check_profile5_crc``) then
  ``Message.decode(data, decode_choices=False)``.

For one message of each kind (finger 1's for per-finger kinds) and for one
tick's frames (SYNC, 4 setpoints, 4 states, the two wrench halves, the
controller status; and the CAN FD profile's tick: SYNC, 4 states, one
WRENCH, one SETPOINT_ALL, the status): median and p99 µs per call of each path (each call timed
on its own with ``perf_counter_ns``; the timer's own cost is reported), and
the ratios of the medians. Targets of issue 14: at most 3 µs median per frame
for encode and decode, and one tick's frames at most 0.25x cantools' strict
path (stretch 0.1x).

Secured frames (``--auth``, :mod:`hand_protocol.secoc`): one truncated
AES-128 CMAC, protect and verify of a secured setpoint, state, wrench and
SYNC (the controller makes its nine MACs, a finger checks one), and the
controller's side of one secured CAN FD tick (encode and secure SYNC, 4
setpoints and the status; verify and decode 4 states and the wrench)
against its side of the unsecured FD tick, in the same run. Prints a
table, writes JSON.
"""

from __future__ import annotations

import time
from typing import Any, Callable

import numpy as np
from cantools.autosar.end_to_end import apply_profile2_crc, apply_profile5_crc, check_profile2_crc, check_profile5_crc

import hand_protocol
from hand_protocol import messages as m
from hand_protocol import reference
from hand_protocol.database import e2e_data_ids, e2e_profile5_data_id
from hand_protocol.message_map import dbc_message
from hand_protocol.progress import STEP_EVERY_S, Progress
from hand_protocol.secoc import Keys, SecOC, layouts, secured_ids

from .output import save_report

FRAME_TARGET_US = 3.0
TICK_RATIO_TARGET = 0.25
TICK_RATIO_STRETCH = 0.1
PATHS = ("compiled", "reference", "cantools")
#: The CAN FD messages (16 and 64 bytes), outside the per-frame target of issue 14's classic frames.
FD_KINDS = ("Wrench", "AllSetpoints")


def kinds() -> dict[str, Any]:
    """One message of each kind, by class name."""
    items = [m.Sync(7), m.ForceSetpoint(1, 2, 4.0, 0.5, -0.5), m.ContactState(1, 3, 3.0, 0.1, -0.2, slip=True),
             m.WrenchForce(4, 1.0, 1.0, -1.0), m.WrenchTorque(4, 0.0, 0.5, 0.5), m.ControllerStatus(1, 3, 0, 0, 27.94),
             m.Heartbeat(1, m.NodeState.OPERATIONAL), m.Emergency(1, 0x8110, 1, 42), m.Nmt(m.NmtCommand.START, 0),
             m.GeometryRequest(0), m.PositionPage(1, 1, -0.1, -0.02, 0.0, counter=3),
             m.NormalPage(1, 1, 0.0, 0.0, 1.0, counter=3), m.TangentPage(1, 1, 1.0, 0.0, 0.0, counter=3),
             m.FrictionPage(1, 1, 0.4, True, counter=3), m.Wrench(7, 1.0, 1.0, -1.0, 0.0, 0.5, 0.5),
             m.AllSetpoints.of(2, {node: (4.0 + node, 0.5, -0.5) for node in range(1, 5)})]
    return {type(message).__name__: message for message in items}


def tick_messages(fingers: int = 4) -> list[Any]:
    """The frames of one tick on the bus: SYNC, a setpoint and a state per
    finger, the wrench in two halves, the controller status."""
    return [m.Sync(7), *(m.ForceSetpoint(node, 2, 4.0 + node, 0.5, -0.5) for node in range(1, fingers + 1)),
            *(m.ContactState(node, 2, 3.0 + node, 0.1, -0.2) for node in range(1, fingers + 1)),
            m.WrenchForce(2, 1.0, 1.0, -1.0), m.WrenchTorque(2, 0.0, 0.5, 0.5), m.ControllerStatus(9, 3, 0, 0, 27.94)]


def fd_tick_messages(fingers: int = 4) -> list[Any]:
    """The frames of one tick in the CAN FD profile: SYNC, a state per
    finger, one WRENCH, one SETPOINT_ALL, the controller status."""
    return [m.Sync(7), m.AllSetpoints.of(2, {node: (4.0 + node, 0.5, -0.5) for node in range(1, fingers + 1)}),
            *(m.ContactState(node, 7, 3.0 + node, 0.1, -0.2) for node in range(1, fingers + 1)),
            m.Wrench(7, 1.0, 1.0, -1.0, 0.0, 0.5, 0.5), m.ControllerStatus(9, 3, 0, 0, 27.94)]


def _cantools_calls(message: Any) -> tuple[Callable[[], Any], Callable[[], Any]]:
    """cantools' own strict encode and decode of ``message`` (with the
    profile 2 CRC when the message is protected)."""
    dbc = dbc_message(message)
    signals = reference.signal_values(message, dbc)
    data_ids = e2e_data_ids(dbc)
    data = hand_protocol.encode(message)[1]
    data_id = e2e_profile5_data_id(dbc)
    if data_id is not None:
        def encode_fd() -> bytes:
            return apply_profile5_crc(dbc.encode(signals, strict=True), data_id)

        def decode_fd() -> dict:
            if not check_profile5_crc(data, data_id):
                raise ValueError("CRC")
            return dbc.decode(data, decode_choices=False)

        return encode_fd, decode_fd
    if data_ids is None:
        return (lambda: dbc.encode(signals, strict=True)), (lambda: dbc.decode(data, decode_choices=False))

    def encode() -> bytes:
        encoded = dbc.encode(signals, strict=True)
        return apply_profile2_crc(encoded, data_ids[encoded[1] & 0x0F])

    def decode() -> dict:
        if not check_profile2_crc(data, data_ids[data[1] & 0x0F]):
            raise ValueError("CRC")
        return dbc.decode(data, decode_choices=False)

    return encode, decode


def calls(message: Any) -> dict[str, dict[str, Callable[[], Any]]]:
    """operation ("encode", "decode") -> path -> a call without arguments."""
    frame_id, data = hand_protocol.encode(message)
    if reference.encode(message) != (frame_id, data):
        raise RuntimeError(f"{message}: the compiled and the reference codec make different frames")
    cantools_encode, cantools_decode = _cantools_calls(message)
    return {"encode": {"compiled": lambda: hand_protocol.encode(message),
                       "reference": lambda: reference.encode(message), "cantools": cantools_encode},
            "decode": {"compiled": lambda: hand_protocol.decode(frame_id, data),
                       "reference": lambda: reference.decode(frame_id, data), "cantools": cantools_decode}}


def time_calls(groups: list[list[Callable[[], Any]]], runs: int) -> list[np.ndarray]:
    """ns per run of each group (its calls one after the other), the groups
    interleaved within each run so that they share the machine's moods."""
    clock = time.perf_counter_ns
    samples = [np.empty(runs) for _ in groups]
    for run in range(runs):
        for index, group in enumerate(groups):
            start = clock()
            for call in group:
                call()
            samples[index][run] = clock() - start
    return samples


def _summary(samples_ns: np.ndarray) -> dict[str, float]:
    return {"median_us": float(np.median(samples_ns) / 1e3), "p99_us": float(np.percentile(samples_ns, 99) / 1e3)}


def measure(runs: int) -> dict:
    """The report: per kind and per tick, each operation, each path."""
    report: dict = {"runs": runs, "kinds": {}, "tick": {}}
    report["timer_overhead_us"] = _summary(time_calls([[]], runs)[0])["median_us"]
    progress = Progress(STEP_EVERY_S)
    for name, message in kinds().items():
        progress.step(f"bench codec: {name}")
        per_operation = calls(message)
        report["kinds"][name] = {}
        for operation, paths in per_operation.items():
            samples = time_calls([[paths[path]] for path in PATHS], runs)
            report["kinds"][name][operation] = _entry(dict(zip(PATHS, samples)))
    progress.show("bench codec: one tick")
    progress.end()
    tick = [calls(message) for message in tick_messages()]
    report["tick"]["frames"] = len(tick)
    for operation in ("encode", "decode"):
        samples = time_calls([[frame[operation][path] for frame in tick] for path in PATHS], runs)
        report["tick"][operation] = _entry(dict(zip(PATHS, samples)))
    both = {path: report["tick"]["encode"][path]["median_us"] + report["tick"]["decode"][path]["median_us"]
            for path in PATHS}
    report["tick"]["encode_and_decode_median_us"] = both
    report["targets"] = _targets(report, both)
    fd_tick = [calls(message) for message in fd_tick_messages()]
    report["tick_fd"] = {"frames": len(fd_tick)}
    for operation in ("encode", "decode"):
        samples = time_calls([[frame[operation][path] for frame in fd_tick] for path in PATHS], runs)
        report["tick_fd"][operation] = _entry(dict(zip(PATHS, samples)))
    report["tick_fd"]["encode_and_decode_median_us"] = {
        path: report["tick_fd"]["encode"][path]["median_us"] + report["tick_fd"]["decode"][path]["median_us"]
        for path in PATHS}
    report["secured"] = measure_secured(runs)
    return report


#: Secured frames timed on their own: (name, message, the receiving node whose MAC is checked).
SECURED_KINDS = (("setpoint", m.ForceSetpoint(1, 2, 4.0, 0.5, -0.5), 1),
                 ("state", m.ContactState(1, 3, 3.0, 0.1, -0.2), 1),
                 ("wrench", m.Wrench(7, 1.0, 1.0, -1.0, 0.0, 0.5, 0.5), 9), ("sync", m.Sync(7), 1))


def _secured_frames(sender: SecOC, frame: tuple[int, bytes], runs: int) -> list[tuple[int, bytes]]:
    """``runs`` secured copies of ``frame``, at freshness 1, 2, ... (each verifies once, in order)."""
    return [sender.protect(*frame) for _ in range(runs)]


def measure_secured(runs: int, fingers: int = 4) -> dict:
    """µs of one CMAC, of protect and verify per secured kind, and of the
    controller's side of one FD tick with and without securing."""
    keys = Keys.ephemeral()
    controller, finger = SecOC(keys), SecOC(keys)
    layout_of = {name: layouts()[secured_ids()[hand_protocol.encode(message)[0]]]
                 for name, message, _ in SECURED_KINDS}
    report: dict = {"cmac_us": _summary(time_calls([[lambda: controller.mac(1, layout_of["setpoint"], bytes(8), 1)]],
                                                   runs)[0])["median_us"], "kinds": {}}
    for name, message, node in SECURED_KINDS:
        frame = hand_protocol.encode(message)
        received = iter(_secured_frames(SecOC(keys), frame, runs))
        protect, verify = time_calls([[lambda: controller.protect(*frame)],
                                      [lambda: finger.verify(*next(received), node)]], runs)
        report["kinds"][name] = {"bytes": layout_of[name].length, "macs": len(layout_of[name].slots),
                                 "protect": _summary(protect), "verify": _summary(verify)}
    sent = [m.Sync(7), *(m.ForceSetpoint(node, 2, 4.0 + node, 0.5, -0.5) for node in range(1, fingers + 1)),
            m.ControllerStatus(9, 3, 0, 0, 27.94)]
    answers = [*(m.ContactState(node, 7, 3.0 + node, 0.1, -0.2) for node in range(1, fingers + 1)),
               m.Wrench(7, 1.0, 1.0, -1.0, 0.0, 0.5, 0.5)]
    plain_sent = [m.Sync(7), m.AllSetpoints.of(2, {node: (4.0 + node, 0.5, -0.5) for node in range(1, fingers + 1)}),
                  m.ControllerStatus(9, 3, 0, 0, 27.94)]
    plain_answers = [hand_protocol.encode(message) for message in answers]
    sources = [SecOC(keys) for _ in answers]
    secured_answers = iter([[source.protect(*hand_protocol.encode(message))
                             for source, message in zip(sources, answers)] for _ in range(runs)])
    receiver = SecOC(keys)

    def secured_tick() -> None:
        for message in sent:
            controller.protect(*hand_protocol.encode(message))
        for frame in next(secured_answers):
            hand_protocol.decode(*receiver.verify(*frame))

    def plain_tick() -> None:
        for message in plain_sent:
            hand_protocol.encode(message)
        for frame in plain_answers:
            hand_protocol.decode(*frame)

    plain, secured = time_calls([[plain_tick], [secured_tick]], runs)
    report["controller_tick"] = {"fd": _summary(plain), "fd_auth": _summary(secured),
                                 "frames_fd": len(plain_sent) + len(answers),
                                 "frames_fd_auth": len(sent) + len(answers)}
    report["controller_tick"]["extra_us"] = (report["controller_tick"]["fd_auth"]["median_us"]
                                             - report["controller_tick"]["fd"]["median_us"])
    report["controller_tick"]["auth_over_fd"] = (report["controller_tick"]["fd_auth"]["median_us"]
                                                 / report["controller_tick"]["fd"]["median_us"])
    return report


def _entry(samples: dict[str, np.ndarray]) -> dict:
    entry = {path: _summary(values) for path, values in samples.items()}
    entry["compiled_over_cantools"] = entry["compiled"]["median_us"] / entry["cantools"]["median_us"]
    entry["compiled_over_reference"] = entry["compiled"]["median_us"] / entry["reference"]["median_us"]
    entry["reference_over_cantools"] = entry["reference"]["median_us"] / entry["cantools"]["median_us"]
    return entry


def _targets(report: dict, both: dict[str, float]) -> dict:
    slowest = max(entry[operation]["compiled"]["median_us"] for name, entry in report["kinds"].items()
                  if name not in FD_KINDS for operation in ("encode", "decode"))
    ratio = both["compiled"] / both["cantools"]
    return {"frame_median_us_max": slowest, "frame_target_us": FRAME_TARGET_US,
            "frame_met": slowest <= FRAME_TARGET_US, "tick_over_cantools": ratio,
            "tick_target": TICK_RATIO_TARGET, "tick_met": ratio <= TICK_RATIO_TARGET,
            "tick_stretch": TICK_RATIO_STRETCH, "tick_stretch_met": ratio <= TICK_RATIO_STRETCH}


def _print_table(report: dict) -> None:
    print(f"{'frame':<17} {'op':<6} " + " ".join(f"{path + ' med':>13} {'p99':>7}" for path in PATHS)
          + f" {'/cantools':>9} {'/reference':>10}")
    rows = [(name, entry) for name, entry in report["kinds"].items()]
    rows.append((f"tick ({report['tick']['frames']} frames)", {op: report["tick"][op] for op in ("encode", "decode")}))
    if "tick_fd" in report:
        rows.append((f"FD tick ({report['tick_fd']['frames']})",
                     {op: report["tick_fd"][op] for op in ("encode", "decode")}))
    for name, entry in rows:
        for operation in ("encode", "decode"):
            cells = entry[operation]
            print(f"{name:<17} {operation:<6} " + " ".join(
                f"{cells[path]['median_us']:>13.2f} {cells[path]['p99_us']:>7.2f}" for path in PATHS)
                + f" {cells['compiled_over_cantools']:>9.3f} {cells['compiled_over_reference']:>10.3f}")
    targets = report["targets"]
    print(f"(µs per call; timer overhead {report['timer_overhead_us']:.2f} µs included)")
    print(f"target: every classic frame's median <= {FRAME_TARGET_US:g} µs for encode and decode: slowest "
          f"{targets['frame_median_us_max']:.2f} µs ({'met' if targets['frame_met'] else 'NOT met'})")
    print(f"target: one tick's frames (encode + decode) <= {TICK_RATIO_TARGET}x cantools' strict path: "
          f"{targets['tick_over_cantools']:.3f}x ({'met' if targets['tick_met'] else 'NOT met'}; stretch "
          f"{TICK_RATIO_STRETCH}x {'met' if targets['tick_stretch_met'] else 'not met'})")
    secured = report["secured"]
    print(f"\nsecured frames (--auth): one truncated AES-128 CMAC {secured['cmac_us']:.2f} µs")
    print(f"{'frame':<10} {'bytes':>5} {'MACs':>4} {'protect med':>11} {'p99':>7} {'verify med':>10} {'p99':>7}")
    for name, entry in secured["kinds"].items():
        print(f"{name:<10} {entry['bytes']:>5} {entry['macs']:>4} {entry['protect']['median_us']:>11.2f} "
              f"{entry['protect']['p99_us']:>7.2f} {entry['verify']['median_us']:>10.2f} "
              f"{entry['verify']['p99_us']:>7.2f}")
    tick = secured["controller_tick"]
    print(f"controller's side of one FD tick: {tick['fd']['median_us']:.1f} µs ({tick['frames_fd']} frames), secured "
          f"{tick['fd_auth']['median_us']:.1f} µs ({tick['frames_fd_auth']} frames): +{tick['extra_us']:.1f} µs, "
          f"{tick['auth_over_fd']:.2f}x")


def run_codec_bench(runs: int = 2000, out: str | None = None) -> int:
    """Run the benchmark, print its table and write the JSON report to ``out`` (None: no file)."""
    report = measure(runs)
    _print_table(report)
    save_report(report, out)
    return 0
