//! Wall-clock pacing for the real-time world process.
//!
//! [`Pacer`] sleeps to absolute deadlines `start + k * period` (never "sleep one period",
//! which accumulates drift), counts overruns, and when it falls behind skips ahead to the next
//! future deadline instead of bursting through the missed ones (the ros2_control loop of
//! docs/design.md section 6). The world steps once per tick, so simulated time tracks wall time
//! to within the skipped periods, which the pacer reports.

use std::time::{Duration, Instant};

/// What one [`Pacer::wait`] found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Tick {
    /// Index of the deadline this tick belongs to (from 0; jumps when periods were skipped).
    pub index: u64,
    /// The deadline had already passed when `wait` was called.
    pub overrun: bool,
    /// Periods skipped to get back ahead of the wall clock.
    pub skipped: u64,
}

/// Sleeps to absolute periodic deadlines. See the module docs.
#[derive(Debug, Clone)]
pub struct Pacer {
    start: Instant,
    period: Duration,
    next_index: u64,
    overruns: u64,
    skipped: u64,
}

impl Pacer {
    /// A pacer started now.
    ///
    /// A zero `period` is raised to 1 ns (pacing then never sleeps).
    pub fn new(period: Duration) -> Self {
        Self {
            start: Instant::now(),
            period: period.max(Duration::from_nanos(1)),
            next_index: 0,
            overruns: 0,
            skipped: 0,
        }
    }

    /// Deadline `index` is `start + (index + 1) * period`: the first wait sleeps one period.
    fn deadline(&self, index: u64) -> Instant {
        // Duration multiplies by u32: 2^32 periods of 1 ms is 50 days; beyond that the
        // deadline saturates rather than panics.
        let n = u32::try_from(index.saturating_add(1)).unwrap_or(u32::MAX);
        self.start + self.period.checked_mul(n).unwrap_or(Duration::MAX / 4)
    }

    /// Sleeps until the next deadline, or returns at once (an overrun) if it has passed,
    /// skipping every deadline already in the past.
    pub fn wait(&mut self) -> Tick {
        let index = self.next_index;
        let deadline = self.deadline(index);
        let now = Instant::now();
        let mut tick = Tick {
            index,
            overrun: false,
            skipped: 0,
        };
        if now < deadline {
            std::thread::sleep(deadline - now);
            self.next_index = index + 1;
        } else {
            tick.overrun = true;
            self.overruns += 1;
            // The first deadline strictly in the future: (next + 1) * period > elapsed.
            let behind = (now - self.start).as_nanos() / self.period.as_nanos();
            let next = u64::try_from(behind).unwrap_or(u64::MAX).max(index + 1);
            tick.skipped = next.saturating_sub(index + 1);
            self.skipped += tick.skipped;
            self.next_index = next;
        }
        tick
    }

    /// Overruns so far.
    pub fn overruns(&self) -> u64 {
        self.overruns
    }

    /// Periods skipped so far.
    pub fn skipped(&self) -> u64 {
        self.skipped
    }

    /// The period.
    pub fn period(&self) -> Duration {
        self.period
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_late_caller_gets_an_overrun_and_skips_ahead() {
        let mut p = Pacer::new(Duration::from_millis(2));
        let first = p.wait();
        assert_eq!(first.index, 0);
        // Sleeping far past several deadlines must be seen as an overrun, whatever the load.
        std::thread::sleep(Duration::from_millis(20));
        let late = p.wait();
        assert!(late.overrun);
        assert!(late.skipped >= 5, "{late:?}");
        assert_eq!(p.overruns(), 1 + u64::from(first.overrun));
        let after = p.wait();
        assert!(after.index > late.index);
    }
}
