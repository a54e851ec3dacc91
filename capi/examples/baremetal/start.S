/* Boot code of the bare-metal C example (qemu virt, EL1, core 0, MMU off): FP/SIMD on, .bss
 * cleared, a stack, then main; its return value leaves qemu through semihosting SYS_EXIT. */
    .section .text.boot, "ax"
    .global _start
_start:
    mrs     x0, mpidr_el1
    and     x0, x0, #0xff
    cbnz    x0, park                    /* core 0 only */
    mov     x0, #(3 << 20)              /* CPACR_EL1.FPEN = 3: FP/SIMD at EL1 and EL0 */
    msr     cpacr_el1, x0
    isb
    ldr     x0, =__bss_start
    ldr     x1, =__bss_end
clear:
    cmp     x0, x1
    b.hs    cleared
    str     xzr, [x0], #8
    b       clear
cleared:
    ldr     x0, =__stack_top
    mov     sp, x0
    bl      main
    /* SYS_EXIT (0x18) with {ADP_Stopped_ApplicationExit, code}: qemu exits with `code`. */
    ldr     x1, =exit_block
    str     x0, [x1, #8]
    mov     w0, #0x18
    hlt     #0xf000
park:
    wfe
    b       park

    .data
    .balign 8
exit_block:
    .quad   0x20026
    .quad   0

/* The blob and the camera frames, linked in as a firmware would have them in flash. */
    .section .rodata.model, "a"
    .balign 64                          /* CTADEPTH_BLOB_ALIGN */
    .global model_blob
model_blob:
    .incbin BLOB_PATH
    .global model_blob_end
model_blob_end:
    .balign 16
    .global camera_frames
camera_frames:
    .incbin FRAMES_PATH
    .global camera_frames_end
camera_frames_end:
