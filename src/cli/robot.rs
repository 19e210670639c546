//! `vservo robot`: an arm's URDF chain as the controller builds it, for a person at the cell.
//!
//! - `fk`: the tip pose in the base link's frame at given joint positions;
//! - `jacobian`: the 6 x n geometric Jacobian there;
//! - `check`: every arm of a controller configuration: chain, limits, reach, and whether the
//!   configured reference poses are reachable inside the limits with the configured margin.
//!
//! `fk` and `jacobian` evaluate [`hal::robot::Chain`], the same fixed-size chain the hard loop
//! runs; nothing here computes kinematics of its own.

use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::{Args as ClapArgs, Subcommand};
use hal::kinematics::{ArmModel, IkOptions, isometry_to_pose, reference};
use hal::robot::{Chain, ContinuousLimit, LoadOptions, MAX_JOINTS, RobotDescription};
use ipc_types::NUM_JOINTS;
use nalgebra::{Isometry3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rt_controller::config::Config;

#[derive(Debug, Subcommand)]
pub enum Command {
    /// The tip pose in the base link's frame: position (m), quaternion (x y z w, w >= 0) and
    /// the fixed-axis angles R = Rz(rz) Ry(ry) Rx(rx) the project's poses use (rad).
    Fk(ChainArgs),
    /// The 6 x n geometric Jacobian in the base link's frame: rows vx vy vz (m/s) then
    /// wx wy wz (rad/s) of the tip, per rad/s of each joint.
    Jacobian(ChainArgs),
    /// Every arm of a controller configuration: its chain, limits and reach, and the IK of
    /// its reference pose inside the limits with the configured margin. Exits non-zero when
    /// an arm does not load or its reference pose is not reachable.
    Check(CheckArgs),
}

#[derive(Debug, ClapArgs)]
pub struct ChainArgs {
    /// The URDF file.
    #[arg(long)]
    pub urdf: PathBuf,
    /// The link the chain starts at (the frame of the result).
    #[arg(long)]
    pub base: String,
    /// The link the chain ends at.
    #[arg(long)]
    pub tip: String,
    /// Joint positions in chain order, comma-separated (rad, or deg with --deg).
    #[arg(
        long,
        value_delimiter = ',',
        allow_hyphen_values = true,
        num_args = 1..,
        required_unless_present = "joints_file"
    )]
    pub joints: Vec<f64>,
    /// Many joint vectors: a file with one comma-separated vector per line (blank lines and
    /// lines starting with `#` skipped); one result per vector, in order (with --json, one
    /// JSON object per line).
    #[arg(long, conflicts_with = "joints")]
    pub joints_file: Option<PathBuf>,
    /// The joint positions are in degrees.
    #[arg(long)]
    pub deg: bool,
    /// Position limits of a continuous joint on the chain, deg: NAME=LO,HI (repeatable);
    /// a continuous joint has none in URDF.
    #[arg(long = "continuous", value_name = "NAME=LO,HI")]
    pub continuous: Vec<String>,
    /// Print JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

#[derive(Debug, ClapArgs)]
pub struct CheckArgs {
    /// The controller configuration (TOML).
    #[arg(long, default_value = "config/sim.toml")]
    pub config: PathBuf,
}

pub fn run(cmd: Command) -> anyhow::Result<()> {
    match cmd {
        Command::Fk(a) => fk(&a),
        Command::Jacobian(a) => jacobian(&a),
        Command::Check(a) => check(&a),
    }
}

/// Calls `$f::<N>(chain, rest...)` with the description's chain at its own joint count.
macro_rules! with_chain {
    ($desc:expr, $f:ident ( $($arg:expr),* )) => {{
        let d = $desc;
        match d.joints().len() {
            1 => $f::<1>(&d.chain::<1>()? $(, $arg)*),
            2 => $f::<2>(&d.chain::<2>()? $(, $arg)*),
            3 => $f::<3>(&d.chain::<3>()? $(, $arg)*),
            4 => $f::<4>(&d.chain::<4>()? $(, $arg)*),
            5 => $f::<5>(&d.chain::<5>()? $(, $arg)*),
            6 => $f::<6>(&d.chain::<6>()? $(, $arg)*),
            7 => $f::<7>(&d.chain::<7>()? $(, $arg)*),
            n => bail!(
                "{}: the chain from '{}' to '{}' has {n} moving joints; expected 1..={MAX_JOINTS}",
                d.file(),
                d.base_link(),
                d.tip_link()
            ),
        }
    }};
}

