# The MC68040 User's Manual's instruction times (section 10, cache hits) as data, and the decoder that prices an instruction.
"""The second clock's table: the clocks of one 68040 instruction from its
words, by the MC68040 User's Manual (MC68040UM/AD, Motorola 1993), section
10, "Instruction Execution Timing".

Source of the figures. The manual's PDF text was not reachable from here;
the cells below were read from two independent public transcriptions of its
section 10 tables (printed pages 10-9 to 10-28), which agree on every cell
used here: the C tables of ``Livadix`` (m68k timing, "the numbers are
Motorola's") and the CSV transcription behind ``llrm``'s m68k timing tests
(its cell tests cite table and page). Each table below names its UM section.

How a time is composed (assumptions, stated once):

* The manual gives each instruction and addressing mode an ``<ea>
  calculate`` time and an ``execute`` time (written ``lead L + base``). The
  integer unit's stages overlap, so an instruction is charged the larger of
  the two: ``max(calculate, execute)``, with the execute column's lead time
  counted (execute = lead + base). Hiding the lead instead (the stall a
  preceding instruction absorbs) would make a few cells one clock cheaper
  (ADDA (An)+: 2 instead of 3); stalls between dependent instructions are
  not modelled either way.
* Every time is the manual's "cache-hit best case": instruction and data
  accesses hit. :mod:`controller.m68k.um_clock` adds the instruction-cache
  misses; data-cache misses, write-backs and ATC misses are not priced.
* MULS.L/MULU.L price the 32x32->32 and 32x32->64 forms alike, DIVS.L/DIVU.L
  the 32/32 and 64/32 forms alike (the manual has one MULx.L and one DIVx.L
  row).
* The manual's full-format memory-indirect modes, PC-relative full formats,
  exceptions (TRAP, CHK taken, a divide by zero) and the rest of the
  instruction set not listed here are not priced: :func:`price` returns
  None and the clock counts them by name, so nothing goes unpriced silently.
* Floating point (UM 10.7): the integer unit's support time for the source
  operand plus the FPU's conversion, execution and normalization times for
  normalized operands, added (no overlap counted; halves rounded up).

All times are in processor clocks (BCLK at the 68040's rated clock).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

#: Addressing-mode rows in the order of the UM 10.6 tables.
ROWS = ("Dn", "An", "(An)", "(An)+", "-(An)", "(d16,An)", "(d16,PC)", "(xxx).W/L", "#<xxx>", "(d8,An,Xn)",
        "(d8,PC,Xn)", "(BR,Xn)", "(bd,BR,Xn)")
DN, AN, IND, POST, PRE, DISP, PCDISP, ABS, IMM, INDEX, PCINDEX, FULL_NULL, FULL = range(len(ROWS))

_ = None  # a dash in the manual: the mode is not allowed, no entry
# (calculate, execute) by row. UM 10.6, pages 10-13 to 10-28.
ALU = [(1, 1), (1, 1), (1, 1), (1, 1), (1, 1), (1, 1), (3, 3), (1, 1), (1, 1), (3, 3), (5, 5), (6, 6), (7, 7)]
"""ADD, AND, EOR, OR, SUB, TST <ea> (UM 10.6, p. 10-13); CMP (p. 10-17) has the same cells."""
ADDA = [(1, 2), (1, 1), (1, 2), (2, 3), (2, 3), (2, 3), (3, 4), (1, 2), (1, 1), (4, 5), (5, 6), (6, 7), (7, 8)]
"""ADDA <ea>,An (UM 10.6, p. 10-13)."""
SUBA = [(1, 1), (1, 2), (1, 2), (2, 3), (2, 3), (2, 3), (3, 4), (1, 2), (1, 2), (4, 5), (5, 6), (6, 7), (7, 8)]
"""SUBA <ea>,An (UM 10.6, p. 10-27)."""
CMPA = [(1, 1), (1, 1), (1, 1), (2, 2), (2, 2), (2, 2), (3, 3), (1, 1), (1, 1), (3, 3), (5, 5), (6, 6), (7, 7)]
"""CMPA.L <ea>,An (UM 10.6, p. 10-17)."""
IMMEDIATE = [(1, 1), _, (1, 1), (2, 2), (2, 2), (2, 2), _, (2, 2), _, (3, 3), _, (7, 7), (8, 8)]
"""ADDI, ANDI, EORI, ORI, SUBI #<xxx>,<ea> (UM 10.6, p. 10-14)."""
CMPI = [(1, 1), _, (1, 1), (2, 2), (2, 2), (2, 2), (3, 3), (2, 2), _, (3, 3), (5, 6), (6, 7), (7, 8)]
"""CMPI #<xxx>,<ea> (UM 10.6, p. 10-18)."""
QUICK = [(1, 1), (1, 1), (1, 1), (2, 2), (2, 2), (2, 2), _, (1, 1), _, (3, 3), _, (7, 7), (8, 8)]
"""ADDQ, SUBQ #<data>,<ea> (UM 10.6, p. 10-14)."""
SINGLE = [(1, 1), _, (1, 1), (1, 1), (1, 1), (1, 1), _, (1, 1), _, (3, 3), _, (6, 6), (7, 7)]
"""CLR, NEG, NEGX, NOT <ea> (UM 10.6, pp. 10-17, 10-25)."""
SET_ON_CONDITION = [(1, 2), _, (1, 2), (1, 2), (1, 2), (1, 2), _, (1, 2), _, (4, 5), _, (6, 7), (7, 8)]
"""Scc <ea> (UM 10.6, p. 10-26)."""
LEA = [_, _, (1, 1), _, _, (2, 2), (4, 4), (1, 1), _, (4, 4), (5, 5), (6, 6), (7, 7)]
"""LEA <ea>,An (UM 10.6, p. 10-22)."""
PEA = [_, _, (2, 2), _, _, (2, 2), (4, 4), (2, 2), _, (4, 4), (6, 6), (7, 7), (8, 8)]
"""PEA <ea> (UM 10.6, p. 10-26)."""
JUMP = [_, _, (3, 3), _, _, (4, 4), (6, 6), (3, 3), _, (6, 6), (7, 7), (8, 8), (9, 9)]
"""JMP and JSR <ea> (UM 10.6, p. 10-22; the two agree on these rows)."""
MOVEA_LONG = [(1, 1), (1, 1), (1, 1), (1, 1), (1, 1), (1, 1), (3, 3), (1, 1), (1, 1), (4, 4), (5, 5), (6, 6), (7, 7)]
"""MOVEA.L <ea>,An (UM 10.6, p. 10-23); MOVEA.W adds a clock to execute but from Dn and #<xxx> (its note)."""
MULTIPLY_SIGNED_WORD = [(1, 16), _, (1, 16), (1, 16), (1, 16), (1, 16), (3, 18), (1, 16), (1, 16), (3, 18), (5, 20),
                        (6, 21), (7, 22)]
