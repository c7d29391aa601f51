//! The two AS5600 knee encoders, read over the hardware TWI through a TCA9548A multiplexer.
//!
//! Owns the TWI. Both AS5600 have the one fixed address [`AS5600_ADDRESS`], so each sits on
//! its own multiplexer channel ([`MUX_CHANNEL`]). A round, started at every Timer1 compare
//! match ([`crate::sensors::on_tick`]), is an interrupt-driven state machine, per leg:
//!
//! ```text
//!  START ─▶ mux+W ─▶ 1 << channel ─▶ STOP+START      (the TCA9548A switches at the STOP)
//!        ─▶ AS5600+W ─▶ RAW_ANGLE (0x0C) ─▶ repeated START ─▶ AS5600+R
//!        ─▶ high byte (ACK) ─▶ low byte (NACK) ─▶ angle = (high << 8 | low) & 0x0FFF
//!  left leg done ─▶ STOP+START, the same for the right leg ─▶ STOP, idle
//! ```
//!
//! Every step waits for the TWI interrupt and checks the status code the datasheet gives for
//! it (0x08 START, 0x10 repeated START, 0x18/0x40 address ACK, 0x28 data ACK, 0x50/0x58
//! data received). Any other status — an address or data NACK (a missing or unpowered chip,
//! an unselected channel), arbitration lost, a bus error — leaves that leg at `READ_FAILED`
//! and moves on to the other leg (after a bus error, which ends with a bare STOP, the round
//! ends). A round not finished by the next compare match (a slave stretching the clock, a
//! stuck bus) is aborted by switching the TWI off and on; the legs it did not finish read
//! `READ_FAILED`. The control core's supervisor faults a `READ_FAILED` leg. At 400 kHz a
//! round takes ≈ 0.37 ms of the 1 ms (measured in the processor-in-the-loop target: 371 µs
//! from the first START to the last STOP, interrupt latency included).

use core::cell::Cell;

use avr_device::atmega2560::TWI;
use avr_device::interrupt::{CriticalSection, Mutex};
use kneexo_mega2560_map::{
    AS5600_ADDRESS, AS5600_ANGLE_MASK, AS5600_RAW_ANGLE, MUX_ADDRESS, MUX_CHANNEL, TWBR,
};
use kneexo_protocol::plant::READ_FAILED;

/// TWI status codes, master modes (TWSR & 0xF8; ATmega2560 datasheet, TWI status tables).
mod status {
    pub const START: u8 = 0x08;
    pub const REPEATED_START: u8 = 0x10;
    pub const ADDRESS_WRITE_ACK: u8 = 0x18;
    pub const DATA_SENT_ACK: u8 = 0x28;
    pub const ADDRESS_READ_ACK: u8 = 0x40;
    pub const DATA_RECEIVED_ACK: u8 = 0x50;
    pub const DATA_RECEIVED_NACK: u8 = 0x58;
    pub const BUS_ERROR: u8 = 0x00;
    /// Mask of the status bits in TWSR (the low bits are the prescaler).
    pub const MASK: u8 = 0xF8;
}

/// What the state machine waits for.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Step {
    /// START before addressing the multiplexer.
    MuxStart,
    /// The multiplexer's address (write) sent.
    MuxAddress,
    /// The channel byte sent.
    MuxSelect,
    /// START before addressing the encoder (after the STOP that switched the channel).
    EncoderStart,
    /// The encoder's address (write) sent.
    EncoderAddressWrite,
    /// The register pointer sent.
    EncoderRegister,
    /// Repeated START before reading.
    EncoderRestart,
    /// The encoder's address (read) sent.
    EncoderAddressRead,
    /// The high byte is being received (ACK follows).
    EncoderHigh,
    /// The low byte is being received (NACK follows).
    EncoderLow,
    /// Round over (or not started).
    Idle,
}

/// The round's state, one cell per field: single-byte loads and stores in the interrupt
/// handler (a whole-struct copy costs a `memcpy` call and a full register save).
struct Round {
    step: Cell<Step>,
    /// The leg being read (0 left, 1 right).
    leg: Cell<u8>,
    high: Cell<u8>,
    angles: [Cell<u16>; 2],
}

static ROUND: Mutex<Round> = Mutex::new(Round {
    step: Cell::new(Step::Idle),
    leg: Cell::new(0),
    high: Cell::new(0),
    angles: [Cell::new(READ_FAILED), Cell::new(READ_FAILED)],
});

/// What to do on the bus next (TWCR bits besides TWINT, TWEN and TWIE).
#[derive(Clone, Copy)]
enum Action {
    Start,
    StopStart,
    Stop,
    Send(u8),
    ReceiveAck,
    ReceiveNack,
}

fn twi() -> &'static avr_device::atmega2560::twi::RegisterBlock {
    // SAFETY: this module is the only user of the TWI.
    unsafe { &*TWI::ptr() }
}

