//! The perception core, sans I/O: robot states, camera frames and operator commands in;
//! pose corrections, IBVS features and command replies out.
//!
//! [`Node`] owns everything perception keeps between messages: the model and its cached target,
//! the history of robot states that frames are matched against, the newest frame, and the IBVS
//! feature detector. It never touches a socket, a file or a clock: the caller passes the time
//! (`now_ns`, any monotonic nanosecond clock) and moves the bytes. Two drivers run it:
//! - the `perception` process (`perception run`), around iceoryx2 (`crate::ipc`);
//! - the lockstep benchmark (`vservo bench servo`), which renders the simulated camera into the
//!   same [`FrameHeader`] + Mono8 payload and feeds the controller's published [`RobotState`]s.
//!
//! # The stamp matching rule
//! A correction refers to the pose at its image's capture time: a frame is matched to the kept
//! robot state whose `stamp_ns` is nearest the frame's `stamp_ns`, within
//! [`NodeConfig::match_slack_ns`]; the model sees that state's poses and wrenches, and the
//! correction carries the frame's capture stamp, so the controller can set
//! `r* = r(t_image) + delta` from its own pose history. A frame that matches no state gives no
//! correction (counted in [`NodeStats::unused_frames`]).
//!
//! # What goes out
//! - A correction for every new frame that matches a state: valid when a model with a target
//!   ran and gave a finite output; invalid otherwise (no model, no target, non-finite output), so
//!   the controller sees perception alive but nothing to servo on.
//! - A repeated frame (a capture stamp not newer than the last one: a frozen camera) gives
//!   nothing, so the controller's corrections go stale as they should.
//! - IBVS features ([`Node::features`]) of the newest frame, on request, after the correction:
//!   they need neither a model nor a robot state.
//!
//! # The frame stays where it is
//! The core keeps no copy of a frame. [`Node::on_frame`] runs the model on the pixels it is
//! given (in the `perception` process: the camera's shared-memory sample, in place), and the
//! driver keeps the newest frame it handed in (the process holds that sample until the next
//! one) for the two uses that come after: [`Node::features`] and a target capture
//! ([`Node::on_command`]). Both take the frame back with its header and use it only if it is
//! the frame the core took last (same sequence number, capture stamp and size).

use std::collections::VecDeque;
use std::time::Instant;

use ipc_types::{
    CNN_ARMS, CommandKind, CommandReply, Encoding, FrameHeader, ImageFeatures, MAX_ARMS,
    OperatorCommand, PoseCorrection, RejectReason, RobotState,
};

use crate::features::{FeatureParams, PadDetector};
use crate::model::{Definet, LoadOptions, ModelError};
use crate::preprocess::Frame;

/// The core's tunables.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NodeConfig {
    /// Robot states kept to match frames against (256: a quarter second at 1 kHz).
    pub history: usize,
    /// A frame further than this from every kept state is not used, ns.
    pub match_slack_ns: u64,
    /// No robot state for this long means the controller is gone: the history is dropped, ns.
    pub controller_stale_ns: u64,
}

impl Default for NodeConfig {
    fn default() -> Self {
        Self {
            history: 256,
            match_slack_ns: 20_000_000,
            controller_stale_ns: 100_000_000,
        }
    }
}

/// Why a frame was refused.
#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    #[error(
        "frame {seq}: {width}x{height}, stride {stride}, encoding {encoding}, {len} bytes is not a tight Mono8 frame"
    )]
    Malformed {
        seq: u64,
        width: u32,
        height: u32,
        stride: u32,
        encoding: u32,
        len: usize,
    },
    #[error("frame {seq}: {source}")]
    Model {
        seq: u64,
        #[source]
        source: ModelError,
    },
}

/// A change of the controller's liveness as the core sees it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Liveness {
    /// Robot states started (or started again) to arrive.
    Arrived,
    /// No robot state for [`NodeConfig::controller_stale_ns`]: the history was dropped.
    Stale,
}

/// What the core has done so far.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct NodeStats {
    /// Corrections returned by [`Node::on_frame`], valid or not.
    pub corrections: u64,
    /// Of those, invalid ones.
    pub invalid: u64,
    /// Frames refused ([`FrameError`]).
    pub rejected_frames: u64,
    /// Frames repeated (not newer than the last) or without a matching robot state.
    pub unused_frames: u64,
    /// Frames whose IBVS features were asked for.
    pub feature_frames: u64,
    /// Per arm, frames in which its feature was found.
    pub features_found: [u64; MAX_ARMS],
}

