//! Stack painting: how deep the stack has ever grown.
//!
//! Owns the free SRAM between the end of the static data (`__heap_start`, the linker's end
//! of `.data`, `.bss` and `.noinit`; the firmware has no heap) and the stack. [`paint`] fills
//! it with [`PATTERN`] at boot; [`deepest_use`] finds the lowest byte that no longer holds
//! the pattern, so the stack reached at least down to it. (A frame that happens to store the
//! pattern byte at its deepest slot would hide one byte: the figure can be short by a byte
//! or two, never by a frame.)

#[cfg(feature = "hang-test")]
use core::ptr::read_volatile;
use core::ptr::{addr_of, write_volatile};

/// The paint byte.
pub const PATTERN: u8 = 0xC5;
/// Internal SRAM of the ATmega2560 (datasheet, data memory map): 0x0200..=0x21FF.
#[cfg(feature = "hang-test")]
pub const SRAM_START: usize = 0x0200;
/// The last SRAM address, where the stack starts (RAMEND).
#[cfg(feature = "hang-test")]
pub const SRAM_END: usize = 0x21FF;

unsafe extern "C" {
    /// First address after the static data (avr-libc linker script).
    static __heap_start: u8;
}

fn heap_start() -> usize {
    addr_of!(__heap_start) as usize
}

fn stack_pointer() -> usize {
    let low: u8;
    let high: u8;
    // SAFETY: reads SPL and SPH (I/O 0x3D, 0x3E).
    unsafe {
        core::arch::asm!(
            "in {low}, 0x3d",
            "in {high}, 0x3e",
            low = out(reg) low,
            high = out(reg) high,
            options(nomem, nostack, preserves_flags),
        )
    };
    usize::from(high) << 8 | usize::from(low)
}

/// Paints every free byte below the current stack pointer.
pub fn paint() {
    let sp = stack_pointer();
    for address in heap_start()..sp {
        // SAFETY: below the stack pointer and above every static: memory nothing uses yet.
        unsafe { write_volatile(address as *mut u8, PATTERN) };
    }
}

/// Static RAM: `.data` + `.bss` + `.noinit`, bytes.
#[cfg(feature = "hang-test")]
pub fn static_bytes() -> usize {
    heap_start() - SRAM_START
}

/// The deepest the stack has been since [`paint`], bytes from the top of SRAM.
#[cfg(feature = "hang-test")]
pub fn deepest_use() -> usize {
    let lowest = (heap_start()..=SRAM_END)
        // SAFETY: a read of internal SRAM.
        .find(|&address| unsafe { read_volatile(address as *const u8) } != PATTERN)
        .unwrap_or(SRAM_END);
    SRAM_END + 1 - lowest
}
