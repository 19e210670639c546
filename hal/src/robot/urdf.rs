//! Reading the serial chain between two links of a URDF: [`RobotDescription`].
//!
//! Start-up code: it allocates freely and reports every problem as a [`UrdfError`] that names
//! the file (and the line, where one element is at fault), the joint or link, the value found
//! and what was expected.
//!
//! What is read: the `<link name>`s and, of every top-level `<joint>`, its name, type, parent
//! and child (to build the link tree and check it is a tree). Only the joints on the path from
//! the base to the tip are read further (`<origin xyz rpy>`, `<axis xyz>`, `<limit>`,
//! `<mimic>`), so a malformed inertia or a gripper's prismatic finger elsewhere in the file
//! does not stop an arm from loading. Visuals, collisions, inertials, transmissions and
//! `<gazebo>` blocks are ignored.

use std::collections::{HashMap, HashSet};
use std::path::Path;

use nalgebra::{Isometry3, Translation3, Unit, UnitQuaternion, Vector3};

use super::MAX_JOINTS;
use super::chain::{Chain, JointLimit};

/// Why a URDF could not give a chain, or why a configured limit was refused.
///
/// Every message names the file; joint- and link-related ones name the joint or link, the
/// value found and what was expected.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum UrdfError {
    /// The file could not be read.
    #[error("{file}: cannot read the URDF: {message}")]
    Io { file: String, message: String },
    /// Not well-formed XML, or the root element is not `<robot>`.
    #[error("{file}: not a URDF: {message}")]
    Xml { file: String, message: String },
    /// A required attribute is absent.
    #[error("{file}:{line}: {element} has no '{attribute}' attribute; expected {expected}")]
    MissingAttribute {
        file: String,
        line: u32,
        element: String,
        attribute: &'static str,
        expected: &'static str,
    },
    /// An attribute that must hold numbers does not.
    #[error("{file}:{line}: {element} {attribute}=\"{value}\"; expected {expected}")]
    Number {
        file: String,
        line: u32,
        element: String,
        attribute: &'static str,
        value: String,
        expected: &'static str,
    },
    /// Two `<link>`s or two `<joint>`s share a name.
    #[error("{file}:{line}: second {element} named '{name}'; expected unique names")]
    Duplicate {
        file: String,
        line: u32,
        element: &'static str,
        name: String,
    },
    /// A joint's parent or child is not a declared `<link>`.
    #[error(
        "{file}:{line}: joint '{joint}' names {role} link '{link}', which the file does not declare"
    )]
    UndeclaredLink {
        file: String,
        line: u32,
        joint: String,
        role: &'static str,
        link: String,
    },
    /// The requested base or tip link is not in the file.
    #[error("{file}: {role} link '{link}' is not in the file (links: {known})")]
    MissingLink {
        file: String,
        role: &'static str,
        link: String,
        known: String,
    },
    /// A link is the child of two joints: the link graph is not a tree.
    #[error(
        "{file}: link '{link}' is the child of joint '{first}' and of joint '{second}'; expected one parent joint per link (a tree)"
    )]
    TwoParents {
        file: String,
        link: String,
        first: String,
        second: String,
    },
    /// Following parents from a link comes back to it: the link graph has a loop.
    #[error(
        "{file}: link '{link}' is its own ancestor (loop through joint '{joint}'); expected a tree"
    )]
    Cycle {
        file: String,
        link: String,
        joint: String,
    },
    /// Base and tip are in different trees of the file: no path joins them.
    #[error(
        "{file}: tip link '{tip}' is not reachable from base link '{base}': they share no ancestor"
    )]
    Unreachable {
        file: String,
        base: String,
        tip: String,
    },
    /// The base sits below a moving joint on the way to the tip (the tip is not downstream of
    /// the base through fixed joints): such a path has no fixed base.
    #[error(
        "{file}: the path from base link '{base}' to tip link '{tip}' climbs the {kind} joint '{joint}' from child to parent; expected only fixed joints between the base and the tip's branch"
    )]
    MovingJointAboveBase {
        file: String,
        base: String,
        tip: String,
        joint: String,
        kind: String,
    },
    /// A joint on the chain is of a type the chain does not model.
    #[error(
        "{file}:{line}: joint '{joint}' on the chain from '{base}' to '{tip}' is {kind}; expected revolute, continuous or fixed"
    )]
    UnsupportedJoint {
        file: String,
        line: u32,
        joint: String,
        kind: String,
        base: String,
        tip: String,
    },
    /// A joint's axis has (near) zero length, so it has no direction.
    #[error(
        "{file}:{line}: joint '{joint}' axis xyz=\"{x:?} {y:?} {z:?}\" has length {norm:e}; expected a non-zero axis"
    )]
    ZeroAxis {
        file: String,
        line: u32,
        joint: String,
        x: f64,
        y: f64,
        z: f64,
        norm: f64,
    },
    /// A revolute joint without `<limit lower upper>`.
    #[error(
        "{file}:{line}: revolute joint '{joint}' has no <limit> {attribute}; expected {attribute}=\"<rad>\""
    )]
    MissingLimit {
        file: String,
        line: u32,
        joint: String,
        attribute: &'static str,
    },
    /// A continuous joint on the chain for which the caller gave no position limits.
    #[error(
        "{file}:{line}: continuous joint '{joint}' has no position limits; expected the configuration to give lower and upper limits for it"
    )]
    ContinuousWithoutLimits {
        file: String,
        line: u32,
        joint: String,
    },
    /// Limits that are not ordered, not finite or not positive where they must be.
    #[error("{file}: joint '{joint}' {what} {value}; expected {expected}")]
    InvalidLimit {
        file: String,
        joint: String,
        what: &'static str,
        value: String,
        expected: &'static str,
    },
    /// A configured limit would widen the file's limit.
    #[error(
        "{file}: joint '{joint}' {bound} limit {requested} would widen the one in force, {current}; expected a limit within it (configuration may only tighten the URDF's limits)"
    )]
    Widened {
        file: String,
        joint: String,
        bound: &'static str,
        current: f64,
        requested: f64,
    },
    /// A configured joint name that the chain does not have.
    #[error("{file}: joint '{joint}' is not {expected} (chain joints: {known})")]
    UnknownJoint {
        file: String,
        joint: String,
        expected: &'static str,
        known: String,
    },
    /// More moving joints between base and tip than [`MAX_JOINTS`].
    #[error(
        "{file}: {found} moving joints from '{base}' to '{tip}' ({joints}); expected at most {max}"
    )]
    TooManyJoints {
        file: String,
        base: String,
        tip: String,
        found: usize,
        max: usize,
        joints: String,
    },
    /// The chain's joint count differs from the one the caller's types are sized for.
    #[error(
        "{file}: {found} moving joints from '{base}' to '{tip}' ({joints}); expected {expected}"
    )]
    JointCount {
        file: String,
        base: String,
        tip: String,
        found: usize,
        expected: usize,
        joints: String,
    },
}

