//! Shared plumbing of the multi-process tests: locate the binaries, give every test its own
//! iceoryx2 process group, and never leave a child behind.
#![allow(dead_code)]

pub mod cell;

use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

/// The directory holding the workspace's binaries (`target/<profile>`).
pub fn bin_dir() -> PathBuf {
    // Test executables live in target/<profile>/deps.
    let exe = std::env::current_exe().expect("test executable path");
    let deps = exe.parent().expect("deps dir");
    deps.parent().expect("profile dir").to_path_buf()
}

/// Path of workspace binary `name`; panics with the command to build it when it is missing.
pub fn bin(name: &str) -> PathBuf {
    let path = bin_dir().join(name);
    assert!(
        path.exists(),
        "{} is missing: build the workspace binaries first with `cargo build --workspace --bins`",
        path.display()
    );
    path
}

/// Runs `vservo bench servo ARGS --json OUT` and returns the report it wrote.
pub fn bench_servo(args: &[&str], out: &Path) -> serde_json::Value {
    let status = Command::new(env!("CARGO_BIN_EXE_vservo"))
        .args(["bench", "servo"])
        .args(args)
        .arg("--json")
        .arg(out)
        .status()
        .expect("vservo runs");
    assert!(
        status.success(),
        "vservo bench servo {args:?} failed: {status}"
    );
    let text = std::fs::read_to_string(out).unwrap_or_else(|e| panic!("{}: {e}", out.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", out.display()))
}

/// Runs `vservo ctl --prefix PREFIX ARGS` to its end.
pub fn ctl(prefix: &str, args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_vservo"))
        .arg("ctl")
        .args(["--prefix", prefix])
        .args(args)
        .output()
        .expect("run vservo ctl")
}

/// A finished command's stdout then stderr, as text.
pub fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// An iceoryx2 prefix no other test (or run) shares.
pub fn unique_prefix(test: &str) -> String {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    format!("vst_{}_{}_{}", test, std::process::id(), nanos % 100_000)
}

/// A child process killed (SIGKILL) and reaped when dropped.
#[derive(Debug)]
pub struct Proc {
    pub name: String,
    pub child: Child,
}

impl Proc {
    /// Starts workspace binary `name` with `args`, stderr captured.
    pub fn spawn(name: &str, args: &[&str]) -> Self {
        let mut cmd = Command::new(bin(name));
        cmd.args(args);
        Self::start(name, cmd)
    }

    /// Starts workspace binary `name` with `args` inside network namespace `netns` (through
    /// `ip netns exec`, which execs it: the child is the binary itself).
    pub fn spawn_in_netns(netns: &str, name: &str, args: &[&str]) -> Self {
        let mut cmd = Command::new("ip");
        cmd.args(["netns", "exec", netns]).arg(bin(name)).args(args);
        Self::start(name, cmd)
    }

    fn start(name: &str, mut cmd: Command) -> Self {
        let child = cmd
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("starting {name}: {e}"));
        Self {
            name: name.to_string(),
            child,
        }
    }

    /// SIGKILL, reap, and return what it wrote to stderr.
    pub fn kill(mut self) -> String {
        let _ = self.child.kill();
        let _ = self.child.wait();
        self.stderr()
    }

    /// Waits up to `timeout` for the process to exit; returns its exit status and stderr.
    pub fn wait_exit(mut self, timeout: Duration) -> Option<(std::process::ExitStatus, String)> {
        let end = Instant::now() + timeout;
        while Instant::now() < end {
            if let Ok(Some(status)) = self.child.try_wait() {
                return Some((status, self.stderr()));
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        None
    }

    fn stderr(&mut self) -> String {
        let mut s = String::new();
        if let Some(mut e) = self.child.stderr.take() {
            let _ = e.read_to_string(&mut s);
        }
        s
    }
}

impl Drop for Proc {
    /// SIGKILL and reap. When the test is failing, the child first gets SIGTERM and a moment to
    /// print its shutdown summary (rt-controller: faults, HAL errors; sim-world: overruns and
    /// skipped periods), and everything it wrote goes to the test's output, so a failure on CI
    /// says what each process saw.
    fn drop(&mut self) {
        if std::thread::panicking() {
            // SAFETY: kill(2) on our own, not yet reaped, child.
            unsafe {
                libc::kill(self.child.id() as libc::pid_t, libc::SIGTERM);
            }
            let end = Instant::now() + Duration::from_secs(2);
            while Instant::now() < end && matches!(self.child.try_wait(), Ok(None)) {
                std::thread::sleep(Duration::from_millis(20));
            }
            let _ = self.child.kill();
            let _ = self.child.wait();
            let log = self.stderr();
            eprintln!(
                "---- {} (pid {}) wrote ----\n{log}",
                self.name,
                self.child.id()
            );
            return;
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// Polls `cond` every 10 ms until it holds or `timeout` passes; returns whether it held.
/// Timeouts here are generous liveness bounds, not performance assertions.
pub fn wait_until(timeout: Duration, mut cond: impl FnMut() -> bool) -> bool {
    let end = Instant::now() + timeout;
    while Instant::now() < end {
        if cond() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    cond()
}