"""MULS.W <ea>,Dn (UM 10.6, p. 10-25)."""
MULTIPLY_UNSIGNED_WORD = [(1, 14), _, (1, 14), (1, 14), (1, 14), (1, 14), (3, 14), (1, 14), (1, 14), (3, 16),
                          (5, 18), (6, 19), (7, 20)]
"""MULU.W <ea>,Dn (UM 10.6, p. 10-25)."""
MULTIPLY_LONG = [(1, 20), _, (1, 20), (1, 20), (1, 20), (2, 20), (3, 22), (2, 20), (1, 20), (3, 22), (5, 24), (6, 25),
                 (7, 26)]
"""MULS.L and MULU.L <ea>,Dl or Dh:Dl (UM 10.6, p. 10-25)."""
DIVIDE_WORD = [(8, 27), _, (8, 27), (8, 27), (8, 27), (8, 27), (11, 30), (8, 27), (8, 27), (11, 30), (12, 31), (13, 32),
               (14, 33)]
"""DIVS.W and DIVU.W <ea>,Dn (UM 10.6, p. 10-20)."""
DIVIDE_LONG = [(9, 44), _, (9, 44), (9, 44), (9, 44), (11, 46), (12, 47), (11, 46), (10, 45), (12, 47), (13, 48),
               (14, 49), (15, 50)]
"""DIVS.L and DIVU.L <ea>,Dq or Dr:Dq (UM 10.6, p. 10-20)."""
BIT_TEST = ([(1, 1), _, (1, 1), (1, 1), (1, 1), (2, 2), (3, 3), (2, 2), _, (3, 3), (5, 5), (7, 7), (8, 8)],
            [(1, 2), _, (1, 2), (1, 2), (1, 2), (1, 2), (3, 4), (1, 2), _, (3, 4), (5, 6), (6, 8), (7, 9)])
