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
//! `no_std`, depending only on `kneexo-protocol` (for the reset cause): it builds for the
//! host and for `avr-none`. Its few functions are the board's safety decisions that need no
//! registers (the output word's port bits, the watchdog's mode and period, the reset cause),
//! here so that host tests and the mutation gate cover them.
#![no_std]
#![deny(unsafe_code)]
#![warn(missing_docs)]

use kneexo_protocol::ResetCause;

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
pub const UBRR0: u16 = ubrr_u2x(CPU_HZ, BAUD);

/// The baud-rate register for `baud` at `cpu_hz` in double-speed mode (U2X = 1), rounded to
/// the nearest rate: round(f / (8 baud)) − 1 (ATmega2560 datasheet, USART baud rate
/// equations).
pub const fn ubrr_u2x(cpu_hz: u32, baud: u32) -> u16 {
    ((cpu_hz + 4 * baud) / (8 * baud) - 1) as u16
}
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

/// What PORTA is written with to drive the actuator word `actuator_bits`
/// (`kneexo_protocol::Actuators::bits`): its bit `i` on PA`i`, and PA6, PA7 always 0 (they
/// stay inputs with their pull-ups off, whatever the word holds).
pub const fn output_port_bits(actuator_bits: u8) -> u8 {
    actuator_bits & OUTPUT_MASK
}

/// AVR watchdog prescaler bits WDP3..0 = 0b0001: 4 096 cycles of the 128 kHz watchdog
/// oscillator, 32 ms typical at 5 V (ATmega2560 datasheet, watchdog time-out table).
pub const WATCHDOG_WDP: u8 = 0b0001;
/// The watchdog period [`WATCHDOG_WDP`] selects, µs (4 096 / 128 kHz).
pub const WATCHDOG_PERIOD_US: u32 = 32_000;

/// WDTCSR bits (ATmega2560 datasheet, Watchdog Timer Control Register).
pub mod wdtcsr {
    /// Interrupt flag.
    pub const WDIF: u8 = 0b1000_0000;
    /// Interrupt enable: with WDE, the first time-out would interrupt instead of resetting.
    pub const WDIE: u8 = 0b0100_0000;
    /// Prescaler bit 3 (apart from WDP2..0, bits 2..0).
    pub const WDP3: u8 = 0b0010_0000;
    /// Change enable of the timed sequence.
    pub const WDCE: u8 = 0b0001_0000;
    /// System reset enable.
    pub const WDE: u8 = 0b0000_1000;
}

/// WDTCSR of the armed watchdog: system-reset mode (WDE, no WDIE: a time-out resets the
/// chip at once, it does not first run an interrupt), prescaler [`WATCHDOG_WDP`].
pub const WATCHDOG_WDTCSR: u8 = wdtcsr::WDE
    | (WATCHDOG_WDP & 0b0111)
    | if WATCHDOG_WDP & 0b1000 != 0 {
        wdtcsr::WDP3
    } else {
        0
    };

/// The time-out, µs, that the prescaler bits of a WDTCSR value select: 2 048 << WDP cycles
/// of the 128 kHz watchdog oscillator (16 ms for WDP = 0, 8 s for WDP = 9; datasheet,
/// watchdog time-out table; WDP 10–15 are reserved and read here as `None`).
pub const fn watchdog_timeout_us(wdtcsr_value: u8) -> Option<u32> {
    let wdp = (wdtcsr_value & 0b0111) | ((wdtcsr_value & wdtcsr::WDP3) >> 2);
    if wdp > 9 { None } else { Some(16_000 << wdp) }
}

/// MCUSR bits (ATmega2560 datasheet, MCU Status Register): the reset flags.
pub mod mcusr {
    /// Power-on reset.
    pub const PORF: u8 = 0b0000_0001;
    /// External reset (the RESET pin).
    pub const EXTRF: u8 = 0b0000_0010;
    /// Brown-out reset.
    pub const BORF: u8 = 0b0000_0100;
    /// Watchdog system reset.
    pub const WDRF: u8 = 0b0000_1000;
    /// JTAG reset.
    pub const JTRF: u8 = 0b0001_0000;
}

