//! `vservo robot` against an independent forward kinematics: the shipped VS-068 and three other
//! vendors' 6-DOF arms (public URDFs, `hal/tests/fixtures/`, each naming its source), 1,000
//! random joint vectors inside the limits each, to 1e-9 m and 1e-9 rad; the Jacobian against
//! finite differences of the same independent FK; `check` on the shipped configuration and on
//! one whose reference pose is out of reach.

#[path = "../hal/tests/independent_fk/mod.rs"]
mod independent_fk;

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::Command;

use hal::robot::{LoadOptions, RobotDescription};
use independent_fk::{M4, independent_fk};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

struct Arm {
    name: &'static str,
    urdf: PathBuf,
    base: &'static str,
    tip: &'static str,
}

fn arms() -> Vec<Arm> {
    let f = |p: &str| root().join(p);
    vec![
        Arm {
            name: "vs068",
            urdf: f("hal/robots/vs068.urdf"),
            base: "base_link",
            tip: "flange",
        },
        Arm {
            name: "ur5e",
            urdf: f("hal/tests/fixtures/ur5e.urdf"),
            base: "base",
            tip: "tool0",
        },
        Arm {
            name: "abb irb1200",
            urdf: f("hal/tests/fixtures/abb_irb1200_5_90.urdf"),
            base: "base",
            tip: "tool0",
        },
        Arm {
            name: "kuka kr6r900sixx",
            urdf: f("hal/tests/fixtures/kuka_kr6r900sixx.urdf"),
            base: "base_link",
            tip: "tool0",
        },
    ]
}

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("vservo-robot-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).expect("scratch");
    d
}

fn vservo(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_vservo"))
        .args(args)
        .current_dir(root())
        .output()
        .expect("run vservo")
}

/// Random joint vectors inside the file's limits (the limits are read with hal; the FK under
/// test is the binary's).
fn random_vectors(arm: &Arm, n: usize, seed: u64) -> (Vec<String>, Vec<[f64; 6]>) {
    let d = RobotDescription::from_file(&arm.urdf, arm.base, arm.tip, &LoadOptions::default())
        .expect("loads");
    let names: Vec<String> = d.joints().iter().map(|j| j.name().to_owned()).collect();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let q = (0..n)
        .map(|_| {
            core::array::from_fn(|i| {
                let l = d.joints()[i].limit();
                rng.random_range(l.lower_rad..=l.upper_rad)
            })
        })
        .collect();
    (names, q)
}

fn write_vectors(path: &Path, q: &[[f64; 6]]) {
    // `{:?}` of an f64 is its shortest round-trip form: the binary reads back the same bits.
    let text: String = q
        .iter()
        .map(|v| {
            let s: Vec<String> = v.iter().map(|x| format!("{x:?}")).collect();
            s.join(",") + "\n"
        })
        .collect();
    std::fs::write(path, text).expect("write joints");
}

fn json_lines(out: &std::process::Output) -> Vec<serde_json::Value> {
    assert!(
        out.status.success(),
        "vservo failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{e}: {l}")))
        .collect()
}

fn arr(v: &serde_json::Value, key: &str) -> Vec<f64> {
    v[key]
        .as_array()
        .unwrap_or_else(|| panic!("{key} in {v}"))
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

/// The rotation matrix of a unit quaternion (x, y, z, w).
fn quat_matrix(q: &[f64]) -> [[f64; 3]; 3] {
    let (x, y, z, w) = (q[0], q[1], q[2], q[3]);
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - z * w),
            2.0 * (x * z + y * w),
        ],
        [
            2.0 * (x * y + z * w),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - x * w),
        ],
        [
            2.0 * (x * z - y * w),
            2.0 * (y * z + x * w),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ]
}

