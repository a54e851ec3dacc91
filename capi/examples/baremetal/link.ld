/* qemu virt: RAM at 0x4000_0000, the device tree in its first MiB; the image at 0x4010_0000. */
ENTRY(_start)
SECTIONS
{
    . = 0x40100000;
    .text : { KEEP(*(.text.boot)) *(.text .text.*) }
    .rodata : ALIGN(64) { *(.rodata .rodata.*) }
    .data : ALIGN(16) { *(.data .data.*) }
    .bss (NOLOAD) : ALIGN(16) {
        __bss_start = .;
        *(.bss .bss.* COMMON)
        . = ALIGN(16);
        __bss_end = .;
    }
    . = ALIGN(16);
    . += 0x10000;                       /* 64 KiB stack */
    __stack_top = .;
    /DISCARD/ : { *(.comment) *(.eh_frame) *(.eh_frame_hdr) }
}
