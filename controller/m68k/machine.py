# One grasp's fixed-point tick on an emulated MC68040: the kernel loaded, its constants written once, a call per tick.
""":class:`HandComputer` is the process's one Musashi 68040 (machine68k: its
CPU and memory are process-wide) with the tick kernels (:file:`tick.bin`, its
entry points from :file:`tick.map`, and the FPU's :file:`tick_fpu.bin`,
:mod:`controller.m68k.fpu_machine`). :class:`M68kTick` is one grasp on it:
its constants are laid out once, when the plan is made, and written with a
call of the kernel's ``start`` when the grasp is first ticked (again only
after another grasp was). Each
:meth:`M68kTick.tick` writes the wrench, the iterate, its carry and K, calls
``tick`` until it returns (an A-line trap at its return address ends the
run, not a cycle budget), and reads the outputs back with the emulated
cycles; :meth:`M68kTick.retarget` and :meth:`M68kTick.squeeze` call the
kernel's other stages (:file:`stages.c`) the same way. Every call leaves
the wire integers of its words and their integer check
(:mod:`controller.fixedpoint.check`). Any CPU exception (a bus or address error, an illegal
instruction) or an access outside the RAM ends the run too and raises
:class:`M68kFault`.

Musashi's 68040 cycle counts approximate the real chip's (its own caveat):
the cycles are an emulator's count, not a measurement on silicon.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from importlib import resources

import numpy as np

from hand_protocol import ForceSetpoint, WrenchForce, WrenchTorque, wire_scales

from ..fixedpoint.check import DEFAULT_LIMITS, IntegerSetpointCheck
from ..fixedpoint.recursion import FixedPointRecursion
from .layout import (CODE_BASE, COUNTERS, FIELD, FPU_CODE_BASE, HEADER_BYTES, HEADER_FIELDS, IO_BASE, MAX_CONTACTS,
                     RAM_KIB, RETURN_ADDRESS, STACK_TOP)
from .um_clock import UMClock

#: Cycles per slice of emulation. A call over RUNAWAY_CYCLES per step it was asked for (a step at
#: N = 16 is about 1.5e6) is a runaway kernel.
CYCLE_SLICE = 1 << 20
RUNAWAY_CYCLES = 1 << 25
#: Exception vectors sent to the fault address (all but reset's two and the A-line trap's 10).
FAULT_VECTORS = [vector for vector in range(2, 64) if vector != 10]
FAULT_ADDRESS = RETURN_ADDRESS + 0x10
STATUS = ("step", "converged", "overflow")
#: stages.c's enum refusal: retarget()'s outcomes.
REFUSALS = ("taken", "no_internal_force", "saturated", "no_squeeze")
INT32 = np.dtype(">i4")
#: The grasp's constants in words of their own formats (FixedPointRecursion's (words, bits) pairs) and the
#: header fields of their fraction bits.
CONSTANT_MATRICES = {"metric": "metric_bits", "grasp_matrix": "grasp_bits", "shift": "shift_bits"}


class M68kFault(RuntimeError):
    """The emulated CPU took an exception or ran away inside the kernel."""


def kernel_image(name: str = "tick") -> tuple[bytes, dict[str, int]]:
    """A committed kernel: the flat binary ``name``.bin (loaded at CODE_BASE for tick, FPU_CODE_BASE for
    tick_fpu) and its symbols' addresses (``name``.map)."""
    files = resources.files(__package__)
    symbols = {}
    for line in (files / f"{name}.map").read_text().splitlines():
        address, _, symbol = line.split()
        symbols[symbol] = int(address, 16)
    return (files / f"{name}.bin").read_bytes(), symbols