"""BTST #<data>,<ea> and BTST Dn,<ea> (UM 10.6, p. 10-16)."""
BIT_CHANGE = ([(1, 3), _, (1, 3), (1, 3), (1, 3), (2, 4), _, (2, 4), _, (3, 5), _, (7, 9), (8, 10)],
              [(1, 4), _, (1, 4), (1, 4), (1, 4), (1, 4), _, (1, 4), _, (3, 6), _, (7, 10), (8, 11)])
"""BCHG, BCLR, BSET #<data>,<ea> and Dn,<ea> (UM 10.6, p. 10-15)."""
#: Shifts and rotates of a data register: (count immediate, count in a register) (UM 10.6, pp. 10-14, 10-26).
REGISTER_SHIFTS = {"ASL": ((1, 3), (1, 4)), "ASR": ((1, 2), (1, 3)), "LSL": ((1, 2), (1, 3)), "LSR": ((1, 2), (1, 3)),
                   "ROL": ((1, 3), (1, 4)), "ROR": ((1, 3), (1, 4)), "ROXL": ((1, 5), (1, 6)),
                   "ROXR": ((1, 5), (1, 6))}
#: Shifts and rotates of a memory word by one (UM 10.6, pp. 10-14, 10-26).
MEMORY_SHIFTS = {"ASL": [_, _, (1, 3), (1, 3), (1, 3), (1, 3), _, (1, 3), _, (3, 5), _, (7, 9), (8, 10)],
                 "ASR": [_, _, (1, 2), (1, 2), (1, 2), (1, 2), _, (1, 2), _, (3, 4), _, (7, 8), (8, 9)],
                 "ROL": [_, _, (1, 3), (1, 3), (1, 3), (1, 3), _, (1, 3), _, (3, 5), _, (6, 8), (7, 9)],
                 "ROXL": [_, _, (1, 2), (1, 2), (1, 2), (1, 2), _, (1, 2), _, (3, 4), _, (6, 7), (7, 8)]}
MEMORY_SHIFTS |= {"LSL": MEMORY_SHIFTS["ASR"], "LSR": MEMORY_SHIFTS["ASR"], "ROR": MEMORY_SHIFTS["ROL"],
                  "ROXR": MEMORY_SHIFTS["ROXL"]}
#: Bit field instructions on a data register: (offset and width immediate, either in a register) (UM 10.6,
#: pp. 10-15, 10-16).
REGISTER_BIT_FIELDS = {"BFTST": ((1, 3), (2, 4)), "BFEXTU": ((1, 4), (2, 5)), "BFEXTS": ((1, 4), (2, 5)),
                       "BFFFO": ((3, 6), (4, 7)), "BFINS": ((2, 5), (3, 6)), "BFCHG": ((3, 6), (4, 7)),
                       "BFCLR": ((3, 6), (4, 7)), "BFSET": ((3, 6), (4, 7))}
#: Bit field instructions in memory, by row (UM 10.6, pp. 10-15, 10-16): a field within one longword (one that
#: spans two costs more, by the tables' notes; not modelled).
_FIELD_READ = [_, _, (9, 9), _, _, (9, 9), (10, 10), (9, 9), _, (10, 10), (11, 11), (13, 13), (14, 14)]
_FIELD_WRITE = [_, _, (9, 9), _, _, (9, 9), _, (9, 9), _, (10, 10), _, (13, 13), (14, 14)]
_FIELD_CHANGE = [_, _, (9, 10), _, _, (9, 10), _, (9, 10), _, (10, 11), _, (13, 14), (14, 15)]
MEMORY_BIT_FIELDS = {"BFTST": _FIELD_READ, "BFEXTU": _FIELD_READ, "BFEXTS": _FIELD_READ,
                     "BFFFO": [_, _, (9, 11), _, _, (9, 11), (10, 12), (9, 11), _, (10, 12), (11, 13), (13, 15),
                               (14, 16)],
                     "BFINS": _FIELD_WRITE, "BFCHG": _FIELD_CHANGE, "BFCLR": _FIELD_CHANGE, "BFSET": _FIELD_CHANGE}
