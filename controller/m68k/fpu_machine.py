# One grasp's float tick on the emulated MC68040's FPU: its doubles laid out once, a call of tick_fpu.c per stage.
"""``--arith m68k-fpu``: :class:`M68kFpuTick` is one grasp on the process's
:class:`~controller.m68k.machine.HandComputer`, with the FPU kernel
(:file:`tick_fpu.c`, built by ``scripts/build-m68k`` into the committed
:file:`tick_fpu.bin`). Its constants (:class:`FpuConstants`, those of the
host's float tick) are written when the grasp is first ticked (again only
after another grasp was); each call writes the forces (and the wrenches or
the squeeze) as big-endian doubles, runs the kernel's entry point and reads
the results back with the emulated cycles. The numbers are those of
:mod:`controller.m68k.fpu_reference` to the bit (tested)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..optim.costs import Cost
from ..optim.errors import GraspError
from ..optim.projection import AffineSet
from .layout import FPU_FIELD, FPU_HEADER_BYTES, FPU_HEADER_FIELDS, FPU_IO_BASE, MAX_CONTACTS, RAM_KIB
from .machine import hand_computer
from .um_clock import UMClock

DOUBLE = np.dtype(">f8")
INT32 = np.dtype(">i4")


@dataclass(frozen=True)
class FpuConstants:
    """The float tick's constants of one grasp (:class:`~controller.optim.compiled.Workspace`'s and
    :class:`~controller.optim.compiled.CompiledRetarget`'s): mu (N,); wp, wi (N, 3, 3); scale (N, 3);
    linear_gradient (3N,); forms (N, 2, 3, 3); projector (3N, 3N) the reduced Q-bar; shift_matrix
    (3N, 6); internal (N, 3) N or None; unit: internal on the squeeze grid (2**-squeeze_bits of it);
    margin N; limit, one: the largest squeeze and 1 N, in grid steps."""

    mu: np.ndarray
    wp: np.ndarray
    wi: np.ndarray
    scale: np.ndarray
    linear_gradient: np.ndarray
    forms: np.ndarray
    projector: np.ndarray
    shift_matrix: np.ndarray
    internal: np.ndarray | None
    unit: np.ndarray
    margin: float
    limit: int
    one: int

    @classmethod
    def of(cls, cost: Cost, affine: AffineSet, projector: np.ndarray, internal_force: np.ndarray | None,
           margin: float, squeeze_bits: int, limit: int) -> "FpuConstants":
        """From the grasp's Phi, affine set and reduced projector, as the float tick holds them."""
        if not cost.inverse_barrier or cost.forms.shape[1:] != (2, 3, 3):
            raise ValueError("m68k-fpu runs Phi (the held grasp's cost) only")
        n = cost.mu.shape[0]
        if projector.shape != (3 * n, 3 * n):
            raise ValueError("m68k-fpu runs the reduced projector only")
        one = 1 << squeeze_bits
        internal = None if internal_force is None else np.array(internal_force, float, order="C").reshape(n, 3)

        def contiguous(array):
            return np.ascontiguousarray(array, float)

        return cls(contiguous(cost.mu), contiguous(cost.wp), contiguous(cost.wi), contiguous(cost.scale),
                   contiguous(cost.linear_gradient), contiguous(cost.forms), contiguous(projector),
                   contiguous(affine.shift_matrix()), internal,
                   np.zeros((n, 3)) if internal is None else internal / one, float(margin), int(limit), one)

    @property
    def internal_or_zero(self) -> np.ndarray:
        """The internal force, zeros without one."""
        return np.zeros_like(self.unit) if self.internal is None else self.internal


@dataclass(frozen=True)
class FpuResult:
    """What a call wrote: forces (N, 3) N (a retarget's moved forces, a squeeze's squeezed ones),
    alpha and change of a tick's last step, steps of a retarget (the squeeze in grid steps, 0 none,
    -1 refused), cycles: the call's emulated cycles."""

    forces: np.ndarray
    alpha: float
    change: float
    steps: int
    cycles: int