#[inline(always)]
fn act(action: Action) {
    let t = twi();
    if let Action::Send(byte) = action {
        t.twdr().write(|w| w.set(byte));
    }
    t.twcr().write(|w| {
        let w = w.twint().set_bit().twen().set_bit().twie().set_bit();
        match action {
            Action::Start => w.twsta().set_bit(),
            Action::StopStart => w.twsto().set_bit().twsta().set_bit(),
            Action::Stop => w.twsto().set_bit().twie().clear_bit(),
            Action::Send(_) | Action::ReceiveNack => w,
            Action::ReceiveAck => w.twea().set_bit(),
        }
    });
}

/// Sets the bit rate ([`TWBR`], prescaler 1) and enables the TWI; interrupts still off. SDA
/// and SCL are pulled up by the board's resistors (the Mega carries 10 kΩ on both).
pub fn init() {
    let t = twi();
    t.twsr().write(|w| w.twps().prescaler_1());
    t.twbr().write(|w| w.set(TWBR));
    t.twcr().write(|w| w.twen().set_bit());
}

/// Starts a round (the previous one must be closed).
pub fn start_round(cs: CriticalSection) {
    let round = ROUND.borrow(cs);
    round.step.set(Step::MuxStart);
    round.leg.set(0);
    round.angles[0].set(READ_FAILED);
    round.angles[1].set(READ_FAILED);
    act(Action::Start);
}

/// Ends the round: aborts it if it is still running, returns both legs' angles (`READ_FAILED`
/// for a leg not read).
pub fn close_round(cs: CriticalSection) -> [u16; 2] {
    let round = ROUND.borrow(cs);
    if round.step.get() != Step::Idle {
        let t = twi();
        t.twcr().write(|w| w.twen().clear_bit());
        t.twcr().write(|w| w.twen().set_bit());
        round.step.set(Step::Idle);
    }
    [round.angles[0].get(), round.angles[1].get()]
}

/// The next step and bus action of `round` for the status the TWI reports.
#[inline(always)]
fn advance(round: &Round, code: u8, data: u8) -> Action {
    use Step::*;
    let leg = round.leg.get() as usize;
    let (next, action) = match (round.step.get(), code) {
        (MuxStart, status::START | status::REPEATED_START) => {
            (MuxAddress, Action::Send(MUX_ADDRESS << 1))
        }
        (MuxAddress, status::ADDRESS_WRITE_ACK) => (MuxSelect, Action::Send(1 << MUX_CHANNEL[leg])),
        (MuxSelect, status::DATA_SENT_ACK) => (EncoderStart, Action::StopStart),
        (EncoderStart, status::START | status::REPEATED_START) => {
            (EncoderAddressWrite, Action::Send(AS5600_ADDRESS << 1))
        }
        (EncoderAddressWrite, status::ADDRESS_WRITE_ACK) => {
            (EncoderRegister, Action::Send(AS5600_RAW_ANGLE))
        }
        (EncoderRegister, status::DATA_SENT_ACK) => (EncoderRestart, Action::Start),
        (EncoderRestart, status::REPEATED_START) => {
            (EncoderAddressRead, Action::Send(AS5600_ADDRESS << 1 | 1))
        }
        (EncoderAddressRead, status::ADDRESS_READ_ACK) => (EncoderHigh, Action::ReceiveAck),
        (EncoderHigh, status::DATA_RECEIVED_ACK) => {
            round.high.set(data);
            (EncoderLow, Action::ReceiveNack)
        }
        (EncoderLow, status::DATA_RECEIVED_NACK) => {
            round.angles[leg]
                .set(((round.high.get() as u16) << 8 | data as u16) & AS5600_ANGLE_MASK);
            return next_leg(round);
        }
        (_, status::BUS_ERROR) => (Idle, Action::Stop),
        _ => return next_leg(round),
    };
    round.step.set(next);
    action
}

/// The current leg is over (read or failed): on to the right leg, or the end of the round.
#[inline(always)]
fn next_leg(round: &Round) -> Action {
    let leg = round.leg.get() + 1;
    if (leg as usize) < MUX_CHANNEL.len() {
        round.leg.set(leg);
        round.step.set(Step::MuxStart);
        Action::StopStart
    } else {
        round.step.set(Step::Idle);
        Action::Stop
    }
}

/// TWI interrupts served, counted in the test build only (its worst tick's breakdown,
/// `hang_test`).
#[cfg(feature = "hang-test")]
static INTERRUPTS: Mutex<Cell<u8>> = Mutex::new(Cell::new(0));

/// TWI interrupts served so far, wrapping (test build).
#[cfg(feature = "hang-test")]
pub fn interrupts() -> u8 {
    avr_device::interrupt::free(|cs| INTERRUPTS.borrow(cs).get())
}

#[avr_device::interrupt(atmega2560)]
fn TWI() {
    avr_device::interrupt::free(|cs| {
        #[cfg(feature = "hang-test")]
        INTERRUPTS
            .borrow(cs)
            .set(INTERRUPTS.borrow(cs).get().wrapping_add(1));
        let t = twi();
        let code = t.twsr().read().bits() & status::MASK;
        let data = t.twdr().read().bits();
        let round = ROUND.borrow(cs);
        if round.step.get() == Step::Idle {
            // Nothing expected (a late interrupt of an aborted round): release the bus.
            act(Action::Stop);
            return;
        }
        act(advance(round, code, data));
    });
}
