//! # kneexo-mega2560-map
//!
//! The one map of the JSI-KneExo's control unit on its Arduino Mega 2560 (ATmega2560,
//! 16 MHz): which pin, ADC channel, I²C address and port bit carries which sensor, valve and
//! the pump, and the clocks and scalings the board runs with. The board firmware
//! (`firmware/boards/mega2560`) configures its peripherals from these constants and the
//! processor-in-the-loop target of the harness wires the emulated chip to the plant from the
//! same constants, so the two cannot disagree; `docs/HARDWARE.md`'s wiring table is checked
//! against [`WIRING`] by a test.
//!
//! No dependencies, `no_std`: it builds for the host and for `avr-none`.
#![no_std]
#![deny(unsafe_code)]
#![warn(missing_docs)]

/// CPU clock of the Arduino Mega 2560 (16 MHz crystal), Hz.
pub const CPU_HZ: u32 = 16_000_000;

/// The control tick: Timer1 in CTC mode, prescaler 8 (0.5 µs a count), compare value
/// [`TIMER1_TOP`], one compare match per millisecond.
pub const TIMER1_PRESCALER: u32 = 8;
/// Timer1 counts per microsecond at [`CPU_HZ`] / [`TIMER1_PRESCALER`].
pub const TIMER1_COUNTS_PER_US: u32 = CPU_HZ / TIMER1_PRESCALER / 1_000_000;
/// Timer1's compare value (OCR1A) for a 1 000 µs period: counts 0..=1999.
pub const TIMER1_TOP: u16 = (1_000 * TIMER1_COUNTS_PER_US - 1) as u16;

/// USART0 (the Mega's USB serial through its ATmega16U2), nominal baud, 8N1.
pub const BAUD: u32 = 115_200;
/// USART0 in double-speed mode (U2X0 = 1), as the Arduino core runs 115 200 baud.
pub const USART_U2X: bool = true;
/// UBRR0 for [`BAUD`] with U2X0: round(16 MHz / (8 × 115 200)) − 1 = 16.
pub const UBRR0: u16 = ((CPU_HZ + 4 * BAUD) / (8 * BAUD) - 1) as u16;
/// The baud rate the USART really runs at: 16 MHz / (8 × (UBRR0 + 1)) = 117 647 baud
/// (+2.1 % from nominal, within the ±4.5 % an 8N1 receiver tolerates).
pub const ACTUAL_BAUD: u32 = CPU_HZ / (8 * (UBRR0 as u32 + 1));

/// ADC reference: AVcc, the board's 5 V supply, mV. The pressure transducer and the load
/// cell amplifiers are ratiometric to the same 5 V.
pub const ADC_REFERENCE_MV: u32 = 5_000;
/// ADC channel (Arduino pin A0) of the manifold pressure transducer.
pub const ADC_PRESSURE: u8 = 0;
/// ADC channels (Arduino pins A1, A2) of the left and right cylinder load-cell amplifiers.
pub const ADC_FORCE: [u8; 2] = [1, 2];
/// ADC clock prescaler: 16 MHz / 128 = 125 kHz, inside the 50–200 kHz the datasheet asks
/// for full 10-bit resolution; a conversion takes 13 ADC clocks = 104 µs, the three
/// channels of a tick ≈ 0.31 ms.
pub const ADC_PRESCALER: u32 = 128;

/// I²C (TWI) clock, Hz. Both AS5600 encoders have the fixed address [`AS5600_ADDRESS`], so
/// they sit behind a TCA9548A multiplexer on the Mega's one hardware TWI (pins 20 SDA,
/// 21 SCL), each on its own channel.
pub const TWI_HZ: u32 = 400_000;
/// TWBR for [`TWI_HZ`] with prescaler 1: (16 MHz / 400 kHz − 16) / 2 = 12.
pub const TWBR: u8 = ((CPU_HZ / TWI_HZ - 16) / 2) as u8;
/// 7-bit address of the TCA9548A I²C multiplexer (A0–A2 tied low).
pub const MUX_ADDRESS: u8 = 0x70;
/// The multiplexer channel of each leg's encoder (left, right); the control byte written to
/// the multiplexer is `1 << channel`.
pub const MUX_CHANNEL: [u8; 2] = [0, 1];
/// 7-bit address of the AS5600 magnetic encoder (fixed, datasheet).
pub const AS5600_ADDRESS: u8 = 0x36;
/// AS5600 register RAW ANGLE, high byte (bits 11..8); the low byte follows at 0x0D.
pub const AS5600_RAW_ANGLE: u8 = 0x0C;
/// The 12 bits of the two RAW ANGLE bytes (high byte first) that carry the angle.
pub const AS5600_ANGLE_MASK: u16 = 0x0FFF;

/// The port that drives the six MOSFET gates: PORTA. Bit `i` of the protocol's actuator word
/// (`kneexo_protocol::Actuators::bits`) drives pin PA`i`, so one write of PORTA sets every
/// output at once and no intermediate combination ever reaches the valves.
pub const OUTPUT_PORT: char = 'A';
/// The Arduino digital pin of PA0; PA`i` is digital pin `22 + i`.
pub const OUTPUT_FIRST_DIGITAL_PIN: u8 = 22;
/// Bits of PORTA used as outputs (PA0..PA5); PA6 and PA7 stay inputs.
pub const OUTPUT_MASK: u8 = 0b0011_1111;

/// AVR watchdog prescaler bits WDP3..0 = 0b0001: 4 096 cycles of the 128 kHz watchdog
/// oscillator, 32 ms typical at 5 V (ATmega2560 datasheet, watchdog time-out table).
pub const WATCHDOG_WDP: u8 = 0b0001;
/// The watchdog period [`WATCHDOG_WDP`] selects, µs (4 096 / 128 kHz).
pub const WATCHDOG_PERIOD_US: u32 = 32_000;

