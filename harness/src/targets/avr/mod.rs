//! Processor in the loop: the board firmware (the ATmega2560 ELF of
//! `firmware/boards/mega2560`) runs in simavr through avr-tester, cycle by cycle at 16 MHz,
//! against the plant simulator, and the [`Rig`](crate::targets::sim::Rig) puts it on the same serial
//! line as the host core, so every scenario and the whole simulator channel run on it.
//!
//! One control period of [`EmulatedBoard::tick`], all in AVR time:
//!
//! ```text
//! plant.sensors() ─┬─ ADC counts ─→ millivolts on ADC0..2 (adc.rs, simavr's transfer)
//!                  └─ encoder counts ─→ the TWI0 bus model (twi.rs: mux + two AS5600)
//! run the AVR for 1 ms ── host bytes into UART0, one per byte time at the UART's actual
//!                          baud (simavr's 11 bit times), as fast as its receiver takes them
//!                      └─ UART0 bytes out, as the AVR sends them
//! PA0..PA5 (an output and high = energised) ─→ actuator word ─→ plant.step(1 ms)
//! ```
//!
//! A watchdog reset puts every pin back to an input: every output off, as on the board.
//! The chip stopping altogether (simavr reports it done, crashed or asleep with nothing to
//! wake it) ends the run with [`BoardError::Stopped`].

pub mod adc;
pub mod twi;

use std::cell::RefCell;
use std::collections::VecDeque;
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::{Path, PathBuf};
use std::rc::Rc;

use avr_tester::{AnalogPin, AvrTester, DigitalPin, Pins, TwiPacket, TwiSlave};
use kneexo_firmware::CONTROL_PERIOD_US;
use kneexo_mega2560_map::{ACTUAL_BAUD, ADC_FORCE, ADC_PRESSURE, CPU_HZ, OUTPUT_MASK, OUTPUT_PORT};
use kneexo_plant_sim::{Params, Plant};
use kneexo_protocol::Actuators;
use kneexo_protocol::plant::SensorSample;
use sha2::{Digest, Sha256};

use crate::targets::line::BITS_PER_BYTE;
use crate::targets::sim::{Exo, ExoError};
use crate::targets::transport::EmulatedFirmware;

use self::twi::{Answer, Condition, SensorBus};

/// The emulator, as traces and reports name it.
pub const EMULATOR: &str = "simavr via avr-tester 0.6.4, ATmega2560 @ 16 MHz";

/// AVR cycles in one control period.
const CYCLES_PER_PERIOD: u64 = CPU_HZ as u64 / 1_000_000 * CONTROL_PERIOD_US as u64;
/// Bit times simavr's UART takes per byte: it counts a parity bit whether or not parity is
/// on (`avr_uart.c`, `word_size`), so an 8N1 byte takes 11 bit times there, not
/// [`BITS_PER_BYTE`]. Its receiver hands the firmware one byte per that time; feeding it
/// faster would pile bytes up in its FIFO (the uart_pty hang of simavr's issue 270).
pub const SIMAVR_BITS_PER_BYTE: u32 = BITS_PER_BYTE + 1;
/// AVR cycles between two bytes fed to UART0: simavr's byte time at the actual baud.
const CYCLES_PER_BYTE: u64 = CPU_HZ as u64 * SIMAVR_BITS_PER_BYTE as u64 / ACTUAL_BAUD as u64;

/// Where a run on the emulated board differs from one on the host simulator.
pub const DIFFERENCES: [&str; 3] = [
    "ADC and encoder quantisation are the same: the plant produces the counts either way",
    "step time and overruns are the board's own (telemetry worst_step_us, overruns), measured in AVR cycles",
    "bytes cross UART0 at its actual 117 647 baud (UBRR0 = 16) with simavr's 11 bit times a byte (93.5 µs), not instantly",
];