impl crate::Error for UrdfError {
    fn kind(&self) -> crate::ErrorKind {
        crate::ErrorKind::InvalidInput
    }
}

/// How a moving joint on the chain turns.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum JointKind {
    /// `type="revolute"`: position limits from the file.
    Revolute,
    /// `type="continuous"`: position limits from the configuration ([`LoadOptions`]).
    Continuous,
}

/// One moving joint of a [`RobotDescription`].
#[derive(Debug, Clone, PartialEq)]
pub struct JointSpec {
    name: String,
    kind: JointKind,
    origin: Isometry3<f64>,
    axis: Unit<Vector3<f64>>,
    limit: JointLimit,
}

impl JointSpec {
    /// The URDF joint name.
    pub fn name(&self) -> &str {
        &self.name
    }
    /// Revolute or continuous.
    pub fn kind(&self) -> JointKind {
        self.kind
    }
    /// The joint's frame at zero position in the previous moving joint's frame (the base
    /// link's frame for the first), with the fixed joints between them folded in.
    pub fn origin(&self) -> &Isometry3<f64> {
        &self.origin
    }
    /// The unit rotation axis in the joint's own frame (the file's axis, normalised).
    pub fn axis(&self) -> &Unit<Vector3<f64>> {
        &self.axis
    }
    /// The limits now in force.
    pub fn limit(&self) -> &JointLimit {
        &self.limit
    }
}

/// Position limits given by configuration for a continuous joint (the URDF has none).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ContinuousLimit<'a> {
    /// The URDF joint name.
    pub joint: &'a str,
    pub lower_rad: f64,
    pub upper_rad: f64,
}

/// What the caller adds to the file when loading a chain.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoadOptions<'a> {
    /// The tool frame in the tip link's frame; identity for the tip link itself.
    pub tool: Isometry3<f64>,
    /// Position limits of the continuous joints on the chain; each must name one.
    pub continuous_limits: &'a [ContinuousLimit<'a>],
}

impl Default for LoadOptions<'_> {
    fn default() -> Self {
        Self {
            tool: Isometry3::identity(),
            continuous_limits: &[],
        }
    }
}

/// The serial chain between two links of a URDF, as read at start-up.
///
/// Allocating and meant for start-up; [`Self::chain`] turns it into the fixed-size
/// [`Chain`] the hard loop uses.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotDescription {
    file: String,
    robot_name: String,
    base_link: String,
    tip_link: String,
    joints: Vec<JointSpec>,
    tip_offset: Isometry3<f64>,
}

/// One top-level `<joint>` as first read: just enough to build the tree.
struct RawJoint<'a, 'input> {
    node: roxmltree::Node<'a, 'input>,
    name: &'a str,
    kind: &'a str,
    parent: &'a str,
}