/// The description and the joint vectors (rad) of `a`, checked against each other.
fn load(a: &ChainArgs) -> anyhow::Result<(RobotDescription, Vec<Vec<f64>>)> {
    let mut names = Vec::new();
    let mut limits = Vec::new();
    for c in &a.continuous {
        let (name, range) = c
            .split_once('=')
            .with_context(|| format!("--continuous {c:?}: expected NAME=LO,HI (deg)"))?;
        let (lo, hi) = range
            .split_once(',')
            .with_context(|| format!("--continuous {c:?}: expected NAME=LO,HI (deg)"))?;
        let num = |s: &str| {
            s.trim()
                .parse::<f64>()
                .with_context(|| format!("--continuous {c:?}: {s:?} is not a number of degrees"))
        };
        names.push(name.trim().to_owned());
        limits.push((num(lo)?.to_radians(), num(hi)?.to_radians()));
    }
    let continuous: Vec<ContinuousLimit<'_>> = names
        .iter()
        .zip(&limits)
        .map(|(joint, (lower_rad, upper_rad))| ContinuousLimit {
            joint,
            lower_rad: *lower_rad,
            upper_rad: *upper_rad,
        })
        .collect();
    let opts = LoadOptions {
        continuous_limits: &continuous,
        ..LoadOptions::default()
    };
    let desc = RobotDescription::from_file(&a.urdf, &a.base, &a.tip, &opts)?;
    let mut vectors: Vec<(String, Vec<f64>)> = Vec::new();
    match &a.joints_file {
        None => vectors.push(("--joints".to_owned(), a.joints.clone())),
        Some(f) => {
            let text = std::fs::read_to_string(f)
                .with_context(|| format!("--joints-file {}: cannot read", f.display()))?;
            for (n, line) in text.lines().enumerate() {
                let line = line.trim();
                if line.is_empty() || line.starts_with('#') {
                    continue;
                }
                let at = format!("{}:{}", f.display(), n + 1);
                let v = line
                    .split(',')
                    .map(|x| {
                        x.trim().parse::<f64>().with_context(|| {
                            format!("{at}: {x:?} is not a number (expected comma-separated joint positions)")
                        })
                    })
                    .collect::<anyhow::Result<Vec<f64>>>()?;
                vectors.push((at, v));
            }
        }
    }
    let joints = desc.joints();
    let mut out = Vec::with_capacity(vectors.len());
    for (at, v) in vectors {
        let q: Vec<f64> = if a.deg {
            v.iter().map(|x| x.to_radians()).collect()
        } else {
            v
        };
        if q.len() != joints.len() {
            let names: Vec<&str> = joints.iter().map(|j| j.name()).collect();
            bail!(
                "{at}: {} values for the {} moving joints from '{}' to '{}' of {} ({})",
                q.len(),
                joints.len(),
                a.base,
                a.tip,
                desc.file(),
                names.join(", ")
            );
        }
        if let Some(x) = q.iter().find(|x| !x.is_finite()) {
            bail!("{at}: {x} is not a finite joint position");
        }
        for (j, x) in joints.iter().zip(&q) {
            let l = j.limit();
            if !l.contains(*x) {
                eprintln!(
                    "warning: {at}: joint '{}' at {x} rad is outside its limits [{}, {}] rad",
                    j.name(),
                    l.lower_rad,
                    l.upper_rad
                );
            }
        }
        out.push(q);
    }
    Ok((desc, out))
}

/// `{"position_m", "quaternion_xyzw", "rpy_rad"}` of a tip frame.
#[derive(Debug, serde::Serialize)]
struct TipPose {
    position_m: [f64; 3],
    quaternion_xyzw: [f64; 4],
    rpy_rad: [f64; 3],
}

fn tip_pose(t: &Isometry3<f64>) -> TipPose {
    let c = t.rotation.coords;
    // q and -q are the same rotation: print the one with w >= 0.
    let s = if c.w < 0.0 { -1.0 } else { 1.0 };
    TipPose {
        position_m: t.translation.vector.into(),
        quaternion_xyzw: [s * c.x, s * c.y, s * c.z, s * c.w],
        rpy_rad: isometry_to_pose(t).rot_rad,
    }
}

fn fk_of<const N: usize>(chain: &Chain<N>, q: &[f64]) -> anyhow::Result<TipPose> {
    let q: [f64; N] = q.try_into().context("joint count")?;
    Ok(tip_pose(&chain.fk(&q)))
}

