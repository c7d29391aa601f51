//! The board: what the core needs from the hardware, and the thin driver loop around the
//! core.
//!
//! A [`Board`] is a clock, a tick source, the sensors, the six outputs and a byte link. The
//! real Arduino Mega 2560 board (its own crate: timer, ADC, TWI, USART, GPIO on avr-device,
//! pin map, flashing) implements it with a 1 kHz timer for [`Board::wait_tick`], the AS5600
//! over TWI and the ADC for [`Board::read_sensors`], six MOSFET gates for [`Board::drive`]
//! and an interrupt-fed USART ring for [`Board::receive`] / [`Board::transmit`]. The host
//! board of the simulator and the tests is [`crate::host::HostBoard`].
//!
//! Failures stay inside the board's vocabulary, in the manner of embedded-hal's fallible
//! traits but without an error type the core could do nothing with: a sensor that cannot
//! be read is reported as [`crate::measure::READ_FAILED`] (the supervisor faults it), a
//! link that is busy takes fewer bytes. Outputs must fail safe in hardware: a board that
//! loses control of a gate must de-energise it.

use kneexo_protocol::plant::SensorSample;
use kneexo_protocol::{Actuators, Board as BoardKind};

use crate::controller::Controller;

/// Most received bytes handed to the core per tick, so that a flood cannot starve the
/// control step; the board keeps the rest for the next tick.
pub const MAX_RX_PER_TICK: usize = 64;

/// The hardware the core runs on.
pub trait Board {
    /// Which board this is (reported in the hello reply).
    const KIND: BoardKind;

    /// Blocks until the next control tick (every [`crate::CONTROL_PERIOD_US`]).
    fn wait_tick(&mut self);

    /// Monotonic time since boot, µs.
    fn now_us(&mut self) -> u64;

    /// Reads the five sensors; an unreadable one as [`crate::measure::READ_FAILED`].
    fn read_sensors(&mut self) -> SensorSample;

    /// Sets the five valves and the pump.
    fn drive(&mut self, actuators: Actuators);

    /// Copies received bytes into `buf`; returns how many (0 when none).
    fn receive(&mut self, buf: &mut [u8]) -> usize;

    /// Queues bytes for sending; returns how many it took (0 when busy).
    ///
    /// Take only what the line will send soon (a UART FIFO's worth, one DMA transfer at a
    /// time), not a large buffer's worth: the backlog must stay in the core's transmit ring,
    /// which paces telemetry by it (`crate::outbox`). A board that swallows everything hides
    /// the link's speed and the host gets stale samples.
    fn transmit(&mut self, bytes: &[u8]) -> usize;
}

/// One control tick: receive, step, drive, transmit, and the tick's execution time.
pub fn run_tick<B: Board>(board: &mut B, controller: &mut Controller) {
    let start_us = board.now_us();

    let mut buf = [0u8; MAX_RX_PER_TICK];
    let n = board.receive(&mut buf).min(MAX_RX_PER_TICK);
    controller.handle_rx(start_us, &buf[..n]);

    let sample = board.read_sensors();
    let actuators = controller.step(start_us, &sample);
    board.drive(actuators);
    transmit_pending(board, controller);

    let elapsed = board.now_us().saturating_sub(start_us);
    controller.record_step_time(elapsed.min(u32::MAX as u64) as u32);
}

/// Hands the transmit ring's bytes to the board until it takes no more or none are left.
pub fn transmit_pending<B: Board>(board: &mut B, controller: &mut Controller) {
    loop {
        let pending = controller.pending_tx();
        if pending.is_empty() {
            break;
        }
        let sent = board.transmit(pending);
        if sent == 0 {
            break;
        }
        controller.consume_tx(sent);
    }
}

/// The firmware's main loop, framing in the step. A board with deferred framing
/// ([`Controller::set_deferred_framing`]) runs its own: the tick on the timer, and between
/// ticks [`Controller::frame_pending`] and [`transmit_pending`].
pub fn run<B: Board>(board: &mut B, controller: &mut Controller) -> ! {
    controller.prepare();
    loop {
        board.wait_tick();
        run_tick(board, controller);
    }
}