BIT_FIELD_NAMES = ("BFTST", "BFEXTU", "BFCHG", "BFEXTS", "BFCLR", "BFFFO", "BFSET", "BFINS")
MOVEM_TO_MEMORY = [_, _, (2, 2), _, (2, 2), (2, 2), _, (2, 2), _, (9, 9), _, (11, 11), (12, 12)]
"""MOVEM <list>,<ea> without its registers (UM 10.6, p. 10-23): each register adds a clock (D' + A', D' >= 1)."""
MOVEM_TO_REGISTERS = [_, _, (3, 3), (3, 3), _, (3, 3), (4, 4), (3, 3), _, (10, 10), (11, 11), (12, 12), (13, 13)]
"""MOVEM <ea>,<list> without its registers (UM 10.6, p. 10-23); MOVEM.W adds a clock per address register."""

#: UM 10.4 (pp. 10-9, 10-10), MOVE: rows are sources (Dn or An, (An), (An)+, -(An), (d16,An), (d16,PC),
#: (xxx).W/L, #<xxx>, (d8,An,Xn), (d8,PC,Xn), (bd,BR,Xn)), columns destinations (Dn, (An), (An)+, -(An),
#: (d16,An), (xxx).W/L, (d8,An,Xn), (bd,An,Xn)). Every cell's calculate and execute are equal here: one number.
MOVE_SOURCES = {DN: 0, AN: 0, IND: 1, POST: 2, PRE: 3, DISP: 4, PCDISP: 5, ABS: 6, IMM: 7, INDEX: 8, PCINDEX: 9,
                FULL_NULL: 10, FULL: 10}
MOVE_DESTINATIONS = {DN: 0, IND: 1, POST: 2, PRE: 3, DISP: 4, ABS: 5, INDEX: 6, FULL_NULL: 7, FULL: 7}
MOVE = [[1, 1, 1, 1, 1, 1, 3, 7],
        [1, 1, 2, 2, 2, 1, 4, 7],
        [1, 2, 2, 2, 2, 2, 4, 7],
        [1, 2, 2, 2, 2, 2, 4, 7],
        [1, 2, 2, 2, 2, 2, 4, 7],
        [3, 3, 3, 3, 4, 4, 8, 10],
        [1, 1, 2, 2, 2, 2, 4, 7],
        [1, 1, 2, 2, 2, 2, 3, 7],
        [3, 4, 5, 5, 5, 5, 8, 10],
        [5, 5, 6, 6, 6, 6, 9, 11],
        [7, 7, 8, 8, 8, 8, 11, 13]]

#: UM 10.5 (pp. 10-11, 10-12), instructions with one time (the larger of calculate and execute).
MOVEQ = 1
EXTEND = {"EXT.W": 2, "EXT.L": 1, "EXTB.L": 1}
SWAP = 2
EXCHANGE = {"data": 1, "address": 2, "mixed": 1}
EXTENDED_REGISTERS = 1  # ADDX, SUBX Dy,Dx
EXTENDED_MEMORY = 3  # ADDX, SUBX -(Ay),-(Ax)
COMPARE_MEMORY = 3  # CMPM (Ay)+,(Ax)+
BRANCH_TAKEN, BRANCH_NOT_TAKEN = 2, 3  # Bcc
BRANCH_ALWAYS = 2  # BRA
BRANCH_TO_SUBROUTINE = 2  # BSR
DECREMENT_BRANCH_TAKEN, DECREMENT_BRANCH_NOT_TAKEN = 3, 4  # DBcc: cc false and count > -1; count = -1 or cc true
LINK, UNLINK = 3, 2
RETURN, RETURN_RESTORE, RETURN_DEALLOCATE = 5, 7, 6  # RTS, RTR, RTD
NO_OPERATION = 8  # NOP (it synchronizes the pipeline)

#: UM 10.7.2: the integer unit's time to fetch an FPU source, by row and format (B/W, L, S, D, X); FPm: 3.
FPU_SOURCE = [(3, 3, 3, _, _), _, (2, 2, 2, 2, 3), (2, 2, 2, 2, 3), (2, 2, 2, 2, 3), (2, 2, 2, 2, 3),
              (4, 4, 4, 4, 5), (3, 3, 3, 3, 4), (5, 3, 3, 4, 5), (5, 5, 5, 5, 6), (6, 6, 6, 6, 7), (7, 7, 7, 7, 8),
              (8, 8, 8, 8, 9)]
