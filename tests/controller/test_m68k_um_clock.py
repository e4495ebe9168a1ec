# The second clock against hand counts: hand-assembled 68040 snippets run on the emulator, priced from the UM table.
import json

import numpy as np
import pytest

from controller.bench.m68k import _recursions
from controller.fixedpoint import parse_q_format
from controller.m68k import um_timing as um
from controller.m68k.machine import hand_computer
from controller.m68k.summary import TargetCycles, m68k_summary
from controller.m68k.um_clock import LINE_BYTES, MISS_CYCLES, SETS
from controller.optim import load_grasp
from controller.optim.random_grasp import random_grasp
from controller.bench.solver import PAPER_GRASP

#: Where the snippets run: in the emulated RAM above any grasp's I/O image, at a cache line's start.
SNIPPET = 0x38000
#: Bytes between two addresses of one cache set.
SET_STRIDE = SETS * LINE_BYTES
RTS = [0x4E75]


def _run(code: dict[int, list[int]], registers: dict[str, int] = ()):
    """Run the words ``code`` (offset from SNIPPET -> 16-bit words) from SNIPPET
    to its RTS on the process's 68040 with a fresh UM clock; the clock and
    the CPU. ``registers``: starting values by machine68k register name."""
    import machine68k

    computer = hand_computer()
    with computer.lock:
        for offset, words in code.items():
            computer.memory.w_block(SNIPPET + offset, b"".join(word.to_bytes(2, "big") for word in words))
        for name, value in dict(registers).items():
            computer.cpu.w_reg(getattr(machine68k.Register, name), value)
        computer.symbols.setdefault("um_snippet", SNIPPET)
        clock = computer.um_clock()
        computer.call("um_snippet", clock=clock)
        computer.loaded = None  # the next tick writes its grasp's image again
    return clock, computer.cpu


def _register(cpu, name: str) -> int:
    import machine68k

    return cpu.r_reg(getattr(machine68k.Register, name))


def _disassembly(code: list[int]) -> list[str]:
    """The emulator's own disassembly of ``code`` placed at SNIPPET, one mnemonic per instruction."""
    computer = hand_computer()
    computer.memory.w_block(SNIPPET, b"".join(word.to_bytes(2, "big") for word in code))
    names, offset = [], 0
    while offset < 2 * len(code):
        length, text = computer.cpu.disassemble(SNIPPET + offset)
        names.append(" ".join(text.split()))
        offset += length
    return names


REGISTER_LOOP = [0x7005,          # moveq #5,d0           MOVEQ 1 (UM 10.5)
                 0xD481,          # loop: add.l d1,d2     ADD Dn 1 (10.6)
                 0x9883,          # sub.l d3,d4           SUB Dn 1
                 0x5380,          # subq.l #1,d0          SUBQ Dn 1
                 0x66F8,          # bne.s loop            taken 2, not taken 3 (10.5)
                 *RTS]            # rts                   5 (10.5)


def test_a_register_only_loop_costs_the_hand_count_and_one_line_fill():
    assert _disassembly(REGISTER_LOOP) == ["moveq #$5, D0", "add.l D1, D2", "sub.l D3, D4", "subq.l #1, D0",
                                           "bne $38002", "rts"]
    clock, cpu = _run({0: REGISTER_LOOP}, {"D1": 3, "D2": 0})
    assert _register(cpu, "D0") == 0 and _register(cpu, "D2") == 15
    hand = 1 + 5 * (1 + 1 + 1) + 4 * 2 + 3 + 5  # 5 passes, 4 branches taken, the last not
    assert clock.instructions == 1 + 5 * 4 + 1 and clock.misses == 1  # 12 bytes in one line
    assert clock.cycles == hand + MISS_CYCLES and not clock.unknown