/// The captured target as the core holds it (for a driver that keeps it across restarts).
#[derive(Debug, Clone, Copy)]
pub struct TargetView<'a> {
    pub width: usize,
    pub height: usize,
    pub pixels: &'a [u8],
    /// The wrench at the capture, arm A then B, `[fx, fy, fz, tx, ty, tz]`.
    pub forces: &'a [[f64; 6]; MAX_ARMS],
}

/// The perception core (see the module docs).
#[derive(Debug)]
pub struct Node {
    config: NodeConfig,
    model: Option<Box<Definet>>,
    detector: PadDetector,
    history: VecDeque<RobotState>,
    last_state_ns: Option<u64>,
    controller_alive: bool,
    /// The largest frame taken.
    max_frame_bytes: usize,
    /// The newest frame taken, its size (none: no frame yet).
    frame_size: Option<(usize, usize)>,
    frame_stamp_ns: Option<u64>,
    frame_seq: u64,
    /// The newest frame's features have not been asked for yet.
    features_due: bool,
    target: Vec<u8>,
    target_size: (usize, usize),
    target_forces: [[f64; 6]; MAX_ARMS],
    seq: u64,
    feature_seq: u64,
    stats: NodeStats,
}

impl Node {
    /// A core around `model` (`None`: invalid corrections only, IBVS features still found).
    /// Takes frames up to `max_frame_bytes`.
    pub fn new(model: Option<Definet>, config: NodeConfig, max_frame_bytes: usize) -> Self {
        Self {
            config,
            model: model.map(Box::new),
            detector: PadDetector::new(FeatureParams::default()),
            history: VecDeque::with_capacity(config.history),
            last_state_ns: None,
            controller_alive: false,
            max_frame_bytes,
            frame_size: None,
            frame_stamp_ns: None,
            frame_seq: 0,
            features_due: false,
            target: Vec::new(),
            target_size: (0, 0),
            target_forces: [[0.0; 6]; MAX_ARMS],
            seq: 0,
            feature_seq: 0,
            stats: NodeStats::default(),
        }
    }

    /// A core around the model in `dir` (`encoder.onnx`, `head.onnx`), loaded with `options`.
    ///
    /// # Errors
    /// The model's refusal to load ([`ModelError`]).
    pub fn load(
        dir: &std::path::Path,
        options: &LoadOptions,
        config: NodeConfig,
        max_frame_bytes: usize,
    ) -> Result<Self, ModelError> {
        Ok(Self::new(
            Some(Definet::load(dir, options)?),
            config,
            max_frame_bytes,
        ))
    }

    /// The model, if one was given.
    pub fn model(&self) -> Option<&Definet> {
        self.model.as_deref()
    }

    /// What the core has done so far.
    pub fn stats(&self) -> &NodeStats {
        &self.stats
    }

    /// Whether robot states are arriving.
    pub fn controller_alive(&self) -> bool {
        self.controller_alive
    }

    /// Forgets the robot states and frames seen so far (a new run whose clock may start over);
    /// the model and its target stay.
    pub fn reset(&mut self) {
        self.history.clear();
        self.last_state_ns = None;
        self.controller_alive = false;
        self.frame_size = None;
        self.frame_stamp_ns = None;
        self.features_due = false;
    }

    /// Keeps a robot state (they arrive oldest first) received at `now_ns`.
    pub fn on_state(&mut self, state: &RobotState, now_ns: u64) -> Option<Liveness> {
        if self.history.len() >= self.config.history.max(1) {
            self.history.pop_front();
        }
        self.history.push_back(*state);
        self.last_state_ns = Some(now_ns);
        (!std::mem::replace(&mut self.controller_alive, true)).then_some(Liveness::Arrived)
    }

    /// Checks the controller's liveness at `now_ns` (call once per driver iteration).
    pub fn poll(&mut self, now_ns: u64) -> Option<Liveness> {
        let stale = self
            .last_state_ns
            .is_some_and(|t| now_ns.saturating_sub(t) > self.config.controller_stale_ns);
        if self.controller_alive && stale {
            self.controller_alive = false;
            self.history.clear();
            return Some(Liveness::Stale);
        }
        None
    }

    /// The kept state nearest `stamp_ns` within the match slack.
    fn state_at(&self, stamp_ns: u64) -> Option<&RobotState> {
        self.history
            .iter()
            .min_by_key(|s| s.stamp_ns.abs_diff(stamp_ns))
            .filter(|s| s.stamp_ns.abs_diff(stamp_ns) <= self.config.match_slack_ns)
    }

