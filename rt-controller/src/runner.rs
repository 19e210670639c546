//! The loop runner: fixed rate to absolute deadlines, real-time setup, timing, exit summary.
//!
//! [`run`] wraps [`Controller::step`] with its I/O: each cycle it sleeps to the next absolute
//! deadline ([`Clock::sleep_until`]; `clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME)` in
//! [`MonotonicClock`]), exchanges with the cell ([`CellIo`]), takes the newest messages
//! ([`MessageIo`]), steps, writes, publishes, and records wake-up latency and compute time in
//! fixed-bound [`Histogram`]s. A cycle that ends after the next deadline is an overrun: the
//! missed deadlines are counted and skipped, never caught up in a burst; the controller
//! faults after the configured number in a row.
//!
//! The clock is passed in, so tests and lockstep simulation run in simulated time
//! ([`SimClock`]).

use std::sync::atomic::{AtomicBool, Ordering};

use ipc_types::{CommandReply, ControllerStatus, LatencySummary, MAX_ARMS, OperatorCommand};
use serde::Serialize;

use crate::config::RtConfig;
use crate::controller::{ArmInputs, Controller, CycleInputs, CycleOutputs};
use crate::safety::fault_name;
use ipc_types::histogram::Histogram;

/// A monotonic clock the loop sleeps on.
pub trait Clock {
    /// Now, ns.
    fn now_ns(&mut self) -> u64;
    /// Returns at or after `deadline_ns` (immediately when it has passed).
    fn sleep_until(&mut self, deadline_ns: u64);
}

/// `CLOCK_MONOTONIC` with absolute-deadline sleeps.
#[derive(Debug, Clone, Copy, Default)]
pub struct MonotonicClock;

impl Clock for MonotonicClock {
    fn now_ns(&mut self) -> u64 {
        hal::monotonic_ns()
    }

    fn sleep_until(&mut self, deadline_ns: u64) {
        let ts = libc::timespec {
            tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
            tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
        };
        // Bounded: EINTR restarts the same absolute sleep, which cannot extend past the
        // deadline; at most a few signals arrive per cycle.
        for _ in 0..8 {
            // SAFETY: `ts` is a valid timespec; the remainder pointer may be null with
            // TIMER_ABSTIME.
            let rc = unsafe {
                libc::clock_nanosleep(
                    libc::CLOCK_MONOTONIC,
                    libc::TIMER_ABSTIME,
                    &ts,
                    core::ptr::null_mut(),
                )
            };
            if rc != libc::EINTR {
                break;
            }
        }
    }
}

/// Simulated time: sleeping jumps to the deadline, plus an optional injected lateness.
#[derive(Debug, Clone, Copy, Default)]
pub struct SimClock {
    pub now_ns: u64,
    /// Added to every wake-up (a model of scheduling latency).
    pub wake_delay_ns: u64,
    /// Time one cycle's work takes: the first [`Clock::now_ns`] after a wake-up returns the
    /// wake-up time, later ones that time plus this.
    pub compute_ns: u64,
    pending_ns: u64,
}

impl SimClock {
    /// A clock at `now_ns` with no injected delays.
    pub const fn at(now_ns: u64) -> Self {
        Self {
            now_ns,
            wake_delay_ns: 0,
            compute_ns: 0,
            pending_ns: 0,
        }
    }
}

impl Clock for SimClock {
    fn now_ns(&mut self) -> u64 {
        let t = self.now_ns;
        self.now_ns += self.pending_ns;
        self.pending_ns = 0;
        t
    }

    fn sleep_until(&mut self, deadline_ns: u64) {
        if deadline_ns > self.now_ns {
            self.now_ns = deadline_ns;
        }
        self.now_ns += self.wake_delay_ns;
        self.pending_ns = self.compute_ns;
    }
}