/// Errors of the emulated board.
#[derive(Debug, thiserror::Error)]
pub enum BoardError {
    /// The ELF could not be read.
    #[error("cannot read the board firmware {path}: {source}")]
    Read {
        /// The ELF.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The file is not an ELF simavr could load.
    #[error("{path} is not an AVR ELF that simavr can load{detail}")]
    Load {
        /// The file.
        path: PathBuf,
        /// What simavr said, if anything.
        detail: String,
    },
    /// The chip stopped running.
    #[error("the emulated board stopped at {time_us} µs: {reason}")]
    Stopped {
        /// AVR time, µs since boot.
        time_us: u64,
        /// What simavr reported.
        reason: String,
    },
}

/// The TWI0 bus shared between the emulator's callback and the board.
#[derive(Clone)]
struct SharedBus(Rc<RefCell<SensorBus>>);

impl TwiSlave for SharedBus {
    /// simavr's TWI messages to a slave: START carries the address byte, WRITE a byte the
    /// master sends, READ asks for a byte, STOP ends the transfer; an answer with ACK
    /// acknowledges, no answer is a NACK.
    fn recv(&mut self, packet: TwiPacket) -> Option<TwiPacket> {
        let condition = if packet.is_start() {
            Condition::Address(packet.addr)
        } else if packet.is_stop() {
            Condition::Stop
        } else if packet.is_write() {
            Condition::Write(packet.data)
        } else if packet.is_read() {
            Condition::Read
        } else {
            return None;
        };
        match self.0.borrow_mut().condition(condition) {
            Answer::Ack => Some(packet.respond_ack()),
            Answer::Data(byte) => Some(packet.respond_data(byte)),
            Answer::Nothing => None,
        }
    }
}

/// The ELF, checked and hashed once, loaded again at every power cycle.
#[derive(Debug, Clone)]
struct Firmware {
    path: PathBuf,
    sha256: String,
    vref_mv: u32,
}

impl Firmware {
    fn read(path: &Path) -> Result<Firmware, BoardError> {
        let bytes = std::fs::read(path).map_err(|source| BoardError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        if !bytes.starts_with(b"\x7fELF") {
            return Err(BoardError::Load {
                path: path.to_path_buf(),
                detail: String::new(),
            });
        }
        let sha256 = Sha256::digest(&bytes)
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect();
        Ok(Firmware {
            path: path.to_path_buf(),
            sha256,
            vref_mv: adc::simavr_avcc_mv(&bytes),
        })
    }

    fn load(&self) -> Result<AvrTester, BoardError> {
        let path = self.path.clone();
        catch_unwind(move || AvrTester::atmega2560().with_clock_of_16_mhz().load(&path)).map_err(
            |panic| BoardError::Load {
                path: self.path.clone(),
                detail: format!(": {}", panic_text(&panic)),
            },
        )
    }
}

fn panic_text(panic: &Box<dyn std::any::Any + Send>) -> String {
    panic
        .downcast_ref::<String>()
        .cloned()
        .or_else(|| panic.downcast_ref::<&str>().map(|s| (*s).to_string()))
        .unwrap_or_else(|| "(no message)".into())
}

/// The ATmega2560 running the board firmware, wired to the plant.
pub struct EmulatedBoard {
    firmware: Firmware,
    avr: AvrTester,
    bus: Rc<RefCell<SensorBus>>,
    plant: Plant,
    /// AVR cycles run since boot (an instruction may end a few cycles past a period).
    cycles: u64,
    /// Control periods the plant has stepped; period `n` ends at AVR cycle `(n + 1) ×`
    /// [`CYCLES_PER_PERIOD`], so plant and chip keep one clock.
    periods: u64,
    next_rx_cycle: u64,
    to_avr: VecDeque<u8>,
    from_avr: VecDeque<u8>,
    /// The millivolts last handed to each ADC channel since the firmware configured its
    /// outputs (`None`: not since then).
    adc_mv: [Option<u32>; 3],
    stopped: Option<String>,
}

impl EmulatedBoard {
    /// Loads the ELF at `path` into a fresh ATmega2560 at time 0 against a plant with
    /// `params` and `seed`.
    pub fn load(path: &Path, params: Params, seed: u64) -> Result<EmulatedBoard, ExoError> {
        let firmware = Firmware::read(path)?;
        EmulatedBoard::boot(firmware, params, seed)
    }

