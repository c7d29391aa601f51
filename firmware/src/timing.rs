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

    /// Mean step time since the mean restarted, µs, rounded down (0 before any step).
    pub fn mean_us(&self) -> u32 {
        self.sum_us.checked_div(self.steps).unwrap_or(0)
    }

    /// Starts a new mean: telemetry reports the mean of the steps between two frames.
    pub fn restart_mean(&mut self) {
        self.sum_us = 0;
        self.steps = 0;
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

    #[test]
    fn the_mean_covers_the_steps_since_it_restarted() {
        let mut t = StepTiming::new();
        assert_eq!(t.mean_us(), 0, "no step yet");
        for us in [100, 200, 301] {
            t.record(us);
        }
        assert_eq!(t.mean_us(), 200, "601 / 3 rounded down");
        t.restart_mean();
        assert_eq!(t.mean_us(), 0);
        t.record(40);
        t.record(60);
        assert_eq!(t.mean_us(), 50);
        assert_eq!(t.worst_us(), 301, "the worst stays since boot");
    }
}
