//! The PL011 UART of qemu `virt` at 0x0900_0000, transmit only (qemu needs no initialisation).

use core::fmt;

/// Base address of the PL011.
const BASE: usize = 0x0900_0000;
/// Data register.
const DR: usize = 0x00;
/// Flag register.
const FR: usize = 0x18;
/// `FR.TXFF`: transmit FIFO full.
const TXFF: u32 = 1 << 5;

/// A writer to the UART. Not locked: only core 0 prints, except a panic or exception on core 1.
pub struct Uart;

impl Uart {
    /// Sends one byte, waiting while the transmit FIFO is full.
    pub fn put(&mut self, byte: u8) {
        // SAFETY: BASE is the PL011 of the `virt` board, mapped as device memory (identity, or
        // MMU off); its flag and data registers are 32-bit registers that may be read and written
        // at any time. Volatile, so each access happens exactly once and in order.
        unsafe {
            while core::ptr::read_volatile((BASE + FR) as *const u32) & TXFF != 0 {
                core::hint::spin_loop();
            }
            core::ptr::write_volatile((BASE + DR) as *mut u32, byte as u32);
        }
    }
}

impl fmt::Write for Uart {
    fn write_str(&mut self, s: &str) -> fmt::Result {
        for b in s.bytes() {
            self.put(b);
        }
        Ok(())
    }
}

/// `print!` over the UART.
#[macro_export]
macro_rules! print {
    ($($arg:tt)*) => {{
        let _ = core::fmt::Write::write_fmt(&mut $crate::uart::Uart, format_args!($($arg)*));
    }};
}

/// `println!` over the UART.
#[macro_export]
macro_rules! println {
    () => { $crate::print!("\n") };
    ($($arg:tt)*) => {{
        $crate::print!($($arg)*);
        $crate::print!("\n");
    }};
}
