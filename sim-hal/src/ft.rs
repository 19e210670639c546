//! A simulated 6-axis force/torque sensor (ATI Axia80 class).
//!
//! Each sample is `true wrench + bias + seeded Gaussian noise`, clamped at the sensing range.
//! A clamped component sets status bit 0 (saturated) and bit 31 (any error), as the real
//! sensor's gauge-saturation flag does. The sample counter increments with every sample and
//! wraps. Noise comes from a ChaCha8 stream seeded at construction, so the same seed and the
//! same true wrenches give bit-identical samples.

use ipc_types::Wrench;
use ipc_types::bus::FtInput;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Status bit: some component is saturated.
pub const STATUS_SATURATED: u32 = 1 << 0;
/// Status bit: any error.
pub const STATUS_ERROR: u32 = 1 << 31;

/// Parameters of a simulated sensor. Components are `[fx, fy, fz, tx, ty, tz]` in N and N·m.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FtParams {
    /// Constant offset added to every sample (what a tare removes).
    pub bias: [f64; 6],
    /// Standard deviation of the white noise per component.
    pub noise_sigma: [f64; 6],
    /// Sensing range: readings are clamped to `[-range, range]`.
    pub range: [f64; 6],
}

impl Default for FtParams {
    /// Axia80-like: range 500 N (x, y), 900 N (z), 20 N·m; noise 0.05 N and 0.002 N·m; an
    /// arbitrary but fixed bias of a few newtons (pad weight, mounting preload).
    fn default() -> Self {
        Self {
            bias: [0.8, -0.5, 2.3, 0.02, -0.03, 0.01],
            noise_sigma: [0.05, 0.05, 0.05, 0.002, 0.002, 0.002],
            range: [500.0, 500.0, 900.0, 20.0, 20.0, 20.0],
        }
    }
}

/// One simulated F/T sensor. See the module docs.
#[derive(Debug, Clone)]
pub struct SimFtSensor {
    params: FtParams,
    rng: ChaCha8Rng,
    last: FtInput,
}

impl SimFtSensor {
    /// A sensor whose noise stream is seeded by `seed`.
    pub fn new(params: FtParams, seed: u64) -> Self {
        Self {
            params,
            rng: ChaCha8Rng::seed_from_u64(seed),
            last: FtInput::default(),
        }
    }

    /// Parameters.
    pub fn params(&self) -> &FtParams {
        &self.params
    }

    /// Takes one sample of the true wrench on the tool, in the sensor frame.
    pub fn sample(&mut self, true_wrench: &[f64; 6]) -> FtInput {
        let mut out = [0.0; 6];
        let mut status = 0;
        for (k, o) in out.iter_mut().enumerate() {
            let v =
                true_wrench[k] + self.params.bias[k] + self.params.noise_sigma[k] * self.gauss();
            let r = self.params.range[k];
            *o = if v.is_finite() { v.clamp(-r, r) } else { r };
            if v.abs() >= r || !v.is_finite() {
                status |= STATUS_SATURATED | STATUS_ERROR;
            }
        }
        self.last = FtInput {
            wrench: Wrench::from_array(out),
            status,
            sample_counter: self.last.sample_counter.wrapping_add(1),
        };
        self.last
    }

    /// The last sample.
    pub fn last(&self) -> FtInput {
        self.last
    }

    /// Standard normal deviate by Box-Muller (one of the pair; simple and deterministic).
    fn gauss(&mut self) -> f64 {
        // 1 - u is in (0, 1], so the logarithm is finite.
        let u1: f64 = 1.0 - self.rng.random::<f64>();
        let u2: f64 = self.rng.random::<f64>();
        (-2.0 * u1.ln()).sqrt() * (2.0 * core::f64::consts::PI * u2).cos()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bias_and_noise_statistics() {
        let p = FtParams::default();
        let mut s = SimFtSensor::new(p, 3);
        let n = 20_000;
        let mut sum = [0.0; 6];
        let mut sq = [0.0; 6];
        for _ in 0..n {
            let w = s.sample(&[1.0, 0.0, -4.0, 0.0, 0.1, 0.0]).wrench.to_array();
            for k in 0..6 {
                sum[k] += w[k];
                sq[k] += w[k] * w[k];
            }
        }
        let truth = [1.0, 0.0, -4.0, 0.0, 0.1, 0.0];
        for k in 0..6 {
            let mean = sum[k] / n as f64;
            let sd = (sq[k] / n as f64 - mean * mean).sqrt();
            assert!((mean - truth[k] - p.bias[k]).abs() < 4.0 * p.noise_sigma[k] / 100.0);
            assert!((sd / p.noise_sigma[k] - 1.0).abs() < 0.05, "{k}: {sd}");
        }
        assert_eq!(s.last().sample_counter, n);
        assert_eq!(s.last().status, 0);
    }

    #[test]
    fn saturation_sets_status_and_clamps() {
        let mut s = SimFtSensor::new(FtParams::default(), 1);
        let r = s.sample(&[0.0, 0.0, 2000.0, 0.0, 0.0, 0.0]);
        assert_eq!(r.wrench.force_n[2], 900.0);
        assert_eq!(r.status, STATUS_SATURATED | STATUS_ERROR);
        let r = s.sample(&[0.0; 6]);
        assert_eq!(r.status, 0);
    }

    #[test]
    fn same_seed_same_samples() {
        let mut a = SimFtSensor::new(FtParams::default(), 9);
        let mut b = SimFtSensor::new(FtParams::default(), 9);
        let mut c = SimFtSensor::new(FtParams::default(), 10);
        let w = [0.5; 6];
        let sa: Vec<_> = (0..100).map(|_| a.sample(&w)).collect();
        let sb: Vec<_> = (0..100).map(|_| b.sample(&w)).collect();
        let sc: Vec<_> = (0..100).map(|_| c.sample(&w)).collect();
        assert_eq!(sa, sb);
        assert_ne!(sa, sc);
    }
}
