# Configuration of the hand computer's tick loop (rates, budgets, limits, safe behaviour).
"""ControllerConfig: every knob of the tick loop, with its unit."""

from __future__ import annotations

from dataclasses import dataclass

from .fixedpoint import parse_q_format

SAFE_STATES = ("grip", "release")
OVERRUN_POLICIES = ("skip", "restart")


@dataclass(frozen=True)
class ControllerConfig:
    """tick_hz: Hz. max_iterations: iterations of (17) per tick, or None
    (``auto``) for the most whose worst-case tick fits the emulated 68040's
    budget, measured per grasp at start-up (:mod:`controller.tick_budget`). receive_window: fraction of the
    period spent collecting the tick's states and wrench. compute_fraction:
    the compute deadline, as a fraction of the period after the tick's start.
    cone_margin_n: every setpoint has ``mu c1 - |ct| >= cone_margin_n`` (N).
    max_normal_n, max_tangential_n: force limits per finger (N).
    stale_ticks: a finger or the wrench silent this many ticks is stale.
    hold_ticks: ticks the last valid setpoint holds in a fault before the
    safe state. safe_state: "grip" (add ``safe_squeeze_n`` N of internal
    squeeze) or "release" (stop commanding: NMT stop to the fingers).
    overrun_policy: "skip" missed cycles keeping the schedule's phase, or
    "restart" the schedule at the late tick. bitrate: bit/s, for the bus
    load check (the nominal rate on CAN FD). warn_load: warn above this bus
    load fraction. fd: the CAN FD bus profile (every frame CAN FD with
    bit-rate switching, one SETPOINT_ALL frame for every finger, the wrench
    in one WRENCH frame; the finger bus must be in it too); data_bitrate:
    its data-phase bit/s, for the bus load check. auth: (needs fd) the
    frames that carry forces travel SecOC-secured (:mod:`hand_protocol.secoc`):
    SYNC, NMT, per-finger setpoints, contact states and the wrench; the
    keys are not part of the config (:func:`controller.session.start`).
    wp, wi: weights of Phi. geometry_timeout_s: start-up wait for geometry.
    join_wait_s: joining a running hand, the longest start-up waits (s) for
    a finger heard of (heartbeat or state) without its geometry, or while
    the measured forces miss the wrench (a finger that touches the object
    is silent); then it starts with whoever answered, and a finger that
    speaks later is taken in as a returning one.
    wrench_timeout_s: start-up wait for the first wrench after one SYNC (s).
    initial_forces: (3N,) start point in N; None starts at the offline optimum.
    projector: "reduced" (3N x 3N) or "literal" (the paper's n^2 x n^2 Q-bar).
    fingers: fingers to wait for at start-up (None: whoever answers).
    arith: "float" (float64), "fixed" (the tick in Q-format integers, as an
    FPU-less hand computer runs it), "m68k" (the same integers as MC68040
    machine code on an emulated CPU, :mod:`controller.m68k`) or "m68k-fpu"
    (the float tick in doubles on that CPU's FPU,
    :mod:`controller.m68k.fpu_machine`; cpu_hz: its
    clock, Hz, for the emulated time; cpu_budget: the share of each period
    the hand computer spends on the tick's computation, the rest being its
    I/O: ``period x cpu_hz x cpu_budget`` cycles per tick, whatever the
    arith, since the hand computer is the 68040; cycle_model: "musashi", its cycles by
    Musashi, or "um", also every instruction priced by the MC68040 User's
    Manual with an instruction-cache model, :mod:`controller.m68k.um_clock`,
    slow); q_format: that format, e.g. "Q16.16",
    or "auto": the finest one that holds the force limits, the fingers' mu,
    wi and the cone margin (:func:`controller.fixedpoint.qformat.q_format_for`).
    max_lost: fingers that may be lost at once (a fault, not operational,
    or stale) with the others taking their load on a sub-grasp prepared at
    start-up (:mod:`controller.sub_grasps`); 0: any lost finger is a fault.
    geometry_retry_s: ask a finger again for its geometry when a version of
    it stays incomplete this long (s); geometry_poll_s: ask every finger this
    often (s), for a change none of whose pages arrived.
    max_delta_counter: E2E profile 2's MaxDeltaCounterInit for the frames
    received (1..7): the window grows by one with each SYNC cycle without a
    frame and each frame checked (docs/can.md). max_drain_frames:
    frames handled between two receive windows; a flood beyond them is
    dropped and counted, so the tick keeps its time.
    kernel: "compiled" (numba kernels, compiled or loaded from the cache
    when the grasp is prepared, before the first tick) or "numpy" (the
    reference implementation); None: the process default
    (:func:`controller.optim.compiled.set_default_kernel`, which the command
    line's ``--kernel`` sets; compiled otherwise).
    actuator_fault_ticks: a finger whose state frames report ``saturated``
    (its actuator at its limit) or ``slip`` this many ticks in a row cannot
    do what it is told: it is lost as a finger in fault that holds its
    measured force (the others take its load on a sub-grasp) until a frame
    without the bit, and ``Fault.ACTUATOR_LIMIT`` is set while it lasts.
    series_ticks: the last ticks whose records and setpoints the report's
    series and plots keep (memory stays fixed however long the run; the
    whole run's figures come from running aggregates).
    """

    tick_hz: float = 250.0
    max_iterations: int | None = None
    receive_window: float = 0.45
    compute_fraction: float = 0.7
    cone_margin_n: float = 0.01
    max_normal_n: float = 25.0
    max_tangential_n: float = 25.0
    stale_ticks: int = 3
    hold_ticks: int = 50
    safe_state: str = "grip"
    safe_squeeze_n: float = 1.0
    overrun_policy: str = "skip"
    bitrate: int = 1_000_000
    warn_load: float = 0.70
    fd: bool = False
    auth: bool = False
    data_bitrate: int = 5_000_000
    wp: float = 1.0
    wi: float = 0.512
    geometry_timeout_s: float = 1.0
    join_wait_s: float = 2.0
    wrench_timeout_s: float = 0.1
    initial_forces: tuple[float, ...] | None = None
    projector: str = "reduced"
    fingers: int | None = None
    arith: str = "float"
    q_format: str = "Q16.16"
    cpu_hz: float = 25e6
    cycle_model: str = "musashi"
    cpu_budget: float = 0.8
    max_lost: int = 1
    geometry_retry_s: float = 0.05
    geometry_poll_s: float = 1.0
    kernel: str | None = None
    max_delta_counter: int = 1
    max_drain_frames: int = 128
    actuator_fault_ticks: int = 3
    series_ticks: int = 10_000

    def __post_init__(self):
        checks = [(self.tick_hz > 0, "tick_hz must be > 0"),
                  (self.max_iterations is None or self.max_iterations >= 1, "max_iterations must be >= 1"),
                  (0 < self.receive_window < self.compute_fraction <= 1.0,
                   "need 0 < receive_window < compute_fraction <= 1"),
                  (self.cone_margin_n > 0, "cone_margin_n must be > 0"),
                  (self.max_normal_n > 0 and self.max_tangential_n > 0, "force limits must be > 0"),
                  (self.stale_ticks >= 1 and self.hold_ticks >= 0, "stale_ticks >= 1, hold_ticks >= 0"),
                  (self.safe_state in SAFE_STATES, f"safe_state must be one of {SAFE_STATES}"),
                  (self.overrun_policy in OVERRUN_POLICIES, f"overrun_policy must be one of {OVERRUN_POLICIES}"),
                  (self.bitrate > 0, "bitrate must be > 0"),
                  (self.fd or not self.auth, "auth needs the CAN FD profile (--fd): a secured frame is longer "
                                             "than the 8 bytes of classic CAN"),
                  (not self.fd or self.data_bitrate >= self.bitrate,
                   f"data_bitrate must be at least the bitrate {self.bitrate}, got {self.data_bitrate}"),
                  (self.projector in ("reduced", "literal"), "projector must be reduced or literal"),
                  (self.fingers is None or 1 <= self.fingers <= 8, "fingers must be 1..8"),
                  (self.geometry_timeout_s > 0, "geometry_timeout_s must be > 0"),
                  (self.join_wait_s >= 0, f"join_wait_s must be >= 0, got {self.join_wait_s}"),
                  (self.wrench_timeout_s > 0, "wrench_timeout_s must be > 0"),
                  (self.arith in ("float", "fixed", "m68k", "m68k-fpu"),
                   f"arith must be float, fixed, m68k or m68k-fpu, got {self.arith}"),
                  (self.cpu_hz > 0, "cpu_hz must be > 0"),
                  (self.cycle_model in ("musashi", "um"), f"cycle_model must be musashi or um, got {self.cycle_model}"),
                  (self.cycle_model == "musashi" or self.arith == "m68k",
                   "cycle model um prices the emulated 68040's instructions: it needs arith m68k"),
                  (0 < self.cpu_budget <= 1, f"cpu_budget must be in (0, 1], got {self.cpu_budget}"),
                  (self.kernel in (None, "compiled", "numpy"), "kernel must be compiled or numpy"),
                  (self.arith != "m68k-fpu" or self.kernel != "numpy",
                   "arith m68k-fpu mirrors the compiled float tick: it needs kernel compiled"),
                  (0 <= self.max_lost <= 7, "max_lost must be 0..7"),
                  (1 <= self.max_delta_counter <= 7, "max_delta_counter must be 1..7"),
                  (self.max_drain_frames >= 16, "max_drain_frames must be >= 16"),
                  (self.actuator_fault_ticks >= 1,
                   f"actuator_fault_ticks must be >= 1, got {self.actuator_fault_ticks}"),
                  (self.series_ticks >= 1, f"series_ticks must be >= 1, got {self.series_ticks}"),
                  (self.geometry_retry_s > 0 and self.geometry_poll_s > 0, "geometry retry and poll must be > 0 s"),
                  (self.arith == "float" or self.projector == "reduced",
                   f"arith {self.arith} runs the reduced projector")]
        for ok, message in checks:
            if not ok:
                raise ValueError(f"controller config: {message}")
        if self.q_format != "auto":
            parse_q_format(self.q_format)

    @property
    def period_s(self) -> float:
        """Tick period, s."""
        return 1.0 / self.tick_hz

    @property
    def cpu_budget_cycles(self) -> float:
        """The emulated 68040's cycles per tick for the computation: period x cpu_hz x cpu_budget."""
        return self.period_s * self.cpu_hz * self.cpu_budget
