# The emulated 68040's memory map and the tick's I/O header (the order of tick.c's enum header).
"""Addresses in the emulated RAM and the fields of the header at IO_BASE.

The header is 32-bit big-endian words, one per field of
:data:`HEADER_FIELDS` (``H_`` + the upper-case name in :file:`tick.c`;
a test checks that both agree). Fields that name an array hold its offset
(bytes) from IO_BASE; the arrays follow the header, as 32-bit words."""

from __future__ import annotations

RAM_KIB = 512
#: The return address of every call: an A-line trap that ends the emulator's run.
RETURN_ADDRESS = 0x0800
#: The kernel's load address (tick.ld).
CODE_BASE = 0x1000
#: The stack grows down from here (tick.ld keeps the kernel below 0x1c000).
STACK_TOP = 0x1FFF0
IO_BASE = 0x20000

HEADER_FIELDS = (
    "n", "fraction_bits", "min_raw", "max_raw",
    "mu_bits", "adjugate_bits", "projector_bits", "metric_bits", "grasp_bits", "shift_bits",
    "mu", "weight_gradient", "adjugate_forms", "projector_upper", "projector_diagonal", "metric",
    "grasp_matrix", "shift", "setpoint_numerators", "setpoint_denominators",
    "iterations", "step_margin", "wrench", "forces", "carry", "wire", "counts",
    "done", "status", "overflow_steps",
    "internal", "has_internal", "retarget_margin", "wrench_numerators", "wrench_denominators",
    "check_mu", "check_margin", "check_max_normal", "check_max_tangential",
    "wrench_wire", "squeeze", "verdicts", "refusal", "squeeze_steps",
)
FIELD = {name: index for index, name in enumerate(HEADER_FIELDS)}
HEADER_BYTES = 4 * len(HEADER_FIELDS)
#: tick.c's MAX_CONTACTS: the largest grasp its scratch holds.
MAX_CONTACTS = 16
#: The counters tick.c writes: FixedALU's flags in order.
COUNTERS = 7

#: The FPU kernel (tick_fpu.ld): its load address, and its I/O area (a header of 32-bit words,
#: tick_fpu.c's enum header, ``F_`` + the upper-case name, then arrays of big-endian doubles).
FPU_CODE_BASE = 0x40000
FPU_IO_BASE = 0x60000
FPU_HEADER_FIELDS = (
    "n", "iterations", "done", "has_internal",
    "mu", "wp", "wi", "scale", "linear_gradient", "forms", "projector",
    "forces", "alpha", "change",
    "shift_matrix", "old_wrench", "new_wrench", "unit", "internal", "margin", "limit", "one", "steps",
    "squeeze", "squeezed",
)
FPU_FIELD = {name: index for index, name in enumerate(FPU_HEADER_FIELDS)}
#: The header padded to whole doubles.
FPU_HEADER_BYTES = 8 * ((4 * len(FPU_HEADER_FIELDS) + 7) // 8)
