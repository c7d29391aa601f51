//! The `hang-test` feature: a test build that can be made to hang, and that reports its
//! stack. **Never flash it on the exo**; the normal build has none of this.
//!
//! It looks at each request as the main loop decodes it between ticks (the core carries it
//! out as usual in the next tick) and acts on a `Command::Ping` by its nonce:
//! - [`SPIN`]: the main loop spins forever with interrupts on (the UART, ADC and TWI
//!   interrupts keep running, no tick completes);
//! - [`STOP_TIMER`]: Timer1 is stopped and the main loop goes on (no tick becomes due);
//! - [`REPORT`]: one text line on USART1 (Mega pins 18 TX1 / 19 RX1, same rate as USART0):
//!   `worst_step_us=<µs> overruns=<n> ticks=<n> step_sum_us=<µs> worst_latency_us=<µs> worst_tick_latency_us=<µs> worst_tick_stepped_us=<µs> worst_tick_us=<µs> worst_tick_twi_interrupts=<n> stack_max=<bytes> static=<bytes> rx_overruns=<n> rx_overflows=<n> reset=<cause>`
//!   (`ticks`, `step_sum_us`, `worst_latency_us`: the ticks timed, the sum of their step
//!   times, for the mean step, and the longest wait from a compare match to its tick's
//!   work; `worst_tick_*`: the longest tick's marks from its compare match — its work
//!   begun, the step done, the tick's end — and the TWI
//!   interrupts served inside it; all since boot or the last [`RESTART_TIMING`]);
//! - [`RESTART_TIMING`]: the core's worst step and overruns (as telemetry reports them) and
//!   the sum above start again from the next tick, so that a test reads one path's ticks.
//!
//! The watcher runs after the timed part of each tick. Inside it the test build only reads
//! Timer1's count once more (two loads) and counts its TWI interrupts. Its step
//! times are close to the release build's, not equal: the every-path run's mean step is
//! 273 µs with the marks and 267.5 µs without them. The marks inside a tick are that count,
//! so they wrap past the next compare match: an overrun tick's are not meaningful.
//!
//! In both hangs the watchdog resets the chip within its 32 ms; the test then sees the boot
//! delimiter again and the reset cause `Watchdog`. The report is how the deepest stack use
//! of a run is measured for the RAM budget (`build.sh`).

use avr_device::atmega2560::USART1;
use kneexo_firmware::Controller;
use kneexo_mega2560_map::UBRR0;
use kneexo_protocol::{Command, HostToDevice, ResetCause};

use crate::{clock, reset, serial, stack};

/// Ping nonce: spin forever in the main loop.
pub const SPIN: u32 = 0xDEAD_0001;
/// Ping nonce: stop Timer1.
pub const STOP_TIMER: u32 = 0xDEAD_0002;
/// Ping nonce: report the stack and the receive losses on USART1.
pub const REPORT: u32 = 0xDEAD_0003;
/// Ping nonce: restart the step-time accounting.
pub const RESTART_TIMING: u32 = 0xDEAD_0004;

/// UCSR1A's data-register-empty bit (datasheet).
const UDRE1: u8 = 1 << 5;

fn usart1() -> &'static avr_device::atmega2560::usart1::RegisterBlock {
    // SAFETY: USART1 is used by this module only.
    unsafe { &*USART1::ptr() }
}

/// The test build's watcher of the host's bytes.
pub struct HangTest {
    /// Ticks timed since boot or the last [`RESTART_TIMING`].
    ticks: u32,
    /// The sum of their step times, µs.
    step_sum_us: u64,
    /// The longest wait from a compare match to the start of its tick's work, µs.
    worst_latency_us: u32,
    /// The marks of the longest tick.
    worst: TickMarks,
}

/// Where a tick's time went, µs from its compare match.
#[derive(Clone, Copy)]
pub struct TickMarks {
    /// Its work begun.
    pub latency_us: u32,
    /// The control step done.
    pub stepped_us: u32,
    /// The tick's end (its step time).
    pub elapsed_us: u32,
    /// TWI interrupts served inside it.
    pub twi_interrupts: u8,
}

impl TickMarks {
    const NONE: TickMarks = TickMarks {
        latency_us: 0,
        stepped_us: 0,
        elapsed_us: 0,
        twi_interrupts: 0,
    };
}

