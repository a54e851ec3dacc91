//! Arm semihosting (qemu `-semihosting`): `SYS_EXIT` ends qemu with an exit code.

use core::arch::asm;

/// `SYS_EXIT`.
const SYS_EXIT: usize = 0x18;
/// `ADP_Stopped_ApplicationExit`: with it `SYS_EXIT` passes the code on (AArch64 block form).
const ADP_STOPPED_APPLICATION_EXIT: usize = 0x20026;

/// Ends the emulation with `code` (qemu exits with `code mod 256`). Without a semihosting host
/// (real hardware, or qemu without `-semihosting`) `hlt` traps; the exception handler would then
/// call this again, so the last resort is a `wfe` loop.
pub fn exit(code: u32) -> ! {
    let block = [ADP_STOPPED_APPLICATION_EXIT, code as usize];
    // SAFETY: the AArch64 semihosting call: `hlt #0xf000` with the operation in w0 and a pointer
    // to its parameter block (two 64-bit words, alive on this stack) in x1; the host writes only
    // x0. SYS_EXIT does not return under qemu.
    unsafe {
        asm!(
            "hlt #0xf000",
            inout("x0") SYS_EXIT => _,
            in("x1") block.as_ptr(),
            options(nostack, readonly)
        );
    }
    loop {
        // SAFETY: `wfe` only waits for an event; it touches no memory.
        unsafe { asm!("wfe", options(nomem, nostack)) };
    }
}
