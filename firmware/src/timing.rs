//! Execution-time accounting of the control step. The core reads no clock: the driver
//! measures each tick with the board's clock and reports it here
//! ([`crate::Controller::record_step_time`]); telemetry carries the worst time, the mean
//! time of the steps since the previous telemetry frame and the overrun count.

use crate::CONTROL_PERIOD_US;

/// Worst step time and overruns since boot; the mean over the steps since the last
/// [`StepTiming::restart_mean`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StepTiming {
    worst_us: u32,
    overruns: u32,
    /// Sum of the step times since the mean restarted, µs (saturating).
    sum_us: u32,
    /// Steps since the mean restarted.
    steps: u32,
}

/// The steps of a mean not yet divided ([`StepTiming::mean`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Mean {
    /// Sum of the step times, µs (saturating).
    pub sum_us: u32,
    /// Steps.
    pub steps: u32,
}

impl Mean {
    /// The mean step time, µs, rounded down and saturated to the telemetry's u16 (0
    /// without a step), without a library division ([`quotient_u16`]).
    pub fn us_u16(&self) -> u16 {
        quotient_u16(self.sum_us, self.steps)
    }
}

impl StepTiming {
    /// Nothing measured.
    pub const fn new() -> StepTiming {
        StepTiming {
            worst_us: 0,
            overruns: 0,
            sum_us: 0,
            steps: 0,
        }
    }

    /// One tick took `elapsed_us`; longer than the control period is an overrun.
    pub fn record(&mut self, elapsed_us: u32) {
        self.worst_us = self.worst_us.max(elapsed_us);
        self.sum_us = self.sum_us.saturating_add(elapsed_us);
        self.steps = self.steps.saturating_add(1);
        if elapsed_us > CONTROL_PERIOD_US {
            self.overruns = self.overruns.saturating_add(1);
        }
    }

    /// Worst step time, µs.
    pub fn worst_us(&self) -> u32 {
        self.worst_us
    }

    /// Steps longer than the control period.
    pub fn overruns(&self) -> u32 {
        self.overruns
    }

    /// The steps since the mean restarted, to take their mean later ([`Mean::us_u16`]):
    /// the telemetry frame divides when it is framed, between ticks on the board.
    pub fn mean(&self) -> Mean {
        Mean {
            sum_us: self.sum_us,
            steps: self.steps,
        }
    }

    /// Starts a new mean: telemetry reports the mean of the steps between two frames.
    pub fn restart_mean(&mut self) {
        self.sum_us = 0;
        self.steps = 0;
    }
}

/// `n / d` rounded down and saturated to `u16::MAX` (0 when `d` is 0): the telemetry's mean
/// step time, divided when its frame is framed ([`Mean::us_u16`]).
///
/// The AVR has no divide instruction. In the control step libgcc's 32-bit division
/// (`__udivmodsi4`, 32 steps) took ≈ 44 µs on the ATmega2560 and compiler_builtins' generic
/// one ≈ 72 µs; a quotient that fits 16 bits needs only 16 steps of long division, which
/// the AVR build does in assembly in ≈ 14 µs. A divisor past 16 bits (more than 65 535
/// steps since the last frame: over a minute without telemetry) takes the library's
/// division.
pub fn quotient_u16(n: u32, d: u32) -> u16 {
    if d == 0 {
        return 0;
    }
    let Ok(d) = u16::try_from(d) else {
        // d ≥ 2^16, so the quotient is below 2^16.
        return (n / d) as u16;
    };
    let high = (n >> 16) as u16;
    if high >= d {
        // n ≥ d · 2^16: the quotient has more than 16 bits.
        return u16::MAX;
    }
    long_division(high, n as u16, d)
}

// `long_division(high, low, d)`: `(high · 2^16 + low) / d` for `high < d` (so the quotient
// fits 16 bits), by 16 steps of restoring long division. Each step shifts the next bit of
// `low` into the remainder and the quotient bit into `low`'s place.
#[cfg(target_arch = "avr")]
use avr_long_division as long_division;
#[cfg(not(target_arch = "avr"))]
use portable_long_division as long_division;

/// The long division in Rust, for every target but the AVR.
#[cfg(not(target_arch = "avr"))]
fn portable_long_division(high: u16, low: u16, d: u16) -> u16 {
    let (mut rem, mut low) = (high, low);
    for _ in 0..16 {
        // rem < d, so rem · 2 + 1 < 2d; past 2^16 it is certainly ≥ d, and the wrapped
        // difference is the true one.
        let over = rem & 0x8000 != 0;
        rem = (rem << 1) + (low >> 15);
        low <<= 1;
        if over || rem >= d {
            rem = rem.wrapping_sub(d);
            low |= 1;
        }
    }
    low
}