fn jacobian_of<const N: usize>(chain: &Chain<N>, q: &[f64]) -> anyhow::Result<Vec<Vec<f64>>> {
    let q: [f64; N] = q.try_into().context("joint count")?;
    let j = chain.jacobian(&q);
    Ok((0..6).map(|r| j.row(r).iter().copied().collect()).collect())
}

fn header(desc: &RobotDescription) -> String {
    let names: Vec<&str> = desc.joints().iter().map(|j| j.name()).collect();
    format!(
        "{}: {} -> {} ({} joints: {})",
        desc.file(),
        desc.base_link(),
        desc.tip_link(),
        names.len(),
        names.join(", ")
    )
}

fn fmt3(v: &[f64]) -> String {
    // `+ 0.0` prints -0 as 0.
    let s: Vec<String> = v.iter().map(|x| format!("{:.9}", x + 0.0)).collect();
    format!("[{}]", s.join(", "))
}

fn fk(a: &ChainArgs) -> anyhow::Result<()> {
    let (desc, vectors) = load(a)?;
    if !a.json {
        println!("{}", header(&desc));
    }
    for q in &vectors {
        let pose = with_chain!(&desc, fk_of(q))?;
        if a.json {
            println!("{}", serde_json::to_string(&pose)?);
            continue;
        }
        if vectors.len() > 1 {
            println!("joints_rad      {}", fmt3(q));
        }
        println!("position_m      {}", fmt3(&pose.position_m));
        println!("quaternion_xyzw {}", fmt3(&pose.quaternion_xyzw));
        println!("rpy_rad         {}", fmt3(&pose.rpy_rad));
        let deg: Vec<f64> = pose.rpy_rad.iter().map(|v| v.to_degrees()).collect();
        println!("rpy_deg         {}", fmt3(&deg));
    }
    Ok(())
}

fn jacobian(a: &ChainArgs) -> anyhow::Result<()> {
    #[derive(serde::Serialize)]
    struct Out {
        rows: usize,
        cols: usize,
        jacobian: Vec<Vec<f64>>,
    }
    let (desc, vectors) = load(a)?;
    if !a.json {
        println!("{}", header(&desc));
    }
    for q in &vectors {
        let rows = with_chain!(&desc, jacobian_of(q))?;
        if a.json {
            let out = Out {
                rows: 6,
                cols: q.len(),
                jacobian: rows,
            };
            println!("{}", serde_json::to_string(&out)?);
            continue;
        }
        if vectors.len() > 1 {
            println!("joints_rad {}", fmt3(q));
        }
        for (name, r) in ["vx", "vy", "vz", "wx", "wy", "wz"].iter().zip(&rows) {
            let s: Vec<String> = r.iter().map(|x| format!("{x:>12.6}")).collect();
            println!("{name} {}", s.join(" "));
        }
    }
    Ok(())
}

/// Largest tip distance from the base origin over `samples` random joint vectors inside the
/// limits, and the bound from the chain's link offsets.
fn reach(model: &ArmModel, samples: usize) -> (f64, f64) {
    let chain = model.chain();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let mut best = 0.0f64;
    for _ in 0..samples {
        let q: [f64; NUM_JOINTS] = core::array::from_fn(|i| {
            let l = chain.limits()[i];
            rng.random_range(l.lower_rad..=l.upper_rad)
        });
        best = best.max(chain.fk(&q).translation.vector.norm());
    }
    let bound: f64 = (0..NUM_JOINTS)
        .filter_map(|i| chain.joint_origin(i))
        .map(|o| o.translation.vector.norm())
        .sum::<f64>()
        + chain.tip_offset().translation.vector.norm();
    (best, bound)
}