    /// A camera frame: `header` and its Mono8 payload, read in place. Returns the correction to
    /// publish, or `None` for a repeated frame or one that matches no robot state. A frame newer
    /// than the last becomes the newest ([`Self::newest_frame`]): the driver keeps it for a
    /// target capture and [`Self::features`].
    ///
    /// `correction.publish_stamp_ns` is the newest robot state's stamp (the controller's "now"
    /// as far as perception knows); a driver that models a transport delay overwrites it.
    ///
    /// # Errors
    /// [`FrameError::Malformed`] for a frame that is not tight Mono8 (not kept);
    /// [`FrameError::Model`] when the model refuses it (its size, or a tract failure).
    pub fn on_frame(
        &mut self,
        header: &FrameHeader,
        pixels: &[u8],
    ) -> Result<Option<PoseCorrection>, FrameError> {
        let r = self.frame_inner(header, pixels);
        match &r {
            Ok(Some(c)) => {
                self.stats.corrections += 1;
                if c.valid == 0 {
                    self.stats.invalid += 1;
                }
            }
            Ok(None) => self.stats.unused_frames += 1,
            Err(_) => self.stats.rejected_frames += 1,
        }
        r
    }

    fn frame_inner(
        &mut self,
        header: &FrameHeader,
        pixels: &[u8],
    ) -> Result<Option<PoseCorrection>, FrameError> {
        let well_formed = Encoding::from_code(header.encoding) == Some(Encoding::Mono8)
            && header.stride == header.width
            && header.payload_len() == pixels.len()
            && pixels.len() <= self.max_frame_bytes;
        if !well_formed {
            return Err(FrameError::Malformed {
                seq: header.seq,
                width: header.width,
                height: header.height,
                stride: header.stride,
                encoding: header.encoding,
                len: pixels.len(),
            });
        }
        if self.frame_stamp_ns.is_some_and(|t| header.stamp_ns <= t) {
            return Ok(None);
        }
        self.frame_stamp_ns = Some(header.stamp_ns);
        self.frame_size = Some((header.width as usize, header.height as usize));
        self.frame_seq = header.seq;
        self.features_due = true;
        let Some(state) = self.state_at(header.stamp_ns).copied() else {
            return Ok(None);
        };
        let mut c = PoseCorrection::new(self.seq);
        c.image_seq = header.seq;
        c.image_stamp_ns = header.stamp_ns;
        c.publish_stamp_ns = self.history.back().map_or(state.stamp_ns, |s| s.stamp_ns);
        // The network estimates the DEFINET cell's two arms: on a cell of another arm count
        // (the controller's state says) its corrections stay invalid.
        let cell_fits = usize::from(state.arm_count) == CNN_ARMS;
        if let Some(m) = self
            .model
            .as_deref_mut()
            .filter(|m| m.has_target() && cell_fits)
        {
            let t0 = Instant::now();
            // The model was trained on what the controller publishes: each flange pose in its
            // arm's base frame and each F/T reading in its sensor frame.
            let poses = state.arms.map(|a| a.ee_pose.to_array());
            let forces = state.arms.map(|a| a.wrench.to_array());
            let frame = Frame::new(header.width as usize, header.height as usize, pixels);
            let out = m
                .infer(&frame, &poses, &forces)
                .map_err(|source| FrameError::Model {
                    seq: header.seq,
                    source,
                })?;
            c.inference_ns = t0.elapsed().as_nanos() as u64;
            c.model_id = m.model_id();
            if out.is_valid() {
                c.delta = out.delta;
                c.valid = c.delta.iter().flatten().all(|v| v.is_finite()) as u8;
            }
        }
        self.seq += 1;
        Ok(Some(c))
    }

    /// The sequence number and capture stamp of the newest frame taken, if any.
    pub fn newest_frame(&self) -> Option<(u64, u64)> {
        self.frame_stamp_ns.map(|t| (self.frame_seq, t))
    }

    /// Whether `header` and `pixels` are the newest frame taken.
    fn is_newest(&self, header: &FrameHeader, pixels: &[u8]) -> Option<(usize, usize)> {
        let (w, h) = self.frame_size?;
        (self.newest_frame() == Some((header.seq, header.stamp_ns))
            && (header.width as usize, header.height as usize) == (w, h)
            && pixels.len() == w * h)
            .then_some((w, h))
    }