class M68kFpuTick:
    """One grasp's float tick on the emulated 68040's FPU: its memory image made here, loaded by the
    first call."""

    io_base = FPU_IO_BASE
    start_symbol = None

    def __init__(self, constants: FpuConstants):
        n = constants.mu.shape[0]
        if n > MAX_CONTACTS:
            raise ValueError(f"m68k-fpu tick: {n} contacts, the kernel holds at most {MAX_CONTACTS}")
        self.n, self.constants = n, constants
        self.computer = hand_computer()
        if not self.computer.fpu_rounds_once:
            raise GraspError("arith m68k-fpu: this machine68k's FPU rounds twice per operation (its softfloat "
                             "precision is not exported), so it would not be bit-identical with the float tick")
        self.start_cycles = 0
        self.last_um: tuple[int, int, int] | None = None
        self.image = self._image(constants)

    def _image(self, c: FpuConstants) -> bytes:
        """The header and the grasp's doubles after it (bytes from FPU_IO_BASE)."""
        n = self.n
        arrays = {"mu": c.mu, "wp": c.wp, "wi": c.wi, "scale": c.scale, "linear_gradient": c.linear_gradient,
                  "forms": c.forms, "projector": c.projector, "forces": np.zeros(3 * n), "alpha": [0.0],
                  "change": [0.0], "shift_matrix": c.shift_matrix, "old_wrench": np.zeros(6),
                  "new_wrench": np.zeros(6), "unit": c.unit, "internal": c.internal_or_zero, "margin": [c.margin],
                  "limit": [float(c.limit)], "one": [float(c.one)], "steps": [0.0], "squeeze": [0.0],
                  "squeezed": np.zeros(3 * n)}
        header = np.zeros(len(FPU_HEADER_FIELDS), np.int64)
        header[FPU_FIELD["n"]], header[FPU_FIELD["has_internal"]] = n, c.internal is not None
        self.offsets, offset, blocks = {}, FPU_HEADER_BYTES, []
        for name, value in arrays.items():
            words = np.asarray(value, float).astype(DOUBLE).tobytes()
            header[FPU_FIELD[name]] = self.offsets[name] = offset
            blocks.append(words)
            offset += len(words)
        if FPU_IO_BASE + offset > RAM_KIB * 1024:
            raise ValueError(f"m68k-fpu tick: {offset} bytes of I/O do not fit the emulated RAM")
        image = header.astype(INT32).tobytes().ljust(FPU_HEADER_BYTES, b"\0") + b"".join(blocks)
        return image

    def _write(self, name: str, values) -> None:
        self.computer.memory.w_block(FPU_IO_BASE + self.offsets[name],
                                     np.asarray(values, float).astype(DOUBLE).tobytes())

    def _read(self, name: str, size: int) -> np.ndarray:
        data = self.computer.memory.r_block(FPU_IO_BASE + self.offsets[name], 8 * size)
        return np.frombuffer(bytes(data), DOUBLE).astype(float)

    def _set_header(self, name: str, value: int) -> None:
        self.computer.memory.w_block(FPU_IO_BASE + 4 * FPU_FIELD[name], np.array([value], INT32).tobytes())

    def _call(self, symbol: str, steps: int = 1, clock: UMClock | None = None) -> int:
        """The kernel's ``symbol``, its Musashi cycles (and the User's Manual's in ``last_um`` when a
        clock prices it, as :meth:`M68kTick._call`)."""
        cycles, self.last_um = self.computer.priced_call(symbol, steps, clock)
        return cycles

    def _result(self, name: str, cycles: int, steps: int = 0) -> FpuResult:
        return FpuResult(forces=self._read(name, 3 * self.n).reshape(-1, 3), alpha=float(self._read("alpha", 1)[0]),
                         change=float(self._read("change", 1)[0]), steps=steps, cycles=cycles)

    def tick(self, forces: np.ndarray, iterations: int, clock: UMClock | None = None) -> FpuResult:
        """``iterations`` steps of (17) from forces (N, 3) N on the 68040's FPU."""
        with self.computer.lock:
            self.computer.load(self)
            self._write("forces", np.ravel(forces))
            self._set_header("iterations", iterations)
            return self._result("forces", self._call("fpu_tick", iterations, clock))

    def retarget(self, forces: np.ndarray, old_wrench: np.ndarray, new_wrench: np.ndarray) -> FpuResult:
        """FloatIterate.retarget on the FPU: forces (N, 3) N moved from a balance of ``old_wrench`` (6,)
        N, N m to one of ``new_wrench`` inside the margin; ``steps`` -1 when no squeeze restores it
        (forces then unchanged)."""
        with self.computer.lock:
            self.computer.load(self)
            self._write("forces", np.ravel(forces))
            self._write("old_wrench", old_wrench)
            self._write("new_wrench", new_wrench)
            cycles = self._call("fpu_retarget")
            return self._result("forces", cycles, int(self._read("steps", 1)[0]))

    def squeeze(self, forces: np.ndarray, normal_force: float) -> FpuResult:
        """FloatIterate.squeezed on the FPU: forces (N, 3) N plus ``normal_force`` N of the internal force."""
        with self.computer.lock:
            self.computer.load(self)
            self._write("forces", np.ravel(forces))
            self._write("squeeze", [normal_force])
            return self._result("squeezed", self._call("fpu_squeeze"))
