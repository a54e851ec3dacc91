//! Boot code: the entry of core 0 (`_start`), the entry of core 1 (`_secondary_start`, handed to
//! PSCI `CPU_ON`), the exception vectors and the identity-mapped MMU.
//!
//! Both cores, before any Rust code runs:
//! 1. enable FP/SIMD at EL1 (`CPACR_EL1.FPEN = 0b11`): Rust code (and the NEON kernels) use the
//!    vector registers, which trap without it;
//! 2. install the exception vectors (`VBAR_EL1`), so any fault prints over the UART and exits
//!    through semihosting instead of hanging silently;
//! 3. set their two stacks: `SP_EL1` = the core's exception stack (`__exc0_top`, `__exc1_top`),
//!    then `SPSel = 0` and `SP_EL0` = the core's stack (core 0: `__stack0_top`; core 1: the
//!    context PSCI passes in `x0`). All code runs on `SP_EL0`; an exception switches to `SP_EL1`,
//!    so even a fault of the stack pointer itself (an overrun into a guard page) is reported;
//! 4. turn the MMU on with the identity map `__page_table`: the first GiB (the devices, the PL011
//!    among them) one Device-nGnRnE execute-never block; RAM (0x4000_0000..0x8000_0000) 2 MiB
//!    blocks of normal write-back cacheable inner-shareable memory (`__l2_table`), except the
//!    blocks that hold a **guard page**, which core 0 splits into 4 KiB pages (`__l3_tables`)
//!    with the guard pages left unmapped: below and above each core's stack and exception stack,
//!    and below and above the arena (link.ld). A run that overruns a stack or the arena faults
//!    (a data abort with FAR in the guard page) instead of corrupting its neighbour.
//!
//! Core 0 also checks that it runs at EL1 (semihosting exit 3 otherwise), clears `.bss` and
//! unmaps the guard pages (before the MMU is on, so the zeroes and the tables are in memory, not
//! in a cache) before `firmware_main`.

use core::arch::global_asm;

global_asm!(
    r#"
    .equ    GUARD_PAGES, 6              // entries of __guard_pages
    .equ    L3_TABLES, 4                // level-3 tables: 2 MiB blocks that may hold guard pages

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

    adrp    x1, __exc0_top              // SP_EL1: the exception stack
    add     x1, x1, :lo12:__exc0_top
    mov     sp, x1
    msr     spsel, #0
    adrp    x1, __stack0_top            // SP_EL0: the stack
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
    adrp    x19, __guard_pages          // unmap every guard page listed in link.ld's order
    add     x19, x19, :lo12:__guard_pages
    mov     x20, #GUARD_PAGES
3:  ldr     x0, [x19], #8
    bl      __unmap_page
    subs    x20, x20, #1
    b.ne    3b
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
    adrp    x1, __exc1_top              // SP_EL1: the exception stack
    add     x1, x1, :lo12:__exc1_top
    mov     sp, x1
    msr     spsel, #0
    mov     sp, x0                      // SP_EL0: the stack
    bl      __mmu_on
    bl      firmware_secondary_main
    b       9b

// Unmaps the 4 KiB page at x0 (in RAM, 0x4000_0000..0x8000_0000; MMU off): its 2 MiB block in
// `__l2_table` becomes a table of 512 pages (the next free one of `__l3_tables`) with the same
// attributes, unless it is one already, and the page's entry is cleared. More blocks with guard
// pages than `__l3_tables` has tables: semihosting exit 4. Clobbers x0-x11.
__unmap_page:
    ubfx    x1, x0, #21, #9             // the 2 MiB block's index in the level-2 table
    adrp    x2, __l2_table
    add     x2, x2, :lo12:__l2_table
    ldr     x3, [x2, x1, lsl #3]
    and     x4, x3, #3
    cmp     x4, #3
    b.eq    2f                          // already a table of pages
    adrp    x5, __l3_used
    add     x5, x5, :lo12:__l3_used
    ldr     x6, [x5]
    cmp     x6, #L3_TABLES
    b.hs    7f
    add     x7, x6, #1
    str     x7, [x5]
    adrp    x4, __l3_tables
    add     x4, x4, :lo12:__l3_tables
    add     x4, x4, x6, lsl #12
    bic     x8, x0, #0x1fffff           // the block's first page
    mov     x9, #0x703                  // page, AttrIdx 0 (normal), SH inner, AF
    orr     x8, x8, x9
    mov     x10, #512
    mov     x11, x4
1:  str     x8, [x11], #8
    add     x8, x8, #4096
    subs    x10, x10, #1
    b.ne    1b
    orr     x3, x4, #3                  // table descriptor
    str     x3, [x2, x1, lsl #3]
2:  bic     x4, x3, #0xfff              // the level-3 table
    ubfx    x1, x0, #12, #9
    str     xzr, [x4, x1, lsl #3]       // invalid: any access faults
    ret
7:  adrp    x1, __exit_tables_block
    add     x1, x1, :lo12:__exit_tables_block
    mov     x0, #0x18
    hlt     #0xf000
    b       7b

// Turns on the MMU and caches with the identity map `__page_table` (4 KiB granule, 39-bit VA,
// walks from level 1: the first GiB one block, RAM through `__l2_table`). Clobbers x0-x1 only.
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
__exit_tables_block:
    .quad   0x20026
    .quad   4

    // The guard pages (link.ld), unmapped by core 0 at boot.
    .balign 8
    .global __guard_pages
__guard_pages:
    .quad   __guard_exc1, __guard_stack1, __guard_exc0, __guard_stack0
    .quad   __guard_arena_below, __guard_arena_above

    .section .data.pagetables, "aw"
    .balign 4096
    .global __page_table
__page_table:
    // 0x0000_0000..0x4000_0000: block, AttrIdx 1 (device), AF, PXN | UXN.
    .quad   0x0060000000000405
    // 0x4000_0000..0x8000_0000: the level-2 table.
    .quad   __l2_table + 3
    .fill   510, 8, 0

    // 0x4000_0000..0x8000_0000 in 2 MiB blocks: AttrIdx 0 (normal), SH inner, AF.
    .balign 4096
    .global __l2_table
__l2_table:
    .set    block, 0x40000000
    .rept   512
    .quad   block + 0x701
    .set    block, block + 0x200000
    .endr

    // Level-3 tables for the blocks with guard pages (filled at boot), and how many are used.
    .balign 4096
__l3_tables:
    .fill   512 * L3_TABLES, 8, 0
__l3_used:
    .quad   0
"#
);
