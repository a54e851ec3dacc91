//! Boot code: the entry of core 0 (`_start`), the entry of core 1 (`_secondary_start`, handed to
//! PSCI `CPU_ON`), the exception vectors and the identity-mapped MMU.
//!
//! Both cores, before any Rust code runs:
//! 1. enable FP/SIMD at EL1 (`CPACR_EL1.FPEN = 0b11`): Rust code (and the NEON kernels) use the
//!    vector registers, which trap without it;
//! 2. install the exception vectors (`VBAR_EL1`), so any fault prints over the UART and exits
//!    through semihosting instead of hanging silently;
//! 3. set their own stack (core 0: `__stack0_top`; core 1: the context PSCI passes in `x0`);
//! 4. turn the MMU on with the one identity map `__page_table`: RAM
//!    (0x4000_0000..0x8000_0000) normal write-back cacheable inner shareable, the first GiB
//!    (the devices, the PL011 among them) Device-nGnRnE, execute-never.
//!
//! Core 0 also checks that it runs at EL1 (semihosting exit 3 otherwise) and clears `.bss`
//! (before the MMU is on, so the zeroes are in memory, not in a cache) before `firmware_main`.

use core::arch::global_asm;

global_asm!(
    r#"
    .section .text.boot, "ax"
    .global _start
_start:
    mrs     x1, mpidr_el1
    and     x1, x1, #0xff
    cbnz    x1, 9f                      // only core 0 is started by qemu; park any other
    mrs     x1, CurrentEL
    lsr     x1, x1, #2
    cmp     x1, #1
    b.ne    8f

    mov     x1, #(3 << 20)              // CPACR_EL1.FPEN = 0b11: no FP/SIMD traps at EL1/EL0
    msr     cpacr_el1, x1
    adrp    x1, __vectors
    add     x1, x1, :lo12:__vectors
    msr     vbar_el1, x1
    isb

    adrp    x1, __stack0_top
    add     x1, x1, :lo12:__stack0_top
    mov     sp, x1

    adrp    x1, __bss_start
    add     x1, x1, :lo12:__bss_start
    adrp    x2, __bss_end
    add     x2, x2, :lo12:__bss_end
1:  cmp     x1, x2
    b.hs    2f
    stp     xzr, xzr, [x1], #16
    b       1b
2:
    bl      __mmu_on
    bl      firmware_main
    b       9f

8:  // Not at EL1 (e.g. `virtualization=on` starts at EL2): semihosting SYS_EXIT with code 3.
    adrp    x1, __exit_el_block
    add     x1, x1, :lo12:__exit_el_block
    mov     x0, #0x18
    hlt     #0xf000
9:  wfe
    b       9b

    .global _secondary_start
_secondary_start:
    // PSCI CPU_ON entry of core 1: EL1, MMU off, x0 = context = the top of its stack.
    mov     x1, #(3 << 20)
    msr     cpacr_el1, x1
    adrp    x1, __vectors
    add     x1, x1, :lo12:__vectors
    msr     vbar_el1, x1
    isb
    mov     sp, x0
    bl      __mmu_on
    bl      firmware_secondary_main
    b       9b

// Turns on the MMU and caches with the identity map `__page_table` (level 1, 4 KiB granule,
// 39-bit VA: one 1 GiB block per entry). Clobbers x0-x1 only.
__mmu_on:
    mov     x0, #0xff                   // MAIR attr0 = normal WB RW-allocate, attr1 = Device-nGnRnE
    msr     mair_el1, x0
    // TCR_EL1: T0SZ = 25, IRGN0 = ORGN0 = WB WA, SH0 = inner, TG0 = 4K, EPD1 = 1, IPS = 32 bits.
    movz    x0, #0x3519
    movk    x0, #0x80, lsl #16
    msr     tcr_el1, x0
    adrp    x0, __page_table
    add     x0, x0, :lo12:__page_table
    msr     ttbr0_el1, x0
    isb
    tlbi    vmalle1
    dsb     nsh
    isb
    mrs     x0, sctlr_el1
    orr     x0, x0, #(1 << 0)           // M: MMU on
    orr     x0, x0, #(1 << 2)           // C: data cache
    orr     x0, x0, #(1 << 12)          // I: instruction cache
    bic     x0, x0, #(1 << 1)           // A: no alignment faults
    msr     sctlr_el1, x0
    isb
    ret

// Exception vectors: 16 entries of 0x80 bytes, 2 KiB aligned. Every entry passes its index to
// `firmware_exception` (which prints and exits; it never returns).
    .balign 0x800
    .global __vectors
__vectors:
    .irp kind, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15
    .balign 0x80
    mov     x0, #\kind
    b       __exception_common
    .endr
__exception_common:
    mrs     x1, esr_el1
    mrs     x2, elr_el1
    mrs     x3, far_el1
    bl      firmware_exception
    b       9b

    .section .rodata.boot, "a"
    .balign 8
__exit_el_block:
    .quad   0x20026                     // ADP_Stopped_ApplicationExit
    .quad   3

    .section .data.pagetables, "aw"
    .balign 4096
    .global __page_table
__page_table:
    // 0x0000_0000..0x4000_0000: block, AttrIdx 1 (device), AF, PXN | UXN.
    .quad   0x0060000000000405
    // 0x4000_0000..0x8000_0000: block, AttrIdx 0 (normal), SH inner, AF.
    .quad   0x0000000040000701
    .fill   510, 8, 0
"#
);