/// The cell side of a cycle (a `hal` bus and its drive/sensor views).
pub trait CellIo {
    /// Writes the outputs staged by the last [`CellIo::write`] and reads the newest feedback.
    /// Returns false when the exchange failed (then `arms` keeps the last good feedback).
    fn exchange(&mut self, now_ns: u64, arms: &mut [ArmInputs; MAX_ARMS]) -> bool;
    /// Stages this cycle's commands and power requests.
    fn write(&mut self, out: &CycleOutputs);
}

/// The message side of a cycle (the iceoryx2 endpoint, or nothing).
///
/// Operator commands take the one path every command takes into the controller: `receive`
/// puts at most one into [`CycleInputs::command`], the step answers it in
/// [`CycleOutputs::reply`], and `publish` sends that reply back to whoever asked.
pub trait MessageIo {
    /// Fills `inputs.correction`, `inputs.features` and `inputs.command` with the newest
    /// messages.
    fn receive(&mut self, inputs: &mut CycleInputs);
    /// Publishes the cycle's state, the reply to the cycle's command if there was one, and
    /// `status` when one is due.
    fn publish(&mut self, out: &CycleOutputs, status: Option<&ControllerStatus>);
}

/// No messages: a controller driven only by its own commands (tests, benchmarks).
#[derive(Debug, Clone, Copy, Default)]
pub struct NoMessages;

impl MessageIo for NoMessages {
    fn receive(&mut self, _inputs: &mut CycleInputs) {}
    fn publish(&mut self, _out: &CycleOutputs, _status: Option<&ControllerStatus>) {}
}

/// When to stop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RunLimits {
    /// Stop after this many cycles (`u64::MAX`: no limit).
    pub max_cycles: u64,
    /// Stop after this long from the first deadline (`u64::MAX`: no limit).
    pub max_duration_ns: u64,
    /// Status is published every this many cycles (and on every mode change).
    pub status_every: u64,
}

impl Default for RunLimits {
    fn default() -> Self {
        Self {
            max_cycles: u64::MAX,
            max_duration_ns: u64::MAX,
            status_every: 100,
        }
    }
}

/// Counters and histograms of a run.
#[derive(Debug, Clone, Default)]
pub struct LoopStats {
    pub cycles: u64,
    /// Deadlines missed (skipped).
    pub overruns: u64,
    pub consecutive_overruns: u32,
    pub wake_latency: Histogram,
    pub compute: Histogram,
    /// Per applied correction: its image's capture to the cycle that applied it.
    pub correction_latency: Histogram,
    /// Per applied correction: its publication to the cycle that applied it.
    pub correction_pickup: Histogram,
}

/// Hooks a run calls every cycle, with a look at the cell (the lockstep benchmark runs the
/// camera and the perception core here; tests inject oracle corrections from a simulator's
/// ground truth; the binary does nothing).
pub trait CycleHook<K> {
    /// Before the step, after the messages: may change `inputs`.
    fn before_step(&mut self, _cycle: u64, _now_ns: u64, _cell: &K, _inputs: &mut CycleInputs) {}
    /// After the step and the cell's write, with what the step published (the state a
    /// subscriber would receive this cycle, the command reply).
    fn after_step(&mut self, _cycle: u64, _now_ns: u64, _cell: &K, _out: &CycleOutputs) {}
}

/// No hook.
#[derive(Debug, Clone, Copy, Default)]
pub struct NoHook;
impl<K> CycleHook<K> for NoHook {}

/// Everything the loop needs, owned for the run.
#[derive(Debug)]
pub struct Runner<C, K, M, H = NoHook> {
    pub controller: Controller,
    pub clock: C,
    pub cell: K,
    pub messages: M,
    pub hook: H,
    pub stats: LoopStats,
    inputs: CycleInputs,
    /// A command for the next cycle from an in-process driver ([`Runner::send`]).
    queued: Option<OperatorCommand>,
    /// The reply to the last command a cycle carried.
    reply: Option<CommandReply>,
}

