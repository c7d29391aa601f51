//! The tick's sensor sample: the ADC's three channels and the two encoders.
//!
//! Owns the ADC and the published sample. At every Timer1 compare match (the clock's
//! interrupt calls [`on_tick`]) the round of conversions and encoder reads started at the
//! previous compare match is closed and published, and the next round starts. So **the
//! values acquired during tick k are the sample tick k + 1's control step uses** (at most
//! 1 ms old plus the main loop's latency), and every round gets a full millisecond however
//! late the main loop serves a tick. Both acquisitions run by interrupt while the control step
//! computes; the step never waits for a peripheral.
//!
//! ADC: reference AVcc (the sensors' own 5 V, so the readings are ratiometric), prescaler
//! [`ADC_PRESCALER`] (125 kHz), single 10-bit conversions of the manifold pressure and
//! both load cells one after the other; the conversion-complete interrupt stores each result
//! and starts the next channel (≈ 0.31 ms for the three). A channel not converted by the
//! next compare match reads `READ_FAILED`, which the supervisor's ADC window faults (and that
//! round is left to finish before a new one starts, so a result never lands in the wrong
//! channel's slot). The encoders are in [`crate::encoders`].

use core::cell::Cell;

use avr_device::atmega2560::ADC;
use avr_device::interrupt::{self, CriticalSection, Mutex};
use kneexo_mega2560_map::{ADC_FORCE, ADC_PRESCALER, ADC_PRESSURE};
use kneexo_protocol::plant::{READ_FAILED, SensorSample};

use crate::encoders;

/// The channels converted each tick, in this order.
const CHANNELS: [u8; 3] = [ADC_PRESSURE, ADC_FORCE[0], ADC_FORCE[1]];

const _: () = assert!(ADC_PRESSURE < 8 && ADC_FORCE[0] < 8 && ADC_FORCE[1] < 8);
const _: () = assert!(ADC_PRESCALER == 128, "ADPS below selects clk/128");

/// The conversion round in progress, one cell per field (no struct copies in the
/// interrupt handlers).
struct Round {
    /// Index into [`CHANNELS`] of the conversion running; `CHANNELS.len()` when done.
    next: Cell<u8>,
    results: [Cell<u16>; 3],
}

/// The last closed round, as the control step gets it.
struct Latest {
    angle_counts: [Cell<u16>; 2],
    pressure_adc: Cell<u16>,
    force_adc: [Cell<u16>; 2],
}

static ROUND: Mutex<Round> = Mutex::new(Round {
    next: Cell::new(0),
    results: [const { Cell::new(READ_FAILED) }; 3],
});
/// Every field `READ_FAILED` until the first round closes.
static LATEST: Mutex<Latest> = Mutex::new(Latest {
    angle_counts: [const { Cell::new(READ_FAILED) }; 2],
    pressure_adc: Cell::new(READ_FAILED),
    force_adc: [const { Cell::new(READ_FAILED) }; 2],
});

fn adc() -> &'static avr_device::atmega2560::adc::RegisterBlock {
    // SAFETY: this module is the only user of the ADC.
    unsafe { &*ADC::ptr() }
}

/// Enables the ADC and the encoder bus and starts the first round; interrupts still off.
pub fn init() {
    let a = adc();
    // The three pins are analogue only: their digital input buffers off.
    let pins = CHANNELS.iter().fold(0u8, |m, &c| m | 1 << c);
    // SAFETY: bits ADC0D..ADC7D, one per channel used.
    a.didr0().write(|w| unsafe { w.bits(pins) });
    a.adcsrb().write(|w| w.mux5().clear_bit());
    encoders::init();
    interrupt::free(|cs| {
        start_round(cs);
        encoders::start_round(cs);
    });
}

fn start_conversion(channel: u8) {
    let a = adc();
    a.admux()
        .write(|w| w.refs().avcc().adlar().clear_bit().mux().set(channel));
    a.adcsra().write(|w| {
        w.aden()
            .set_bit()
            .adie()
            .set_bit()
            .adps()
            .prescaler_128()
            .adsc()
            .set_bit()
    });
}

fn start_round(cs: CriticalSection) {
    let round = ROUND.borrow(cs);
    round.next.set(0);
    round.results[0].set(READ_FAILED);
    round.results[1].set(READ_FAILED);
    round.results[2].set(READ_FAILED);
    start_conversion(CHANNELS[0]);
}

/// Closes the round of the tick that just ended, publishes it and starts the next one.
/// Called from the Timer1 compare interrupt.
pub fn on_tick(cs: CriticalSection) {
    let round = ROUND.borrow(cs);
    let latest = LATEST.borrow(cs);
    let [left, right] = encoders::close_round(cs);
    latest.angle_counts[0].set(left);
    latest.angle_counts[1].set(right);
    latest.pressure_adc.set(round.results[0].get());
    latest.force_adc[0].set(round.results[1].get());
    latest.force_adc[1].set(round.results[2].get());
    if round.next.get() as usize >= CHANNELS.len() {
        start_round(cs);
    }
    encoders::start_round(cs);
}

/// The sample of the last closed round.
pub fn latest() -> SensorSample {
    interrupt::free(|cs| {
        let latest = LATEST.borrow(cs);
        SensorSample {
            angle_counts: [latest.angle_counts[0].get(), latest.angle_counts[1].get()],
            pressure_adc: latest.pressure_adc.get(),
            force_adc: [latest.force_adc[0].get(), latest.force_adc[1].get()],
        }
    })
}

#[avr_device::interrupt(atmega2560)]
fn ADC() {
    interrupt::free(|cs| {
        let round = ROUND.borrow(cs);
        let next = round.next.get();
        if let Some(slot) = round.results.get(next as usize) {
            slot.set(adc().adc().read().bits());
            round.next.set(next + 1);
            if let Some(&channel) = CHANNELS.get(next as usize + 1) {
                start_conversion(channel);
            }
        }
    });
}