def round_to_double_precision(machine68k_module) -> bool:
    """Make Musashi honour the FPCR's rounding precision "double", which the FPU kernel sets on entry:
    Musashi keeps the FPCR's PREC bits but rounds every operation to extended precision (its
    softfloat's ``floatx80_rounding_precision`` stays 80), and FDADD, FDMUL, ... then round that result
    to double a second time, which differs from one rounding in about one inexact result in 2^11.
    On a 68040 with PREC = double every operation rounds once, to 53 bits; so does softfloat at 64.
    The integer kernel executes no FPU instruction, so the setting is the process's.
    True when set; False when this machine68k does not export the setting (m68k-fpu is then refused)."""
    import ctypes

    library = ctypes.CDLL(machine68k_module.__file__)  # the loaded extension (dlopen returns its handle)
    try:
        ctypes.c_int8.in_dll(library, "floatx80_rounding_precision").value = 64
    except ValueError:  # the symbol is not there
        return False
    return True


@dataclass(frozen=True)
class TickResult:
    """What one call of the kernel wrote: forces and carry (N, 3) raw words,
    wire (N, 3) the setpoints' wire integers, verdicts (N,) their check codes
    (:meth:`IntegerSetpointCheck.codes`), counts (7,) the ALU counter
    deltas (FixedALU's flags in order), done: steps run, status of the last,
    overflow_steps among them, cycles: emulated CPU cycles of the call."""

    forces: np.ndarray
    carry: np.ndarray
    wire: np.ndarray
    verdicts: np.ndarray
    counts: np.ndarray
    done: int
    status: str
    overflow_steps: int
    cycles: int


@dataclass(frozen=True)
class StageResult:
    """What a retarget or a squeeze wrote: refusal (one of REFUSALS;
    "taken" for a squeeze), and on "taken" forces (N, 3) the moved iterate
    (a squeeze: the iterate, which stays), wrench (6,) the new wrench's raw
    words, wire (N, 3) and verdicts (N,) of the moved (squeezed) words; counts
    and cycles as :class:`TickResult`'s; squeeze_steps: the squeeze a taken
    retarget needed (grid steps, as FixedIterate.squeeze_steps; 0: none)."""

    refusal: str
    forces: np.ndarray
    wrench: np.ndarray
    wire: np.ndarray
    verdicts: np.ndarray
    counts: np.ndarray
    cycles: int
    squeeze_steps: int = 0


@dataclass(frozen=True)
class StageConstants:
    """The grasp's constants of the stages after (17): internal (N, 3) raw
    words of the internal force (None without force closure), margin: the
    iterate's cone margin (raw word), check: the setpoints' integer check."""

    internal: np.ndarray | None
    margin: int
    check: IntegerSetpointCheck

    @classmethod
    def of_iterations(cls, recursion: FixedPointRecursion) -> "StageConstants":
        """For a grasp that only iterates (a benchmark): no internal force,
        no margin, the check with the recursion's rounded-down mu and
        ControllerConfig's default limits."""
        return cls(None, 0, IntegerSetpointCheck(recursion.mu / (1 << recursion.mu_bits), DEFAULT_LIMITS,
                                                 wire_scales(ForceSetpoint)))


def _int32(values, what: str) -> np.ndarray:
    """Values as 32-bit words; raises ValueError naming ``what`` when one does not fit."""
    array = np.asarray(values, np.int64).ravel()
    if array.size and (array.max() > np.iinfo(np.int32).max or array.min() < np.iinfo(np.int32).min):
        raise ValueError(f"m68k tick: {what} does not fit 32-bit words")
    return array.astype(INT32)


