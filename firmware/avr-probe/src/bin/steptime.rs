//! Execution time of the control tick on the ATmega2560, in cycles of Timer1 (clk/8,
//! 0.5 µs at 16 MHz), under simavr, for every answer path of the core.
//!
//! A session is opened, assisted mode armed, and 4000 ticks run on a synthetic charging
//! trace with telemetry every 10 ms and a heartbeat every 100 ms; the charge then reaches
//! its setpoint. Then the other paths, one tick each: a ping, a manifold over-pressure
//! latch, `ClearFault`, `Configure`, `Arm`, `Disarm`, the watchdog firing, `SetMode`,
//! `EmergencyStop`. A tick is timed from before `handle_rx` (its request, if any, already
//! framed by the "host") to after `step`, as a board counts it.
//!
//! Each path is reported as its mean and worst tick, and the same without framing: the
//! bytes a tick queued are decoded again outside the timed section and each message is
//! framed again with `frame::encode` (postcard, CRC-32C, COBS), timed; that time is taken
//! off the tick. The worst `handle_rx` share (with the framing of the events it queues) is
//! reported too, and last what a `Configure` converts (settings, pressure band), timed on
//! its own. Output on USART0 as text: first the summary line of the trace that
//! `firmware/ci.sh` checks, then a line per path; then the CPU sleeps with interrupts off,
//! which ends the simulation.
#![no_std]
#![no_main]
#![feature(asm_experimental_arch)]

use core::ptr::{addr_of_mut, read_volatile, write_volatile};

use kneexo_avr_probe as _;
use kneexo_firmware::measure::Scaling;
use kneexo_firmware::pump::PressureBand;
use kneexo_firmware::{CONTROL_PERIOD_US, Controller, DEFAULT_CONFIG, Settings};
use kneexo_protocol::handshake::Identity;
use kneexo_protocol::plant::SensorSample;
use kneexo_protocol::sensor::SensorCalibration;
use kneexo_protocol::{
    Board as BoardKind, Command, Decoder, DeviceToHost, Feed, HostToDevice, Leg, Mode, Phase, frame,
};

static mut CONTROLLER: Controller =
    Controller::new(BoardKind::Mega2560Emulated, SensorCalibration::DEFAULT);
static mut DECODER: Decoder<DeviceToHost> = Decoder::new();
static mut SINK: u8 = 0;

const TCCR1B: *mut u8 = 0x81 as *mut u8;
const TCNT1L: *mut u8 = 0x84 as *mut u8;
const TCNT1H: *mut u8 = 0x85 as *mut u8;
const UCSR0A: *mut u8 = 0xC0 as *mut u8;
const UCSR0B: *mut u8 = 0xC1 as *mut u8;
const UDR0: *mut u8 = 0xC6 as *mut u8;

fn timer1() -> u16 {
    // SAFETY: Timer1 registers of the ATmega2560; the low byte first latches the high byte.
    unsafe {
        let lo = read_volatile(TCNT1L) as u16;
        let hi = read_volatile(TCNT1H) as u16;
        hi << 8 | lo
    }
}

fn put(byte: u8) {
    // SAFETY: USART0 registers; wait for an empty data register, then write.
    unsafe {
        while read_volatile(UCSR0A) & (1 << 5) == 0 {}
        write_volatile(UDR0, byte);
    }
}

fn put_str(s: &str) {
    s.bytes().for_each(put);
}

fn put_u32(mut v: u32) {
    let mut digits = [0u8; 10];
    let mut n = 0;
    loop {
        digits[n] = b'0' + (v % 10) as u8;
        n += 1;
        v /= 10;
        if v == 0 {
            break;
        }
    }
    digits[..n].iter().rev().for_each(|&d| put(d));
}

/// One timed tick: Timer1 cycles (0.5 µs) in all, in `handle_rx` and in framing, and
/// frames queued.
#[derive(Clone, Copy)]
struct Tick {
    cycles8: u32,
    rx8: u32,
    framing8: u32,
    frames: u32,
}

