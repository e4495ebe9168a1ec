/* Where the FPU tick kernel lives in the emulated 68040's memory: code from 0x40000, below its I/O area at 0x60000 (the stack is the fixed kernel's, below 0x20000). */
ENTRY(fpu_tick)
SECTIONS
{
    . = 0x40000;
    .text : { *(.text .text.*) }
    .rodata : { *(.rodata .rodata.*) }
    .data : { *(.data .data.*) }
    .bss : { *(.bss .bss.*) *(COMMON) }
    ASSERT(. <= 0x60000, "the FPU kernel and its scratch must end below its I/O area (0x60000)")
    /DISCARD/ : { *(.comment) *(.note .note.*) *(.eh_frame .eh_frame_hdr) }
}
