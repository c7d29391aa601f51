//! The six outputs: the MOSFET gates of the five valves and the pump on PORTA.
//!
//! Owns PORTA. Bit `i` of the protocol's actuator word drives PA`i` (the map's
//! `output_port_bits`: PA0..PA5, PA6 and PA7 never), so one write sets all six at once and
//! no intermediate combination reaches the valves. The reset code ([`crate::reset`]) has
//! already driven every gate low and made the six pins outputs before any Rust code runs;
//! before that, and whenever the chip is in reset (the watchdog's included), the pins are
//! high-impedance and the gates' pull-down resistors hold every MOSFET off.

use avr_device::atmega2560::PORTA;
use kneexo_mega2560_map::output_port_bits;
use kneexo_protocol::Actuators;

/// Drives the six gates to `actuators`, in one write of PORTA.
pub fn drive(actuators: Actuators) {
    // SAFETY: this module is the only writer of PORTA; PA6 and PA7 are inputs whose
    // pull-ups stay off (their bits written 0).
    let port = unsafe { &*PORTA::ptr() };
    port.porta()
        .write(|w| unsafe { w.bits(output_port_bits(actuators.bits())) });
}
