//! What a run of the servo benchmark reports: per method the rates, their intervals and the
//! error quantiles over its episodes (JSON), and the same as text lines.

use serde::Serialize;

use crate::criterion::{TOL_DEG, TOL_MM};
use crate::episode::{Episode, NetworkError, SETTLED_S};
use crate::perturbation::{MAX_PERTURBATION_DRAWS, Scenario, SlippedPerturbation};
use crate::slip::beyond_tolerance;
use crate::stats::{Median, Quantiles, quantile, quantiles, wilson};

#[derive(Debug, Serialize)]
pub struct MethodReport {
    pub success_rate: f64,
    pub success_ci95: [f64; 2],
    /// The rate of `fabric_converged` episodes, and its 95% interval: how often the method put
    /// the fabric back as the target image shows it and flat, whether or not the pad had to end
    /// off its target pose to do so.
    pub fabric_success_rate: f64,
    pub fabric_success_ci95: [f64; 2],
    pub final_error_mm: Quantiles,
    pub final_error_deg: Quantiles,
    pub max_height_mm: Quantiles,
    pub time_to_converge_s: Median,
    pub inference_ms: Option<Quantiles>,
    pub final_ssd: Quantiles,
    /// Episodes whose final image is farther from the target image (higher final SSD) than
    /// the oracle's final image in the same episode, when the oracle ran: where the method
    /// settled away from a pose whose image matches the target better, its perception, not
    /// the fabric, decided where it stopped.
    pub final_ssd_above_oracle: Option<usize>,
    /// Final error of each arm against the fabric-consistent pose (see [`Episode`]).
    pub fabric_error_mm: Quantiles,
    pub fabric_error_deg: Quantiles,
    /// Episodes where the slip moved some arm's fabric-consistent pose beyond the tolerance:
    /// restoring the fabric cannot meet the pose criterion there.
    pub slipped_beyond_tolerance: usize,
    /// Of those, the episodes whose perturbation move had already slipped beyond the tolerance
    /// when the servo started (the same episodes for every method: the perturbation runs before
    /// the method does). `1 - slipped_in_perturbation / episodes` bounds the success rate of any
    /// method that restores the fabric.
    pub slipped_in_perturbation: usize,
    /// Episodes whose first perturbation draw slipped beyond the tolerance and was drawn again
    /// (`--slipped-perturbation redraw`; 0 under `keep`).
    pub perturbations_redrawn: usize,
    /// Success over the other episodes, and its 95% interval.
    pub success_rate_without_slip: Option<f64>,
    pub success_ci95_without_slip: [f64; 2],
    /// Medians over the episodes of their network errors.
    #[serde(flatten)]
    pub network: NetworkError,
    pub episodes: Vec<Episode>,
}

#[derive(Debug, Serialize)]
pub struct Report {
    pub episodes: usize,
    pub seed: u64,
    pub scenario: Scenario,
    pub slipped_perturbation: SlippedPerturbation,
    pub latency_ms: f64,
    /// The controller configuration's source and its `gains.cnn_target`.
    pub config: String,
    pub cnn_target: String,
    pub methods: std::collections::BTreeMap<&'static str, MethodReport>,
}