impl RobotDescription {
    /// Reads the URDF at `path` (see [`Self::from_urdf`]); messages name `path` as given.
    ///
    /// # Errors
    /// [`UrdfError::Io`] when the file cannot be read, else as [`Self::from_urdf`].
    pub fn from_file(
        path: &Path,
        base_link: &str,
        tip_link: &str,
        opts: &LoadOptions<'_>,
    ) -> Result<Self, UrdfError> {
        let file = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| UrdfError::Io {
            file: file.clone(),
            message: e.to_string(),
        })?;
        Self::from_urdf(&text, &file, base_link, tip_link, opts)
    }

    /// Extracts the chain from `base_link` to `tip_link` of the URDF `text`; `file` names it
    /// in messages.
    ///
    /// Fixed joints on the path are folded into the neighbouring moving joints' origins (or
    /// the tip offset); joints and links off the path are ignored. The base need not be the
    /// file's root, and may hang off the tip's branch through fixed joints (UR's `base` beside
    /// `base_link`): the path climbs from the base to the first common ancestor, which must
    /// take fixed joints only, then descends to the tip. `opts.tool` is appended after the tip.
    ///
    /// # Errors
    /// A [`UrdfError`] for malformed XML or numbers, a missing base or tip link, a link graph
    /// that is not a tree (two parents, a loop), no path, a prismatic, planar, floating or
    /// mimic joint on the path, a zero axis, missing or disordered limits, a continuous joint
    /// without configured limits, a configured limit for a joint that is not a continuous
    /// joint of the chain, or more than [`MAX_JOINTS`] moving joints.
    pub fn from_urdf(
        text: &str,
        file: &str,
        base_link: &str,
        tip_link: &str,
        opts: &LoadOptions<'_>,
    ) -> Result<Self, UrdfError> {
        let f = || file.to_owned();
        let doc = roxmltree::Document::parse(text).map_err(|e| UrdfError::Xml {
            file: f(),
            message: e.to_string(),
        })?;
        let root = doc.root_element();
        if root.tag_name().name() != "robot" {
            return Err(UrdfError::Xml {
                file: f(),
                message: format!(
                    "root element is <{}>, expected <robot>",
                    root.tag_name().name()
                ),
            });
        }
        let line = |n: roxmltree::Node<'_, '_>| doc.text_pos_at(n.range().start).row;
        let robot_name = root.attribute("name").unwrap_or("").to_owned();

        // Links, in file order (for messages), and their set.
        let mut links: Vec<&str> = Vec::new();
        let mut link_set: HashSet<&str> = HashSet::new();
        for n in root.children().filter(|n| n.has_tag_name("link")) {
            let name = required(n, "name", "link", "a link name", file, line(n))?;
            if !link_set.insert(name) {
                return Err(UrdfError::Duplicate {
                    file: f(),
                    line: line(n),
                    element: "link",
                    name: name.to_owned(),
                });
            }
            links.push(name);
        }

        // Joints: name, type, parent, child; each child link's parent joint.
        let mut joints: Vec<RawJoint<'_, '_>> = Vec::new();
        let mut joint_names: HashSet<&str> = HashSet::new();
        let mut parent_of: HashMap<&str, usize> = HashMap::new();
        for n in root.children().filter(|n| n.has_tag_name("joint")) {
            let ln = line(n);
            let name = required(n, "name", "joint", "a joint name", file, ln)?;
            let element = format!("joint '{name}'");
            let kind = required(n, "type", &element, "a joint type", file, ln)?;
            let link_of = |tag: &str, role: &'static str| {
                let el = n.children().find(|c| c.has_tag_name(tag));
                let el_line = el.map_or(ln, line);
                let link = el.and_then(|c| c.attribute("link")).ok_or_else(|| {
                    UrdfError::MissingAttribute {
                        file: f(),
                        line: el_line,
                        element: format!("joint '{name}' <{tag}>"),
                        attribute: "link",
                        expected: "the name of a declared link",
                    }
                })?;
                if link_set.contains(link) {
                    Ok(link)
                } else {
                    Err(UrdfError::UndeclaredLink {
                        file: f(),
                        line: el_line,
                        joint: name.to_owned(),
                        role,
                        link: link.to_owned(),
                    })
                }
            };
            let parent = link_of("parent", "parent")?;
            let child = link_of("child", "child")?;
            if !joint_names.insert(name) {
                return Err(UrdfError::Duplicate {
                    file: f(),
                    line: ln,
                    element: "joint",
                    name: name.to_owned(),
                });
            }
            if let Some(&first) = parent_of.get(child) {
                return Err(UrdfError::TwoParents {
                    file: f(),
                    link: child.to_owned(),
                    first: joints[first].name.to_owned(),
                    second: name.to_owned(),
                });
            }
            parent_of.insert(child, joints.len());
            joints.push(RawJoint {
                node: n,
                name,
                kind,
                parent,
            });
        }

        // A loop anywhere makes "the tree" meaningless, on the path or not. With one parent
        // per link, following parents from any link either ends at a root or loops; a walk
        // longer than the joint count has looped.
        for &start in &links {
            let mut link = start;
            let mut steps = 0;
            while let Some(&j) = parent_of.get(link) {
                link = joints[j].parent;
                steps += 1;
                if link == start || steps > joints.len() {
                    return Err(UrdfError::Cycle {
                        file: f(),
                        link: link.to_owned(),
                        joint: joints[j].name.to_owned(),
                    });
                }
            }
        }

        for (role, link) in [("base", base_link), ("tip", tip_link)] {
            if !link_set.contains(link) {
                return Err(UrdfError::MissingLink {
                    file: f(),
                    role,
                    link: link.to_owned(),
                    known: links.join(", "),
                });
            }
        }

        // The base's ancestors (itself first), then the tip's climb to the first of them.
        let mut base_up: Vec<&str> = vec![base_link];
        let mut link = base_link;
        while let Some(&j) = parent_of.get(link) {
            link = joints[j].parent;
            base_up.push(link);
        }
        let mut down: Vec<usize> = Vec::new();
        link = tip_link;
        let common = loop {
            if let Some(k) = base_up.iter().position(|l| *l == link) {
                break k;
            }
            match parent_of.get(link) {
                Some(&j) => {
                    down.push(j);
                    link = joints[j].parent;
                }
                None => {
                    return Err(UrdfError::Unreachable {
                        file: f(),
                        base: base_link.to_owned(),
                        tip: tip_link.to_owned(),
                    });
                }
            }
        };
        down.reverse();

        // Climb from the base to the common ancestor: fixed joints only, inverted.
        let mut pending = Isometry3::identity();
        for l in &base_up[..common] {
            // Every link below the common ancestor was reached through its parent joint.
            let Some(&ji) = parent_of.get(l) else { break };
            let j = &joints[ji];
            if j.kind != "fixed" {
                return Err(UrdfError::MovingJointAboveBase {
                    file: f(),
                    base: base_link.to_owned(),
                    tip: tip_link.to_owned(),
                    joint: j.name.to_owned(),
                    kind: j.kind.to_owned(),
                });
            }
            // `pending` becomes the common ancestor's frame in the base frame: the inverse of
            // the walk down from it, so each climbed joint's inverse origin goes on the right.
            pending *= origin_of(j, file, &line)?.inverse();
        }

        let mut out: Vec<JointSpec> = Vec::new();
        let mut used_limits = vec![false; opts.continuous_limits.len()];
        for &ji in &down {
            let j = &joints[ji];
            let ln = line(j.node);
            let origin = origin_of(j, file, &line)?;
            let kind = match j.kind {
                "fixed" => {
                    pending *= origin;
                    continue;
                }
                "revolute" => JointKind::Revolute,
                "continuous" => JointKind::Continuous,
                other => {
                    return Err(UrdfError::UnsupportedJoint {
                        file: f(),
                        line: ln,
                        joint: j.name.to_owned(),
                        kind: format!("of type '{other}'"),
                        base: base_link.to_owned(),
                        tip: tip_link.to_owned(),
                    });
                }
            };
            if j.node.children().any(|c| c.has_tag_name("mimic")) {
                return Err(UrdfError::UnsupportedJoint {
                    file: f(),
                    line: ln,
                    joint: j.name.to_owned(),
                    kind: "a mimic joint (driven by another joint)".to_owned(),
                    base: base_link.to_owned(),
                    tip: tip_link.to_owned(),
                });
            }
            let axis = axis_of(j, file, &line)?;
            let limit = limit_of(j, kind, file, &line, opts, &mut used_limits)?;
            out.push(JointSpec {
                name: j.name.to_owned(),
                kind,
                origin: pending * origin,
                axis,
                limit,
            });
            pending = Isometry3::identity();
        }

        if let Some(k) = used_limits.iter().position(|u| !u) {
            return Err(UrdfError::UnknownJoint {
                file: f(),
                joint: opts.continuous_limits[k].joint.to_owned(),
                expected: "a continuous joint on the chain (configured position limits)",
                known: names(&out),
            });
        }
        if out.len() > MAX_JOINTS {
            return Err(UrdfError::TooManyJoints {
                file: f(),
                base: base_link.to_owned(),
                tip: tip_link.to_owned(),
                found: out.len(),
                max: MAX_JOINTS,
                joints: names(&out),
            });
        }
        Ok(Self {
            file: f(),
            robot_name,
            base_link: base_link.to_owned(),
            tip_link: tip_link.to_owned(),
            joints: out,
            tip_offset: pending * opts.tool,
        })
    }

    /// The file as named when loading.
    pub fn file(&self) -> &str {
        &self.file
    }
    /// The `<robot name>`.
    pub fn robot_name(&self) -> &str {
        &self.robot_name
    }
    /// The base link: the frame of [`Chain::fk`] for an identity mounting.
    pub fn base_link(&self) -> &str {
        &self.base_link
    }
    /// The tip link (the tool, if any, is in [`Self::tip_offset`]).
    pub fn tip_link(&self) -> &str {
        &self.tip_link
    }
    /// The moving joints from base to tip, in order.
    pub fn joints(&self) -> &[JointSpec] {
        &self.joints
    }
    /// The tip frame (tool included) in the last moving joint's frame.
    pub fn tip_offset(&self) -> &Isometry3<f64> {
        &self.tip_offset
    }

    /// Tightens joint `joint`'s limits to `[lower_rad, upper_rad]` and, where given, its
    /// velocity limit to `velocity_rad_s`. A joint the file gives no velocity limit takes any.
    ///
    /// # Errors
    /// [`UrdfError::UnknownJoint`] for a name not on the chain, [`UrdfError::InvalidLimit`] for
    /// non-finite, disordered or non-positive values, [`UrdfError::Widened`] for a bound
    /// outside the current one (naming both). Nothing changes on error.
    pub fn tighten(
        &mut self,
        joint: &str,
        lower_rad: f64,
        upper_rad: f64,
        velocity_rad_s: Option<f64>,
    ) -> Result<(), UrdfError> {
        let known = names(&self.joints);
        let file = &self.file;
        let Some(spec) = self.joints.iter_mut().find(|j| j.name == joint) else {
            return Err(UrdfError::UnknownJoint {
                file: file.clone(),
                joint: joint.to_owned(),
                expected: "a moving joint on the chain",
                known,
            });
        };
        check_position_limits(file, joint, lower_rad, upper_rad)?;
        let cur = spec.limit;
        let widened = |bound, current, requested| UrdfError::Widened {
            file: file.clone(),
            joint: joint.to_owned(),
            bound,
            current,
            requested,
        };
        if lower_rad < cur.lower_rad {
            return Err(widened("lower", cur.lower_rad, lower_rad));
        }
        if upper_rad > cur.upper_rad {
            return Err(widened("upper", cur.upper_rad, upper_rad));
        }
        if let Some(v) = velocity_rad_s {
            check_velocity(file, joint, v)?;
            if let Some(c) = cur.velocity_rad_s
                && v > c
            {
                return Err(widened("velocity", c, v));
            }
        }
        spec.limit.lower_rad = lower_rad;
        spec.limit.upper_rad = upper_rad;
        if velocity_rad_s.is_some() {
            spec.limit.velocity_rad_s = velocity_rad_s;
        }
        Ok(())
    }

    /// The fixed-size chain for `N` joints.
    ///
    /// # Errors
    /// [`UrdfError::JointCount`] when the description has another number of moving joints.
    pub fn chain<const N: usize>(&self) -> Result<Chain<N>, UrdfError> {
        if self.joints.len() != N {
            return Err(UrdfError::JointCount {
                file: self.file.clone(),
                base: self.base_link.clone(),
                tip: self.tip_link.clone(),
                found: self.joints.len(),
                expected: N,
                joints: names(&self.joints),
            });
        }
        let j = &self.joints;
        Ok(Chain::from_parts(
            core::array::from_fn(|i| j[i].origin),
            core::array::from_fn(|i| j[i].axis),
            self.tip_offset,
            core::array::from_fn(|i| j[i].limit),
        ))
    }
}

