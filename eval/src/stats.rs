//! Statistics of a set of episodes: quantiles and the Wilson interval of a rate.

use serde::Serialize;

/// Median and 95th percentile.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Quantiles {
    pub median: f64,
    pub p95: f64,
}

/// A median that may not exist (no values).
#[derive(Debug, Clone, Copy, Serialize)]
pub struct Median {
    pub median: Option<f64>,
}

/// The `q` quantile of `values` (sorted in place), nearest rank; NaN when empty.
pub fn quantile(values: &mut [f64], q: f64) -> f64 {
    if values.is_empty() {
        return f64::NAN;
    }
    values.sort_by(f64::total_cmp);
    let i = ((values.len() as f64 - 1.0) * q).round() as usize;
    values[i]
}

/// Median and p95 of `values` (NaN, null in JSON, when there are none).
pub fn quantiles(mut values: Vec<f64>) -> Quantiles {
    Quantiles {
        median: quantile(&mut values, 0.5),
        p95: quantile(&mut values, 0.95),
    }
}

/// Wilson score interval for `k` successes out of `n`, 95%.
pub fn wilson(k: usize, n: usize) -> [f64; 2] {
    if n == 0 {
        return [0.0, 1.0];
    }
    let (k, n, z) = (k as f64, n as f64, 1.959_964);
    let p = k / n;
    let centre = (p + z * z / (2.0 * n)) / (1.0 + z * z / n);
    let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / (1.0 + z * z / n);
    [(centre - half).max(0.0), (centre + half).min(1.0)]
}
