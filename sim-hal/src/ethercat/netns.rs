//! A network namespace holding one veth pair: the isolated wire the EtherCAT tests and
//! benchmarks put a master and the emulator on. Made with iproute2's `ip`; needs root.

use std::fs::File;
use std::os::fd::AsRawFd;
use std::process::Command;

/// The master's end of the pair.
pub const MASTER_IF: &str = "ecm0";
/// The emulator's end of the pair.
pub const SLAVE_IF: &str = "ecs0";

/// A network namespace with the veth pair [`MASTER_IF`] / [`SLAVE_IF`] up, deleted on drop.
#[derive(Debug)]
pub struct VethNetns {
    name: String,
}

impl VethNetns {
    /// Creates `vservo-ecat-TAG-PID` and its veth pair.
    ///
    /// # Errors
    /// Why it cannot be made here (no `ip`, not root), as one line.
    pub fn create(tag: &str) -> Result<Self, String> {
        let name = format!("vservo-ecat-{tag}-{}", std::process::id());
        ip(&["netns", "add", &name])?;
        let ns = Self { name };
        let n = ns.name.as_str();
        ip(&[
            "-n", n, "link", "add", MASTER_IF, "type", "veth", "peer", "name", SLAVE_IF,
        ])?;
        for dev in [MASTER_IF, SLAVE_IF] {
            ip(&["-n", n, "link", "set", dev, "up"])?;
        }
        Ok(ns)
    }

    /// The namespace's name (for `ip netns exec`).
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Moves the calling thread into the namespace (a thread's network namespace is its own).
    ///
    /// # Errors
    /// The namespace file cannot be opened or `setns` fails.
    pub fn enter(&self) -> Result<(), String> {
        let path = format!("/run/netns/{}", self.name);
        let f = File::open(&path).map_err(|e| format!("{path}: {e}"))?;
        // SAFETY: `f` is an open namespace file; setns affects the calling thread only.
        if unsafe { libc::setns(f.as_raw_fd(), libc::CLONE_NEWNET) } != 0 {
            return Err(format!(
                "setns({path}): {}",
                std::io::Error::last_os_error()
            ));
        }
        Ok(())
    }

    /// Runs `f` on a new thread moved into the namespace and returns its result; a failure to
    /// enter, or a panic of `f`, is the thread's panic (`Err`), as from `JoinHandle::join`.
    pub fn run_inside<T: Send + 'static>(
        self: &std::sync::Arc<Self>,
        f: impl FnOnce() -> T + Send + 'static,
    ) -> std::thread::Result<T> {
        let ns = std::sync::Arc::clone(self);
        std::thread::spawn(move || {
            if let Err(e) = ns.enter() {
                panic!("entering the namespace {}: {e}", ns.name);
            }
            f()
        })
        .join()
    }
}

impl Drop for VethNetns {
    fn drop(&mut self) {
        let _ = Command::new("ip")
            .args(["netns", "del", &self.name])
            .status();
    }
}

fn ip(args: &[&str]) -> Result<(), String> {
    let out = Command::new("ip")
        .args(args)
        .output()
        .map_err(|e| format!("`ip` from iproute2 is not runnable: {e}"))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(format!(
            "`ip {}` failed: {}",
            args.join(" "),
            String::from_utf8_lossy(&out.stderr).trim()
        ))
    }
}