fn names(joints: &[JointSpec]) -> String {
    let v: Vec<&str> = joints.iter().map(|j| j.name.as_str()).collect();
    v.join(", ")
}

fn required<'a>(
    n: roxmltree::Node<'a, '_>,
    attribute: &'static str,
    element: &str,
    expected: &'static str,
    file: &str,
    line: u32,
) -> Result<&'a str, UrdfError> {
    n.attribute(attribute)
        .ok_or_else(|| UrdfError::MissingAttribute {
            file: file.to_owned(),
            line,
            element: element.to_owned(),
            attribute,
            expected,
        })
}

/// The `K` finite numbers of attribute `attribute` of `n`, or `None` when it is absent.
fn numbers<const K: usize>(
    n: roxmltree::Node<'_, '_>,
    attribute: &'static str,
    element: &str,
    expected: &'static str,
    file: &str,
    line: u32,
) -> Result<Option<[f64; K]>, UrdfError> {
    let Some(raw) = n.attribute(attribute) else {
        return Ok(None);
    };
    let bad = || UrdfError::Number {
        file: file.to_owned(),
        line,
        element: element.to_owned(),
        attribute,
        value: raw.to_owned(),
        expected,
    };
    let mut out = [0.0; K];
    let mut it = raw.split_whitespace();
    for v in &mut out {
        let s = it.next().ok_or_else(bad)?;
        *v = s.parse::<f64>().map_err(|_| bad())?;
        if !v.is_finite() {
            return Err(bad());
        }
    }
    if it.next().is_some() {
        return Err(bad());
    }
    Ok(Some(out))
}