class HandComputer:
    """The process's one emulated 68040 with the kernel loaded (Musashi's
    CPU and memory are process-wide, so there is one). It holds one grasp's
    constants at a time: a tick of another grasp writes that grasp's first
    and runs ``start`` (counted in ``loads``)."""

    def __init__(self):
        import machine68k

        self.machine = machine68k.Machine(machine68k.CPUType.M68040, RAM_KIB)
        self.cpu, self.memory = self.machine.cpu, self.machine.mem
        image, self.symbols = kernel_image()
        self.memory.w_block(CODE_BASE, image)
        fpu_image, fpu_symbols = kernel_image("tick_fpu")  # its entry points are named fpu_*
        self.memory.w_block(FPU_CODE_BASE, fpu_image)
        self.symbols.update({name: address for name, address in fpu_symbols.items() if name.startswith("fpu_")})
        #: Whether the FPU rounds once per operation, as a 68040's at PREC = double (m68k-fpu needs it).
        self.fpu_rounds_once = round_to_double_precision(machine68k)
        self.memory.w32(0, STACK_TOP)
        self.memory.w32(4, RETURN_ADDRESS)
        for vector in FAULT_VECTORS:
            self.memory.w32(4 * vector, FAULT_ADDRESS)
        self.cpu.execute(self.cpu.pulse_reset())
        self._returned = self.machine.create_execute_end("the kernel returned")
        self._faulted = self.machine.create_execute_end("the CPU took an exception")
        self.memory.w16(RETURN_ADDRESS, 0xA000 | self.machine.traps.alloc(lambda opcode, pc: self._returned))
        self.memory.w16(FAULT_ADDRESS, 0xA000 | self.machine.traps.alloc(lambda opcode, pc: self._faulted))
        self.memory.set_invalid_func(self._invalid_access)
        self.lock = threading.Lock()
        self.loaded: M68kTick | None = None
        self.loads = 0
        #: the second clock (--cycle-model um) that prices every call when set, else None
        self.clock: UMClock | None = None

    @staticmethod
    def _invalid_access(mode: str, width: int, address: int) -> None:
        raise M68kFault(f"m68k tick: invalid {width}-bit {'read' if mode == 'R' else 'write'} at 0x{address:x}")

    def priced_call(self, symbol: str, steps: int = 1,
                    clock: UMClock | None = None) -> tuple[int, tuple[int, int, int] | None]:
        """:meth:`call`, priced by ``clock`` when given (the caller resets and
        reads it), else by :attr:`clock` when one is set (``--cycle-model
        um``): its Musashi cycles and, priced by :attr:`clock`, its (cycles,
        instruction-cache misses, unpriced instructions), else None."""
        own = self.clock if clock is None else None
        if own is not None:
            own.reset()
        cycles = self.call(symbol, steps, clock or own)
        return cycles, None if own is None else (own.cycles, own.misses, sum(own.unknown.values()))

    def call(self, symbol: str, steps: int = 1, clock: UMClock | None = None) -> int:
        """Call the kernel's ``symbol`` (void, no arguments) until it returns;
        its emulated cycles. ``steps``: the steps it runs (for the runaway
        limit). ``clock``: also price every instruction by the User's Manual
        (an instruction hook for the call, slow)."""
        if clock is None:
            return self._run(symbol, steps)
        self.cpu.set_instr_hook_callback(clock.hook)
        try:
            return self._run(symbol, steps)
        finally:
            self.cpu.set_instr_hook_callback(None)
            clock.finish()

    def um_clock(self) -> UMClock:
        """A User's Manual clock for this CPU (the return and fault traps are not priced)."""
        return UMClock(self.cpu, self.memory, ignore=(RETURN_ADDRESS, FAULT_ADDRESS))

    def _run(self, symbol: str, steps: int) -> int:
        limit = RUNAWAY_CYCLES * max(1, steps)
        self.cpu.w_sp(STACK_TOP - 4)
        self.memory.w32(STACK_TOP - 4, RETURN_ADDRESS)
        self.cpu.w_pc(self.symbols[symbol])
        cycles = 0
        while True:
            result = self.machine.execute(CYCLE_SLICE)
            cycles += result.cycles
            if result.result is self._returned:
                return cycles
            if result.result is self._faulted:
                raise M68kFault(f"m68k tick: the CPU took an exception in {symbol} (pc 0x{self.cpu.r_pc():x})")
            if cycles > limit:
                raise M68kFault(f"m68k tick: {symbol} ran over {limit} cycles")

    def load(self, grasp) -> None:
        """``grasp``'s header and constants into memory at its ``io_base``, and
        its ``start_symbol`` called (None: the kernel reads them in place)."""
        if self.loaded is not grasp:
            self.memory.w_block(grasp.io_base, grasp.image)
            grasp.start_cycles = 0 if grasp.start_symbol is None else self.call(grasp.start_symbol)
            self.loaded = grasp
            self.loads += 1