pub fn summarise(episodes: Vec<Episode>, inference_ns: Vec<u64>) -> MethodReport {
    let n = episodes.len();
    let k = episodes.iter().filter(|e| e.converged).count();
    let k_fabric = episodes.iter().filter(|e| e.fabric_converged).count();
    let mm = episodes.iter().flat_map(|e| e.final_error_mm).collect();
    let deg = episodes.iter().flat_map(|e| e.final_error_deg).collect();
    let height = episodes.iter().map(|e| e.max_height_mm).collect();
    let mut times: Vec<f64> = episodes
        .iter()
        .filter_map(|e| e.time_to_converge_s)
        .collect();
    let inference_ms = (!inference_ns.is_empty())
        .then(|| quantiles(inference_ns.iter().map(|v| *v as f64 / 1e6).collect()));
    let network = NetworkError::median(&episodes.iter().map(|e| e.network).collect::<Vec<_>>());
    let slipped = |e: &Episode| beyond_tolerance(&(e.slip_shift_mm, e.slip_shift_deg));
    let n_slip = episodes.iter().filter(|e| slipped(e)).count();
    let n_slip_start = episodes
        .iter()
        .filter(|e| beyond_tolerance(&(e.start_slip_shift_mm, e.start_slip_shift_deg)))
        .count();
    let k_rest = episodes
        .iter()
        .filter(|e| !slipped(e) && e.converged)
        .count();
    MethodReport {
        fabric_error_mm: quantiles(episodes.iter().flat_map(|e| e.fabric_error_mm).collect()),
        fabric_error_deg: quantiles(episodes.iter().flat_map(|e| e.fabric_error_deg).collect()),
        slipped_beyond_tolerance: n_slip,
        slipped_in_perturbation: n_slip_start,
        perturbations_redrawn: episodes.iter().filter(|e| e.perturbation_draw > 0).count(),
        success_rate_without_slip: (n > n_slip).then(|| k_rest as f64 / (n - n_slip) as f64),
        success_ci95_without_slip: wilson(k_rest, n - n_slip),
        network,
        success_rate: k as f64 / n.max(1) as f64,
        success_ci95: wilson(k, n),
        fabric_success_rate: k_fabric as f64 / n.max(1) as f64,
        fabric_success_ci95: wilson(k_fabric, n),
        final_error_mm: quantiles(mm),
        final_error_deg: quantiles(deg),
        max_height_mm: quantiles(height),
        final_ssd: quantiles(episodes.iter().map(|e| e.final_ssd).collect()),
        final_ssd_above_oracle: None,
        time_to_converge_s: Median {
            median: (!times.is_empty()).then(|| quantile(&mut times, 0.5)),
        },
        inference_ms,
        episodes,
    }
}

impl Report {
    /// Fills each method's `final_ssd_above_oracle` when the oracle ran.
    pub fn compare_with_oracle(&mut self) {
        let oracle_ssd: Option<Vec<f64>> = self
            .methods
            .get("oracle")
            .map(|m| m.episodes.iter().map(|e| e.final_ssd).collect());
        if let Some(o) = &oracle_ssd {
            for (name, m) in self.methods.iter_mut() {
                if *name != "oracle" {
                    m.final_ssd_above_oracle = Some(
                        m.episodes
                            .iter()
                            .zip(o)
                            .filter(|(e, o)| e.final_ssd > **o)
                            .count(),
                    );
                }
            }
        }
    }