/// Position error and rotation error (`|R_a - R_b|_F / sqrt(2)`) of a printed pose.
fn pose_errors(pos: &[f64], rot: &[[f64; 3]; 3], indep: &M4) -> (f64, f64) {
    let dp = (0..3)
        .map(|i| (pos[i] - indep[i][3]).powi(2))
        .sum::<f64>()
        .sqrt();
    let mut dr = 0.0;
    for i in 0..3 {
        for j in 0..3 {
            dr += (rot[i][j] - indep[i][j]).powi(2);
        }
    }
    (dp, (dr / 2.0).sqrt())
}

/// `vservo robot VERB --json` of `arm` on the joint vectors in `file`.
fn batch(arm: &Arm, verb: &str, file: &Path) -> std::process::Output {
    vservo(&[
        "robot",
        verb,
        "--urdf",
        arm.urdf.to_str().expect("utf-8"),
        "--base",
        arm.base,
        "--tip",
        arm.tip,
        "--joints-file",
        file.to_str().expect("utf-8"),
        "--json",
    ])
}

fn by_name(names: &[String], q: &[f64; 6]) -> HashMap<String, f64> {
    names.iter().cloned().zip(q.iter().copied()).collect()
}

#[test]
fn fk_agrees_with_an_independent_fk_on_four_arms() {
    let d = scratch("fk");
    for (k, arm) in arms().iter().enumerate() {
        let (names, qs) = random_vectors(arm, 1000, 24 + k as u64);
        let file = d.join(format!("q{k}.csv"));
        write_vectors(&file, &qs);
        let urdf_text = std::fs::read_to_string(&arm.urdf).expect("urdf");
        let out = batch(arm, "fk", &file);
        let poses = json_lines(&out);
        assert_eq!(poses.len(), qs.len(), "{}: one pose per vector", arm.name);
        let (mut wp, mut wq, mut wr) = (0.0f64, 0.0f64, 0.0f64);
        for (q, pose) in qs.iter().zip(&poses) {
            let indep = independent_fk(&urdf_text, arm.base, arm.tip, &by_name(&names, q));
            let quat = arr(pose, "quaternion_xyzw");
            assert!(quat[3] >= 0.0, "w >= 0: {pose}");
            let (dp, dq) = pose_errors(&arr(pose, "position_m"), &quat_matrix(&quat), &indep);
            // The fixed-axis angles describe the same rotation: R = Rz(rz) Ry(ry) Rx(rx).
            let rpy = arr(pose, "rpy_rad");
            let r = independent_fk::rpy(rpy[0], rpy[1], rpy[2]);
            let (_, dr) = pose_errors(&arr(pose, "position_m"), &r, &indep);
            assert!(
                dp < 1e-9 && dq < 1e-9 && dr < 1e-9,
                "{}: {dp} m, {dq} rad (quaternion), {dr} rad (rpy) at {q:?}",
                arm.name
            );
            wp = wp.max(dp);
            wq = wq.max(dq);
            wr = wr.max(dr);
        }
        println!(
            "{}: worst {wp:.1e} m, {wq:.1e} rad (quaternion), {wr:.1e} rad (rpy) over {} vectors",
            arm.name,
            qs.len()
        );
    }
}

