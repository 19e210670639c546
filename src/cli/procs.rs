//! The benchmarks' process plumbing: the workspace binaries beside `vservo`, children that are
//! stopped and reaped however a run ends, and the wait for a started `sim-world`.

use anyhow::{Context, bail};
use ipc_types::SimTruth;
use ipc_types::node::{self, Subscriber};
use ipc_types::services::SIM_TRUTH;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

/// The binaries' directory: `given`, or the one `vservo` runs from.
///
/// # Errors
/// When the running executable cannot be located.
pub fn bin_dir(given: Option<&Path>) -> anyhow::Result<PathBuf> {
    match given {
        Some(d) => Ok(d.to_path_buf()),
        None => Ok(std::env::current_exe()?
            .parent()
            .context("locating the binaries' directory")?
            .to_path_buf()),
    }
}

/// `dir/name`, or the command that builds it.
///
/// # Errors
/// When the binary is missing.
pub fn binary(dir: &Path, name: &str) -> anyhow::Result<PathBuf> {
    let path = dir.join(name);
    if !path.exists() {
        bail!(
            "{} is missing: build the workspace binaries with `cargo build --release --workspace --bins`",
            path.display()
        );
    }
    Ok(path)
}

/// The model folder `given`, or `shipped`; refused when it holds no `encoder.onnx`.
///
/// # Errors
/// When the folder holds no model.
pub fn model_dir(given: Option<&Path>, shipped: &str) -> anyhow::Result<PathBuf> {
    let model = given.map_or_else(|| PathBuf::from(shipped), Path::to_path_buf);
    if !model.join("encoder.onnx").exists() {
        bail!(
            "--model: {} holds no encoder.onnx; expected a model folder",
            model.display()
        );
    }
    Ok(model)
}

/// A child stopped with SIGTERM (then SIGKILL after 3 s) and reaped when dropped.
pub struct Managed {
    pub name: String,
    pub child: Child,
}

impl Managed {
    /// Starts `exe ARGS`, its stdout and stderr to `log`.
    ///
    /// # Errors
    /// When the log cannot be created or the process not started.
    pub fn spawn(exe: &Path, args: &[&str], log: &Path) -> anyhow::Result<Self> {
        let file =
            std::fs::File::create(log).with_context(|| format!("creating {}", log.display()))?;
        let child = Command::new(exe)
            .args(args)
            .stdin(Stdio::null())
            .stdout(file.try_clone()?)
            .stderr(file)
            .spawn()
            .with_context(|| format!("starting {}", exe.display()))?;
        let name = exe
            .file_name()
            .map_or_else(|| exe.display().to_string(), |n| n.to_string_lossy().into());
        Ok(Self { name, child })
    }

    /// Starts `exe ARGS` inside network namespace `netns` (through `ip netns exec`, which
    /// execs it: the child is `exe` itself), its stdout and stderr to `log`.
    ///
    /// # Errors
    /// When the log cannot be created or `ip` not started.
    pub fn spawn_in_netns(
        netns: &str,
        exe: &Path,
        args: &[&str],
        log: &Path,
    ) -> anyhow::Result<Self> {
        let exe_arg = exe.to_string_lossy().into_owned();
        let mut all = vec!["netns", "exec", netns, exe_arg.as_str()];
        all.extend_from_slice(args);
        let mut m = Self::spawn(Path::new("ip"), &all, log)?;
        m.name = exe
            .file_name()
            .map_or_else(|| exe.display().to_string(), |n| n.to_string_lossy().into());
        Ok(m)
    }

    /// Waits for the process to end by itself.
    ///
    /// # Errors
    /// When waiting fails or the process exits unsuccessfully.
    pub fn wait(&mut self) -> anyhow::Result<()> {
        let status = self.child.wait()?;
        if !status.success() {
            bail!("{} exited with {status}", self.name);
        }
        Ok(())
    }

    /// Fails when the process has exited.
    ///
    /// # Errors
    /// Its exit status.
    pub fn check_alive(&mut self) -> anyhow::Result<()> {
        if let Some(status) = self.child.try_wait()? {
            bail!("{} exited early with {status}", self.name);
        }
        Ok(())
    }

    /// SIGTERM, then waits up to `within` for the exit (the process writes its summary).
    ///
    /// # Errors
    /// When it does not exit in time or exits unsuccessfully.
    pub fn stop(&mut self, within: Duration) -> anyhow::Result<()> {
        // SAFETY: kill(2) on our own, not yet reaped child.
        unsafe {
            libc::kill(self.child.id() as libc::pid_t, libc::SIGTERM);
        }
        let end = Instant::now() + within;
        while Instant::now() < end {
            if let Some(status) = self.child.try_wait()? {
                if !status.success() {
                    bail!("{} exited with {status}", self.name);
                }
                return Ok(());
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        bail!("{} did not stop within {within:?}", self.name)
    }
}

impl Drop for Managed {
    fn drop(&mut self) {
        if let Ok(Some(_)) = self.child.try_wait() {
            return;
        }
        let _ = self.stop(Duration::from_secs(3));
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Waits until `world` publishes its ground truth on `truth` (it is stepping), up to 30 s.
///
/// # Errors
/// When it exits first or stays silent.
pub fn wait_for_world(world: &mut Managed, truth: &Subscriber<SimTruth>) -> anyhow::Result<()> {
    let up = Instant::now();
    while node::newest(truth, 4)?.is_none() {
        world.check_alive()?;
        if up.elapsed() > Duration::from_secs(30) {
            bail!("no truth from sim-world within 30 s");
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    Ok(())
}

/// A subscriber to the world's truth in `n`'s group.
///
/// # Errors
/// When the service or the port cannot be opened.
pub fn truth_subscriber(
    n: &iceoryx2::node::Node<node::Svc>,
) -> anyhow::Result<(node::PubSub<SimTruth>, Subscriber<SimTruth>)> {
    let service = node::open_pubsub::<SimTruth>(n, &SIM_TRUTH)?;
    let rx = node::subscriber(&service, &SIM_TRUTH, 1)?;
    Ok((service, rx))
}