/// The ticks of one path.
#[derive(Clone, Copy)]
struct Path {
    name: &'static str,
    ticks: u32,
    frames: u32,
    total8: u32,
    worst8: u32,
    bare_total8: u32,
    bare_worst8: u32,
    rx_worst8: u32,
}

impl Path {
    const fn new(name: &'static str) -> Path {
        Path {
            name,
            ticks: 0,
            frames: 0,
            total8: 0,
            worst8: 0,
            bare_total8: 0,
            bare_worst8: 0,
            rx_worst8: 0,
        }
    }

    fn add(&mut self, tick: Tick) {
        let bare = tick.cycles8.saturating_sub(tick.framing8);
        self.ticks += 1;
        self.frames += tick.frames;
        self.total8 += tick.cycles8;
        self.worst8 = self.worst8.max(tick.cycles8);
        self.bare_total8 += bare;
        self.bare_worst8 = self.bare_worst8.max(bare);
        self.rx_worst8 = self.rx_worst8.max(tick.rx8);
    }

    fn report(&self) {
        let n = self.ticks.max(1);
        put_str(self.name);
        put_str(": ticks=");
        put_u32(self.ticks);
        put_str(" frames=");
        put_u32(self.frames);
        put_str(" mean_us=");
        put_u32(self.total8 / n / 2);
        put_str(" worst_us=");
        put_u32(self.worst8 / 2);
        put_str(" without_framing: mean_us=");
        put_u32(self.bare_total8 / n / 2);
        put_str(" worst_us=");
        put_u32(self.bare_worst8 / 2);
        put_str(" handle_rx_worst_us=");
        put_u32(self.rx_worst8 / 2);
        put(b'\n');
    }
}

/// The "host": frames a request into `buf`, returns its length.
fn request(buf: &mut [u8], request_id: u16, command: Command) -> usize {
    frame::encode(
        &HostToDevice {
            request_id,
            command,
        },
        buf,
    )
    .unwrap_or(0)
}

/// Frames every message queued in this tick again, timed; drains the ring. The ring is
/// drained after every tick, so its bytes are contiguous.
fn reframe(controller: &mut Controller) -> (u32, u32) {
    // SAFETY: the only reference to DECODER.
    let decoder = unsafe { &mut *addr_of_mut!(DECODER) };
    let (mut framing8, mut frames) = (0u32, 0u32);
    let mut buf = [0u8; frame::MAX_FRAME_LEN];
    let pending = controller.pending_tx();
    let n = pending.len();
    let mut rest = pending;
    while !rest.is_empty() {
        match decoder.feed(rest) {
            Feed::Message { message, rest: r } => {
                let start = timer1();
                let len = frame::encode(&message, &mut buf).unwrap_or(0);
                framing8 += timer1().wrapping_sub(start) as u32;
                // SAFETY: keeps the frame alive.
                unsafe { write_volatile(addr_of_mut!(SINK), len as u8) };
                frames += 1;
                rest = r;
            }
            Feed::Error { rest: r, .. } => rest = r,
            Feed::Consumed => rest = &[],
        }
    }
    controller.consume_tx(n);
    (framing8, frames)
}

/// Runs one tick at `now_us`: the request (if any) through `handle_rx`, then `step`.
fn tick(
    controller: &mut Controller,
    now_us: u64,
    command: Option<Command>,
    sample: &SensorSample,
) -> Tick {
    let mut buf = [0u8; frame::MAX_FRAME_LEN];
    let len = match command {
        Some(command) => request(&mut buf, (now_us / 1_000) as u16, command),
        None => 0,
    };
    let start = timer1();
    if len > 0 {
        controller.handle_rx(now_us, &buf[..len]);
    }
    let rx8 = timer1().wrapping_sub(start) as u32;
    let out = controller.step(now_us, sample);
    let cycles8 = timer1().wrapping_sub(start) as u32;
    // SAFETY: keeps the output alive.
    unsafe { write_volatile(addr_of_mut!(SINK), out.bits()) };
    let (framing8, frames) = reframe(controller);
    Tick {
        cycles8,
        rx8,
        framing8,
        frames,
    }
}