    fn boot(firmware: Firmware, params: Params, seed: u64) -> Result<EmulatedBoard, ExoError> {
        let plant = Plant::new(params, seed)?;
        let mut avr = firmware.load()?;
        let bus = attach_sensor_bus(&mut avr);
        Ok(EmulatedBoard {
            firmware,
            avr,
            bus,
            plant,
            cycles: 0,
            periods: 0,
            next_rx_cycle: 0,
            to_avr: VecDeque::new(),
            from_avr: VecDeque::new(),
            adc_mv: [None; 3],
            stopped: None,
        })
    }

    /// The ELF.
    pub fn elf(&self) -> &Path {
        &self.firmware.path
    }

    /// The ADC reference simavr converts against for this ELF, mV.
    pub fn adc_reference_mv(&self) -> u32 {
        self.firmware.vref_mv
    }

    /// AVR cycles since boot.
    pub fn cycles(&self) -> u64 {
        self.cycles
    }

    /// What the firmware sent on USART1 since the last call (the board's test builds report
    /// there; the device link is USART0).
    pub fn take_uart1(&mut self) -> Vec<u8> {
        self.avr.uart1().read()
    }

    /// The actuator word the output pins drive now ([`driven_actuators`]).
    pub fn outputs(&mut self) -> Actuators {
        driven_actuators(&mut self.avr)
    }

    /// Whether the firmware has configured any output pin (it has booted).
    fn configured(&mut self) -> bool {
        let mut pins = self.avr.pins();
        (0..8)
            .filter(|b| OUTPUT_MASK & (1 << b) != 0)
            .any(|bit| output_pin(&mut pins, bit).is_output())
    }

    /// The plant's raw sample onto the pins and the bus.
    fn apply_sensors(&mut self, sample: &SensorSample) {
        self.bus.borrow_mut().set_counts(sample.angle_counts);
        if !self.configured() {
            // simavr hands queued voltages to conversions in order; a chip that is not
            // converting (booting, or after a reset) would let them pile up.
            self.adc_mv = [None; 3];
            return;
        }
        let channels = [
            (ADC_PRESSURE, sample.pressure_adc),
            (ADC_FORCE[0], sample.force_adc[0]),
            (ADC_FORCE[1], sample.force_adc[1]),
        ];
        for (i, (channel, counts)) in channels.into_iter().enumerate() {
            let mv = adc::emulated_mv_for_counts(counts, self.firmware.vref_mv);
            if self.adc_mv[i] != Some(mv) {
                self.adc_mv[i] = Some(mv);
                set_adc_mv(&mut self.avr, channel, mv);
            }
        }
    }

    /// Runs the AVR up to cycle `end`, feeding UART0 at the line rate.
    fn run_until(&mut self, end: u64) {
        while self.cycles < end {
            if !self.to_avr.is_empty() && self.cycles >= self.next_rx_cycle {
                let byte = self.to_avr.pop_front().expect("checked non-empty");
                self.avr.uart0().write(byte);
                self.next_rx_cycle = self.cycles + CYCLES_PER_BYTE;
            }
            let until = if self.to_avr.is_empty() {
                end
            } else {
                end.min(self.next_rx_cycle)
            };
            while self.cycles < until {
                self.cycles += self.avr.run().as_cycles();
            }
        }
        let out: Vec<u8> = self.avr.uart0().read();
        self.from_avr.extend(out);
    }
}

/// Puts the board's I²C bus ([`SensorBus`]: the mux and both encoders) on `avr`'s TWI0;
/// returns it, to set the encoders' readings.
pub fn attach_sensor_bus(avr: &mut AvrTester) -> Rc<RefCell<SensorBus>> {
    let bus = Rc::new(RefCell::new(SensorBus::new()));
    avr.twi0().attach_slave(SharedBus(bus.clone()));
    bus
}

/// The actuator word `avr`'s output pins drive now: bit `i` is energised when PA`i` is an
/// output and high. A pin left as an input (after a reset) drives nothing.
pub fn driven_actuators(avr: &mut AvrTester) -> Actuators {
    let mut bits = 0u8;
    let mut pins = avr.pins();
    for bit in (0..8).filter(|b| OUTPUT_MASK & (1 << b) != 0) {
        let mut pin = output_pin(&mut pins, bit);
        if pin.is_output() && pin.is_high() {
            bits |= 1 << bit;
        }
    }
    Actuators::from_bits(bits).expect("OUTPUT_MASK covers only actuator bits")
}

/// Applies `mv` to ADC channel `channel` of `avr`, from its next conversion on (simavr hands
/// queued voltages to conversions in order).
pub fn set_adc_mv(avr: &mut AvrTester, channel: u8, mv: u32) {
    adc_pin(&mut avr.pins(), channel).set_mv(mv);
}

/// The pin of bit `bit` of [`OUTPUT_PORT`].
fn output_pin<'a>(pins: &'a mut Pins<'_>, bit: u8) -> DigitalPin<'a> {
    match (OUTPUT_PORT, bit) {
        ('A', 0) => pins.pa0(),
        ('A', 1) => pins.pa1(),
        ('A', 2) => pins.pa2(),
        ('A', 3) => pins.pa3(),
        ('A', 4) => pins.pa4(),
        ('A', 5) => pins.pa5(),
        ('A', 6) => pins.pa6(),
        ('A', 7) => pins.pa7(),
        (port, bit) => unreachable!("no output pin P{port}{bit} on the board"),
    }
}

/// The analog input of ADC channel `channel`.
fn adc_pin<'a>(pins: &'a mut Pins<'_>, channel: u8) -> AnalogPin<'a> {
    match channel {
        0 => pins.adc0(),
        1 => pins.adc1(),
        2 => pins.adc2(),
        3 => pins.adc3(),
        4 => pins.adc4(),
        5 => pins.adc5(),
        6 => pins.adc6(),
        7 => pins.adc7(),
        c => unreachable!("ADC channel {c} is not wired on the board"),
    }
}

impl Exo for EmulatedBoard {
    fn describe(&self) -> String {
        format!("avr:{}", self.firmware.path.display())
    }