_computer: HandComputer | None = None
_computer_lock = threading.Lock()


def hand_computer() -> HandComputer:
    """The process's emulated 68040, made on first use."""
    global _computer
    with _computer_lock:
        if _computer is None:
            _computer = HandComputer()
        return _computer


class M68kTick:
    """One grasp's tick on the emulated 68040: its memory image (header and
    constants, ``recursion``'s and ``stages``', default
    :meth:`StageConstants.of_iterations`) made here, loaded by the first call."""

    io_base = IO_BASE
    start_symbol = "start"

    def __init__(self, recursion: FixedPointRecursion, stages: StageConstants | None = None):
        n = recursion.mu.shape[0]
        if n > MAX_CONTACTS:
            raise ValueError(f"m68k tick: {n} contacts, the kernel holds at most {MAX_CONTACTS}")
        self.n = n
        self.computer = hand_computer()
        self.recursion = recursion
        self.start_cycles = 0
        self.last_um: tuple[int, int, int] | None = None
        self.stages = stages = stages or StageConstants.of_iterations(recursion)
        self.image = self._image(recursion, stages)

    def _image(self, recursion: FixedPointRecursion, stages: StageConstants) -> bytes:
        """The header and the grasp's constants laid out after it (bytes from IO_BASE)."""
        n, q = self.n, recursion.q
        header = np.zeros(len(HEADER_FIELDS), np.int64)
        scales = wire_scales(ForceSetpoint)
        constants = {"mu": recursion.mu, "weight_gradient": recursion.weight_gradient,
                     "adjugate_forms": recursion.adjugate_forms, "projector_upper": recursion.projector_upper,
                     "projector_diagonal": recursion.projector_diagonal}
        for name, field in CONSTANT_MATRICES.items():
            constants[name], header[FIELD[field]] = getattr(recursion, name)
        for name in ("mu_bits", "adjugate_bits", "projector_bits"):
            header[FIELD[name]] = getattr(recursion, name)
        constants["setpoint_numerators"] = [scale.numerator for scale in scales]
        constants["setpoint_denominators"] = [scale.denominator for scale in scales]
        wrench_scales = wire_scales(WrenchForce) + wire_scales(WrenchTorque)
        constants["internal"] = np.zeros((n, 3), np.int64) if stages.internal is None else stages.internal
        constants["wrench_numerators"] = [scale.numerator for scale in wrench_scales]
        constants["wrench_denominators"] = [scale.denominator for scale in wrench_scales]
        constants["check_mu"] = stages.check.mu
        header[FIELD["has_internal"]] = stages.internal is not None
        header[FIELD["retarget_margin"]], header[FIELD["check_margin"]] = stages.margin, stages.check.margin
        header[FIELD["check_max_normal"]] = stages.check.max_normal
        header[FIELD["check_max_tangential"]] = stages.check.max_tangential
        sizes = {"wrench": 6, "forces": 3 * n, "carry": 3 * n, "wire": 3 * n, "counts": COUNTERS,
                 "verdicts": n, "wrench_wire": 6}
        header[FIELD["n"]], header[FIELD["fraction_bits"]] = n, q.fraction_bits
        header[FIELD["min_raw"]], header[FIELD["max_raw"]] = q.min_raw, q.max_raw
        self.offsets, offset = {}, HEADER_BYTES
        for name, size in [(name, np.size(value)) for name, value in constants.items()] + list(sizes.items()):
            header[FIELD[name]] = self.offsets[name] = offset
            offset += 4 * int(size)
        if IO_BASE + offset > FPU_CODE_BASE:
            raise ValueError(f"m68k tick: {offset} bytes of I/O do not fit the emulated RAM")
        image = bytearray(offset)
        image[:HEADER_BYTES] = _int32(header, "the header").tobytes()
        for name, value in constants.items():
            words = _int32(value, name).tobytes()
            image[self.offsets[name]:self.offsets[name] + len(words)] = words
        return bytes(image)

    def _write(self, name: str, values) -> None:
        self.computer.memory.w_block(IO_BASE + self.offsets[name], _int32(values, name).tobytes())

    def _read(self, name: str, size: int) -> np.ndarray:
        data = self.computer.memory.r_block(IO_BASE + self.offsets[name], 4 * size)
        return np.frombuffer(bytes(data), INT32).astype(np.int64)

    def _header(self, name: str) -> int:
        return self.computer.memory.r32s(IO_BASE + 4 * FIELD[name])

    def _set_header(self, name: str, value: int) -> None:
        self.computer.memory.w_block(IO_BASE + 4 * FIELD[name], _int32([value], name).tobytes())

    def _call(self, symbol: str, steps: int = 1, clock: UMClock | None = None) -> int:
        """The kernel's ``symbol``, its Musashi cycles; the User's Manual's in
        ``last_um`` (:meth:`HandComputer.priced_call`)."""
        cycles, self.last_um = self.computer.priced_call(symbol, steps, clock)
        return cycles

    def tick(self, forces: np.ndarray, carry: np.ndarray, wrench: np.ndarray, iterations: int,
             clock: UMClock | None = None) -> TickResult:
        """Up to ``iterations`` steps of (17) from ``forces`` and ``carry``
        (N, 3) raw words under ``wrench`` (6,) raw words, on the 68040;
        ``clock`` (optional) prices the call by the User's Manual too."""
        with self.computer.lock:
            self.computer.load(self)
            self._write("wrench", wrench)
            self._write("forces", forces)
            self._write("carry", carry)
            self._set_header("iterations", iterations)
            self._set_header("step_margin", self.recursion.step_margin)
            cycles = self._call("tick", iterations, clock)
            size = 3 * self.n
            return TickResult(forces=self._read("forces", size).reshape(-1, 3),
                              carry=self._read("carry", size).reshape(-1, 3),
                              wire=self._read("wire", size).reshape(-1, 3), verdicts=self._read("verdicts", self.n),
                              counts=self._read("counts", COUNTERS), done=self._header("done"),
                              status=STATUS[self._header("status")], overflow_steps=self._header("overflow_steps"),
                              cycles=cycles)

    def retarget(self, forces: np.ndarray, wrench_wire) -> StageResult:
        """FixedIterate.retarget on the 68040: ``forces`` (N, 3) raw words
        onto the wrench of wire integers ``wrench_wire`` (6,), squeezed if
        the margin needs it."""
        with self.computer.lock:
            self.computer.load(self)
            self._write("forces", forces)
            self._write("wrench_wire", wrench_wire)
            cycles = self._call("retarget")
            return self._stage_result(REFUSALS[self._header("refusal")], cycles)

    def squeeze(self, forces: np.ndarray, amount: int) -> StageResult:
        """FixedIterate.squeezed on the 68040: ``forces`` (N, 3) raw words
        plus ``amount`` (a raw word, N) times the internal force."""
        with self.computer.lock:
            self.computer.load(self)
            self._write("forces", forces)
            self._set_header("squeeze", amount)
            return self._stage_result("taken", self._call("squeeze"))

    def _stage_result(self, refusal: str, cycles: int) -> StageResult:
        size = 3 * self.n
        return StageResult(refusal=refusal, forces=self._read("forces", size).reshape(-1, 3),
                           wrench=self._read("wrench", 6), wire=self._read("wire", size).reshape(-1, 3),
                           verdicts=self._read("verdicts", self.n), counts=self._read("counts", COUNTERS),
                           cycles=cycles, squeeze_steps=self._header("squeeze_steps"))