/// The joint's `<origin>`: `Translation(xyz) * R(rpy)`, with URDF's fixed-axis
/// roll-pitch-yaw `R = Rz(yaw) * Ry(pitch) * Rx(roll)`; absent parts are zero.
fn origin_of(
    j: &RawJoint<'_, '_>,
    file: &str,
    line: &impl Fn(roxmltree::Node<'_, '_>) -> u32,
) -> Result<Isometry3<f64>, UrdfError> {
    let Some(o) = j.node.children().find(|c| c.has_tag_name("origin")) else {
        return Ok(Isometry3::identity());
    };
    let element = format!("joint '{}' <origin>", j.name);
    let ln = line(o);
    let xyz = numbers::<3>(o, "xyz", &element, "three finite numbers (m)", file, ln)?;
    let rpy = numbers::<3>(o, "rpy", &element, "three finite numbers (rad)", file, ln)?;
    let [x, y, z] = xyz.unwrap_or([0.0; 3]);
    let [r, p, yaw] = rpy.unwrap_or([0.0; 3]);
    // nalgebra's Euler angles are this same convention: roll about x first, then pitch about
    // the fixed y, then yaw about the fixed z.
    Ok(Isometry3::from_parts(
        Translation3::new(x, y, z),
        UnitQuaternion::from_euler_angles(r, p, yaw),
    ))
}

/// Shortest axis accepted: shorter ones are typos (`1e-12` for `1`), not directions.
const MIN_AXIS_NORM: f64 = 1e-9;

/// The joint's `<axis xyz>`, normalised (as KDL's parser does); URDF's default is x.
fn axis_of(
    j: &RawJoint<'_, '_>,
    file: &str,
    line: &impl Fn(roxmltree::Node<'_, '_>) -> u32,
) -> Result<Unit<Vector3<f64>>, UrdfError> {
    let Some(a) = j.node.children().find(|c| c.has_tag_name("axis")) else {
        return Ok(Vector3::x_axis());
    };
    let element = format!("joint '{}' <axis>", j.name);
    let ln = line(a);
    let xyz = numbers::<3>(a, "xyz", &element, "three finite numbers", file, ln)?;
    let [x, y, z] = xyz.unwrap_or([1.0, 0.0, 0.0]);
    let v = Vector3::new(x, y, z);
    let norm = v.norm();
    if norm < MIN_AXIS_NORM {
        return Err(UrdfError::ZeroAxis {
            file: file.to_owned(),
            line: ln,
            joint: j.name.to_owned(),
            x,
            y,
            z,
            norm,
        });
    }
    Ok(Unit::new_normalize(v))
}

fn limit_of(
    j: &RawJoint<'_, '_>,
    kind: JointKind,
    file: &str,
    line: &impl Fn(roxmltree::Node<'_, '_>) -> u32,
    opts: &LoadOptions<'_>,
    used: &mut [bool],
) -> Result<JointLimit, UrdfError> {
    let el = j.node.children().find(|c| c.has_tag_name("limit"));
    let element = format!("joint '{}' <limit>", j.name);
    let ln = el.map_or_else(|| line(j.node), line);
    let one = |attribute: &'static str, expected: &'static str| match el {
        Some(n) => Ok(numbers::<1>(n, attribute, &element, expected, file, ln)?.map(|[v]| v)),
        None => Ok(None),
    };
    let lower = one("lower", "one finite number (rad)")?;
    let upper = one("upper", "one finite number (rad)")?;
    let velocity = one("velocity", "one finite number (rad/s)")?;
    let effort = one("effort", "one finite number (N·m)")?;
    if let Some(v) = velocity {
        check_velocity(file, j.name, v)?;
    }
    if let Some(e) = effort
        && e < 0.0
    {
        return Err(UrdfError::InvalidLimit {
            file: file.to_owned(),
            joint: j.name.to_owned(),
            what: "effort",
            value: e.to_string(),
            expected: "an effort limit >= 0",
        });
    }
    let (lower_rad, upper_rad) = match kind {
        JointKind::Revolute => {
            let missing = |attribute| UrdfError::MissingLimit {
                file: file.to_owned(),
                line: ln,
                joint: j.name.to_owned(),
                attribute,
            };
            (
                lower.ok_or_else(|| missing("lower"))?,
                upper.ok_or_else(|| missing("upper"))?,
            )
        }
        // A continuous joint's <limit lower upper> carries no meaning in URDF (urdfdom ignores
        // them); the configuration must say how far this arm may turn it.
        JointKind::Continuous => {
            let Some(k) = opts
                .continuous_limits
                .iter()
                .position(|c| c.joint == j.name)
            else {
                return Err(UrdfError::ContinuousWithoutLimits {
                    file: file.to_owned(),
                    line: line(j.node),
                    joint: j.name.to_owned(),
                });
            };
            used[k] = true;
            let c = opts.continuous_limits[k];
            (c.lower_rad, c.upper_rad)
        }
    };
    check_position_limits(file, j.name, lower_rad, upper_rad)?;
    Ok(JointLimit {
        lower_rad,
        upper_rad,
        velocity_rad_s: velocity,
        effort_nm: effort,
    })
}

fn check_position_limits(file: &str, joint: &str, lower: f64, upper: f64) -> Result<(), UrdfError> {
    if lower.is_finite() && upper.is_finite() && lower <= upper {
        return Ok(());
    }
    Err(UrdfError::InvalidLimit {
        file: file.to_owned(),
        joint: joint.to_owned(),
        what: "position limits",
        value: format!("[{lower}, {upper}]"),
        expected: "finite lower <= upper (rad)",
    })
}