    fn firmware(&self) -> Option<EmulatedFirmware> {
        Some(EmulatedFirmware {
            sha256: self.firmware.sha256.clone(),
            emulator: EMULATOR.into(),
            differences: DIFFERENCES.iter().map(|d| (*d).to_string()).collect(),
        })
    }

    fn time_us(&self) -> u64 {
        self.cycles * 1_000_000 / u64::from(CPU_HZ)
    }

    fn receive(&mut self, bytes: &[u8]) {
        self.to_avr.extend(bytes);
    }

    /// The board's UART paces its output itself.
    fn pace_tx(&mut self, _paced: bool) {}

    fn transmit_up_to(&mut self, out: &mut Vec<u8>, max: usize) {
        let n = max.min(self.from_avr.len());
        out.extend(self.from_avr.drain(..n));
    }

    fn tick(&mut self) -> Result<(), ExoError> {
        if let Some(reason) = &self.stopped {
            return Err(BoardError::Stopped {
                time_us: self.time_us(),
                reason: reason.clone(),
            }
            .into());
        }
        let sample = self.plant.sensors();
        self.apply_sensors(&sample);
        self.periods += 1;
        let end = self.periods * CYCLES_PER_PERIOD;
        if let Err(panic) = catch_unwind(AssertUnwindSafe(|| self.run_until(end))) {
            let reason = panic_text(&panic);
            self.stopped = Some(reason.clone());
            return Err(BoardError::Stopped {
                time_us: self.time_us(),
                reason,
            }
            .into());
        }
        let actuators = self.outputs();
        self.plant
            .step(CONTROL_PERIOD_US as f64 * 1e-6, actuators)
            .map_err(ExoError::from)
    }

    fn input_waiting(&self) -> usize {
        self.to_avr.len()
    }

    /// The board's firmware times its own steps in emulated time.
    fn step_time(&mut self, _us: u64) {}

    /// Not reachable inside the emulated board: it keeps its session (see the trait).
    fn end_session(&mut self) {
        tracing::warn!("the emulated board keeps its session across a new client");
    }

    fn plant(&self) -> &Plant {
        &self.plant
    }

    fn plant_mut(&mut self) -> &mut Plant {
        &mut self.plant
    }

    fn power_cycle(&mut self, params: Params, seed: u64) -> Result<(), ExoError> {
        *self = EmulatedBoard::boot(self.firmware.clone(), params, seed)?;
        Ok(())
    }
}
