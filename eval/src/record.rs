//! `--record`: a method's closed-loop captures written as a training set (`vservo-collect-v1`,
//! labels from the simulator's truth): the states the network meets in closed loop, which the
//! collector's random moves need not cover (DAgger's idea).

use sim_hal::camera::{Camera, CameraParams};
use sim_hal::collect::{DatasetWriter, StoredImage};

use crate::criterion::WINDOW_S;
use crate::episode::{Episode, RECORD_AT_S, STORED_SIDE_PX};
use crate::perturbation::Scenario;

/// Writes `--record`'s captures of `episodes` (taken out of them) into `dir`, one data-set
/// episode per servo episode.
pub fn write_record(
    dir: &std::path::Path,
    seed: u64,
    scenario: Scenario,
    episodes: &mut [Episode],
) -> anyhow::Result<()> {
    let camera = CameraParams::default();
    let stored = StoredImage::new(&Camera::new(camera.clone())?, STORED_SIDE_PX);
    let mut w = DatasetWriter::create(dir, &stored)?;
    for (i, e) in episodes.iter_mut().enumerate() {
        let captures = std::mem::take(&mut e.captures);
        w.write_episode(
            &sim_hal::collect::Episode {
                index: i,
                captures,
                returned_max_height_m: 0.0,
                simulated_s: WINDOW_S,
            },
            usize::MAX,
        )?;
    }
    let meta = match serde_json::json!({
        "source": "vservo bench servo --record: per episode the flat target capture, then the closed loop's state at record_at_s of the servo run",
        "seed": seed,
        "scenario": format!("{scenario:?}"),
        "record_at_s": RECORD_AT_S,
    }) {
        serde_json::Value::Object(m) => m,
        _ => serde_json::Map::new(),
    };
    let pairs = w.finish(&camera, meta)?;
    eprintln!("bench servo: recorded {pairs} pairs into {}", dir.display());
    Ok(())
}