MEMORY_OPERANDS = [0x41F9, 0x0003, 0x8100,  # lea $38100.l,a0         LEA (xxx).L 1
                   0x43F9, 0x0003, 0x8200,  # lea $38200.l,a1         LEA (xxx).L 1
                   0x7800,                  # moveq #0,d4             MOVEQ 1
                   0x2210,                  # move.l (a0),d1          MOVE (An),Dn 1 (10.4)
                   0x2418,                  # move.l (a0)+,d2         MOVE (An)+,Dn 1
                   0x2628, 0x0004,          # move.l (4,a0),d3        MOVE (d16,An),Dn 1
                   0xD2A8, 0x0008,          # add.l (8,a0),d1         ADD (d16,An) 1 (10.6)
                   0x2301,                  # move.l d1,-(a1)         MOVE Dn,-(An) 1
                   0x2290,                  # move.l (a0),(a1)        MOVE (An),(An) 1
                   0x2358, 0x0004,          # move.l (a0)+,(4,a1)     MOVE (An)+,(d16,An) 2
                   0x2A30, 0x4800,          # move.l (0,a0,d4.l),d5   MOVE (d8,An,Xn),Dn 3
                   0xD3D0,                  # adda.l (a0),a1          ADDA (An): calculate 1, execute 2 -> 2
                   0xB298,                  # cmp.l (a0)+,d1          CMP (An)+ 1
                   *RTS]


def test_memory_operands_in_several_addressing_modes_cost_the_tables_cells():
    assert [name.split()[0] for name in _disassembly(MEMORY_OPERANDS)] == [
        "lea", "lea", "moveq", "move.l", "move.l", "move.l", "add.l", "move.l", "move.l", "move.l", "move.l",
        "adda.l", "cmp.l", "rts"]
    clock, cpu = _run({0: MEMORY_OPERANDS, 0x100: [0, 7, 0, 11, 0, 13, 0, 17]})
    assert _register(cpu, "D1") == 7 + 17 and _register(cpu, "D5") == 13  # (a0) moved on by two longs by then
    hand = 1 + 1 + 1 + 1 + 1 + 1 + 1 + 1 + 1 + 2 + 3 + 2 + 1 + 5
    lines = (2 * len(MEMORY_OPERANDS) + LINE_BYTES - 1) // LINE_BYTES
    assert clock.misses == lines and clock.cycles == hand + lines * MISS_CYCLES and not clock.unknown


MULTIPLY_DIVIDE = [0x7207,          # moveq #7,d1
                   0x7403,          # moveq #3,d2
                   0x4C02, 0x1800,  # muls.l d2,d1            MULS.L Dn 20 (10.6)
                   0x4C02, 0x1C03,  # muls.l d2,d3:d1         MULS.L Dn 20 (the 64-bit form)
                   0x4C42, 0x1801,  # divs.l d2,d1            DIVS.L Dn: calculate 9, execute 44 -> 44
                   *RTS]


def test_muls_l_and_divs_l_cost_the_tables_times():
    assert [name.split()[0] for name in _disassembly(MULTIPLY_DIVIDE)] == [
        "moveq", "moveq", "muls.l", "muls.l", "divs.l", "rts"]
    clock, cpu = _run({0: MULTIPLY_DIVIDE})
    assert _register(cpu, "D1") == 21 and _register(cpu, "D3") == 0  # 7 * 3 * 3 / 3
    assert clock.misses == 2  # 18 bytes: two lines
    assert clock.cycles == 1 + 1 + 20 + 20 + 44 + 5 + 2 * MISS_CYCLES


BRANCHES = [0x7000,  # moveq #0,d0       1
            0x4A80,  # tst.l d0          TST Dn 1
            0x6702,  # beq.s +2          taken: 2
            0x7201,  # moveq #1,d1       skipped
            0x4A80,  # tst.l d0          1
            0x6602,  # bne.s +2          not taken: 3
            0x7402,  # moveq #2,d2       1
            *RTS]


def test_a_branch_taken_and_one_not_cost_2_and_3():
    clock, cpu = _run({0: BRANCHES}, {"D1": 99, "D2": 0})
    assert _register(cpu, "D1") == 99 and _register(cpu, "D2") == 2
    assert clock.instructions == 7 and clock.cycles == 1 + 1 + 2 + 1 + 3 + 1 + 5 + MISS_CYCLES