    /// The report as text: a Markdown table of the methods, then one line per finding.
    pub fn print_text(&self) {
        let report = self;
        println!(
            "| method | success | 95% CI | final mm (median / p95) | final deg (median / p95) | cloth max mm (median / p95) | time to converge s (median) | network error mm / deg (median) | near the target |"
        );
        println!("|---|---|---|---|---|---|---|---|---|");
        for (name, m) in &report.methods {
            println!(
                "| {name} | {:.2} | [{:.2}, {:.2}] | {:.3} / {:.3} | {:.3} / {:.3} | {:.2} / {:.2} | {} | {} | {} |",
                m.success_rate,
                m.success_ci95[0],
                m.success_ci95[1],
                m.final_error_mm.median,
                m.final_error_mm.p95,
                m.final_error_deg.median,
                m.final_error_deg.p95,
                m.max_height_mm.median,
                m.max_height_mm.p95,
                m.time_to_converge_s
                    .median
                    .map_or("-".into(), |t| format!("{t:.2}")),
                match (
                    m.network.perception_error_mm,
                    m.network.perception_error_deg
                ) {
                    (Some(mm), Some(deg)) => format!("{mm:.2} / {deg:.2}"),
                    _ => "-".into(),
                },
                match (
                    m.network.perception_error_near_mm,
                    m.network.perception_error_near_deg
                ) {
                    (Some(mm), Some(deg)) => format!("{mm:.2} / {deg:.2}"),
                    _ => "-".into(),
                }
            );
        }
        for (name, m) in &report.methods {
            if let (Some(bm), Some(bd), Some(jm), Some(jd)) = (
                m.network.settled_bias_mm,
                m.network.settled_bias_deg,
                m.network.settled_jitter_mm,
                m.network.settled_jitter_deg,
            ) {
                println!(
                    "{name}: network error over the last {SETTLED_S} s (worst arm, median over episodes): bias {bm:.3} mm / {bd:.3} deg, jitter (sd over frames) {jm:.3} mm / {jd:.3} deg"
                );
            }
        }
        for (name, m) in &report.methods {
            println!(
                "{name}: {} of {} episodes slipped beyond the tolerance (the fabric-consistent pose of an arm is over {TOL_MM} mm or {TOL_DEG} deg from its target), {} of them in the perturbation move, before the servo started (a method that restores the fabric succeeds in at most {:.2}); success over the others {}; final error against the fabric-consistent pose (median / p95) {:.3} / {:.3} mm, {:.3} / {:.3} deg",
                m.slipped_beyond_tolerance,
                m.episodes.len(),
                m.slipped_in_perturbation,
                1.0 - m.slipped_in_perturbation as f64 / m.episodes.len().max(1) as f64,
                m.success_rate_without_slip.map_or("-".into(), |r| format!(
                    "{r:.2} [{:.2}, {:.2}]",
                    m.success_ci95_without_slip[0], m.success_ci95_without_slip[1]
                )),
                m.fabric_error_mm.median,
                m.fabric_error_mm.p95,
                m.fabric_error_deg.median,
                m.fabric_error_deg.p95,
            );
        }
        if let Some(m) = report.methods.values().next() {
            // The perturbation runs before the method: its draws are the same for every method.
            let n = m.episodes.len();
            let line = match report.slipped_perturbation {
                SlippedPerturbation::Redraw => format!(
                    "in {} of {n} episodes the first move slipped the fabric under a pad beyond the tolerance and was drawn again (--slipped-perturbation redraw): {} draws in all, {} episodes still slipped after {MAX_PERTURBATION_DRAWS}",
                    m.perturbations_redrawn,
                    m.episodes
                        .iter()
                        .map(|e| e.perturbation_draw as usize + 1)
                        .sum::<usize>(),
                    m.slipped_in_perturbation,
                ),
                SlippedPerturbation::Keep => format!(
                    "in {} of {n} episodes the move slipped the fabric under a pad beyond the tolerance and the servo started from there (--slipped-perturbation keep)",
                    m.slipped_in_perturbation,
                ),
            };
            println!("perturbation: {line}");
        }
        for (name, m) in &report.methods {
            let count = |f: fn(&Episode) -> bool| m.episodes.iter().filter(|e| f(e)).count();
            let fabric = count(|e| e.fabric_converged);
            let both = count(|e| e.converged && e.fabric_converged);
            println!(
                "{name}: the fabric put back where the target image has it and flat (the same criterion against each arm's fabric-consistent pose, the paper's task) in {fabric} of {} episodes: {:.2} [{:.2}, {:.2}]; {} met the pose criterion only, {} the fabric criterion only",
                m.episodes.len(),
                m.fabric_success_rate,
                m.fabric_success_ci95[0],
                m.fabric_success_ci95[1],
                count(|e| e.converged) - both,
                fabric - both,
            );
        }
        for (name, m) in &report.methods {
            println!(
                "{name}: final SSD to the target image (median / p95) {:.1} / {:.1}{}",
                m.final_ssd.median,
                m.final_ssd.p95,
                m.final_ssd_above_oracle.map_or(String::new(), |k| format!(
                    "; above the oracle's in {k} of {} episodes",
                    m.episodes.len()
                )),
            );
        }
    }
}