impl<C: Clock, K: CellIo, M: MessageIo, H: CycleHook<K>> Runner<C, K, M, H> {
    pub fn new(controller: Controller, clock: C, cell: K, messages: M, hook: H) -> Self {
        Self {
            controller,
            clock,
            cell,
            messages,
            hook,
            stats: LoopStats::default(),
            inputs: CycleInputs::default(),
            queued: None,
            reply: None,
        }
    }

    /// Queues `cmd` for the next cycle, for a driver in this process (lockstep runs, tests): it
    /// takes the same path as a command from the message side, [`CycleInputs::command`], in a
    /// cycle whose message side brought none. Its reply is [`Self::take_reply`] after that
    /// cycle.
    pub fn send(&mut self, cmd: OperatorCommand) {
        self.queued = Some(cmd);
        self.reply = None;
    }

    /// The reply to the last command a cycle carried, once.
    pub fn take_reply(&mut self) -> Option<CommandReply> {
        self.reply.take()
    }

    /// [`Self::send`], one cycle, and the reply (`None` only when the run stopped before the
    /// cycle ran).
    pub fn command(&mut self, cmd: OperatorCommand) -> Option<CommandReply> {
        self.send(cmd);
        self.run_cycles(1);
        self.take_reply()
    }

    /// Runs `cycles` cycles (or until a completed shutdown), with the default status rate.
    pub fn run_cycles(&mut self, cycles: u64) {
        let stop = AtomicBool::new(false);
        self.run(
            &RunLimits {
                max_cycles: cycles,
                ..RunLimits::default()
            },
            &stop,
        );
    }

    /// Runs until `limits`, `stop` or a completed shutdown. Nothing in here allocates.
    pub fn run(&mut self, limits: &RunLimits, stop: &AtomicBool) {
        let period = self.controller.params().period_ns;
        let mut pace = Deadlines::start(&mut self.clock, period);
        let mut last_mode = u8::MAX;
        while pace.more(limits, stop) {
            let woke = pace.wait(&mut self.clock, &mut self.stats);
            self.step_once(woke, limits, &mut last_mode);
            pace.done(&mut self.clock, &mut self.stats, woke);
            if self.controller.outputs().shutdown_complete {
                break;
            }
        }
    }

    /// One cycle's body (exchange, messages, step, write, publish) at time `now_ns`.
    pub fn step_once(&mut self, now_ns: u64, limits: &RunLimits, last_mode: &mut u8) {
        self.inputs.hal_ok = self.cell.exchange(now_ns, &mut self.inputs.arms);
        self.inputs.correction = None;
        self.inputs.features = None;
        self.inputs.command = None;
        self.inputs.consecutive_overruns = self.stats.consecutive_overruns;
        self.messages.receive(&mut self.inputs);
        if self.inputs.command.is_none() {
            self.inputs.command = self.queued.take();
        }
        self.hook
            .before_step(self.stats.cycles, now_ns, &self.cell, &mut self.inputs);
        let cycle = self.stats.cycles;
        self.stats.cycles += 1;
        self.controller.step(&self.inputs, now_ns);
        if let Some((image_ns, published_ns)) = self.controller.applied_correction() {
            self.stats
                .correction_latency
                .record(now_ns.saturating_sub(image_ns));
            self.stats
                .correction_pickup
                .record(now_ns.saturating_sub(published_ns));
        }
        let out = self.controller.outputs();
        self.cell.write(out);
        if out.reply.is_some() {
            self.reply = out.reply;
        }
        self.hook.after_step(cycle, now_ns, &self.cell, out);
        let status_due = out.status.mode != *last_mode
            || (limits.status_every > 0 && self.stats.cycles.is_multiple_of(limits.status_every));
        if status_due {
            *last_mode = out.status.mode;
            let mut status = out.status;
            status.overruns = self.stats.overruns;
            status.wake_latency = self.stats.wake_latency.summary();
            status.compute = self.stats.compute.summary();
            self.messages.publish(out, Some(&status));
        } else {
            self.messages.publish(out, None);
        }
    }