fn check(a: &CheckArgs) -> anyhow::Result<()> {
    let config = Config::load(&a.config)?;
    let params = config.params();
    let margin_rad = config.limits.joint_margin_deg.to_radians();
    let mut bad = Vec::new();
    for (i, arm) in config.arms.iter().enumerate() {
        let model = config.arm_model(i);
        let chain = model.chain();
        let source = match (&arm.model, &arm.urdf) {
            (Some(m), _) => format!(
                "built-in model {m:?} ({})",
                hal::kinematics::VS068_URDF_PATH
            ),
            (None, Some(u)) => format!(
                "{} from '{}' to '{}'",
                u.display(),
                arm.base_link.as_deref().unwrap_or_default(),
                arm.tip_link.as_deref().unwrap_or_default()
            ),
            (None, None) => "?".to_owned(),
        };
        println!("arm {} ({}): {source}", arm.name, i);
        let lim = model.limits();
        println!(
            "  joint  axis (own frame)        origin (m)                     limits (deg)          vel (rad/s)"
        );
        for j in 0..NUM_JOINTS {
            let ax: Vector3<f64> = chain
                .joint_axis(j)
                .map(|u| u.into_inner())
                .unwrap_or_default();
            let o = chain
                .joint_origin(j)
                .map(|o| o.translation.vector)
                .unwrap_or_default();
            println!(
                "  J{}     [{:>6.3} {:>6.3} {:>6.3}]  [{:>8.4} {:>8.4} {:>8.4}]  [{:>8.2}, {:>8.2}]  {:>6.2}",
                j + 1,
                ax.x,
                ax.y,
                ax.z,
                o.x,
                o.y,
                o.z,
                lim.pos_min_rad[j].to_degrees(),
                lim.pos_max_rad[j].to_degrees(),
                lim.vel_max_rad_s[j],
            );
        }
        let t = chain.tip_offset().translation.vector;
        println!(
            "  tip offset (tool included): [{:.4} {:.4} {:.4}] m",
            t.x, t.y, t.z
        );
        let (reach_m, bound_m) = reach(model, 20_000);
        println!(
            "  reach: {reach_m:.3} m from the base origin (largest of 20000 random joint vectors), at most {bound_m:.3} m"
        );
        let target = ipc_types::Pose::from_array(params.reference[i]);
        match reachable(model, &target, margin_rad) {
            Some((q, worst)) => {
                let deg: Vec<String> = q.iter().map(|v| format!("{:.2}", v.to_degrees())).collect();
                println!(
                    "  reference pose {:?} m, {:?} rad: reachable at q = [{}] deg, {:.1} deg from the nearest limit (margin {} deg)",
                    target.pos_m,
                    target.rot_rad,
                    deg.join(", "),
                    worst.to_degrees(),
                    config.limits.joint_margin_deg
                );
            }
            None => {
                println!(
                    "  reference pose {:?} m, {:?} rad: NOT reachable inside the limits less the {} deg margin",
                    target.pos_m, target.rot_rad, config.limits.joint_margin_deg
                );
                bad.push(arm.name.clone());
            }
        }
    }
    if !bad.is_empty() {
        bail!(
            "{}: the reference pose of arm(s) {} is not reachable inside the joint limits with margin",
            a.config.display(),
            bad.join(", ")
        );
    }
    println!(
        "{}: every arm loads and reaches its reference pose",
        a.config.display()
    );
    Ok(())
}

/// An IK solution of `target` whose every joint keeps `margin_rad` from its limits, from the
/// cell's seed and then from random seeds; with the smallest distance to a limit.
fn reachable(
    model: &ArmModel,
    target: &ipc_types::Pose,
    margin_rad: f64,
) -> Option<([f64; NUM_JOINTS], f64)> {
    let lim = model.limits();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut seeds = vec![reference::ik_seed(target)];
    for _ in 0..64 {
        seeds.push(core::array::from_fn(|j| {
            rng.random_range(lim.pos_min_rad[j]..=lim.pos_max_rad[j])
        }));
    }
    let mut best: Option<([f64; NUM_JOINTS], f64)> = None;
    for seed in seeds {
        let Ok(q) = model.ik_pose(target, &seed, &IkOptions::default()) else {
            continue;
        };
        let worst = (0..NUM_JOINTS)
            .map(|j| (q[j] - lim.pos_min_rad[j]).min(lim.pos_max_rad[j] - q[j]))
            .fold(f64::INFINITY, f64::min);
        if worst >= margin_rad && best.is_none_or(|(_, w)| worst > w) {
            best = Some((q, worst));
        }
        if best.is_some_and(|(_, w)| w > 10f64.to_radians()) {
            break;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quaternion_is_printed_with_non_negative_w() {
        let t = Isometry3::from_parts(
            nalgebra::Translation3::new(0.1, 0.2, 0.3),
            nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                -0.5, 0.5, 0.5, 0.5,
            )),
        );
        let p = tip_pose(&t);
        assert_eq!(p.quaternion_xyzw, [-0.5, -0.5, -0.5, 0.5]);
        assert_eq!(p.position_m, [0.1, 0.2, 0.3]);
        let json = serde_json::to_string(&p).expect("json");
        assert!(
            json.starts_with("{\"position_m\":[0.1,0.2,0.3],\"quaternion_xyzw\":["),
            "{json}"
        );
        assert!(json.contains("\"rpy_rad\":["), "{json}");
    }
}
