//! The wall-clock driver of the served virtual exo: a [`Pacer`] wakes at absolute deadlines
//! one control period apart (sleeping most of the way, spinning the last stretch, since a
//! sleep overshoots by the kernel's timer slack) and measures how late each wake-up was. A
//! late period is not skipped: the next deadlines are already past, so the loop catches up
//! and virtual time stays on wall time. A period that starts a whole period or more late is
//! counted as missed.

use std::time::{Duration, Instant};

/// Lateness histogram resolution: one bucket per µs up to this, one overflow bucket above.
const HISTOGRAM_US: usize = 10_000;

/// Counts of wake-up lateness, µs.
#[derive(Debug, Clone)]
pub struct Lateness {
    buckets: Vec<u64>,
    count: u64,
    max_us: u64,
    missed: u64,
}

impl Default for Lateness {
    fn default() -> Self {
        Lateness {
            buckets: vec![0; HISTOGRAM_US + 1],
            count: 0,
            max_us: 0,
            missed: 0,
        }
    }
}

impl Lateness {
    fn record(&mut self, late_us: u64, missed: bool) {
        self.buckets[(late_us as usize).min(HISTOGRAM_US)] += 1;
        self.count += 1;
        self.max_us = self.max_us.max(late_us);
        self.missed += u64::from(missed);
    }

    fn percentile_us(&self, q: f64) -> u64 {
        if self.count == 0 {
            return 0;
        }
        let rank = ((q * self.count as f64).ceil() as u64).clamp(1, self.count);
        let mut seen = 0;
        for (us, n) in self.buckets.iter().enumerate() {
            seen += n;
            if seen >= rank {
                return if us == HISTOGRAM_US {
                    self.max_us
                } else {
                    us as u64
                };
            }
        }
        self.max_us
    }

    /// The figures.
    pub fn stats(&self) -> LoopStats {
        LoopStats {
            periods: self.count,
            p50_us: self.percentile_us(0.50),
            p99_us: self.percentile_us(0.99),
            max_us: self.max_us,
            missed: self.missed,
        }
    }
}

/// Period jitter of a paced loop: how late each period started, µs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct LoopStats {
    /// Periods run.
    pub periods: u64,
    /// Median lateness, µs.
    pub p50_us: u64,
    /// 99th percentile of lateness, µs.
    pub p99_us: u64,
    /// Worst lateness, µs.
    pub max_us: u64,
    /// Periods that started a whole period or more late.
    pub missed: u64,
}

impl std::fmt::Display for LoopStats {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} periods, lateness p50 {} µs, p99 {} µs, max {} µs, {} missed",
            self.periods, self.p50_us, self.p99_us, self.max_us, self.missed
        )
    }
}

/// Absolute deadlines one period apart, and how late each wake-up was.
pub struct Pacer {
    period: Duration,
    spin: Duration,
    start: Instant,
    next: Instant,
    total: Lateness,
    window: Lateness,
    last_late_us: u64,
}

impl Pacer {
    /// Deadlines every `period` from now; the last `spin` before each is spun, not slept.
    pub fn new(period: Duration, spin: Duration) -> Pacer {
        let start = Instant::now();
        Pacer {
            period,
            spin,
            start,
            next: start,
            total: Lateness::default(),
            window: Lateness::default(),
            last_late_us: 0,
        }
    }

    /// Waits for the next deadline; returns the time of the period that begins, s since
    /// the pacer started (the deadline's time, not the wake-up's).
    pub fn wait(&mut self) -> f64 {
        let deadline = self.next;
        let now = Instant::now();
        if deadline > now + self.spin {
            std::thread::sleep(deadline - now - self.spin);
        }
        while Instant::now() < deadline {
            std::hint::spin_loop();
        }
        let late = Instant::now().saturating_duration_since(deadline);
        let late_us = late.as_micros().min(u128::from(u64::MAX)) as u64;
        let missed = late >= self.period;
        self.last_late_us = late_us;
        self.total.record(late_us, missed);
        self.window.record(late_us, missed);
        self.next = deadline + self.period;
        (deadline - self.start).as_secs_f64()
    }

    /// As [`Pacer::wait`], calling `serve` about every `step` until the deadline, with the
    /// time since the last deadline, s: the line's bytes move between ticks. The sleep is
    /// cut into steps; the spin before the deadline calls `serve` too, and is cut short by
    /// nothing but the deadline.
    pub fn wait_serving<E>(
        &mut self,
        step: Duration,
        mut serve: impl FnMut(f64) -> Result<(), E>,
    ) -> Result<f64, E> {
        let deadline = self.next;
        let last = deadline.checked_sub(self.period).unwrap_or(self.start);
        loop {
            let now = Instant::now();
            if now >= deadline {
                break;
            }
            serve(now.saturating_duration_since(last).as_secs_f64())?;
            let now = Instant::now();
            let left = deadline.saturating_duration_since(now);
            if left > self.spin {
                std::thread::sleep(step.min(left - self.spin));
            } else {
                let until = (now + step).min(deadline);
                while Instant::now() < until {
                    std::hint::spin_loop();
                }
            }
        }
        Ok(self.wait())
    }

    /// How late the period that began last started, µs.
    pub fn last_late_us(&self) -> u64 {
        self.last_late_us
    }

    /// Figures since the pacer started.
    pub fn stats(&self) -> LoopStats {
        self.total.stats()
    }

    /// Figures since the last call, for periodic reports.
    pub fn take_window(&mut self) -> LoopStats {
        std::mem::take(&mut self.window).stats()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn percentiles_come_from_the_histogram_and_late_periods_count_as_missed() {
        let mut l = Lateness::default();
        for us in 0..100 {
            l.record(us, false);
        }
        l.record(50_000, true);
        let s = l.stats();
        assert_eq!(s.periods, 101);
        assert_eq!(s.p50_us, 50);
        assert_eq!(s.p99_us, 99);
        assert_eq!(s.max_us, 50_000);
        assert_eq!(s.missed, 1);
        assert_eq!(Lateness::default().stats(), LoopStats::default());
    }

    #[test]
    fn the_pacer_keeps_to_absolute_deadlines() {
        let mut p = Pacer::new(Duration::from_millis(1), Duration::from_micros(200));
        let mut last = -1.0;
        for _ in 0..20 {
            let t = p.wait();
            assert!(t > last);
            last = t;
        }
        assert!((last - 0.019).abs() < 1e-9, "{last}");
        assert!(p.last_late_us() <= p.stats().max_us);
        assert_eq!(p.stats().periods, 20);
        assert_eq!(p.take_window().periods, 20);
        assert_eq!(p.take_window().periods, 0);
    }

    #[test]
    fn between_deadlines_the_line_is_served_in_steps_with_the_time_into_the_period() {
        let mut p = Pacer::new(Duration::from_millis(2), Duration::from_micros(300));
        p.wait();
        let mut calls = Vec::new();
        let t = p
            .wait_serving(Duration::from_micros(250), |into: f64| {
                calls.push(into);
                Ok::<(), ()>(())
            })
            .unwrap();
        assert!((t - 0.002).abs() < 1e-9, "{t}");
        // At least once (a loaded machine may oversleep a step past the deadline).
        assert!(!calls.is_empty(), "{calls:?}");
        assert!(calls.windows(2).all(|w| w[0] <= w[1]), "{calls:?}");
        assert!(
            calls.iter().all(|&c| (0.0..0.002).contains(&c)),
            "{calls:?}"
        );
        assert_eq!(p.stats().periods, 2);
    }
}