FPU_REGISTER_SOURCE = 3
#: UM 10.7.3, the FPU's execution time by operation (opmode), for normalized operands (FDIV's 37.5 rounded up).
FPU_EXECUTE = {0x22: ("FADD", 3), 0x28: ("FSUB", 3), 0x23: ("FMUL", 5), 0x20: ("FDIV", 38), 0x04: ("FSQRT", 103),
               0x38: ("FCMP", 3), 0x3A: ("FTST", 3)}
#: UM 10.7.3: conversion (2; 3 for an extended source in memory, 6 for an integer one) and normalization (2; 1 for
#: FCMP and FTST, which round nothing).
FPU_CONVERT, FPU_CONVERT_EXTENDED, FPU_CONVERT_INTEGER = 2, 3, 6
FPU_NORMALIZE, FPU_NORMALIZE_COMPARE = 2, 1
#: FMOVE, FABS, FNEG <ea>,FPn and FPm,FPn (UM 10.7.3): FPm 2, single or double from memory 3 (the conversion is
#: the move), an integer 8 (1.5 + 4.5 + 2), extended from memory 4.
FPU_MOVE = {"register": 2, "single/double": 3, "integer": 8, "extended": 4}
FPU_MOVE_OPMODES = {0x00: "FMOVE", 0x18: "FABS", 0x1A: "FNEG"}


@dataclass(frozen=True)
class Price:
    """One instruction's clocks: ``taken`` when it transfers control
    (branches; all others: the same as ``sequential``), ``sequential`` when
    execution goes on at the next instruction. name: what it is."""

    name: str
    sequential: int
    taken: int


def _busiest(table, row: int, extra_execute: int = 0) -> int | None:
    """max(calculate, execute) of ``table``'s cell for ``row`` (None: no entry)."""
    cell = table[row] if row is not None else None
    if cell is None:
        return None
    calculate, execute = cell
    return max(calculate, execute + extra_execute)


def _full_format_length(extension: int) -> int:
    """Bytes of a full-format extension: the word, the base and outer displacements."""
    base = {0: 0, 1: 0, 2: 2, 3: 4}[(extension >> 4) & 3]
    outer = {0: 0, 1: 0, 2: 2, 3: 4}[extension & 3]
    return 2 + base + outer


def effective_address(mode: int, register: int, word_at: Callable[[int], int], offset: int,
                      size: int) -> tuple[int | None, int]:
    """The UM row of the addressing mode (mode, register), its extension
    words starting ``offset`` bytes into the instruction (``word_at(offset)``
    reads one), and their length in bytes. size: the operand's bytes (for an
    immediate). Row None: a mode the table does not price (memory indirect,
    a full format on the PC)."""
    if mode < 5:
        return (DN, AN, IND, POST, PRE)[mode], 0
    if mode == 5:
        return DISP, 2
    if mode == 6 or (mode == 7 and register == 3):
        extension = word_at(offset)
        on_pc = mode == 7
        if not extension & 0x100:
            return (PCINDEX if on_pc else INDEX), 2
        length = _full_format_length(extension)
        if on_pc or extension & 7:
            return None, length
        return (FULL_NULL if (extension >> 4) & 3 == 1 else FULL), length
    if mode == 7:
        if register == 0:
            return ABS, 2
        if register == 1:
            return ABS, 4
        if register == 2:
            return PCDISP, 2
        if register == 4:
            return IMM, 4 if size == 4 else 2
    return None, 0


SIZES = {0: 1, 1: 2, 2: 4}
CONDITIONS = ("T", "F", "HI", "LS", "CC", "CS", "NE", "EQ", "VC", "VS", "PL", "MI", "GE", "LT", "GT", "LE")


def _priced(name: str, clocks: int | None, taken: int | None = None) -> Price | None:
    if clocks is None:
        return None
    return Price(name, clocks, clocks if taken is None else taken)


def price(word_at: Callable[[int], int]) -> Price | None:
    """The price of the instruction whose words ``word_at(offset)`` reads
    (offset in bytes from its first word), or None if the table has no time
    for it."""
    word = word_at(0)
    line = word >> 12
    mode, register = (word >> 3) & 7, word & 7
    opmode = (word >> 6) & 7
    decoders = {0: _line0, 1: _move, 2: _move, 3: _move, 4: _line4, 5: _line5, 6: _branch, 7: _moveq, 8: _logic,
                9: _arithmetic, 0xB: _compare, 0xC: _logic, 0xD: _arithmetic, 0xE: _shift, 0xF: _coprocessor}
    decoder = decoders.get(line)
    return None if decoder is None else decoder(word, mode, register, opmode, word_at)


