//! The sensor calibration in the ATmega2560's EEPROM: read once at boot, written by the
//! EEPROM-ready interrupt one byte at a time, only the bytes that differ.
//!
//! Owns EECR, EEDR, EEAR and the EE_READY interrupt. The record's image
//! (`kneexo_protocol::calibration`, [`CALIBRATION_IMAGE_LEN`] bytes: version, the five zero
//! readings, CRC-32C) lives at EEPROM address [`IMAGE_ADDRESS`]. An erased EEPROM (a new
//! chip, every byte 0xFF) reads as `StoredCalibration::Missing`, and the core refuses to arm
//! until a calibration is written.
//!
//! A byte's erase-and-write takes 3.4 ms (datasheet), more than three control periods, so
//! nothing waits for it: [`store`] (called by the core in the tick that accepts a
//! `WriteCalibration`) copies the image and, unless a write is under way, starts the first
//! byte's write itself; the EEPROM-ready interrupt, which fires when a write has ended,
//! compares the stored bytes with the image from where it left off, starts the write of
//! the first that differs and returns; with none left it disables itself. (The chip raises
//! EE_READY whenever EERIE is set and the EEPROM idle, simavr only when a write ends: the
//! first write started here works on both.) Unchanged bytes are never written (wear: the cells take ≈ 100 000
//! writes each), and a second `store` during a write restarts the comparison on the new
//! image. A reset during the write can leave a mixed image: its CRC then fails, and the
//! next boot reads `Corrupt` and refuses to arm, as for any damaged record.

use core::cell::UnsafeCell;
use core::sync::atomic::{AtomicU8, Ordering};

use avr_device::atmega2560::EEPROM;
use avr_device::interrupt;
use kneexo_protocol::calibration::{CALIBRATION_IMAGE_LEN, CalibrationRecord, StoredCalibration};

/// EEPROM address of the image's first byte.
pub const IMAGE_ADDRESS: u16 = 0;

/// The image being written.
struct Pending(UnsafeCell<[u8; CALIBRATION_IMAGE_LEN]>);

// SAFETY: the main loop writes the image only with interrupts off ([`store`]); the EEPROM
// interrupt, which does not nest, only reads it; the AVR has one core.
unsafe impl Sync for Pending {}

static PENDING: Pending = Pending(UnsafeCell::new([0xFF; CALIBRATION_IMAGE_LEN]));
/// The next image byte the interrupt compares (the ones before it are stored).
static NEXT: AtomicU8 = AtomicU8::new(0);

fn eeprom() -> &'static avr_device::atmega2560::eeprom::RegisterBlock {
    // SAFETY: this module is the only user of the EEPROM registers.
    unsafe { &*EEPROM::ptr() }
}

/// Reads one byte. The EEPROM must be idle (no write in progress).
fn read_byte(address: u16) -> u8 {
    let e = eeprom();
    e.eear().write(|w| w.set(address));
    e.eecr().write(|w| w.eere().set_bit());
    e.eedr().read().bits()
}

/// What the EEPROM holds, read at boot, before the interrupts are enabled.
pub fn load() -> StoredCalibration {
    let mut image = [0u8; CALIBRATION_IMAGE_LEN];
    for (i, byte) in image.iter_mut().enumerate() {
        *byte = read_byte(IMAGE_ADDRESS + i as u16);
    }
    CalibrationRecord::from_image(&image)
}

/// Starts storing `record` (the core's calibration store; returns at once).
pub fn store(record: &CalibrationRecord) {
    let image = record.to_image();
    interrupt::free(|_| {
        // SAFETY: interrupts are off, so the EEPROM interrupt is not reading the image.
        unsafe { *PENDING.0.get() = image };
        NEXT.store(0, Ordering::Relaxed);
        if eeprom().eecr().read().eepe().bit_is_set() {
            // A write is under way: its end's interrupt goes on with the new image.
            eeprom().eecr().modify(|_, w| w.eerie().set_bit());
        } else {
            advance();
        }
    });
}

#[avr_device::interrupt(atmega2560)]
fn EE_READY() {
    advance();
}

/// Starts the write of the next image byte that differs from the EEPROM's and enables the
/// interrupt for its end, or with none left disables the interrupt. The EEPROM must be
/// idle and the interrupts off.
fn advance() {
    // SAFETY: see `Pending`: the image is written only with interrupts off, and this runs
    // with them off.
    let image = unsafe { &*PENDING.0.get() };
    let mut i = NEXT.load(Ordering::Relaxed) as usize;
    while i < CALIBRATION_IMAGE_LEN {
        let address = IMAGE_ADDRESS + i as u16;
        if read_byte(address) != image[i] {
            NEXT.store(i as u8 + 1, Ordering::Relaxed);
            write_byte(address, image[i]);
            eeprom().eecr().modify(|_, w| w.eerie().set_bit());
            return;
        }
        i += 1;
    }
    NEXT.store(i as u8, Ordering::Relaxed);
    eeprom().eecr().modify(|_, w| w.eerie().clear_bit());
}

/// Starts the erase-and-write of one byte (EEPM 0: atomic). The EEPROM must be idle and the
/// interrupts off (the timed sequence must not be interrupted).
fn write_byte(address: u16, value: u8) {
    let e = eeprom();
    e.eear().write(|w| w.set(address));
    e.eedr().write(|w| w.set(value));
    // SAFETY: the datasheet's timed sequence: EEMPE, then EEPE within four cycles; `sbi`
    // on EECR (I/O address 0x1F) sets one bit in two cycles and leaves EERIE as it is.
    unsafe {
        core::arch::asm!(
            "sbi 0x1F, 2",
            "sbi 0x1F, 1",
            options(nostack, preserves_flags),
        )
    };
}
