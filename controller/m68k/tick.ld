/* Where the tick kernel lives in the emulated 68040's memory: code from 0x1000, below the stack and the I/O area at 0x20000. */
ENTRY(tick)
SECTIONS
{
    . = 0x1000;
    .text : { *(.text .text.*) }
    .rodata : { *(.rodata .rodata.*) }
    .data : { *(.data .data.*) }
    .bss : { *(.bss .bss.*) *(COMMON) }
    ASSERT(. <= 0x1c000, "the kernel and its scratch must end below the stack (0x1c000-0x1ffff)")
    /DISCARD/ : { *(.comment) *(.note .note.*) *(.eh_frame .eh_frame_hdr) }
}