/// What a Mega 2560 pin carries.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Signal {
    /// Manifold pressure transducer output (0.5–4.5 V ratiometric).
    Pressure,
    /// Load-cell amplifier output of a leg's cylinder (0.5–4.5 V ratiometric).
    Force(Side),
    /// I²C data to the TCA9548A multiplexer (and through it both AS5600 encoders).
    Sda,
    /// I²C clock to the TCA9548A multiplexer.
    Scl,
    /// A MOSFET gate; `bit` is the output's bit in the actuator word.
    Gate {
        /// Bit in the actuator word (and in PORTA).
        bit: u8,
        /// What the MOSFET switches.
        load: &'static str,
    },
    /// USART0 receive (from the USB bridge).
    Rx,
    /// USART0 transmit (to the USB bridge).
    Tx,
}

/// A leg.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    /// Left leg.
    Left,
    /// Right leg.
    Right,
}

/// One row of the wiring table.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Wire {
    /// Arduino pin name on the Mega's headers (`A0`, `D22`, …).
    pub arduino_pin: &'static str,
    /// ATmega2560 port pin (`PF0`, `PA0`, …).
    pub port_pin: &'static str,
    /// What it carries.
    pub signal: Signal,
}

/// Every pin the board uses, in header order: the source of `docs/HARDWARE.md`'s table.
pub const WIRING: &[Wire] = &[
    Wire {
        arduino_pin: "D0",
        port_pin: "PE0",
        signal: Signal::Rx,
    },
    Wire {
        arduino_pin: "D1",
        port_pin: "PE1",
        signal: Signal::Tx,
    },
    Wire {
        arduino_pin: "D20",
        port_pin: "PD1",
        signal: Signal::Sda,
    },
    Wire {
        arduino_pin: "D21",
        port_pin: "PD0",
        signal: Signal::Scl,
    },
    Wire {
        arduino_pin: "D22",
        port_pin: "PA0",
        signal: Signal::Gate {
            bit: 0,
            load: "left valve 1 (clutch)",
        },
    },
    Wire {
        arduino_pin: "D23",
        port_pin: "PA1",
        signal: Signal::Gate {
            bit: 1,
            load: "left valve 2 (PAM to cylinder)",
        },
    },
    Wire {
        arduino_pin: "D24",
        port_pin: "PA2",
        signal: Signal::Gate {
            bit: 2,
            load: "right valve 1 (clutch)",
        },
    },
    Wire {
        arduino_pin: "D25",
        port_pin: "PA3",
        signal: Signal::Gate {
            bit: 3,
            load: "right valve 2 (PAM to cylinder)",
        },
    },
    Wire {
        arduino_pin: "D26",
        port_pin: "PA4",
        signal: Signal::Gate {
            bit: 4,
            load: "valve P (pump line vent)",
        },
    },
    Wire {
        arduino_pin: "D27",
        port_pin: "PA5",
        signal: Signal::Gate {
            bit: 5,
            load: "pump (12 V)",
        },
    },
    Wire {
        arduino_pin: "A0",
        port_pin: "PF0",
        signal: Signal::Pressure,
    },
    Wire {
        arduino_pin: "A1",
        port_pin: "PF1",
        signal: Signal::Force(Side::Left),
    },
    Wire {
        arduino_pin: "A2",
        port_pin: "PF2",
        signal: Signal::Force(Side::Right),
    },
];

/// The millivolts at an ADC pin that the ATmega2560's 10-bit converter reads as `counts`
/// (single-ended, reference [`ADC_REFERENCE_MV`]): the middle of the count's step,
/// `(counts + 0.5) × 5000 / 1024`, rounded down. The converter's ideal transfer function is
/// `counts = ⌊V_in × 1024 / V_ref⌋` (datasheet, ADC conversion result), so every count's
/// step is 4.88 mV wide and its middle is unambiguous.
pub const fn adc_mv_for_counts(counts: u16) -> u32 {
    let c = if counts > 1023 { 1023 } else { counts as u32 };
    (2 * c + 1) * ADC_REFERENCE_MV / 2048
}

/// The ideal reading of the 10-bit converter for `mv` at an ADC pin.
pub const fn adc_counts_for_mv(mv: u32) -> u16 {
    let c = mv * 1024 / ADC_REFERENCE_MV;
    if c > 1023 { 1023 } else { c as u16 }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clocks_and_rates() {
        assert_eq!(TIMER1_TOP, 1_999);
        assert_eq!(UBRR0, 16);
        assert_eq!(ACTUAL_BAUD, 117_647);
        let error = (ACTUAL_BAUD as f64 - BAUD as f64) / BAUD as f64;
        assert!(error.abs() < 0.025, "baud error {error}");
        assert_eq!(TWBR, 12);
    }

    #[test]
    fn every_adc_count_round_trips_through_its_millivolts() {
        for counts in 0..=1023u16 {
            assert_eq!(adc_counts_for_mv(adc_mv_for_counts(counts)), counts);
        }
    }

    #[test]
    fn the_six_gates_are_pa0_to_pa5_in_actuator_bit_order() {
        let gates: [(u8, &str); 6] = core::array::from_fn(|i| {
            let w = WIRING
                .iter()
                .find(|w| matches!(w.signal, Signal::Gate { bit, .. } if bit as usize == i))
                .expect("every output bit is wired");
            (i as u8, w.port_pin)
        });
        for (bit, pin) in gates {
            assert_eq!(pin.as_bytes()[1], b'A');
            assert_eq!(pin.as_bytes()[2] - b'0', bit);
            assert!(OUTPUT_MASK & (1 << bit) != 0);
        }
    }
}
