/* Memory map of the ctadepth firmware image on qemu `virt` (RAM from 0x4000_0000; qemu puts its
 * device tree at the start of RAM, so the image is linked 1 MiB above it). Everything runs from
 * RAM where qemu's ELF loader put it: no copy of .data is needed. */
ENTRY(_start)

STACK_SIZE = 512K;
/* The exception handler's stack (SP_EL1): it formats one line over the UART and exits. */
EXC_STACK_SIZE = 16K;

SECTIONS
{
    . = 0x40100000;
    __image_start = .;

    .text : {
        KEEP(*(.text.boot))
        *(.text .text.*)
    }

    .rodata : ALIGN(64) {
        *(.rodata .rodata.*)
    }

    .data : ALIGN(4096) {
        *(.data.pagetables)
        *(.data .data.*)
    }

    /* The arena (main.rs's ARENA, section .bss.ctadepth_arena) between two guard pages, which
     * boot.rs unmaps: a write past either end of the arena faults. Cleared with .bss. */
    .arena (NOLOAD) : ALIGN(4096) {
        __bss_start = .;
        __guard_arena_below = .;
        . += 4096;
        __arena_start = .;
        KEEP(*(.bss.ctadepth_arena))
        . = ALIGN(4096);
        __arena_end = .;
        __guard_arena_above = .;
        . += 4096;
    }

    .bss (NOLOAD) : ALIGN(64) {
        *(.bss .bss.*)
        *(COMMON)
        . = ALIGN(16);
        __bss_end = .;
    }

    /* Stacks grow down. Each core's exception stack (SP_EL1) and stack (SP_EL0) has a guard
     * page below it, which boot.rs unmaps, so an overrun faults instead of writing into what
     * lies below. Not cleared at boot. 2 MiB-aligned, so the whole region (1.07 MiB) lies in
     * one 2 MiB block: one level-3 table. */
    .stacks (NOLOAD) : ALIGN(0x200000) {
        __guard_exc1 = .;
        . += 4096;
        __exc1_bottom = .;
        . += EXC_STACK_SIZE;
        __exc1_top = .;
        __guard_stack1 = .;
        . += 4096;
        __stack1_bottom = .;
        . += STACK_SIZE;
        __stack1_top = .;
        __guard_exc0 = .;
        . += 4096;
        __exc0_bottom = .;
        . += EXC_STACK_SIZE;
        __exc0_top = .;
        __guard_stack0 = .;
        . += 4096;
        __stack0_bottom = .;
        . += STACK_SIZE;
        __stack0_top = .;
    }

    __image_end = .;

    /DISCARD/ : {
        *(.comment)
        *(.note .note.*)
        *(.eh_frame .eh_frame_hdr)
    }
}