/// The next tick, one period after `now_us`.
fn run(
    controller: &mut Controller,
    now_us: &mut u64,
    command: Option<Command>,
    sample: SensorSample,
) -> Tick {
    *now_us += CONTROL_PERIOD_US as u64;
    tick(controller, *now_us, command, &sample)
}

/// Times what a `Configure` converts: the validation and conversion of the settings, and
/// the pressure band in ADC counts; prints both in µs.
fn report_configure_conversions() {
    // SAFETY: a volatile read keeps the conversion from being evaluated at compile time.
    let config = unsafe { read_volatile(&DEFAULT_CONFIG) };
    let scaling = Scaling::new(&SensorCalibration::DEFAULT);
    let start = timer1();
    let settings = Settings::new(config).unwrap_or(Settings::DEFAULT);
    let settings8 = timer1().wrapping_sub(start) as u32;
    let start = timer1();
    let band = PressureBand::new(&settings, &scaling);
    let band8 = timer1().wrapping_sub(start) as u32;
    // SAFETY: keeps the band alive.
    unsafe { write_volatile(addr_of_mut!(SINK), band.setpoint_adc as u8) };
    put_str("Configure's conversions: Settings::new_us=");
    put_u32(settings8 / 2);
    put_str(" PressureBand::new_us=");
    put_u32(band8 / 2);
    put(b'\n');
}

/// A sample of a seated subject at `bar` gauge in the manifold.
fn seated(bar: f32) -> SensorSample {
    SensorSample {
        angle_counts: [2_162, 2_162],
        pressure_adc: SensorCalibration::DEFAULT.adc_from_pressure_pa(101_325.0 + bar * 1e5),
        force_adc: [512, 512],
    }
}

