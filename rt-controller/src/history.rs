//! A fixed-size ring of past end-effector poses, for latency compensation.
//!
//! A correction refers to the pose at its image's capture time; [`PoseHistory::at`] looks
//! that pose up (interpolated between the two cycles around the stamp) so that
//! `r* = r(t_image) + delta`. Capacity is a const (a `heapless::Deque`); nothing allocates.

use hal::kinematics::wrap_angle;
use heapless::Deque;
use ipc_types::POSE_DIM;

/// Cycles of history the controller keeps per arm (the config checks the stale timeout fits).
pub const HISTORY_CAPACITY: usize = 1024;

/// Why a pose could not be looked up.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LookupError {
    /// Nothing recorded yet.
    Empty,
    /// The stamp is older than the oldest entry.
    TooOld,
    /// The stamp is later than the newest entry (by more than one cycle's slack).
    InFuture,
}

/// Poses `[x, y, z, rx, ry, rz]` with their stamps, oldest overwritten first.
#[derive(Debug, Clone)]
pub struct PoseHistory<const N: usize> {
    /// `(stamp_ns, pose)`, oldest first.
    entries: Deque<(u64, [f64; POSE_DIM]), N>,
}

impl<const N: usize> Default for PoseHistory<N> {
    fn default() -> Self {
        Self::new()
    }
}

impl<const N: usize> PoseHistory<N> {
    /// An empty history.
    pub const fn new() -> Self {
        Self {
            entries: Deque::new(),
        }
    }

    /// Forgets everything.
    pub fn clear(&mut self) {
        self.entries.clear();
    }

    /// Entries held.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    /// True when nothing is held.
    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Records `pose` at `stamp_ns`. Stamps must not decrease; an older stamp than the newest
    /// entry clears the history first (a clock jump must not mix two time bases).
    pub fn push(&mut self, stamp_ns: u64, pose: [f64; POSE_DIM]) {
        if N == 0 {
            return;
        }
        if self
            .entries
            .back()
            .is_some_and(|(newest, _)| stamp_ns < *newest)
        {
            self.clear();
        }
        if self.entries.is_full() {
            self.entries.pop_front();
        }
        // Not full after the pop: the push cannot fail.
        let _ = self.entries.push_back((stamp_ns, pose));
    }

    /// The `i`-th oldest entry.
    fn get(&self, i: usize) -> Option<(u64, &[f64; POSE_DIM])> {
        self.entries.get(i).map(|(s, p)| (*s, p))
    }

    /// The pose at `stamp_ns`, linearly interpolated between the entries around it (angles
    /// along the short way). A stamp after the newest entry by at most `slack_ns` gives the
    /// newest pose.
    ///
    /// # Errors
    /// [`LookupError`] when the stamp is not covered.
    pub fn at(&self, stamp_ns: u64, slack_ns: u64) -> Result<[f64; POSE_DIM], LookupError> {
        let (oldest, first) = self.get(0).ok_or(LookupError::Empty)?;
        let (newest, last) = self.get(self.len() - 1).ok_or(LookupError::Empty)?;
        if stamp_ns < oldest {
            return Err(LookupError::TooOld);
        }
        if stamp_ns >= newest {
            return if stamp_ns - newest <= slack_ns {
                Ok(*last)
            } else {
                Err(LookupError::InFuture)
            };
        }
        if stamp_ns == oldest {
            return Ok(*first);
        }
        // Binary search for the last entry with stamp <= stamp_ns: O(log N), bounded.
        let (mut lo, mut hi) = (0usize, self.len() - 1);
        while hi - lo > 1 {
            let mid = lo + (hi - lo) / 2;
            match self.get(mid) {
                Some((s, _)) if s <= stamp_ns => lo = mid,
                _ => hi = mid,
            }
        }
        let ((s0, p0), (s1, p1)) = match (self.get(lo), self.get(hi)) {
            (Some(a), Some(b)) => (a, b),
            _ => return Err(LookupError::Empty),
        };
        let span = s1.saturating_sub(s0);
        if span == 0 {
            return Ok(*p1);
        }
        let t = (stamp_ns - s0) as f64 / span as f64;
        let mut out = [0.0; POSE_DIM];
        for k in 0..POSE_DIM {
            out[k] = if k < 3 {
                p0[k] + t * (p1[k] - p0[k])
            } else {
                wrap_angle(p0[k] + t * wrap_angle(p1[k] - p0[k]))
            };
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::f64::consts::PI;

    fn pose(x: f64, rz: f64) -> [f64; POSE_DIM] {
        [x, 0.0, 0.0, PI, 0.0, rz]
    }

    #[test]
    fn interpolates_between_cycles() {
        let mut h = PoseHistory::<8>::new();
        for i in 0..5u64 {
            h.push(i * 1000, pose(i as f64, 0.0));
        }
        let p = h.at(2500, 0).expect("covered");
        assert!((p[0] - 2.5).abs() < 1e-12);
        assert_eq!(h.at(0, 0).expect("oldest")[0], 0.0);
        assert_eq!(h.at(4000, 0).expect("newest")[0], 4.0);
        assert_eq!(h.at(4500, 1000).expect("slack")[0], 4.0);
        assert_eq!(h.at(6000, 1000), Err(LookupError::InFuture));
    }

    #[test]
    fn overwrites_the_oldest_and_refuses_older_stamps() {
        let mut h = PoseHistory::<4>::new();
        assert_eq!(h.at(0, 0), Err(LookupError::Empty));
        for i in 0..10u64 {
            h.push(i * 10, pose(i as f64, 0.0));
        }
        assert_eq!(h.len(), 4);
        assert_eq!(h.at(50, 0), Err(LookupError::TooOld));
        let p = h.at(65, 0).expect("covered");
        assert!((p[0] - 6.5).abs() < 1e-12);
    }

    #[test]
    fn interpolates_angles_across_the_wrap() {
        let mut h = PoseHistory::<4>::new();
        h.push(0, pose(0.0, PI - 0.01));
        h.push(10, pose(0.0, -PI + 0.01));
        let p = h.at(5, 0).expect("covered");
        assert!((wrap_angle(p[5] - PI)).abs() < 1e-12, "{}", p[5]);
    }

    #[test]
    fn a_clock_jump_back_clears() {
        let mut h = PoseHistory::<4>::new();
        h.push(100, pose(1.0, 0.0));
        h.push(50, pose(2.0, 0.0));
        assert_eq!(h.len(), 1);
    }
}
