//! The size probe's stand-in board for the ATmega2560: every input is a volatile read and
//! every output a volatile write of a byte in SRAM, so the optimiser keeps all of the core
//! that a real board would reach, without any driver code of its own. `probe` runs the
//! core through [`kneexo_firmware::run`], `baseline` runs the same board without the core;
//! the difference of their sizes is the core's. `steptime` (timing under simavr) shares
//! only the panic handler.
#![no_std]

use core::ptr::{addr_of, addr_of_mut, read_volatile, write_volatile};

use kneexo_firmware::Board;
use kneexo_protocol::plant::SensorSample;
use kneexo_protocol::{Actuators, Board as BoardKind};

/// Bytes the probe reads and writes volatilely: a clock, five sensors, a link.
struct Io {
    ticks: u32,
    sensors: [u16; 5],
    rx: [u8; 8],
    rx_len: u8,
    tx: u8,
    outputs: u8,
}

static mut IO: Io = Io {
    ticks: 0,
    sensors: [0; 5],
    rx: [0; 8],
    rx_len: 0,
    tx: 0,
    outputs: 0,
};

/// The probe's board.
pub struct ProbeBoard;

impl Board for ProbeBoard {
    const KIND: BoardKind = BoardKind::Mega2560;

    fn wait_tick(&mut self) {
        // SAFETY: single-threaded, no interrupts; IO is only touched here and below.
        unsafe {
            let t = addr_of_mut!(IO.ticks);
            while read_volatile(t) == 0 {}
            write_volatile(t, 0);
        }
    }

    fn now_us(&mut self) -> u64 {
        // SAFETY: see wait_tick.
        unsafe { read_volatile(addr_of!(IO.ticks)) as u64 * 1_000 }
    }

    fn read_sensors(&mut self) -> SensorSample {
        // SAFETY: see wait_tick.
        let s = |i: usize| unsafe { read_volatile(addr_of!(IO.sensors[i])) };
        SensorSample {
            angle_counts: [s(0), s(1)],
            pressure_adc: s(2),
            force_adc: [s(3), s(4)],
        }
    }

    fn drive(&mut self, actuators: Actuators) {
        // SAFETY: see wait_tick.
        unsafe { write_volatile(addr_of_mut!(IO.outputs), actuators.bits()) }
    }

    fn receive(&mut self, buf: &mut [u8]) -> usize {
        // SAFETY: see wait_tick.
        unsafe {
            let n = (read_volatile(addr_of!(IO.rx_len)) as usize)
                .min(8)
                .min(buf.len());
            for (i, b) in buf.iter_mut().take(n).enumerate() {
                *b = read_volatile(addr_of!(IO.rx[i]));
            }
            n
        }
    }

    fn transmit(&mut self, bytes: &[u8]) -> usize {
        // SAFETY: see wait_tick.
        match bytes.first() {
            Some(&b) => {
                unsafe { write_volatile(addr_of_mut!(IO.tx), b) };
                1
            }
            None => 0,
        }
    }
}

#[panic_handler]
fn panic(_: &core::panic::PanicInfo) -> ! {
    loop {}
}
