//! Execution-time accounting of the control step. The core reads no clock: the driver
//! measures each tick with the board's clock and reports it here
//! ([`crate::Controller::record_step_time`]); telemetry carries the worst time and the
//! overrun count.

use crate::CONTROL_PERIOD_US;

/// Worst step time and overruns since boot.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct StepTiming {
    worst_us: u32,
    overruns: u32,
}

impl StepTiming {
    /// Nothing measured.
    pub const fn new() -> StepTiming {
        StepTiming {
            worst_us: 0,
            overruns: 0,
        }
    }

    /// One tick took `elapsed_us`; longer than the control period is an overrun.
    pub fn record(&mut self, elapsed_us: u32) {
        self.worst_us = self.worst_us.max(elapsed_us);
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
}