    /// The IBVS features of the newest frame, once per frame: `header` and `pixels` are that
    /// frame as the driver kept it (`None` when it has been asked for already, or when what is
    /// given is not the newest frame taken). Each arm's disc centroid, `perception::features`.
    pub fn features(&mut self, header: &FrameHeader, pixels: &[u8]) -> Option<ImageFeatures> {
        let (w, h) = self.is_newest(header, pixels)?;
        if !std::mem::take(&mut self.features_due) {
            return None;
        }
        let mut f = ImageFeatures::new(self.feature_seq);
        f.image_seq = self.frame_seq;
        f.image_stamp_ns = self.frame_stamp_ns.unwrap_or(0);
        let frame = Frame::new(w, h, pixels);
        // Only the arms the cell has (the newest state's count; all before the first state).
        let arms = self
            .history
            .back()
            .map_or(MAX_ARMS, |s| usize::from(s.arm_count).min(MAX_ARMS));
        for (a, x) in self.detector.detect(&frame).iter().enumerate().take(arms) {
            if let Some(x) = x {
                f.found[a] = 1;
                f.points_px[a] = x.point_px;
                f.area_px[a] = x.area_px;
                self.stats.features_found[a] += 1;
            }
        }
        self.feature_seq += 1;
        self.stats.feature_frames += 1;
        Some(f)
    }

    /// An operator command. `Ping` is always answered; `CaptureTarget` makes the newest frame
    /// (`newest`: the driver's kept frame, used only if it is the newest taken, else the capture
    /// is refused as `NotReady`) the model's target, with the wrench of the robot state matching
    /// that frame (or the newest state: the cloth is at rest when a target is captured); every
    /// other command is refused as `WrongMode` (it is the controller's).
    pub fn on_command(
        &mut self,
        cmd: &OperatorCommand,
        newest: Option<(&FrameHeader, &[u8])>,
    ) -> Result<CommandReply, ModelError> {
        let reply = |ok: bool, reason| CommandReply::new(cmd.seq, ok, 0, reason);
        match CommandKind::from_code(cmd.kind) {
            Some(CommandKind::Ping) => Ok(reply(true, RejectReason::None)),
            Some(CommandKind::CaptureTarget) => {
                let Some(m) = self.model.as_deref() else {
                    return Ok(reply(false, RejectReason::NotReady));
                };
                if self
                    .history
                    .back()
                    .is_some_and(|s| usize::from(s.arm_count) != CNN_ARMS)
                {
                    return Ok(reply(false, RejectReason::Unsupported));
                }
                let Some((pixels, (w, h))) =
                    newest.and_then(|(hd, px)| self.is_newest(hd, px).map(|size| (px, size)))
                else {
                    return Ok(reply(false, RejectReason::NotReady));
                };
                let forces = self
                    .frame_stamp_ns
                    .and_then(|t| self.state_at(t))
                    .or(self.history.back())
                    .map(|s| s.arms.map(|a| a.wrench.to_array()));
                let forces = match forces {
                    Some(f) => f,
                    // Only a model that takes it needs a robot state to capture a target.
                    None if !m.needs_target_forces() => [[0.0; 6]; MAX_ARMS],
                    None => return Ok(reply(false, RejectReason::NotReady)),
                };
                self.set_target(w, h, pixels, &forces)
                    .map(|()| reply(true, RejectReason::None))
            }
            Some(_) => Ok(reply(false, RejectReason::WrongMode)),
            None => Ok(reply(false, RejectReason::UnknownCode)),
        }
    }

    /// Makes `pixels` (`width` x `height` Mono8) the target, with the wrench at its capture
    /// (a driver restoring a kept target, or [`Self::on_command`]).
    ///
    /// # Errors
    /// [`ModelError::NoTarget`] without a model; the model's refusal otherwise (the previous
    /// target stays).
    pub fn set_target(
        &mut self,
        width: usize,
        height: usize,
        pixels: &[u8],
        forces: &[[f64; 6]; MAX_ARMS],
    ) -> Result<(), ModelError> {
        let m = self.model.as_deref_mut().ok_or(ModelError::NoTarget)?;
        m.set_target_with_forces(&Frame::new(width, height, pixels), forces)?;
        self.target.clear();
        self.target.extend_from_slice(pixels);
        self.target_size = (width, height);
        self.target_forces = *forces;
        Ok(())
    }