#[test]
fn jacobian_matches_finite_differences_of_the_independent_fk() {
    let d = scratch("jacobian");
    for (k, arm) in arms().iter().enumerate() {
        let (names, qs) = random_vectors(arm, 20, 240 + k as u64);
        let file = d.join(format!("q{k}.csv"));
        write_vectors(&file, &qs);
        let urdf_text = std::fs::read_to_string(&arm.urdf).expect("urdf");
        let out = batch(arm, "jacobian", &file);
        let js = json_lines(&out);
        assert_eq!(js.len(), qs.len());
        for (q, j) in qs.iter().zip(&js) {
            assert_eq!((j["rows"].as_u64(), j["cols"].as_u64()), (Some(6), Some(6)));
            let rows: Vec<Vec<f64>> = j["jacobian"]
                .as_array()
                .expect("rows")
                .iter()
                .map(|r| {
                    r.as_array()
                        .expect("row")
                        .iter()
                        .map(|x| x.as_f64().expect("num"))
                        .collect()
                })
                .collect();
            let h = 1e-6;
            for c in 0..6 {
                let (mut qp, mut qm) = (*q, *q);
                qp[c] += h;
                qm[c] -= h;
                let tp = independent_fk(&urdf_text, arm.base, arm.tip, &by_name(&names, &qp));
                let tm = independent_fk(&urdf_text, arm.base, arm.tip, &by_name(&names, &qm));
                for r in 0..3 {
                    let v = (tp[r][3] - tm[r][3]) / (2.0 * h);
                    assert!((rows[r][c] - v).abs() < 1e-6, "{} v{r} col {c}", arm.name);
                }
                // Angular velocity from dR R^T (skew part), central differences.
                let mut w = [[0.0; 3]; 3];
                let t0 = independent_fk(&urdf_text, arm.base, arm.tip, &by_name(&names, q));
                for a in 0..3 {
                    for b in 0..3 {
                        w[a][b] = (0..3)
                            .map(|k| (tp[a][k] - tm[a][k]) / (2.0 * h) * t0[b][k])
                            .sum();
                    }
                }
                let omega = [w[2][1], w[0][2], w[1][0]];
                for r in 0..3 {
                    assert!(
                        (rows[r + 3][c] - omega[r]).abs() < 1e-6,
                        "{} w{r} col {c}: {} vs {}",
                        arm.name,
                        rows[r + 3][c],
                        omega[r]
                    );
                }
            }
        }
    }
}

#[test]
fn fk_refuses_a_wrong_joint_count_and_prints_text() {
    let urdf = root().join("hal/robots/vs068.urdf");
    let u = urdf.to_str().expect("utf-8");
    let out = vservo(&[
        "robot",
        "fk",
        "--urdf",
        u,
        "--base",
        "base_link",
        "--tip",
        "flange",
        "--joints",
        "0,0,0",
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("3 values for the 6 moving joints") && err.contains("joint_1, joint_2"),
        "{err}"
    );
    let out = vservo(&[
        "robot",
        "fk",
        "--urdf",
        u,
        "--base",
        "base_link",
        "--tip",
        "flange",
        "--deg",
        "--joints",
        "0,0,0,0,0,0",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    // The candle: DENSO's flange 0.395 + 0.340 + 0.340 + 0.080 m above the base, 10 mm forward.
    assert!(
        text.contains("position_m      [0.010000000, 0.000000000, 1.155000000]"),
        "{text}"
    );
    assert!(
        text.contains("rpy_rad         [0.000000000, 0.000000000, 0.000000000]"),
        "{text}"
    );
}

#[test]
fn check_passes_the_shipped_config_and_fails_an_unreachable_reference() {
    let out = vservo(&["robot", "check", "--config", "config/sim.toml"]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{text}{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        text.contains("arm A (0): built-in model \"vs068\""),
        "{text}"
    );
    assert!(text.contains("reachable at q = ["), "{text}");
    assert!(
        text.contains("every arm loads and reaches its reference pose"),
        "{text}"
    );
    // Arm B's reference 1.5 m out: beyond the arm's reach.
    let shipped = std::fs::read_to_string(root().join("config/sim.toml")).expect("config");
    let marker = "name = \"B\"\nmodel = \"vs068\"\n";
    assert!(shipped.contains(marker));
    let far = shipped.replacen(
        marker,
        &format!(
            "{marker}reference_pose = {{ pos_mm = [1500.0, 0.0, 300.0], rot_deg = [180.0, 0.0, -180.0] }}\n"
        ),
        1,
    );
    let d = scratch("check");
    let file = d.join("far.toml");
    std::fs::write(&file, far).expect("write");
    let out = vservo(&["robot", "check", "--config", file.to_str().expect("utf-8")]);
    assert!(!out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(text.contains("NOT reachable"), "{text}");
    assert!(err.contains("arm(s) B is not reachable"), "{err}");
}
