//! `vservo demo`: the main job.
//!
//! Today it starts the two real processes (rt-controller and perception) in their own iceoryx2
//! process group, plays the camera itself with synthetic frames at 60 Hz, and prints once a
//! second what the controller reports: cycles, overruns, corrections received from perception
//! and their age. The closed-loop episode (simulated world process, target capture, servoing,
//! report folder) replaces the synthetic camera when the world process lands.

use anyhow::{Context, bail};
use clap::Args as ClapArgs;
use ipc_types::node;
use ipc_types::services::{CAMERA_FRAME, CONTROLLER_STATUS};
use ipc_types::{ControllerMode, ControllerStatus, FrameHeader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

#[derive(Debug, ClapArgs)]
pub struct Args {
    /// Seed of the run.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// How long to run, seconds.
    #[arg(long, default_value_t = 5.0)]
    pub duration: f64,
    /// Directory of the rt-controller and perception binaries (default: beside this one).
    #[arg(long)]
    pub bin_dir: Option<PathBuf>,
}

/// A child process that is killed and reaped however the demo ends.
struct Managed {
    name: &'static str,
    child: Child,
}

impl Managed {
    fn spawn(dir: &Path, name: &'static str, args: &[&str]) -> anyhow::Result<Self> {
        let path = dir.join(name);
        if !path.exists() {
            bail!(
                "{} is missing: build the workspace binaries with `cargo build --release --workspace --bins`",
                path.display()
            );
        }
        let child = Command::new(&path)
            .args(args)
            .stdin(Stdio::null())
            .spawn()
            .with_context(|| format!("starting {}", path.display()))?;
        Ok(Self { name, child })
    }

    fn check_alive(&mut self) -> anyhow::Result<()> {
        if let Some(status) = self.child.try_wait()? {
            bail!("{} exited early with {status}", self.name);
        }
        Ok(())
    }
}

impl Drop for Managed {
    fn drop(&mut self) {
        // SIGTERM first, so the process can stop its arms and print its summary.
        // SAFETY: kill(2) on our own child's pid.
        unsafe {
            libc::kill(self.child.id() as libc::pid_t, libc::SIGTERM);
        }
        let end = Instant::now() + Duration::from_secs(2);
        while Instant::now() < end {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Runs the demo.
///
/// # Errors
/// When a process cannot be started or dies early.
pub fn run(args: Args) -> anyhow::Result<()> {
    if !(args.duration > 0.0 && args.duration.is_finite()) {
        bail!(
            "--duration: {} is not a duration; expected seconds > 0",
            args.duration
        );
    }
    let dir = match args.bin_dir {
        Some(d) => d,
        None => std::env::current_exe()?
            .parent()
            .context("locating the binaries' directory")?
            .to_path_buf(),
    };
    let prefix = format!("vservo_demo_{}", std::process::id());
    let config = node::config(Some(&prefix))?;
    let n = node::create_node("vservo-demo", &config)?;
    let frame_service = node::open_frames(&n, &CAMERA_FRAME)?;
    let frames = frame_service
        .publisher_builder()
        .initial_max_slice_len(640 * 480)
        .create()
        .map_err(|e| node::port_error(CAMERA_FRAME.name, &e))?;
    let status_service = node::open_pubsub::<ControllerStatus>(&n, &CONTROLLER_STATUS)?;
    let status_rx = node::subscriber(&status_service, &CONTROLLER_STATUS, 1)?;

    let secs = format!("{}", args.duration + 2.0);
    let mut controller = Managed::spawn(
        &dir,
        "rt-controller",
        &["--prefix", &prefix, "--duration", &secs],
    )?;
    let mut perception = Managed::spawn(
        &dir,
        "perception",
        &["run", "--prefix", &prefix, "--duration", &secs],
    )?;
    println!(
        "vservo demo: rt-controller and perception started in process group '{prefix}' (seed {})",
        args.seed
    );

    let start = Instant::now();
    let mut next_frame = start;
    let mut next_print = start + Duration::from_secs(1);
    let mut seq = 0u64;
    let mut last: Option<ControllerStatus> = None;
    let pattern: Vec<u8> = (0..640 * 480)
        .map(|i| ((i % 640) ^ (i / 640)) as u8)
        .collect();
    while start.elapsed().as_secs_f64() < args.duration {
        let now = Instant::now();
        if now >= next_frame {
            next_frame += Duration::from_micros(16_667);
            seq += 1;
            let mut sample = frames
                .loan_slice_uninit(pattern.len())
                .map_err(|e| anyhow::anyhow!("loan: {e:?}"))?;
            *sample.user_header_mut() =
                FrameHeader::mono8(640, 480, seq, start.elapsed().as_nanos() as u64);
            sample
                .write_from_slice(&pattern)
                .send()
                .map_err(|e| anyhow::anyhow!("send: {e:?}"))?;
        }
        if let Some(s) = node::newest(&status_rx, 4)? {
            last = Some(s);
        }
        if now >= next_print {
            next_print += Duration::from_secs(1);
            controller.check_alive()?;
            perception.check_alive()?;
            match &last {
                Some(s) => println!(
                    "t={:>4.1}s  controller: mode {:<8} cycles {:>6} overruns {:>3}  corrections received {:>4} (newest {:.1} ms old)  frames sent {seq}",
                    start.elapsed().as_secs_f64(),
                    ControllerMode::from_code(s.mode).map_or("?", |m| m.name()),
                    s.cycles,
                    s.overruns,
                    s.corrections_received,
                    s.correction_age_ns as f64 / 1e6,
                ),
                None => println!(
                    "t={:>4.1}s  no status from rt-controller yet",
                    start.elapsed().as_secs_f64()
                ),
            }
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    drop(n);
    match last {
        Some(s) if s.corrections_received > 0 => {
            println!(
                "vservo demo: done; the controller received {} corrections from perception",
                s.corrections_received
            );
            Ok(())
        }
        _ => bail!("the controller received no corrections from perception"),
    }
}