def _one_set_loop(blocks: int) -> dict[int, list[int]]:
    """A loop of three passes through ``blocks`` pieces of code SET_STRIDE
    bytes apart (so in one cache set): a BRA.W from each to the next, the
    last counting down and branching back (BNE.W) to the first's BRA."""
    code = {0: [0x7003, 0x6000, SET_STRIDE - 4]}  # moveq #3,d0; loop: bra.w next block
    for block in range(1, blocks - 1):
        code[block * SET_STRIDE] = [0x6000, SET_STRIDE - 2]
    last = (blocks - 1) * SET_STRIDE
    code[last] = [0x5380, 0x6600, (2 - (last + 4)) & 0xFFFF, *RTS]  # subq.l #1,d0; bne.w loop; rts
    return code


def test_a_loop_whose_lines_overflow_its_set_misses_every_line_on_every_pass():
    clock, cpu = _run(_one_set_loop(5))  # five lines in a 4-way set; the code spans 4 KiB + 8 bytes
    assert _register(cpu, "D0") == 0
    assert clock.misses == 3 * 5  # the oldest line is the one replaced, then wanted first
    hand = 1 + 3 * (4 * 2 + 1) + 2 * 2 + 3 + 5  # 4 BRA.W a pass, SUBQ, BNE.W taken twice
    assert clock.cycles == hand + 15 * MISS_CYCLES


def test_a_loop_that_fits_misses_only_on_its_first_pass():
    clock, _ = _run(_one_set_loop(4))
    assert clock.misses == 4
    assert clock.cycles == 1 + 3 * (3 * 2 + 1) + 2 * 2 + 3 + 5 + 4 * MISS_CYCLES


def test_an_instruction_without_a_time_is_counted_by_name_and_not_priced():
    clock, _ = _run({0: [0xC300, *RTS]})  # abcd d0,d1: not in the table
    assert dict(clock.unknown) == {"abcd": 1} and clock.cycles == 5 + MISS_CYCLES


def test_an_fpu_add_costs_the_integer_units_support_and_the_fpus_stages():
    price = um.price(lambda offset: [0xF200, 0x0422][offset // 2])  # fadd.x fp1,fp0
    assert price == um.Price("FADD", 3 + 2 + 3 + 2, 3 + 2 + 3 + 2)  # FPm source 3, conversion, execute, normalize


@pytest.mark.parametrize("problem", [load_grasp(PAPER_GRASP), random_grasp(np.random.default_rng(77), 8)],
                         ids=["paper", "random-N8"])
def test_the_kernels_tick_prices_every_instruction_below_musashis_count(problem):
    reference, _, machine, words = _recursions(problem, parse_q_format("Q16.16"))
    clock = machine.computer.um_clock()
    result = machine.tick(words, np.zeros_like(words), reference.wrench, 1, clock)
    assert not clock.unknown and clock.instructions > 1000 and clock.misses > 0
    assert 0 < clock.cycles < result.cycles


def test_the_report_gives_um_cycles_per_tick_only_when_priced():
    cycles = TargetCycles(25e6, 1e-3)
    assert m68k_summary(cycles)["um_cycles_per_tick"] is None
    cycles.add(300, 1)
    assert m68k_summary(cycles)["um_cycles_per_tick"] is None
    cycles.add_calls([(("retarget", "check"), 500, (150, 3, 0)), (("iterate", "check"), 700, (250, 5, 0))], 1)
    summary = m68k_summary(cycles)
    assert summary["um_cycles_per_tick"]["max"] == 400 and summary["um_icache_misses_per_tick_mean"] == 8
    json.dumps(summary)


def test_cycle_model_um_without_the_emulated_cpu_is_refused(capsys):
    from controller.cli import main

    assert main(["demo", "--cycle-model", "um", "--duration", "0.1"]) == 2
    assert "needs arith m68k" in capsys.readouterr().err