    /// The exit summary of the run so far.
    pub fn summary(&self) -> RunSummary {
        RunSummary::new(&self.stats, &self.controller)
    }
}

/// The loop's pacing: absolute deadlines `start + k * period`, the wake-up latency against
/// each, the compute time, and missed deadlines counted and skipped, never caught up. The
/// controller's [`Runner::run`] and the timing [`probe`] share it, so that the two can be
/// compared.
#[derive(Debug, Clone, Copy)]
pub struct Deadlines {
    start: u64,
    deadline: u64,
    period: u64,
    cycles: u64,
}

impl Deadlines {
    /// The first deadline one `period_ns` from now.
    pub fn start<C: Clock>(clock: &mut C, period_ns: u64) -> Self {
        let start = clock.now_ns();
        Self {
            start,
            deadline: start + period_ns,
            period: period_ns,
            cycles: 0,
        }
    }

    /// Whether another cycle fits `limits` and no stop was asked for.
    pub fn more(&self, limits: &RunLimits, stop: &AtomicBool) -> bool {
        self.cycles < limits.max_cycles
            && self.deadline.saturating_sub(self.start) <= limits.max_duration_ns
            && !stop.load(Ordering::Relaxed)
    }

    /// Sleeps to the next deadline and records how late the wake-up was; returns its time.
    pub fn wait<C: Clock>(&mut self, clock: &mut C, stats: &mut LoopStats) -> u64 {
        clock.sleep_until(self.deadline);
        let woke = clock.now_ns();
        stats
            .wake_latency
            .record(woke.saturating_sub(self.deadline));
        woke
    }

    /// Ends the cycle that woke at `woke`: records its compute time and moves to the next
    /// deadline, skipping (and counting as overruns) those already past.
    pub fn done<C: Clock>(&mut self, clock: &mut C, stats: &mut LoopStats, woke: u64) {
        self.cycles += 1;
        let end = clock.now_ns();
        stats.compute.record(end.saturating_sub(woke));
        let next = self.deadline + self.period;
        if end > next {
            let missed = (end - self.deadline) / self.period;
            stats.overruns += missed;
            stats.consecutive_overruns = stats.consecutive_overruns.saturating_add(1);
            self.deadline += (missed + 1) * self.period;
        } else {
            stats.consecutive_overruns = 0;
            self.deadline = next;
        }
    }
}

/// The loop's timing with nothing inside it: [`Deadlines`] at `period_ns` on `clock` until
/// `limits` or `stop`, each cycle's body empty. Run in the controller's process with its
/// real-time settings, it shows what the machine allows; the controller's own wake-ups beside
/// it show what the loop's work and its neighbours cost. `stats.cycles` counts the cycles.
pub fn probe<C: Clock>(
    clock: &mut C,
    period_ns: u64,
    limits: &RunLimits,
    stop: &AtomicBool,
) -> LoopStats {
    let mut stats = LoopStats::default();
    let mut pace = Deadlines::start(clock, period_ns);
    while pace.more(limits, stop) {
        let woke = pace.wait(clock, &mut stats);
        stats.cycles += 1;
        pace.done(clock, &mut stats, woke);
    }
    stats
}

/// The exit summary of a [`probe`]: `{"cycles", "overruns", "wake_latency_us": {...}}`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ProbeSummary {
    pub cycles: u64,
    pub overruns: u64,
    pub wake_latency_us: LatencyUs,
}

impl From<&LoopStats> for ProbeSummary {
    fn from(stats: &LoopStats) -> Self {
        Self {
            cycles: stats.cycles,
            overruns: stats.overruns,
            wake_latency_us: stats.wake_latency.summary().into(),
        }
    }
}

