/* Memory map of the ctadepth firmware image on qemu `virt` (RAM from 0x4000_0000; qemu puts its
 * device tree at the start of RAM, so the image is linked 1 MiB above it). Everything runs from
 * RAM where qemu's ELF loader put it: no copy of .data is needed. */
ENTRY(_start)

STACK_SIZE = 512K;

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

    .bss (NOLOAD) : ALIGN(64) {
        __bss_start = .;
        *(.bss .bss.*)
        *(COMMON)
        . = ALIGN(16);
        __bss_end = .;
    }

    /* Stacks grow down; core 1's lies below core 0's. Not cleared at boot. */
    .stacks (NOLOAD) : ALIGN(4096) {
        __stack1_bottom = .;
        . += STACK_SIZE;
        __stack1_top = .;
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