/// The reset cause that the MCUSR flags saved at a boot tell (the board clears MCUSR at
/// every boot, so they are the flags of this reset and of any reset before it that no
/// firmware cleared).
///
/// Several can be set; one is reported, by priority Watchdog > Jtag > PowerOn > BrownOut >
/// External. A watchdog or JTAG reset is the most specific. A power-on also sets BORF when
/// the supply rose slowly, so BORF counts as a brown-out only without PORF; EXTRF (the reset
/// pin, or the USB bridge's DTR when a host opens the port) is the least telling. No flag at
/// all means something cleared MCUSR before the application ran (a bootloader may):
/// `Unknown`. Bits 5–7 are reserved and ignored.
pub const fn reset_cause(flags: u8) -> ResetCause {
    if flags & mcusr::WDRF != 0 {
        ResetCause::Watchdog
    } else if flags & mcusr::JTRF != 0 {
        ResetCause::Jtag
    } else if flags & mcusr::PORF != 0 {
        ResetCause::PowerOn
    } else if flags & mcusr::BORF != 0 {
        ResetCause::BrownOut
    } else if flags & mcusr::EXTRF != 0 {
        ResetCause::External
    } else {
        ResetCause::Unknown
    }
}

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
    fn baud_registers_of_the_datasheet_table() {
        // ATmega2560 datasheet, UBRRn settings at 16 MHz with U2Xn = 1: 9 600 → 207,
        // 57 600 → 34 (rounded up from 33.7), 115 200 → 16, 250 000 → 7, 1 M → 1.
        for (baud, ubrr) in [
            (9_600, 207),
            (57_600, 34),
            (115_200, 16),
            (250_000, 7),
            (1_000_000, 1),
        ] {
            assert_eq!(ubrr_u2x(16_000_000, baud), ubrr, "{baud} baud");
        }
    }

    #[test]
    fn readings_beyond_the_converter_s_range_are_its_top_count() {
        assert_eq!(adc_mv_for_counts(1024), adc_mv_for_counts(1023));
        assert_eq!(adc_mv_for_counts(u16::MAX), adc_mv_for_counts(1023));
        assert!(adc_mv_for_counts(1023) < ADC_REFERENCE_MV);
        assert_eq!(adc_counts_for_mv(ADC_REFERENCE_MV), 1023);
        assert_eq!(adc_counts_for_mv(ADC_REFERENCE_MV + 1_000), 1023);
        assert_eq!(adc_counts_for_mv(0), 0);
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
    #[test]
    fn the_port_gets_the_actuator_bits_and_never_pa6_or_pa7() {
        for bits in 0..=255u8 {
            let port = output_port_bits(bits);
            assert_eq!(port & 0b1100_0000, 0, "word {bits:#010b} drove PA6/PA7");
            assert_eq!(port & 0b0011_1111, bits & 0b0011_1111, "word {bits:#010b}");
        }
        assert_eq!(
            output_port_bits(0),
            0,
            "the safe word drives every gate low"
        );
    }

    #[test]
    fn the_armed_watchdog_resets_the_chip_after_32_ms() {
        use wdtcsr::*;
        assert_ne!(WATCHDOG_WDTCSR & WDE, 0, "system reset enabled");
        assert_eq!(WATCHDOG_WDTCSR & WDIE, 0, "reset mode, not interrupt mode");
        assert_eq!(WATCHDOG_WDTCSR & (WDCE | WDIF), 0);
        assert_eq!(
            watchdog_timeout_us(WATCHDOG_WDTCSR),
            Some(WATCHDOG_PERIOD_US)
        );
        assert_eq!(WATCHDOG_PERIOD_US, 32_000);
    }

    #[test]
    fn watchdog_timeouts_follow_the_datasheet_table() {
        use wdtcsr::WDP3;
        // Datasheet: 2K cycles 16 ms, 4K 32 ms, 8K 64 ms, …, 512K 4.0 s, 1024K 8.0 s.
        let table = [
            (0b000, 16_000),
            (0b001, 32_000),
            (0b010, 64_000),
            (0b011, 125_000),
            (0b100, 250_000),
            (0b101, 500_000),
            (0b110, 1_000_000),
            (0b111, 2_000_000),
            (WDP3, 4_000_000),
            (WDP3 | 0b001, 8_000_000),
        ];
        for (bits, nominal_us) in table {
            let us = watchdog_timeout_us(bits).expect("a defined prescaler") as i64;
            // The table gives 2^k × 16 ms rounded to about two figures (0.125 s for 128 ms).
            assert!(
                (us - nominal_us).abs() * 33 <= nominal_us,
                "{bits:#010b}: {us} µs"
            );
            // The other bits do not change the period.
            assert_eq!(
                watchdog_timeout_us(bits | wdtcsr::WDE | wdtcsr::WDIE),
                Some(us as u32)
            );
        }
        for wdp in 10..16u8 {
            let bits = (wdp & 0b0111) | if wdp & 0b1000 != 0 { WDP3 } else { 0 };
            assert_eq!(watchdog_timeout_us(bits), None, "WDP {wdp} is reserved");
        }
    }

    #[test]
    fn reset_causes_by_flag_and_priority() {
        use mcusr::*;
        let cases = [
            (0, ResetCause::Unknown),
            (0b1110_0000, ResetCause::Unknown),
            (PORF, ResetCause::PowerOn),
            (EXTRF, ResetCause::External),
            (BORF, ResetCause::BrownOut),
            (WDRF, ResetCause::Watchdog),
            (JTRF, ResetCause::Jtag),
            // A slowly rising supply sets BORF with PORF: a power-on.
            (PORF | BORF, ResetCause::PowerOn),
            (PORF | EXTRF, ResetCause::PowerOn),
            (BORF | EXTRF, ResetCause::BrownOut),
            (JTRF | PORF, ResetCause::Jtag),
            (JTRF | BORF | EXTRF, ResetCause::Jtag),
            (WDRF | JTRF | PORF | BORF | EXTRF, ResetCause::Watchdog),
            (WDRF | BORF, ResetCause::Watchdog),
            (EXTRF | 0b1000_0000, ResetCause::External),
        ];
        for (flags, cause) in cases {
            assert_eq!(reset_cause(flags), cause, "MCUSR {flags:#010b}");
        }
        // Every combination: the highest-priority flag set decides.
        let priority = [
            (WDRF, ResetCause::Watchdog),
            (JTRF, ResetCause::Jtag),
            (PORF, ResetCause::PowerOn),
            (BORF, ResetCause::BrownOut),
            (EXTRF, ResetCause::External),
        ];
        for flags in 0..=255u8 {
            let expected = priority
                .iter()
                .find(|(bit, _)| flags & bit != 0)
                .map_or(ResetCause::Unknown, |&(_, cause)| cause);
            assert_eq!(reset_cause(flags), expected, "MCUSR {flags:#010b}");
        }
    }
}
