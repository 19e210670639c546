//! An MCAP recording of the run's messages that Foxglove opens.
//!
//! Every message is JSON with a JSON Schema (MCAP's `jsonschema` encoding), so Foxglove shows
//! every field without a plugin; camera frames use the schema name `foxglove.RawImage`, which
//! Foxglove's image panel understands. Log time is the message's own stamp.
//!
//! A simulated run also records the world's ground truth (`/sim/truth`: the true flange poses,
//! the cloth's highest point, the fabric's force on each pad), which the controller never
//! reads, so a plot can put the truth beside what the controller and perception believed.

use anyhow::Context;
use base64::Engine;
use ipc_types::{
    ControllerStatus, FrameHeader, ImageFeatures, Pose, PoseCorrection, RobotState, SimTruth,
};
use serde_json::{Value, json};
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

/// Channels of a vservo recording.
#[derive(Debug, Clone, Copy)]
struct Channels {
    robot_state: u16,
    correction: u16,
    features: u16,
    status: u16,
    image: u16,
    truth: u16,
}

/// Writes an MCAP file.
pub struct Recorder {
    writer: mcap::Writer<BufWriter<File>>,
    channels: Channels,
    sequence: u32,
}

impl std::fmt::Debug for Recorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Recorder")
            .field("sequence", &self.sequence)
            .finish()
    }
}

fn pose_schema() -> Value {
    json!({"type": "object", "properties": {
        "pos_m": {"type": "array", "items": {"type": "number"}},
        "rot_rad": {"type": "array", "items": {"type": "number"}}}})
}

fn numbers() -> Value {
    json!({"type": "array", "items": {"type": "number"}})
}

fn pose_json(p: &Pose) -> Value {
    json!({"pos_m": p.pos_m, "rot_rad": p.rot_rad})
}

impl Recorder {
    /// Creates `path` and declares the channels.
    ///
    /// # Errors
    /// When the file cannot be created.
    pub fn create(path: &Path) -> anyhow::Result<Self> {
        let file = File::create(path).with_context(|| format!("creating {}", path.display()))?;
        let mut writer = mcap::Writer::new(BufWriter::new(file))?;
        let mut channel = |topic: &str, name: &str, schema: Value| -> anyhow::Result<u16> {
            let schema_id = writer.add_schema(name, "jsonschema", schema.to_string().as_bytes())?;
            Ok(writer.add_channel(schema_id, topic, "json", &BTreeMap::new())?)
        };
        let arm = json!({"type": "object", "properties": {
            "q_rad": numbers(), "qd_rad_s": numbers(), "qd_cmd_rad_s": numbers(),
            "ee_pose": pose_schema(), "target_pose": pose_schema(),
            "force_n": numbers(), "torque_nm": numbers(),
            "ft_status": {"type": "integer"}, "drive_state": {"type": "integer"}}});
        let robot_state = channel(
            "/robot_state",
            "vservo.RobotState",
            json!({"type": "object", "properties": {
                "seq": {"type": "integer"}, "stamp_ns": {"type": "integer"}, "mode": {"type": "integer"},
                "arms": {"type": "array", "items": arm}}}),
        )?;
        let correction = channel(
            "/pose_correction",
            "vservo.PoseCorrection",
            json!({"type": "object", "properties": {
                "seq": {"type": "integer"}, "valid": {"type": "boolean"},
                "image_seq": {"type": "integer"}, "image_stamp_ns": {"type": "integer"},
                "inference_ms": {"type": "number"}, "model_id": {"type": "string"},
                "delta": {"type": "array", "items": numbers()}}}),
        )?;
        let features = channel(
            "/image_features",
            "vservo.ImageFeatures",
            json!({"type": "object", "properties": {
                "seq": {"type": "integer"}, "image_seq": {"type": "integer"},
                "image_stamp_ns": {"type": "integer"},
                "found": {"type": "array", "items": {"type": "boolean"}},
                "points_px": {"type": "array", "items": numbers()},
                "area_px": {"type": "array", "items": {"type": "integer"}}}}),
        )?;
        let status = channel(
            "/controller_status",
            "vservo.ControllerStatus",
            json!({"type": "object", "properties": {
                "mode": {"type": "integer"}, "fault_bits": {"type": "integer"}, "safety_bits": {"type": "integer"},
                "cycles": {"type": "integer"}, "overruns": {"type": "integer"},
                "correction_age_ms": {"type": "number"}, "corrections_received": {"type": "integer"},
                "wake_latency_p99_us": {"type": "number"}, "compute_p99_us": {"type": "number"}}}),
        )?;
        let image = channel(
            "/camera/image",
            "foxglove.RawImage",
            json!({"type": "object", "properties": {
                "timestamp": {"type": "object", "properties": {"sec": {"type": "integer"}, "nsec": {"type": "integer"}}},
                "frame_id": {"type": "string"}, "width": {"type": "integer"}, "height": {"type": "integer"},
                "encoding": {"type": "string"}, "step": {"type": "integer"},
                "data": {"type": "string", "contentEncoding": "base64"}}}),
        )?;
        let truth = channel(
            "/sim/truth",
            "vservo.SimTruth",
            json!({"type": "object", "properties": {
                "seq": {"type": "integer"}, "stamp_ns": {"type": "integer"},
                "flange_pose_base": {"type": "array", "items": pose_schema()},
                "max_height_mm": {"type": "number"},
                "pad_force_cell_n": {"type": "array", "items": numbers()}}}),
        )?;
        Ok(Self {
            writer,
            channels: Channels {
                robot_state,
                correction,
                features,
                status,
                image,
                truth,
            },
            sequence: 0,
        })
    }