#[unsafe(no_mangle)]
extern "C" fn main() -> ! {
    // SAFETY: Timer1 at clk/8, USART0 transmitter on; the only reference to CONTROLLER.
    let controller = unsafe {
        write_volatile(TCCR1B, 0x02);
        write_volatile(UCSR0B, 1 << 3);
        &mut *addr_of_mut!(CONTROLLER)
    };
    let hello = Command::Hello {
        protocol_version: Identity::LOCAL.protocol_version,
        schema_id: Identity::LOCAL.schema_id,
    };
    controller.prepare();
    let mut buf = [0u8; frame::MAX_FRAME_LEN];
    for (id, command) in [(1, hello), (2, Command::SetMode(Mode::Assisted))] {
        let n = request(&mut buf, id, command);
        controller.handle_rx(0, &buf[..n]);
    }
    let mut first = Path::new("first (hello, SetMode, Arm answered)");
    let mut quiet = Path::new("quiet");
    let mut telemetry = Path::new("telemetry or events");
    let mut transition = Path::new("phase transition");
    let mut heartbeat = Path::new("Heartbeat");
    first.add(tick(controller, 0, Some(Command::Arm), &seated(0.0)));

    // The charging trace: vented for 1 s, then the manifold rises 1 bar/s.
    const STEPS: u32 = 4_000;
    let mut now_us = 0u64;
    for i in 0..STEPS {
        now_us += CONTROL_PERIOD_US as u64;
        let command = (i % 100 == 0).then_some(Command::Heartbeat);
        let bar = if i < 1_000 {
            0.0
        } else {
            (i - 1_000) as f32 * 1e-3
        };
        let phases = [controller.phase(Leg::Left), controller.phase(Leg::Right)];
        let t = tick(controller, now_us, command, &seated(bar));
        if phases != [controller.phase(Leg::Left), controller.phase(Leg::Right)] {
            transition.add(t);
        } else if command.is_some() {
            heartbeat.add(t);
        } else if t.frames == 0 {
            quiet.add(t);
        } else {
            telemetry.add(t);
        }
    }
    let trace_phase = controller.phase(Leg::Left);
    let trace_faults = controller.faults();

    let mut other = [
        Path::new("Ping"),
        Path::new("fault latch (manifold over-pressure)"),
        Path::new("ClearFault"),
        Path::new("Configure"),
        Path::new("step after Configure"),
        Path::new("Arm"),
        Path::new("Disarm"),
        Path::new("watchdog firing"),
        Path::new("SetMode"),
        Path::new("EmergencyStop"),
    ];
    // The charge reaches its setpoint: both legs charged, the pump stopped, in one tick.
    // Heartbeats keep coming, in ticks of their own.
    let heartbeat_every = |i: u32| (i % 50 == 49).then_some(Command::Heartbeat);
    let mut bar = 3.0;
    let mut i = 0;
    while controller.phase(Leg::Left) == Phase::Charging && bar < 4.0 {
        bar += 1e-3;
        let t = run(controller, &mut now_us, heartbeat_every(i), seated(bar));
        if controller.phase(Leg::Left) != Phase::Charging {
            transition.add(t);
        }
        i += 1;
    }
    other[0].add(run(
        controller,
        &mut now_us,
        Some(Command::Ping { nonce: 7 }),
        seated(bar),
    ));
    // Over-pressure: the manifold climbs 10 mbar a tick past the trip at 6 bar.
    while controller.faults().is_empty() && bar < 7.0 {
        bar += 0.01;
        let t = run(controller, &mut now_us, heartbeat_every(i), seated(bar));
        if !controller.faults().is_empty() {
            other[1].add(t);
        }
        i += 1;
    }
    // Back below the trip, then the fault cleared.
    while bar > 3.0 {
        bar -= 0.01;
        run(controller, &mut now_us, heartbeat_every(i), seated(bar));
        i += 1;
    }
    other[2].add(run(
        controller,
        &mut now_us,
        Some(Command::ClearFault),
        seated(bar),
    ));
    other[3].add(run(
        controller,
        &mut now_us,
        Some(Command::Configure(DEFAULT_CONFIG)),
        seated(bar),
    ));
    other[4].add(run(controller, &mut now_us, None, seated(bar)));
    other[5].add(run(
        controller,
        &mut now_us,
        Some(Command::Arm),
        seated(bar),
    ));
    other[6].add(run(
        controller,
        &mut now_us,
        Some(Command::Disarm),
        seated(bar),
    ));
    // Silence while armed, until the watchdog fires; then the fault cleared.
    run(controller, &mut now_us, Some(Command::Arm), seated(bar));
    while controller.faults().is_empty() {
        let t = run(controller, &mut now_us, None, seated(bar));
        if !controller.faults().is_empty() {
            other[7].add(t);
        }
    }
    run(
        controller,
        &mut now_us,
        Some(Command::ClearFault),
        seated(bar),
    );
    other[8].add(run(
        controller,
        &mut now_us,
        Some(Command::SetMode(Mode::Bench)),
        seated(bar),
    ));
    other[9].add(run(
        controller,
        &mut now_us,
        Some(Command::EmergencyStop),
        seated(bar),
    ));

    put_str("steps=");
    put_u32(STEPS);
    put_str(" first_us=");
    put_u32(first.worst8 / 2);
    put_str(" quiet_worst_us=");
    put_u32(quiet.worst8 / 2);
    put_str(" quiet_mean_us=");
    put_u32(quiet.total8 / quiet.ticks.max(1) / 2);
    put_str(" framing_worst_us=");
    put_u32(telemetry.worst8.max(transition.worst8) / 2);
    put_str(" phase=");
    put_u32(trace_phase as u32);
    put_str(" faults=");
    put_u32(trace_faults.0 as u32);
    put(b'\n');
    for path in [first, quiet, telemetry, transition, heartbeat]
        .iter()
        .chain(other.iter())
    {
        path.report();
    }
    report_configure_conversions();
    // SAFETY: sleep with interrupts disabled ends the simulation.
    unsafe { core::arch::asm!("cli", "sleep") };
    loop {}
}

#[link(name = "m")]
unsafe extern "C" {}