    /// The target last set, if any.
    pub fn target(&self) -> Option<TargetView<'_>> {
        self.model.as_deref().filter(|m| m.has_target())?;
        Some(TargetView {
            width: self.target_size.0,
            height: self.target_size.1,
            pixels: &self.target,
            forces: &self.target_forces,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(stamp_ns: u64) -> RobotState {
        RobotState::new(0, stamp_ns)
    }

    fn frame(seq: u64, stamp_ns: u64) -> (FrameHeader, Vec<u8>) {
        (
            FrameHeader::mono8(64, 48, seq, stamp_ns),
            vec![128; 64 * 48],
        )
    }

    #[test]
    fn a_frame_is_matched_to_the_state_nearest_its_capture() {
        let mut n: Node = Node::new(None, NodeConfig::default(), 64 * 48);
        for t in [1_000_000, 2_000_000, 3_000_000] {
            n.on_state(&state(t), t);
        }
        let (h, px) = frame(7, 2_100_000);
        let c = n.on_frame(&h, &px).expect("well formed").expect("matched");
        assert_eq!((c.image_seq, c.image_stamp_ns), (7, 2_100_000));
        // The newest state's stamp is the controller's "now".
        assert_eq!(c.publish_stamp_ns, 3_000_000);
        // No model: alive, nothing to servo on.
        assert_eq!(c.valid, 0);
        assert_eq!(n.stats().invalid, 1);
    }

    #[test]
    fn repeated_unmatched_and_malformed_frames_give_no_correction() {
        let mut n: Node = Node::new(None, NodeConfig::default(), 64 * 48);
        n.on_state(&state(1_000_000), 1_000_000);
        let (h, px) = frame(1, 1_000_000);
        assert!(n.on_frame(&h, &px).expect("ok").is_some());
        // A frozen camera repeats its stamp.
        assert!(n.on_frame(&h, &px).expect("ok").is_none());
        // Beyond the slack of every kept state.
        let (h, px) = frame(2, 1_000_000 + 30_000_000);
        assert!(n.on_frame(&h, &px).expect("ok").is_none());
        let (mut h, px) = frame(3, 50_000_000);
        h.stride = 65;
        assert!(matches!(
            n.on_frame(&h, &px),
            Err(FrameError::Malformed { stride: 65, .. })
        ));
        assert_eq!(n.stats().unused_frames, 2);
        assert_eq!(n.stats().rejected_frames, 1);
    }

    #[test]
    fn a_silent_controller_goes_stale_and_its_history_is_dropped() {
        let mut n: Node = Node::new(None, NodeConfig::default(), 64 * 48);
        assert_eq!(n.on_state(&state(5), 0), Some(Liveness::Arrived));
        assert_eq!(n.on_state(&state(6), 1), None);
        assert_eq!(n.poll(50_000_000), None);
        assert_eq!(n.poll(200_000_000), Some(Liveness::Stale));
        assert!(!n.controller_alive());
        let (h, px) = frame(1, 6);
        assert!(
            n.on_frame(&h, &px).expect("ok").is_none(),
            "no history left"
        );
    }

    #[test]
    fn commands_without_a_model() {
        let mut n: Node = Node::new(None, NodeConfig::default(), 64 * 48);
        let ping = OperatorCommand::new(CommandKind::Ping, 4);
        assert_eq!(n.on_command(&ping, None).expect("reply").accepted, 1);
        let capture = OperatorCommand::new(CommandKind::CaptureTarget, 5);
        let r = n.on_command(&capture, None).expect("reply");
        assert_eq!((r.accepted, r.reason), (0, RejectReason::NotReady as u32));
        let (h, px) = frame(1, 10);
        n.on_frame(&h, &px).expect("ok");
        let r = n.on_command(&capture, Some((&h, &px))).expect("reply");
        assert_eq!(
            (r.accepted, r.reason),
            (0, RejectReason::NotReady as u32),
            "no model to capture with"
        );
        let servo = OperatorCommand::new(CommandKind::Servo, 6);
        let r = n.on_command(&servo, None).expect("reply");
        assert_eq!(r.reason, RejectReason::WrongMode as u32);
        assert!(n.target().is_none());
    }

    #[test]
    fn features_once_per_new_frame() {
        let mut n: Node = Node::new(None, NodeConfig::default(), 64 * 48);
        let (h, px) = frame(9, 10);
        assert!(n.features(&h, &px).is_none(), "no frame taken yet");
        n.on_frame(&h, &px).expect("ok");
        assert_eq!(n.newest_frame(), Some((9, 10)));
        let (other, _) = frame(8, 10);
        assert!(n.features(&other, &px).is_none(), "not the newest frame");
        assert!(
            n.features(&h, &px[1..]).is_none(),
            "not the newest frame's size"
        );
        let f = n.features(&h, &px).expect("a new frame");
        assert_eq!((f.image_seq, f.image_stamp_ns), (9, 10));
        assert_eq!(f.found, [0, 0], "a uniform frame has no disc");
        assert!(n.features(&h, &px).is_none(), "asked once");
        // A repeated frame is not taken: the kept one stays the newest.
        let (again, _) = frame(10, 10);
        assert!(n.on_frame(&again, &px).expect("ok").is_none());
        assert_eq!(n.newest_frame(), Some((9, 10)));
    }
}