/// Latency percentiles in microseconds, for JSON.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LatencyUs {
    pub p50: f64,
    pub p99: f64,
    pub p999: f64,
    pub max: f64,
}

impl From<LatencySummary> for LatencyUs {
    fn from(s: LatencySummary) -> Self {
        Self {
            p50: s.p50_ns as f64 / 1e3,
            p99: s.p99_ns as f64 / 1e3,
            p999: s.p999_ns as f64 / 1e3,
            max: s.max_ns as f64 / 1e3,
        }
    }
}

/// One fault of the summary.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FaultEntry {
    pub stamp_ns: u64,
    pub cause: &'static str,
    pub arm: Option<u8>,
    pub joint: Option<u8>,
    pub value: Option<f64>,
}

/// The exit summary: `{"cycles", "overruns", "faults": [...], "wake_latency_us": {...},
/// "compute_us": {...}}`.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RunSummary {
    pub cycles: u64,
    pub overruns: u64,
    pub faults: Vec<FaultEntry>,
    pub wake_latency_us: LatencyUs,
    pub compute_us: LatencyUs,
    /// Corrections applied, and per applied correction its image's capture to the applying
    /// cycle and its publication to the applying cycle.
    pub corrections_applied: u64,
    pub correction_latency_us: LatencyUs,
    pub correction_pickup_us: LatencyUs,
}

impl RunSummary {
    /// Built after the loop (allocates).
    pub fn new(stats: &LoopStats, controller: &Controller) -> Self {
        let faults = controller
            .fault_log()
            .entries()
            .iter()
            .map(|f| FaultEntry {
                stamp_ns: f.stamp_ns,
                cause: fault_name(f.cause),
                arm: (f.arm != u8::MAX).then_some(f.arm),
                joint: (f.joint != u8::MAX).then_some(f.joint),
                value: f.value.is_finite().then_some(f.value),
            })
            .collect();
        Self {
            cycles: stats.cycles,
            overruns: stats.overruns,
            faults,
            wake_latency_us: stats.wake_latency.summary().into(),
            compute_us: stats.compute.summary().into(),
            corrections_applied: stats.correction_latency.count(),
            correction_latency_us: stats.correction_latency.summary().into(),
            correction_pickup_us: stats.correction_pickup.summary().into(),
        }
    }

    /// Human-readable lines.
    pub fn to_text(&self) -> String {
        let l = |name: &str, s: &LatencyUs| {
            format!(
                "{name}: p50 {:.1} us, p99 {:.1} us, p99.9 {:.1} us, max {:.1} us",
                s.p50, s.p99, s.p999, s.max
            )
        };
        let mut out = format!(
            "cycles {}, overruns {}, faults {}\n{}\n{}\n",
            self.cycles,
            self.overruns,
            self.faults.len(),
            l("wake-up latency", &self.wake_latency_us),
            l("compute", &self.compute_us)
        );
        if self.corrections_applied > 0 {
            out.push_str(&format!(
                "{} corrections applied\n{}\n{}\n",
                self.corrections_applied,
                l("image capture to applied", &self.correction_latency_us),
                l("publication to applied", &self.correction_pickup_us)
            ));
        }
        for f in &self.faults {
            out.push_str(&format!(
                "fault at {} ns: {} (arm {:?}, joint {:?}, value {:?})\n",
                f.stamp_ns, f.cause, f.arm, f.joint, f.value
            ));
        }
        out
    }

    /// The JSON document.
    ///
    /// # Errors
    /// Never in practice (the types serialise infallibly); serde_json's error otherwise.
    pub fn to_json(&self) -> Result<String, serde_json::Error> {
        serde_json::to_string_pretty(self)
    }
}

/// What real-time setup achieved: one line per setting that was not applied.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RtReport {
    pub applied: Vec<String>,
    pub not_applied: Vec<String>,
}

fn errno_text() -> String {
    std::io::Error::last_os_error().to_string()
}