/// The long division in AVR assembly: LLVM's code for `portable_long_division`'s loop
/// took ≈ 48 cycles a step (a 16-bit shift by 15 as a swap and three shifts, selects for
/// the branches), this 13–14 (`lsl`/`rol` through the carry, which is the "over" bit). The
/// probe (`firmware/avr-probe`, `steptime`) checks it against the library's division on
/// the chip.
#[cfg(target_arch = "avr")]
#[allow(unsafe_code)]
fn avr_long_division(high: u16, low: u16, d: u16) -> u16 {
    let mut quotient = low;
    // SAFETY: register arithmetic only (no memory, no stack); every register it writes is
    // an output operand.
    unsafe {
        core::arch::asm!(
            "2:",
            // (rem, low) <<= 1; the carry is rem's bit that left (rem · 2 ≥ 2^16 > d).
            "lsl {q:l}",
            "rol {q:h}",
            "rol {r:l}",
            "rol {r:h}",
            "brcs 3f",
            "cp {r:l}, {d:l}",
            "cpc {r:h}, {d:h}",
            "brcs 4f",
            "3:",
            "sub {r:l}, {d:l}",
            "sbc {r:h}, {d:h}",
            // The bit `lsl` cleared: the quotient bit.
            "inc {q:l}",
            "4:",
            "dec {n}",
            "brne 2b",
            q = inout(reg_pair) quotient,
            r = inout(reg_pair) high => _,
            d = in(reg_pair) d,
            n = inout(reg) 16u8 => _,
            options(pure, nomem, nostack),
        );
    }
    quotient
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn worst_and_overruns() {
        let mut t = StepTiming::new();
        for us in [120, 80, CONTROL_PERIOD_US, CONTROL_PERIOD_US + 1, 300] {
            t.record(us);
        }
        assert_eq!((t.worst_us(), t.overruns()), (CONTROL_PERIOD_US + 1, 1));
    }

    #[test]
    fn the_mean_covers_the_steps_since_it_restarted_saturated_to_the_u16() {
        let mut t = StepTiming::new();
        assert_eq!(t.mean().us_u16(), 0, "no step yet");
        for us in [100, 200, 301] {
            t.record(us);
        }
        assert_eq!(
            t.mean(),
            Mean {
                sum_us: 601,
                steps: 3
            }
        );
        assert_eq!(t.mean().us_u16(), 200, "601 / 3 rounded down");
        t.restart_mean();
        assert_eq!(t.mean().us_u16(), 0);
        t.record(40);
        t.record(60);
        assert_eq!(t.mean().us_u16(), 50);
        assert_eq!(t.worst_us(), 301, "the worst stays since boot");
        t.restart_mean();
        t.record(70_000);
        assert_eq!(t.mean().us_u16(), u16::MAX, "one step past the u16");
    }

    /// The saturated division, as the telemetry needs it.
    fn expected(n: u32, d: u32) -> u16 {
        n.checked_div(d).map_or(0, |q| q.min(65_535) as u16)
    }

    /// The edges: quotients at and next to the saturation, remainders whose doubling
    /// passes 16 bits, divisors of 1, at and past 16 bits, and 0.
    #[test]
    fn quotient_u16_edges() {
        let cases: [(u32, u32); 16] = [
            (0, 1),
            (1, 1),
            (65_535, 1),
            (65_536, 1),
            (u32::MAX, 1),
            (u32::MAX, 65_535),
            (u32::MAX, 65_536),
            (u32::MAX, 65_537),
            (0xFFFE_FFFF, 0xFFFF),
            (0x8000_0000, 0x8001),
            (0xC000_0000, 0xC001),
            (u32::MAX, u32::MAX),
            (9_999, 10),
            (10_000, 10),
            (u32::MAX, 0),
            (0, 0),
        ];
        for (n, d) in cases {
            assert_eq!(quotient_u16(n, d), expected(n, d), "{n} / {d}");
        }
    }

    proptest::proptest! {
        #[test]
        fn quotient_u16_is_the_saturated_division(n: u32, d: u32, mean in 0u32..70_000, steps in 1u32..70_000) {
            // Any pair; a divisor of 16 bits or less (the long division's); a sum of steps
            // of one mean (the telemetry's case, exact and one below).
            let sum = mean.saturating_mul(steps);
            for (n, d) in [(n, d), (n, d & 0xFFFF), (n, d >> 24), (sum, steps), (sum.saturating_sub(1), steps)] {
                proptest::prop_assert_eq!(quotient_u16(n, d), expected(n, d), "{} / {}", n, d);
            }
        }
    }
}