impl HangTest {
    /// Nothing counted yet.
    pub const fn new() -> HangTest {
        HangTest {
            ticks: 0,
            step_sum_us: 0,
            worst_latency_us: 0,
            worst: TickMarks::NONE,
        }
    }

    /// Enables USART1's transmitter (8N1 is its reset setting).
    pub fn init(&mut self) {
        let u = usart1();
        // U2X1 before the rate, as for USART0 (`serial::init`): simavr takes the byte time
        // from U2X1 as it stands when UBRR1 is written, and the other order ran USART1 at
        // half rate there (a report line then took ≈ 28 ms, nearly the watchdog's 32 ms).
        u.ucsr1a().write(|w| w.u2x1().set_bit());
        u.ubrr1().write(|w| w.set(UBRR0));
        u.ucsr1b().write(|w| w.txen1().set_bit());
    }

    /// After the timed part of a tick: counts it.
    pub fn after_tick(&mut self, marks: TickMarks) {
        self.ticks = self.ticks.wrapping_add(1);
        self.step_sum_us += u64::from(marks.elapsed_us);
        self.worst_latency_us = self.worst_latency_us.max(marks.latency_us);
        if marks.elapsed_us > self.worst.elapsed_us {
            self.worst = marks;
        }
    }

    /// A request was just decoded between ticks: carries it out if it is a test ping.
    pub fn inspect(&mut self, controller: &mut Controller) {
        if let Some(&HostToDevice {
            command: Command::Ping { nonce },
            ..
        }) = controller.decoded_requests().last()
        {
            self.act(nonce, controller);
        }
    }

    fn act(&mut self, nonce: u32, controller: &mut Controller) {
        match nonce {
            SPIN => loop {
                core::hint::spin_loop();
            },
            STOP_TIMER => clock::stop(),
            REPORT => report(controller.timing(), self),
            RESTART_TIMING => {
                controller.restart_step_timing();
                *self = HangTest::new();
            }
            _ => {}
        }
    }
}

fn report(timing: kneexo_firmware::timing::StepTiming, counted: &HangTest) {
    let losses = serial::stats();
    let worst = &counted.worst;
    put_str("worst_step_us=");
    put_u32(timing.worst_us());
    put_str(" overruns=");
    put_u32(timing.overruns());
    put_str(" ticks=");
    put_u32(counted.ticks);
    put_str(" step_sum_us=");
    put_u32(counted.step_sum_us.min(u32::MAX as u64) as u32);
    put_str(" worst_latency_us=");
    put_u32(counted.worst_latency_us);
    put_str(" worst_tick_latency_us=");
    put_u32(worst.latency_us);
    put_str(" worst_tick_stepped_us=");
    put_u32(worst.stepped_us);
    put_str(" worst_tick_us=");
    put_u32(worst.elapsed_us);
    put_str(" worst_tick_twi_interrupts=");
    put_u32(u32::from(worst.twi_interrupts));
    put(b' ');
    put_str("stack_max=");
    put_u32(stack::deepest_use() as u32);
    put_str(" static=");
    put_u32(stack::static_bytes() as u32);
    put_str(" rx_overruns=");
    put_u32(losses.overruns as u32);
    put_str(" rx_overflows=");
    put_u32(losses.overflows as u32);
    put_str(" reset=");
    put_str(match reset::last_cause() {
        ResetCause::PowerOn => "PowerOn",
        ResetCause::External => "External",
        ResetCause::BrownOut => "BrownOut",
        ResetCause::Watchdog => "Watchdog",
        ResetCause::Jtag => "Jtag",
        ResetCause::Unknown => "Unknown",
    });
    put(b'\n');
}

fn put(byte: u8) {
    let u = usart1();
    while u.ucsr1a().read().bits() & UDRE1 == 0 {}
    u.udr1().write(|w| w.set(byte));
}

fn put_str(s: &str) {
    s.bytes().for_each(put);
}

fn put_u32(mut value: u32) {
    let mut digits = [0u8; 10];
    let mut n = 0;
    loop {
        digits[n] = b'0' + (value % 10) as u8;
        n += 1;
        value /= 10;
        if value == 0 {
            break;
        }
    }
    digits[..n].iter().rev().for_each(|&d| put(d));
}