/// Applies SCHED_FIFO, CPU affinity and mlockall to the calling thread/process as configured.
/// Nothing is skipped silently: each setting is either applied or reported with its reason.
/// Call after every IPC port exists (iceoryx2's shared memory must be mapped before
/// `mlockall`).
pub fn apply_rt(rt: &RtConfig) -> RtReport {
    let mut r = RtReport::default();
    if rt.sched_fifo_priority > 0 {
        let param = libc::sched_param {
            sched_priority: rt.sched_fifo_priority as libc::c_int,
        };
        // SAFETY: a valid sched_param for the calling thread (pid 0).
        let rc = unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) };
        if rc == 0 {
            r.applied
                .push(format!("SCHED_FIFO priority {}", rt.sched_fifo_priority));
        } else {
            r.not_applied.push(format!(
                "SCHED_FIFO priority {} not applied: {} (needs CAP_SYS_NICE or an rtprio limit)",
                rt.sched_fifo_priority,
                errno_text()
            ));
        }
    } else {
        r.not_applied
            .push("SCHED_FIFO not requested (rt.sched_fifo_priority = 0)".to_owned());
    }
    match rt.cpu {
        Some(cpu) => {
            // SAFETY: cpu_set_t is plain data; CPU_SET stays within it (cpu < CPU_SETSIZE was
            // validated with the config).
            let rc = unsafe {
                let mut set: libc::cpu_set_t = core::mem::zeroed();
                libc::CPU_SET(cpu as usize, &mut set);
                libc::sched_setaffinity(0, core::mem::size_of::<libc::cpu_set_t>(), &set)
            };
            if rc == 0 {
                r.applied.push(format!("pinned to CPU {cpu}"));
            } else {
                r.not_applied
                    .push(format!("CPU affinity {cpu} not applied: {}", errno_text()));
            }
        }
        None => r
            .not_applied
            .push("CPU affinity not requested (rt.cpu absent)".to_owned()),
    }
    if rt.mlockall {
        // SAFETY: mlockall has no memory-safety preconditions.
        let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
        if rc == 0 {
            r.applied
                .push("mlockall(MCL_CURRENT | MCL_FUTURE)".to_owned());
        } else {
            r.not_applied.push(format!(
                "mlockall not applied: {} (needs CAP_IPC_LOCK or a memlock limit)",
                errno_text()
            ));
        }
    } else {
        r.not_applied
            .push("mlockall not requested (rt.mlockall = false)".to_owned());
    }
    r
}

/// Pre-faults `bytes` of stack so the loop never takes a page fault growing it.
pub fn prefault_stack() {
    const BYTES: usize = 256 * 1024;
    let mut buf = [0u8; BYTES];
    for i in (0..BYTES).step_by(4096) {
        // SAFETY: i < BYTES; volatile keeps the writes from being optimised away.
        unsafe { core::ptr::write_volatile(buf.as_mut_ptr().add(i), 1) };
    }
    core::hint::black_box(&buf);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_probe_keeps_the_loops_deadlines_and_records_each_wake_up() {
        let mut clock = SimClock {
            now_ns: 5_000_000,
            wake_delay_ns: 3_000,
            ..SimClock::default()
        };
        let stop = AtomicBool::new(false);
        let limits = RunLimits {
            max_cycles: 100,
            ..RunLimits::default()
        };
        let stats = probe(&mut clock, 1_000_000, &limits, &stop);
        assert_eq!(stats.cycles, 100);
        assert_eq!(stats.overruns, 0);
        assert_eq!(stats.wake_latency.count(), 100);
        assert_eq!(stats.wake_latency.max(), 3_000);
        // Absolute deadlines: the 100th wake-up is 100 periods after the start, plus the delay.
        assert_eq!(clock.now_ns, 5_000_000 + 100 * 1_000_000 + 3_000);
    }
}
