//! An independent forward kinematics of a URDF, for tests: it shares nothing with
//! `hal::robot` but the XML reader. It reads the joints by name straight from the file, builds
//! plain 4x4 matrices from `xyz`, `rpy` (written out as `Rz * Ry * Rx`) and Rodrigues' formula,
//! and takes the tip in the base frame as `inv(root_T_base) * root_T_tip`, walking each link up
//! to the root.
//!
//! Included by `hal/tests/urdf_chains.rs` and by the launcher's `tests/robot_cli.rs`.

#![allow(dead_code)]

use std::collections::HashMap;

use nalgebra::Isometry3;

pub type M4 = [[f64; 4]; 4];

pub fn mul(a: &M4, b: &M4) -> M4 {
    let mut c = [[0.0; 4]; 4];
    for (i, row) in c.iter_mut().enumerate() {
        for (j, v) in row.iter_mut().enumerate() {
            *v = (0..4).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    c
}

pub fn from_r_p(r: [[f64; 3]; 3], p: [f64; 3]) -> M4 {
    let mut m = [[0.0; 4]; 4];
    for i in 0..3 {
        m[i][..3].copy_from_slice(&r[i]);
        m[i][3] = p[i];
    }
    m[3][3] = 1.0;
    m
}

pub fn mul3(a: [[f64; 3]; 3], b: [[f64; 3]; 3]) -> [[f64; 3]; 3] {
    let mut c = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            c[i][j] = (0..3).map(|k| a[i][k] * b[k][j]).sum();
        }
    }
    c
}

/// URDF rpy: rotations about the fixed x, then y, then z: `Rz(yaw) * Ry(pitch) * Rx(roll)`.
pub fn rpy(r: f64, p: f64, y: f64) -> [[f64; 3]; 3] {
    let rx = [
        [1.0, 0.0, 0.0],
        [0.0, r.cos(), -r.sin()],
        [0.0, r.sin(), r.cos()],
    ];
    let ry = [
        [p.cos(), 0.0, p.sin()],
        [0.0, 1.0, 0.0],
        [-p.sin(), 0.0, p.cos()],
    ];
    let rz = [
        [y.cos(), -y.sin(), 0.0],
        [y.sin(), y.cos(), 0.0],
        [0.0, 0.0, 1.0],
    ];
    mul3(rz, mul3(ry, rx))
}

/// Rodrigues: `I + sin(t) K + (1 - cos(t)) K^2` about the unit vector of `axis`.
pub fn rodrigues(axis: [f64; 3], t: f64) -> [[f64; 3]; 3] {
    let n = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]).sqrt();
    let [x, y, z] = axis.map(|v| v / n);
    let k = [[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]];
    let k2 = mul3(k, k);
    let mut r = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            r[i][j] = f64::from(u8::from(i == j)) + t.sin() * k[i][j] + (1.0 - t.cos()) * k2[i][j];
        }
    }
    r
}

pub fn three(node: Option<roxmltree::Node<'_, '_>>, attr: &str, default: [f64; 3]) -> [f64; 3] {
    match node.and_then(|n| n.attribute(attr)) {
        Some(s) => {
            let v: Vec<f64> = s
                .split_whitespace()
                .map(|x| x.parse().expect("num"))
                .collect();
            [v[0], v[1], v[2]]
        }
        None => default,
    }
}

/// `link` in the root frame: the product of the joint transforms from the root down to it.
pub fn from_root<'a>(
    joints: &HashMap<&'a str, roxmltree::Node<'a, '_>>,
    mut link: &'a str,
    q: &HashMap<String, f64>,
) -> M4 {
    let mut t = from_r_p(rpy(0.0, 0.0, 0.0), [0.0; 3]);
    while let Some(j) = joints.get(link) {
        let el = |tag| j.children().find(|c| c.has_tag_name(tag));
        let xyz = three(el("origin"), "xyz", [0.0; 3]);
        let [r, p, y] = three(el("origin"), "rpy", [0.0; 3]);
        let mut local = from_r_p(rpy(r, p, y), xyz);
        if j.attribute("type") != Some("fixed") {
            let angle = q[j.attribute("name").expect("name")];
            let axis = three(el("axis"), "xyz", [1.0, 0.0, 0.0]);
            local = mul(&local, &from_r_p(rodrigues(axis, angle), [0.0; 3]));
        }
        t = mul(&local, &t);
        link = el("parent")
            .and_then(|p| p.attribute("link"))
            .expect("parent");
    }
    t
}

/// The tip link in the base link's frame at joint positions `q` (by joint name).
pub fn independent_fk(urdf: &str, base: &str, tip: &str, q: &HashMap<String, f64>) -> M4 {
    let doc = roxmltree::Document::parse(urdf).expect("xml");
    let joints: HashMap<&str, roxmltree::Node<'_, '_>> = doc
        .root_element()
        .children()
        .filter(|n| n.has_tag_name("joint"))
        .map(|j| {
            let child = j
                .children()
                .find(|c| c.has_tag_name("child"))
                .expect("child");
            (child.attribute("link").expect("link"), j)
        })
        .collect();
    let b = from_root(&joints, base, q);
    let t = from_root(&joints, tip, q);
    // inv(b) for a rigid transform: R^T, -R^T p.
    let mut binv = [[0.0; 4]; 4];
    for i in 0..3 {
        for j in 0..3 {
            binv[i][j] = b[j][i];
        }
        binv[i][3] = -(0..3).map(|k| b[k][i] * b[k][3]).sum::<f64>();
    }
    binv[3][3] = 1.0;
    mul(&binv, &t)
}

/// Position error (m) and rotation error (rad, as `|R_a - R_b|_F / sqrt(2)`, which equals the
/// angle for small angles and is not ill-conditioned near zero as `acos` of the trace is).
pub fn errors(chain: &Isometry3<f64>, indep: &M4) -> (f64, f64) {
    let p = chain.translation.vector;
    let dp = (0..3)
        .map(|i| (p[i] - indep[i][3]).powi(2))
        .sum::<f64>()
        .sqrt();
    let r = chain.rotation.to_rotation_matrix();
    let mut dr = 0.0;
    for i in 0..3 {
        for j in 0..3 {
            dr += (r[(i, j)] - indep[i][j]).powi(2);
        }
    }
    (dp, (dr / 2.0).sqrt())
}