def _move(word, mode, register, opmode, word_at):
    size = {1: 1, 3: 2, 2: 4}[word >> 12]
    source, source_length = effective_address(mode, register, word_at, 2, size)
    destination_mode, destination_register = opmode, (word >> 9) & 7
    if destination_mode == 1:
        if source is None or size == 1:
            return None
        extra = 1 if size == 2 and source not in (DN, IMM) else 0
        return _priced("MOVEA", _busiest(MOVEA_LONG, source, extra))
    destination, _ = effective_address(destination_mode, destination_register, word_at, 2 + source_length, size)
    if source not in MOVE_SOURCES or destination not in MOVE_DESTINATIONS:
        return None
    return _priced("MOVE", MOVE[MOVE_SOURCES[source]][MOVE_DESTINATIONS[destination]])


def _moveq(word, mode, register, opmode, word_at):
    return None if word & 0x100 else Price("MOVEQ", MOVEQ, MOVEQ)


def _line0(word, mode, register, opmode, word_at):
    operation = (word >> 9) & 7
    size_bits = (word >> 6) & 3
    dynamic = bool(word & 0x100)
    if dynamic or operation == 4:  # bit operations: the bit number in Dn (bit 8) or in an extension word (0x08xx)
        if dynamic and mode == 1:
            return None  # MOVEP
        row, _ = effective_address(mode, register, word_at, 2 if dynamic else 4, 1)
        table = BIT_TEST if size_bits == 0 else BIT_CHANGE
        name = ("BTST", "BCHG", "BCLR", "BSET")[size_bits]
        return _priced(name, _busiest(table[int(dynamic)], row))
    if size_bits == 3 or (mode == 7 and register == 4):
        return None  # CAS, CMP2, CHK2, the CCR/SR immediates
    size = SIZES[size_bits]
    immediate = 4 if size == 4 else 2
    row, _ = effective_address(mode, register, word_at, 2 + immediate, size)
    names = {0: "ORI", 1: "ANDI", 2: "SUBI", 3: "ADDI", 5: "EORI", 6: "CMPI"}
    if operation not in names or row is None:
        return None
    return _priced(names[operation], _busiest(CMPI if operation == 6 else IMMEDIATE, row))


def _line4(word, mode, register, opmode, word_at):
    fixed = {0x4E71: ("NOP", NO_OPERATION), 0x4E75: ("RTS", RETURN), 0x4E77: ("RTR", RETURN_RESTORE),
             0x4E74: ("RTD", RETURN_DEALLOCATE)}
    if word in fixed:
        name, clocks = fixed[word]
        return Price(name, clocks, clocks)
    if word & 0xFFF8 in (0x4E50, 0x4808):
        return Price("LINK", LINK, LINK)
    if word & 0xFFF8 == 0x4E58:
        return Price("UNLK", UNLINK, UNLINK)
    if word & 0xFFF8 == 0x4840:
        return Price("SWAP", SWAP, SWAP)
    if word & 0xFFB8 == 0x4880 or word & 0xFFF8 == 0x49C0:
        name = {0x4880: "EXT.W", 0x48C0: "EXT.L", 0x49C0: "EXTB.L"}[word & 0xFFF8]
        return Price(name, EXTEND[name], EXTEND[name])
    if word & 0xFB80 == 0x4880:  # MOVEM
        return _movem(word, mode, register, word_at)
    if word & 0xFF80 in (0x4C00, 0x4C40):  # MULx.L, DIVx.L
        row, _ = effective_address(mode, register, word_at, 4, 4)
        divide = bool(word & 0x40)
        signed = bool(word_at(2) & 0x800)
        name = ("DIV" if divide else "MUL") + ("S" if signed else "U") + ".L"
        return _priced(name, _busiest(DIVIDE_LONG if divide else MULTIPLY_LONG, row))
    if word & 0xF1C0 == 0x41C0:
        row, _ = effective_address(mode, register, word_at, 2, 4)
        return _priced("LEA", _busiest(LEA, row))
    if word & 0xFFC0 == 0x4840:
        row, _ = effective_address(mode, register, word_at, 2, 4)
        return _priced("PEA", _busiest(PEA, row))
    if word & 0xFF80 == 0x4E80:
        row, _ = effective_address(mode, register, word_at, 2, 4)
        return _priced("JSR" if word & 0x40 == 0 else "JMP", _busiest(JUMP, row))
    singles = {0x40: "NEGX", 0x42: "CLR", 0x44: "NEG", 0x46: "NOT", 0x4A: "TST"}
    if word >> 8 in singles and (word >> 6) & 3 != 3:
        size = SIZES[(word >> 6) & 3]
        row, _ = effective_address(mode, register, word_at, 2, size)
        name = singles[word >> 8]
        return _priced(name, _busiest(ALU if name == "TST" else SINGLE, row))
    return None