fn check_velocity(file: &str, joint: &str, v: f64) -> Result<(), UrdfError> {
    if v.is_finite() && v > 0.0 {
        return Ok(());
    }
    Err(UrdfError::InvalidLimit {
        file: file.to_owned(),
        joint: joint.to_owned(),
        what: "velocity limit",
        value: v.to_string(),
        expected: "a finite velocity limit > 0 (rad/s)",
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const FILE: &str = "robots/t.urdf";

    /// A 3-joint arm under `world`, with a fixed joint mid-chain, a prismatic finger off the
    /// chain and a link `beside` the base through a fixed joint. `J2TYPE` and `J2AXIS` are
    /// replaced per test.
    const ARM: &str = r#"<?xml version="1.0"?>
<robot name="t">
  <link name="world"/> <link name="base"/> <link name="l1"/> <link name="l2"/>
  <link name="l3"/> <link name="tip"/> <link name="finger"/> <link name="beside"/>
  <joint name="world_base" type="fixed">
    <parent link="world"/><child link="base"/><origin xyz="0 0 0.1"/>
  </joint>
  <joint name="j1" type="revolute">
    <parent link="base"/><child link="l1"/>
    <origin xyz="0 0 0.2" rpy="0.1 0.2 0.3"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1" upper="1" velocity="2" effort="10"/>
  </joint>
  <joint name="j2" type="J2TYPE">
    <parent link="l1"/><child link="l2"/>
    <origin xyz="0.3 0 0"/>
    <axis xyz="J2AXIS"/>
    <limit lower="-2" upper="2" velocity="3"/>
  </joint>
  <joint name="mid" type="fixed">
    <parent link="l2"/><child link="l3"/>
    <origin xyz="0 0 0.1" rpy="0 1.5707963267948966 0"/>
  </joint>
  <joint name="j3" type="revolute">
    <parent link="l3"/><child link="tip"/>
    <origin xyz="0 0.1 0"/><axis xyz="1 0 0"/><limit lower="-3" upper="3"/>
  </joint>
  <joint name="finger_joint" type="prismatic">
    <parent link="l3"/><child link="finger"/><axis xyz="1 0 0"/><limit lower="0" upper="0.1"/>
  </joint>
  <joint name="beside_joint" type="fixed">
    <parent link="base"/><child link="beside"/><origin rpy="0 0 3.141592653589793"/>
  </joint>
</robot>
"#;

    fn arm(j2_type: &str, j2_axis: &str) -> String {
        ARM.replace("J2TYPE", j2_type).replace("J2AXIS", j2_axis)
    }

    fn load(text: &str, base: &str, tip: &str) -> Result<RobotDescription, UrdfError> {
        RobotDescription::from_urdf(text, FILE, base, tip, &LoadOptions::default())
    }

    /// The error's message names the file and each of `parts`.
    fn assert_names(err: &UrdfError, parts: &[&str]) {
        let msg = err.to_string();
        assert!(msg.contains(FILE), "no file in: {msg}");
        for p in parts {
            assert!(msg.contains(p), "no '{p}' in: {msg}");
        }
    }

    fn close(a: &Isometry3<f64>, b: &Isometry3<f64>) -> bool {
        (a.translation.vector - b.translation.vector).norm() < 1e-14
            && a.rotation.angle_to(&b.rotation) < 1e-14
    }

    #[test]
    fn reads_joints_folds_fixed_and_ignores_branches() {
        let d = load(&arm("revolute", "0 1 0"), "base", "tip").expect("loads");
        assert_eq!(d.robot_name(), "t");
        let names: Vec<&str> = d.joints().iter().map(JointSpec::name).collect();
        assert_eq!(names, ["j1", "j2", "j3"]);
        let rpy = UnitQuaternion::from_euler_angles(0.1, 0.2, 0.3);
        assert!(close(
            d.joints()[0].origin(),
            &Isometry3::from_parts(Translation3::new(0.0, 0.0, 0.2), rpy)
        ));
        // j3's origin carries the fixed "mid" joint before it.
        let mid = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 0.1),
            UnitQuaternion::from_euler_angles(0.0, core::f64::consts::FRAC_PI_2, 0.0),
        );
        assert!(close(
            d.joints()[2].origin(),
            &(mid * Isometry3::translation(0.0, 0.1, 0.0))
        ));
        let l = d.joints()[0].limit();
        assert_eq!(
            (l.lower_rad, l.upper_rad, l.velocity_rad_s, l.effort_nm),
            (-1.0, 1.0, Some(2.0), Some(10.0))
        );
        assert_eq!(d.joints()[2].limit().velocity_rad_s, None);
        assert!(close(d.tip_offset(), &Isometry3::identity()));
    }

    #[test]
    fn base_above_root_and_beside_through_fixed_joints() {
        let text = arm("revolute", "0 1 0");
        let from_base = load(&text, "base", "tip").expect("base");
        let from_world = load(&text, "world", "tip").expect("world");
        let from_beside = load(&text, "beside", "tip").expect("beside");
        let q = [0.3, -0.4, 0.5];
        let t_base = from_base.chain::<3>().expect("3").fk(&q);
        let t_world = from_world.chain::<3>().expect("3").fk(&q);
        let t_beside = from_beside.chain::<3>().expect("3").fk(&q);
        assert!(close(
            &t_world,
            &(Isometry3::translation(0.0, 0.0, 0.1) * t_base)
        ));
        let beside_in_base = Isometry3::rotation(Vector3::new(0.0, 0.0, core::f64::consts::PI));
        assert!(close(&t_beside, &(beside_in_base.inverse() * t_base)));
    }

    #[test]
    fn oblique_axis_is_normalised_and_tool_appended() {
        let tool = Isometry3::translation(0.0, 0.0, 0.05);
        let opts = LoadOptions {
            tool,
            ..LoadOptions::default()
        };
        let d = RobotDescription::from_urdf(&arm("revolute", "0 3 4"), FILE, "base", "tip", &opts)
            .expect("loads");
        let a = d.joints()[1].axis();
        assert!((a.into_inner() - Vector3::new(0.0, 0.6, 0.8)).norm() < 1e-15);
        assert!(close(d.tip_offset(), &tool));
    }

    #[test]
    fn prismatic_planar_floating_on_the_chain_are_refused() {
        for kind in ["prismatic", "planar", "floating", "screw"] {
            let err = load(&arm(kind, "0 1 0"), "base", "tip").expect_err(kind);
            assert!(matches!(err, UrdfError::UnsupportedJoint { .. }), "{err}");
            assert_names(
                &err,
                &["'j2'", kind, "'base'", "'tip'", "expected revolute"],
            );
        }
        // The prismatic finger is fine as long as the chain does not end on it.
        let err = load(&arm("revolute", "0 1 0"), "base", "finger").expect_err("finger");
        assert_names(&err, &["'finger_joint'", "prismatic"]);
    }

    #[test]
    fn mimic_joint_on_the_chain_is_refused() {
        let text = arm("revolute", "0 1 0").replace(
            "<limit lower=\"-2\"",
            "<mimic joint=\"j1\"/><limit lower=\"-2\"",
        );
        let err = load(&text, "base", "tip").expect_err("mimic");
        assert!(matches!(err, UrdfError::UnsupportedJoint { .. }), "{err}");
        assert_names(&err, &["'j2'", "mimic"]);
    }

    #[test]
    fn missing_base_or_tip_link() {
        let text = arm("revolute", "0 1 0");
        let err = load(&text, "base_lnk", "tip").expect_err("base");
        assert!(
            matches!(err, UrdfError::MissingLink { role: "base", .. }),
            "{err}"
        );
        assert_names(&err, &["'base_lnk'", "base link", "world, base"]);
        let err = load(&text, "base", "tool0").expect_err("tip");
        assert!(
            matches!(err, UrdfError::MissingLink { role: "tip", .. }),
            "{err}"
        );
        assert_names(&err, &["'tool0'", "tip link"]);
    }

    #[test]
    fn tip_not_below_base() {
        let text = arm("revolute", "0 1 0");
        // From l2 "to" base would climb j2 and j1 backwards.
        let sub = load(&text, "l2", "tip").expect("l2 to tip is a fine sub-chain");
        assert_eq!(sub.joints().len(), 1);
        let err = load(&text, "tip", "base").expect_err("upwards");
        assert!(
            matches!(err, UrdfError::MovingJointAboveBase { .. }),
            "{err}"
        );
        assert_names(&err, &["'j3'", "revolute", "'tip'", "'base'"]);
        // A second tree in the file: no common ancestor.
        let two_trees = text.replace(
            "<link name=\"beside\"/>",
            "<link name=\"beside\"/><link name=\"island\"/>",
        );
        let err = load(&two_trees, "island", "tip").expect_err("island");
        assert!(matches!(err, UrdfError::Unreachable { .. }), "{err}");
        assert_names(&err, &["'island'", "'tip'", "not reachable"]);
    }

    #[test]
    fn link_with_two_parents_and_loops_are_refused() {
        let two = arm("revolute", "0 1 0").replace(
            "</robot>",
            r#"<joint name="again" type="fixed"><parent link="world"/><child link="l2"/></joint></robot>"#,
        );
        let err = load(&two, "base", "tip").expect_err("two parents");
        assert!(matches!(err, UrdfError::TwoParents { .. }), "{err}");
        assert_names(&err, &["'l2'", "'j2'", "'again'", "one parent"]);
        // world's parent becomes tip: world -> base -> ... -> tip -> world.
        let looped = arm("revolute", "0 1 0").replace(
            "</robot>",
            r#"<joint name="back" type="fixed"><parent link="tip"/><child link="world"/></joint></robot>"#,
        );
        let err = load(&looped, "base", "tip").expect_err("loop");
        assert!(matches!(err, UrdfError::Cycle { .. }), "{err}");
        assert_names(&err, &["its own ancestor", "expected a tree"]);
        let own = arm("revolute", "0 1 0").replace(
            "</robot>",
            r#"<link name="self"/><joint name="selfie" type="fixed"><parent link="self"/><child link="self"/></joint></robot>"#,
        );
        let err = load(&own, "base", "tip").expect_err("self loop");
        assert_names(&err, &["'self'", "'selfie'"]);
    }

    #[test]
    fn continuous_needs_configured_limits() {
        let text = arm("continuous", "0 1 0");
        let err = load(&text, "base", "tip").expect_err("no limits");
        assert!(
            matches!(err, UrdfError::ContinuousWithoutLimits { .. }),
            "{err}"
        );
        assert_names(&err, &["'j2'", "continuous", "lower and upper"]);
        let lim = [ContinuousLimit {
            joint: "j2",
            lower_rad: -4.0,
            upper_rad: 5.0,
        }];
        let opts = LoadOptions {
            continuous_limits: &lim,
            ..LoadOptions::default()
        };
        let d = RobotDescription::from_urdf(&text, FILE, "base", "tip", &opts).expect("limits");
        let j2 = &d.joints()[1];
        assert_eq!(j2.kind(), JointKind::Continuous);
        // Configured positions replace the file's meaningless ones; the velocity stays.
        assert_eq!(
            (
                j2.limit().lower_rad,
                j2.limit().upper_rad,
                j2.limit().velocity_rad_s
            ),
            (-4.0, 5.0, Some(3.0))
        );
        // A configured limit for a joint that is not continuous on the chain is a typo.
        let wrong = [ContinuousLimit {
            joint: "j1",
            ..lim[0]
        }];
        let opts = LoadOptions {
            continuous_limits: &wrong,
            ..LoadOptions::default()
        };
        let err =
            RobotDescription::from_urdf(&arm("revolute", "0 1 0"), FILE, "base", "tip", &opts)
                .expect_err("j1 is revolute");
        assert!(matches!(err, UrdfError::UnknownJoint { .. }), "{err}");
        assert_names(
            &err,
            &["'j1'", "continuous joint on the chain", "j1, j2, j3"],
        );
    }

    #[test]
    fn zero_axis_is_refused() {
        for axis in ["0 0 0", "0 1e-12 0"] {
            let err = load(&arm("revolute", axis), "base", "tip").expect_err(axis);
            assert!(matches!(err, UrdfError::ZeroAxis { .. }), "{err}");
            assert_names(&err, &["'j2'", "non-zero axis", "length"]);
        }
        let err = load(&arm("revolute", "0 0 0"), "base", "tip").expect_err("zero");
        assert_names(&err, &["xyz=\"0.0 0.0 0.0\""]);
    }

    #[test]
    fn malformed_xml_and_numbers() {
        let err = load("<robot><link name=\"a\"></robot>", "a", "a").expect_err("xml");
        assert!(matches!(err, UrdfError::Xml { .. }), "{err}");
        assert_names(&err, &["not a URDF"]);
        let err = load("<sdf/>", "a", "a").expect_err("root");
        assert_names(&err, &["<sdf>", "expected <robot>"]);
        for (axis, value) in [("0 x 1", "0 x 1"), ("0 1", "0 1"), ("0 1 0 0", "0 1 0 0")] {
            let err = load(&arm("revolute", axis), "base", "tip").expect_err(axis);
            assert!(matches!(err, UrdfError::Number { .. }), "{err}");
            assert_names(&err, &["'j2' <axis>", value, "three finite numbers"]);
        }
        let text = arm("revolute", "0 1 0").replace("upper=\"2\"", "upper=\"inf\"");
        let err = load(&text, "base", "tip").expect_err("inf");
        assert_names(
            &err,
            &["'j2' <limit>", "upper=\"inf\"", "one finite number"],
        );
        // The line of the offending element: the axis of j2 is on line 17.
        let err = load(&arm("revolute", "0 x 1"), "base", "tip").expect_err("line");
        assert!(err.to_string().starts_with("robots/t.urdf:17:"), "{err}");
    }

    #[test]
    fn revolute_without_limits_or_with_bad_limits() {
        let text = arm("revolute", "0 1 0").replace("lower=\"-2\" ", "");
        let err = load(&text, "base", "tip").expect_err("no lower");
        assert!(matches!(err, UrdfError::MissingLimit { .. }), "{err}");
        assert_names(&err, &["'j2'", "lower"]);
        let text = arm("revolute", "0 1 0")
            .replace("lower=\"-2\" upper=\"2\"", "lower=\"2\" upper=\"-2\"");
        let err = load(&text, "base", "tip").expect_err("disordered");
        assert!(matches!(err, UrdfError::InvalidLimit { .. }), "{err}");
        assert_names(&err, &["'j2'", "[2, -2]", "lower <= upper"]);
        let text = arm("revolute", "0 1 0").replace("velocity=\"3\"", "velocity=\"-3\"");
        let err = load(&text, "base", "tip").expect_err("velocity");
        assert_names(&err, &["'j2'", "-3", "> 0"]);
    }

    #[test]
    fn tighten_narrows_and_refuses_widening() {
        let mut d = load(&arm("revolute", "0 1 0"), "base", "tip").expect("loads");
        d.tighten("j1", -0.5, 0.75, Some(1.5)).expect("narrower");
        let l = *d.joints()[0].limit();
        assert_eq!(
            (l.lower_rad, l.upper_rad, l.velocity_rad_s),
            (-0.5, 0.75, Some(1.5))
        );
        assert_eq!(d.chain::<3>().expect("3").limits()[0], l);
        // j3 has no velocity limit in the file: any positive one tightens it.
        d.tighten("j3", -3.0, 3.0, Some(9.0))
            .expect("first velocity limit");
        // (lower, upper, velocity, the bound widened, requested, in force)
        let cases = [
            (-0.6, 0.5, None, "lower", "-0.6", "-0.5"),
            (-0.5, 0.8, None, "upper", "0.8", "0.75"),
            (-0.5, 0.5, Some(1.6), "velocity", "1.6", "1.5"),
        ];
        for (lo, hi, v, bound, requested, current) in cases {
            let err = d.tighten("j1", lo, hi, v).expect_err(bound);
            assert!(matches!(err, UrdfError::Widened { .. }), "{err}");
            assert_names(&err, &["'j1'", bound, requested, current, "only tighten"]);
        }
        // Nothing changed on error.
        assert_eq!(*d.joints()[0].limit(), l);
        let err = d.tighten("j1", 0.5, -0.5, None).expect_err("disordered");
        assert!(matches!(err, UrdfError::InvalidLimit { .. }), "{err}");
        let err = d
            .tighten("j1", -0.5, 0.5, Some(0.0))
            .expect_err("zero velocity");
        assert!(matches!(err, UrdfError::InvalidLimit { .. }), "{err}");
        let err = d.tighten("mid", -0.5, 0.5, None).expect_err("fixed joint");
        assert!(matches!(err, UrdfError::UnknownJoint { .. }), "{err}");
        assert_names(&err, &["'mid'", "j1, j2, j3"]);
    }

    #[test]
    fn joint_count_and_maximum() {
        let d = load(&arm("revolute", "0 1 0"), "base", "tip").expect("loads");
        let err = d.chain::<6>().expect_err("3 != 6");
        assert!(
            matches!(
                err,
                UrdfError::JointCount {
                    found: 3,
                    expected: 6,
                    ..
                }
            ),
            "{err}"
        );
        assert_names(&err, &["3 moving joints", "expected 6", "'base'", "'tip'"]);
        // Eight revolute joints in a row.
        let mut text = String::from("<robot name=\"long\"><link name=\"l0\"/>");
        for i in 1..=8 {
            text += &format!(
                "<link name=\"l{i}\"/><joint name=\"q{i}\" type=\"revolute\"><parent link=\"l{}\"/>\
                 <child link=\"l{i}\"/><axis xyz=\"0 0 1\"/><limit lower=\"-1\" upper=\"1\"/></joint>",
                i - 1
            );
        }
        text += "</robot>";
        let err = load(&text, "l0", "l8").expect_err("8 > 7");
        assert!(
            matches!(
                err,
                UrdfError::TooManyJoints {
                    found: 8,
                    max: 7,
                    ..
                }
            ),
            "{err}"
        );
        assert_names(
            &err,
            &["8 moving joints", "at most 7", "'l0'", "'l8'", "q8"],
        );
        assert_eq!(
            load(&text, "l1", "l8").expect("7 fit").joints().len(),
            MAX_JOINTS
        );
    }

    #[test]
    fn duplicate_and_undeclared_names() {
        let text =
            arm("revolute", "0 1 0").replace("<link name=\"beside\"/>", "<link name=\"l1\"/>");
        let err = load(&text, "base", "tip").expect_err("duplicate link");
        assert!(
            matches!(
                err,
                UrdfError::Duplicate {
                    element: "link",
                    ..
                }
            ),
            "{err}"
        );
        assert_names(&err, &["'l1'"]);
        let text =
            arm("revolute", "0 1 0").replace("<child link=\"finger\"/>", "<child link=\"fingr\"/>");
        let err = load(&text, "base", "tip").expect_err("undeclared");
        assert!(matches!(err, UrdfError::UndeclaredLink { .. }), "{err}");
        assert_names(&err, &["'finger_joint'", "'fingr'", "child"]);
    }

    #[test]
    fn from_file_names_the_path() {
        let err = RobotDescription::from_file(
            Path::new("no/such/arm.urdf"),
            "base",
            "tip",
            &LoadOptions::default(),
        )
        .expect_err("absent");
        assert!(matches!(err, UrdfError::Io { .. }), "{err}");
        assert!(err.to_string().contains("no/such/arm.urdf"), "{err}");
    }
}
