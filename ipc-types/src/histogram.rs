//! Fixed-bound latency histograms: the controller's wake-up latency and compute time, the
//! frame-to-correction stages of perception and the controller, summarised as a
//! [`LatencySummary`] wherever they are reported.
//!
//! Log-linear buckets (HdrHistogram's idea, two significant binary digits plus four
//! sub-bucket bits): values below 16 ns have their own bucket, above that each power of two
//! is split into 16 equal buckets, up to 2^27 ns (134 ms); larger values land in one
//! overflow bucket. The relative error of a percentile is below 1/16; the maximum is exact.
//! Recording is a handful of integer operations, no allocation.

use crate::LatencySummary;

const SUB_BITS: u32 = 4;
const SUB: usize = 1 << SUB_BITS;
/// Highest power of two covered (2^27 ns = 134 ms).
const MAX_EXP: u32 = 27;
/// Buckets: SUB direct ones, then SUB per power of two from 2^SUB_BITS to 2^MAX_EXP, then
/// one overflow.
pub const BUCKETS: usize = SUB + (MAX_EXP - SUB_BITS + 1) as usize * SUB + 1;

/// A histogram of nanosecond durations.
#[derive(Debug, Clone)]
pub struct Histogram {
    counts: [u64; BUCKETS],
    total: u64,
    max: u64,
}

impl Default for Histogram {
    fn default() -> Self {
        Self::new()
    }
}

fn bucket_of(v: u64) -> usize {
    if v < SUB as u64 {
        return v as usize;
    }
    let exp = 63 - v.leading_zeros(); // >= SUB_BITS
    if exp > MAX_EXP {
        return BUCKETS - 1;
    }
    let sub = ((v >> (exp - SUB_BITS)) as usize) & (SUB - 1);
    SUB + (exp - SUB_BITS) as usize * SUB + sub
}

/// Largest value that falls into bucket `b`.
fn bucket_upper(b: usize) -> u64 {
    if b < SUB {
        return b as u64;
    }
    if b >= BUCKETS - 1 {
        return u64::MAX;
    }
    let k = b - SUB;
    let exp = (k / SUB) as u32 + SUB_BITS;
    let sub = (k % SUB) as u64;
    let width = 1u64 << (exp - SUB_BITS);
    (1u64 << exp) + (sub + 1) * width - 1
}

impl Histogram {
    pub const fn new() -> Self {
        Self {
            counts: [0; BUCKETS],
            total: 0,
            max: 0,
        }
    }

    /// Records one duration.
    pub fn record(&mut self, ns: u64) {
        self.counts[bucket_of(ns)] += 1;
        self.total += 1;
        if ns > self.max {
            self.max = ns;
        }
    }

    /// Samples recorded.
    pub fn count(&self) -> u64 {
        self.total
    }

    /// The largest sample, exact.
    pub fn max(&self) -> u64 {
        self.max
    }

    /// The value below which a fraction `q` (0..=1) of the samples lie: the upper edge of the
    /// bucket holding that rank, never above the exact maximum. 0 when empty.
    pub fn quantile(&self, q: f64) -> u64 {
        if self.total == 0 {
            return 0;
        }
        // ceil(q * total) without libm (no_std): truncate, and step up when that lost a fraction.
        let x = q.clamp(0.0, 1.0) * self.total as f64;
        let t = x as u64;
        let rank = (if (t as f64) < x { t + 1 } else { t }).max(1);
        let mut seen = 0u64;
        for (b, c) in self.counts.iter().enumerate() {
            seen += c;
            if seen >= rank {
                return bucket_upper(b).min(self.max);
            }
        }
        self.max
    }

    /// p50, p99, p99.9 and max.
    pub fn summary(&self) -> LatencySummary {
        LatencySummary {
            p50_ns: self.quantile(0.50),
            p99_ns: self.quantile(0.99),
            p999_ns: self.quantile(0.999),
            max_ns: self.max,
        }
    }

    /// Forgets every sample.
    pub fn clear(&mut self) {
        *self = Self::new();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buckets_are_monotone_and_tight() {
        let mut last = 0;
        for v in (0..200_000_000u64).step_by(997) {
            let b = bucket_of(v);
            assert!(b >= last);
            last = b;
            assert!(bucket_upper(b) >= v, "{v} above its bucket {b}");
            if v >= 16 && b < BUCKETS - 1 {
                assert!((bucket_upper(b) - v) as f64 <= v as f64 / 16.0 + 1.0);
            }
        }
        assert_eq!(bucket_of(u64::MAX), BUCKETS - 1);
    }

    #[test]
    fn percentiles_of_a_known_distribution() {
        let mut h = Histogram::new();
        for v in 1..=1000u64 {
            h.record(v * 1000); // 1 us .. 1 ms
        }
        let s = h.summary();
        assert!(
            (s.p50_ns as f64 - 500_000.0).abs() / 500_000.0 < 0.07,
            "{s:?}"
        );
        assert!(
            (s.p99_ns as f64 - 990_000.0).abs() / 990_000.0 < 0.07,
            "{s:?}"
        );
        assert_eq!(s.max_ns, 1_000_000);
        assert!(s.p999_ns <= s.max_ns);
        h.record(10_000_000_000);
        assert_eq!(h.max(), 10_000_000_000);
        assert_eq!(Histogram::new().quantile(0.5), 0);
    }
}