    fn write(&mut self, channel_id: u16, stamp_ns: u64, message: &Value) -> anyhow::Result<()> {
        self.sequence = self.sequence.wrapping_add(1);
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: self.sequence,
            log_time: stamp_ns,
            publish_time: stamp_ns,
        };
        self.writer
            .write_to_known_channel(&header, message.to_string().as_bytes())?;
        Ok(())
    }

    /// Records one robot state.
    ///
    /// # Errors
    /// On a write failure.
    pub fn robot_state(&mut self, s: &RobotState) -> anyhow::Result<()> {
        let arms: Vec<Value> = s
            .arms
            .iter()
            .map(|a| {
                json!({"q_rad": a.q_rad, "qd_rad_s": a.qd_rad_s, "qd_cmd_rad_s": a.qd_cmd_rad_s,
                    "ee_pose": pose_json(&a.ee_pose), "target_pose": pose_json(&a.target_pose),
                    "force_n": a.wrench.force_n, "torque_nm": a.wrench.torque_nm,
                    "ft_status": a.ft_status, "drive_state": a.drive_state})
            })
            .collect();
        let m = json!({"seq": s.seq, "stamp_ns": s.stamp_ns, "mode": s.mode, "arms": arms});
        self.write(self.channels.robot_state, s.stamp_ns, &m)
    }

    /// Records one correction.
    ///
    /// # Errors
    /// On a write failure.
    pub fn correction(&mut self, c: &PoseCorrection) -> anyhow::Result<()> {
        let m = json!({"seq": c.seq, "valid": c.valid != 0, "image_seq": c.image_seq,
            "image_stamp_ns": c.image_stamp_ns, "inference_ms": c.inference_ns as f64 / 1e6,
            "model_id": format!("{:016x}", c.model_id), "delta": c.delta});
        self.write(self.channels.correction, c.publish_stamp_ns, &m)
    }

    /// Records one frame's IBVS features.
    ///
    /// # Errors
    /// On a write failure.
    pub fn features(&mut self, f: &ImageFeatures) -> anyhow::Result<()> {
        let m = json!({"seq": f.seq, "image_seq": f.image_seq, "image_stamp_ns": f.image_stamp_ns,
            "found": f.found.map(|x| x != 0), "points_px": f.points_px, "area_px": f.area_px});
        self.write(self.channels.features, f.image_stamp_ns, &m)
    }

    /// Records one controller status.
    ///
    /// # Errors
    /// On a write failure.
    pub fn status(&mut self, s: &ControllerStatus) -> anyhow::Result<()> {
        let age_ms = if s.correction_age_ns == u64::MAX {
            -1.0
        } else {
            s.correction_age_ns as f64 / 1e6
        };
        let m = json!({"mode": s.mode, "fault_bits": s.fault_bits, "safety_bits": s.safety_bits,
            "cycles": s.cycles, "overruns": s.overruns, "correction_age_ms": age_ms,
            "corrections_received": s.corrections_received,
            "wake_latency_p99_us": s.wake_latency.p99_ns as f64 / 1e3,
            "compute_p99_us": s.compute.p99_ns as f64 / 1e3});
        self.write(self.channels.status, s.stamp_ns, &m)
    }

    /// Records one ground truth of the simulated world.
    ///
    /// # Errors
    /// On a write failure.
    pub fn truth(&mut self, t: &SimTruth) -> anyhow::Result<()> {
        let poses: Vec<Value> = t.flange_pose_base.iter().map(pose_json).collect();
        let m = json!({"seq": t.seq, "stamp_ns": t.stamp_ns, "flange_pose_base": poses,
            "max_height_mm": t.max_height_m * 1e3, "pad_force_cell_n": t.pad_force_cell_n});
        self.write(self.channels.truth, t.stamp_ns, &m)
    }

    /// Records one Mono8 camera frame.
    ///
    /// # Errors
    /// On a write failure.
    pub fn image(&mut self, h: &FrameHeader, pixels: &[u8]) -> anyhow::Result<()> {
        let m = json!({
            "timestamp": {"sec": h.stamp_ns / 1_000_000_000, "nsec": h.stamp_ns % 1_000_000_000},
            "frame_id": "camera", "width": h.width, "height": h.height, "encoding": "mono8",
            "step": h.stride, "data": base64::engine::general_purpose::STANDARD.encode(pixels)});
        self.write(self.channels.image, h.stamp_ns, &m)
    }

    /// Writes the summary and closes the file.
    ///
    /// # Errors
    /// On a write failure.
    pub fn finish(mut self) -> anyhow::Result<()> {
        self.writer.finish()?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_recording_reads_back_with_every_channel_and_message() {
        let dir = std::env::temp_dir().join(format!("vservo_rec_{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("run.mcap");
        let mut rec = Recorder::create(&path).unwrap();
        let mut state = RobotState::new(3, 1_000);
        state.arms[1].ee_pose.pos_m = [0.1, 0.2, 0.3];
        rec.robot_state(&state).unwrap();
        rec.correction(&PoseCorrection::new(4)).unwrap();
        let mut f = ImageFeatures::new(6);
        f.found = [1, 0];
        f.points_px[0] = [171.75, 240.0];
        rec.features(&f).unwrap();
        rec.status(&ControllerStatus::new(5, 2_000)).unwrap();
        rec.image(
            &FrameHeader::mono8(4, 2, 6, 3_000),
            &[1, 2, 3, 4, 5, 6, 7, 8],
        )
        .unwrap();
        let mut truth = SimTruth::new(7, 4_000);
        truth.max_height_m = 0.0012;
        truth.flange_pose_base[0].rot_rad = [3.0, 0.0, -1.5];
        rec.truth(&truth).unwrap();
        rec.finish().unwrap();

        let bytes = std::fs::read(&path).unwrap();
        let mut topics = Vec::new();
        for message in mcap::MessageStream::new(&bytes).unwrap() {
            let message = message.unwrap();
            let value: Value = serde_json::from_slice(&message.data).unwrap();
            if message.channel.topic == "/robot_state" {
                assert_eq!(value["arms"][1]["ee_pose"]["pos_m"][2], 0.3);
            }
            if message.channel.topic == "/image_features" {
                assert_eq!(value["found"], json!([true, false]));
                assert_eq!(value["points_px"][0][0], 171.75);
            }
            if message.channel.topic == "/sim/truth" {
                assert!((value["max_height_mm"].as_f64().unwrap() - 1.2).abs() < 1e-12);
                assert_eq!(value["flange_pose_base"][0]["rot_rad"][2], -1.5);
            }
            if message.channel.topic == "/camera/image" {
                assert_eq!(
                    message.channel.schema.as_ref().unwrap().name,
                    "foxglove.RawImage"
                );
                assert_eq!(value["data"], "AQIDBAUGBwg=");
            }
            topics.push(message.channel.topic.clone());
        }
        assert_eq!(
            topics,
            [
                "/robot_state",
                "/pose_correction",
                "/image_features",
                "/controller_status",
                "/camera/image",
                "/sim/truth"
            ]
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