def _movem(word, mode, register, word_at):
    mask = word_at(2)
    to_registers = bool(word & 0x400)
    row, _ = effective_address(mode, register, word_at, 4, 4)
    base = _busiest(MOVEM_TO_REGISTERS if to_registers else MOVEM_TO_MEMORY, row)
    if base is None:
        return None
    # -(An) lists run backwards: bit 0 is A7.
    registers = [15 - bit if mode == 4 else bit for bit in range(16) if mask >> bit & 1]
    data = sum(1 for number in registers if number < 8)
    address = len(registers) - data
    word_size_to_registers = to_registers and not word & 0x40
    return Price("MOVEM", base + max(data, 1) + address + (address if word_size_to_registers else 0),
                 base + max(data, 1) + address + (address if word_size_to_registers else 0))


def _line5(word, mode, register, opmode, word_at):
    if (word >> 6) & 3 != 3:
        size = SIZES[(word >> 6) & 3]
        row, _ = effective_address(mode, register, word_at, 2, size)
        return _priced("SUBQ" if word & 0x100 else "ADDQ", _busiest(QUICK, row))
    condition = CONDITIONS[(word >> 8) & 15]
    if mode == 1:
        return Price("DB" + condition, DECREMENT_BRANCH_NOT_TAKEN, DECREMENT_BRANCH_TAKEN)
    if mode == 7 and register > 1:
        return None  # TRAPcc
    row, _ = effective_address(mode, register, word_at, 2, 1)
    return _priced("S" + condition, _busiest(SET_ON_CONDITION, row))


def _branch(word, mode, register, opmode, word_at):
    condition = (word >> 8) & 15
    if condition == 0:
        return Price("BRA", BRANCH_ALWAYS, BRANCH_ALWAYS)
    if condition == 1:
        return Price("BSR", BRANCH_TO_SUBROUTINE, BRANCH_TO_SUBROUTINE)
    return Price("B" + CONDITIONS[condition], BRANCH_NOT_TAKEN, BRANCH_TAKEN)


def _logic(word, mode, register, opmode, word_at):
    """Lines 8 (OR, DIVx.W) and C (AND, MULx.W, EXG)."""
    line = word >> 12
    if opmode in (3, 7):
        row, _ = effective_address(mode, register, word_at, 2, 2)
        signed = opmode == 7
        if line == 8:
            return _priced("DIVS.W" if signed else "DIVU.W", _busiest(DIVIDE_WORD, row))
        return _priced("MULS.W" if signed else "MULU.W",
                       _busiest(MULTIPLY_SIGNED_WORD if signed else MULTIPLY_UNSIGNED_WORD, row))
    if word & 0x130 == 0x100 and mode in (0, 1):
        if line == 0xC and (word >> 3) & 0x1F in (0x08, 0x09, 0x11):
            kind = {0x08: "data", 0x09: "address", 0x11: "mixed"}[(word >> 3) & 0x1F]
            return Price("EXG", EXCHANGE[kind], EXCHANGE[kind])
        return None  # ABCD, SBCD, PACK, UNPK
    size = SIZES[opmode & 3]
    row, _ = effective_address(mode, register, word_at, 2, size)
    return _priced("OR" if line == 8 else "AND", _busiest(ALU, row))


def _arithmetic(word, mode, register, opmode, word_at):
    """Lines 9 (SUB, SUBA, SUBX) and D (ADD, ADDA, ADDX)."""
    add = word >> 12 == 0xD
    if opmode in (3, 7):
        row, _ = effective_address(mode, register, word_at, 2, 4 if opmode == 7 else 2)
        return _priced("ADDA" if add else "SUBA", _busiest(ADDA if add else SUBA, row))
    if opmode >= 4 and mode in (0, 1):
        clocks = EXTENDED_MEMORY if mode == 1 else EXTENDED_REGISTERS
        return Price("ADDX" if add else "SUBX", clocks, clocks)
    row, _ = effective_address(mode, register, word_at, 2, SIZES[opmode & 3])
    return _priced("ADD" if add else "SUB", _busiest(ALU, row))


def _compare(word, mode, register, opmode, word_at):
    """Line B: CMP, CMPA, EOR, CMPM."""
    if opmode in (3, 7):
        row, _ = effective_address(mode, register, word_at, 2, 4 if opmode == 7 else 2)
        return _priced("CMPA", _busiest(CMPA, row))
    if opmode >= 4 and mode == 1:
        return Price("CMPM", COMPARE_MEMORY, COMPARE_MEMORY)
    row, _ = effective_address(mode, register, word_at, 2, SIZES[opmode & 3])
    return _priced("EOR" if opmode >= 4 else "CMP", _busiest(ALU, row))


def _shift(word, mode, register, opmode, word_at):
    names = ("AS", "LS", "ROX", "RO")
    direction = "L" if word & 0x100 else "R"
    if (word >> 6) & 3 == 3:
        if word & 0x800:
            return _bit_field(word, mode, word_at)
        name = names[(word >> 9) & 3] + direction
        row, _ = effective_address(mode, register, word_at, 2, 2)
        return _priced(name, _busiest(MEMORY_SHIFTS[name], row))
    name = names[(word >> 3) & 3] + direction
    calculate, execute = REGISTER_SHIFTS[name][1 if word & 0x20 else 0]
    return Price(name, max(calculate, execute), max(calculate, execute))


def _bit_field(word, mode, word_at):
    name = BIT_FIELD_NAMES[(word >> 8) & 7]
    if mode == 0:
        in_register = bool(word_at(2) & 0x820)  # Do (bit 11) or Dw (bit 5)
        calculate, execute = REGISTER_BIT_FIELDS[name][int(in_register)]
        return Price(name, max(calculate, execute), max(calculate, execute))
    row, _ = effective_address(mode, word & 7, word_at, 4, 4)
    return _priced(name, _busiest(MEMORY_BIT_FIELDS[name], row))


def _coprocessor(word, mode, register, opmode, word_at):
    """The FPU's general instructions (coprocessor 1, type 0): UM 10.7."""
    if word & 0xFFC0 != 0xF200:
        return None
    command = word_at(2)
    opclass, source_format, operation = command >> 13, (command >> 10) & 7, command & 0x7F
    if opclass not in (0, 2) or (opclass == 2 and source_format == 7):
        return None
    from_memory = opclass == 2
    # formats: 0 L, 1 S, 2 X, 3 P, 4 W, 5 D, 6 B
    column = {0: 1, 1: 2, 2: 4, 4: 0, 5: 3, 6: 0}.get(source_format)
    if from_memory:
        size = {0: 4, 1: 4, 2: 12, 4: 2, 5: 8, 6: 1}.get(source_format, 0)
        row, _ = effective_address(mode, register, word_at, 4, size)
        cells = FPU_SOURCE[row] if row is not None and column is not None else None
        support = None if cells is None else cells[column]
    else:
        support = FPU_REGISTER_SOURCE
    if support is None:
        return None
    integer_source = from_memory and source_format in (0, 4, 6)
    if operation in FPU_MOVE_OPMODES:
        kind = ("register" if not from_memory else "integer" if integer_source
                else "extended" if source_format == 2 else "single/double")
        return Price(FPU_MOVE_OPMODES[operation], support + FPU_MOVE[kind], support + FPU_MOVE[kind])
    if operation not in FPU_EXECUTE:
        return None
    name, execute = FPU_EXECUTE[operation]
    convert = (FPU_CONVERT_INTEGER if integer_source else
               FPU_CONVERT_EXTENDED if from_memory and source_format == 2 else FPU_CONVERT)
    normalize = FPU_NORMALIZE_COMPARE if name in ("FCMP", "FTST") else FPU_NORMALIZE
    clocks = support + convert + execute + normalize
    return Price(name, clocks, clocks)
