//! `vservo bench ipc`: cross-process ping-pong latency, iceoryx2 against a Unix domain socket.
//!
//! For each payload (a `RobotState` and a 640x480 Mono8 frame) and each transport, this
//! process starts a peer (`vservo ipc-peer`) that echoes every message back, and times
//! `--samples` round trips after a warm-up. The figures are one-way latencies, round trip / 2,
//! as in iceoryx2's own `benchmark-publish-subscribe`.
//!
//! Both sides busy-poll on both transports (non-blocking socket reads, iceoryx2 `receive`), so
//! the comparison measures the transports, not the scheduler's wake-up. Each side moves its
//! message the way the vservo processes do: over iceoryx2 the camera renders straight into the
//! loaned shared-memory sample and perception reads it in place, so the transport itself copies
//! nothing (the benchmark writes the header and the first row of each frame, as a stand-in for
//! the renderer, after filling every sample once in the warm-up); over the socket the producer's
//! frame buffer is written into the kernel and read out into the consumer's buffer, two copies
//! of all 307,200 bytes each way, which is the cost the socket adds.

use anyhow::{Context, bail};
use clap::{Args as ClapArgs, ValueEnum};
use ipc_types::node::{self, Svc};
use ipc_types::services::PubSubSpec;
use ipc_types::{FrameHeader, RobotState};
use serde::Serialize;
use std::io::{ErrorKind, Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const FRAME_W: u32 = 640;
const FRAME_H: u32 = 480;
const FRAME_BYTES: usize = (FRAME_W * FRAME_H) as usize;
/// Sequence number that tells a peer to exit.
const STOP_SEQ: u64 = u64::MAX;
/// Sends that write every byte of the frame, so that each sample of the pool is initialised.
const FULL_WRITES: u64 = 256;
/// A peer that does not answer within this long is considered dead.
const PEER_TIMEOUT: Duration = Duration::from_secs(10);

#[derive(Debug, ClapArgs)]
pub struct Args {
    /// Timed round trips per payload and transport.
    #[arg(long, default_value_t = 20_000)]
    pub samples: usize,
    /// Untimed round trips first (at least 256: the warm-up initialises the sample pool).
    #[arg(long, default_value_t = 1_000)]
    pub warmup: usize,
    /// Also write the figures as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Transport {
    Iceoryx2,
    Uds,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Payload {
    RobotState,
    Frame,
}

impl Payload {
    fn name(self) -> &'static str {
        match self {
            Self::RobotState => "robot_state",
            Self::Frame => "frame_640x480",
        }
    }

    fn bytes(self) -> usize {
        match self {
            Self::RobotState => size_of::<RobotState>(),
            Self::Frame => FRAME_BYTES,
        }
    }
}

#[derive(Debug, ClapArgs)]
pub struct PeerArgs {
    #[arg(long, value_enum)]
    transport: Transport,
    #[arg(long, value_enum)]
    payload: Payload,
    /// iceoryx2 prefix (iceoryx2) or socket path (uds).
    #[arg(long)]
    endpoint: String,
}

#[derive(Debug, Clone, Copy, Serialize)]
struct Percentiles {
    p50_us: f64,
    p99_us: f64,
    p999_us: f64,
    max_us: f64,
}

impl Percentiles {
    fn of(mut one_way_ns: Vec<u64>) -> Self {
        one_way_ns.sort_unstable();
        let at = |q: f64| {
            let i = ((one_way_ns.len() as f64 - 1.0) * q).round() as usize;
            one_way_ns[i] as f64 / 1_000.0
        };
        Self {
            p50_us: at(0.50),
            p99_us: at(0.99),
            p999_us: at(0.999),
            max_us: at(1.0),
        }
    }
}

#[derive(Debug, Serialize)]
struct PayloadReport {
    name: &'static str,
    bytes: usize,
    iceoryx2: Percentiles,
    uds: Percentiles,
    ratio_p50: f64,
}

#[derive(Debug, Serialize)]
struct Report {
    samples: usize,
    method: &'static str,
    payloads: Vec<PayloadReport>,
}

/// Runs the benchmark and prints the table.
///
/// # Errors
/// When a peer cannot be started or stops answering.
pub fn run(args: Args) -> anyhow::Result<()> {
    if args.samples == 0 {
        bail!("--samples: 0 is not a sample count; expected at least 1");
    }
    if (args.warmup as u64) < FULL_WRITES {
        bail!(
            "--warmup: {} is too short; expected at least {FULL_WRITES}",
            args.warmup
        );
    }
    let exe = std::env::current_exe().context("locating the vservo executable for the peer")?;
    let mut payloads = Vec::new();
    for payload in [Payload::RobotState, Payload::Frame] {
        let ice = measure(&exe, Transport::Iceoryx2, payload, &args)?;
        let uds = measure(&exe, Transport::Uds, payload, &args)?;
        payloads.push(PayloadReport {
            name: payload.name(),
            bytes: payload.bytes(),
            ratio_p50: uds.p50_us / ice.p50_us,
            iceoryx2: ice,
            uds,
        });
    }
    let report = Report {
        samples: args.samples,
        method: "one-way latency = round trip / 2, both sides busy-polling, separate processes",
        payloads,
    };
    print_table(&report);
    if let Some(path) = &args.json {
        let text = serde_json::to_string_pretty(&report)?;
        std::fs::write(path, text + "\n").with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}

fn print_table(report: &Report) {
    println!(
        "vservo bench ipc: {} samples each; {}",
        report.samples, report.method
    );
    println!(
        "{:<15} {:>8}  {:<9} {:>9} {:>9} {:>9} {:>9}",
        "payload", "bytes", "transport", "p50_us", "p99_us", "p99.9_us", "max_us"
    );
    for p in &report.payloads {
        for (name, q) in [("iceoryx2", &p.iceoryx2), ("uds", &p.uds)] {
            println!(
                "{:<15} {:>8}  {:<9} {:>9.2} {:>9.2} {:>9.2} {:>9.2}",
                p.name, p.bytes, name, q.p50_us, q.p99_us, q.p999_us, q.max_us
            );
        }
    }
    for p in &report.payloads {
        println!("ratio UDS/iceoryx2 p50, {}: {:.1}x", p.name, p.ratio_p50);
    }
}

/// Kills and reaps the peer however the measurement ends.
struct PeerGuard(Child);

impl Drop for PeerGuard {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn spawn_peer(
    exe: &Path,
    transport: Transport,
    payload: Payload,
    endpoint: &str,
) -> anyhow::Result<PeerGuard> {
    let transport = match transport {
        Transport::Iceoryx2 => "iceoryx2",
        Transport::Uds => "uds",
    };
    let payload = match payload {
        Payload::RobotState => "robot-state",
        Payload::Frame => "frame",
    };
    let child = Command::new(exe)
        .args([
            "ipc-peer",
            "--transport",
            transport,
            "--payload",
            payload,
            "--endpoint",
            endpoint,
        ])
        .stdin(Stdio::null())
        .spawn()
        .context("starting the ipc peer")?;
    Ok(PeerGuard(child))
}

fn measure(
    exe: &Path,
    transport: Transport,
    payload: Payload,
    args: &Args,
) -> anyhow::Result<Percentiles> {
    let tag = format!("vbench_{}_{}", std::process::id(), payload.name());
    let total = args.warmup + args.samples;
    let mut one_way = Vec::with_capacity(args.samples);
    match transport {
        Transport::Iceoryx2 => {
            let mut ends = IceoryxEnds::open(&tag, payload, Side::Initiator)?;
            let _peer = spawn_peer(exe, transport, payload, &tag)?;
            ends.wait_connected()?;
            for seq in 0..total as u64 {
                let t0 = Instant::now();
                ends.send(seq)?;
                ends.wait_echo(seq)?;
                if seq as usize >= args.warmup {
                    one_way.push(t0.elapsed().as_nanos() as u64 / 2);
                }
            }
            ends.send(STOP_SEQ)?;
        }
        Transport::Uds => {
            let path = std::env::temp_dir().join(format!("{tag}.sock"));
            let _ = std::fs::remove_file(&path);
            let listener =
                UnixListener::bind(&path).with_context(|| format!("binding {}", path.display()))?;
            let _peer = spawn_peer(exe, transport, payload, &path.to_string_lossy())?;
            let (stream, _) = listener
                .accept()
                .context("accepting the peer's connection")?;
            let _ = std::fs::remove_file(&path);
            let mut ends = UdsEnds::new(stream, payload)?;
            for seq in 0..total as u64 {
                let t0 = Instant::now();
                ends.send(seq)?;
                ends.wait_echo(seq)?;
                if seq as usize >= args.warmup {
                    one_way.push(t0.elapsed().as_nanos() as u64 / 2);
                }
            }
            ends.send(STOP_SEQ)?;
        }
    }
    Ok(Percentiles::of(one_way))
}

/// The peer: echoes every message until it receives [`STOP_SEQ`].
///
/// # Errors
/// When the transport fails or the initiator goes silent.
pub fn peer(args: PeerArgs) -> anyhow::Result<()> {
    match args.transport {
        Transport::Iceoryx2 => {
            let mut ends = IceoryxEnds::open(&args.endpoint, args.payload, Side::Echo)?;
            loop {
                let seq = ends.wait_any()?;
                if seq == STOP_SEQ {
                    return Ok(());
                }
                ends.echo(seq)?;
            }
        }
        Transport::Uds => {
            let stream = UnixStream::connect(&args.endpoint)
                .with_context(|| format!("connecting to {}", args.endpoint))?;
            let mut ends = UdsEnds::new(stream, args.payload)?;
            loop {
                let seq = ends.wait_any()?;
                if seq == STOP_SEQ {
                    return Ok(());
                }
                ends.send(seq)?;
            }
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Side {
    Initiator,
    Echo,
}

type StateFactory = node::PubSub<RobotState>;
type FrameFactory = node::FrameService;

/// One side of the iceoryx2 ping-pong: a publisher on one service, a subscriber on the other.
enum IceoryxEnds {
    State {
        tx: node::Publisher<RobotState>,
        rx: node::Subscriber<RobotState>,
        _services: (StateFactory, StateFactory),
        _node: iceoryx2::prelude::Node<Svc>,
    },
    Frame {
        tx: iceoryx2::port::publisher::Publisher<Svc, [u8], FrameHeader>,
        rx: iceoryx2::port::subscriber::Subscriber<Svc, [u8], FrameHeader>,
        /// Pixels written into every sample during the warm-up.
        source: Vec<u8>,
        /// Frames sent so far.
        sent: u64,
        _services: (FrameFactory, FrameFactory),
        _node: iceoryx2::prelude::Node<Svc>,
    },
}

fn spec(name: &'static str) -> PubSubSpec {
    PubSubSpec {
        name,
        ..ipc_types::services::ROBOT_STATE
    }
}

impl IceoryxEnds {
    fn open(prefix: &str, payload: Payload, side: Side) -> anyhow::Result<Self> {
        let config = node::config(Some(prefix))?;
        let n = node::create_node(
            if side == Side::Initiator {
                "bench-initiator"
            } else {
                "bench-echo"
            },
            &config,
        )?;
        let (ping, pong) = (spec("bench/ping"), spec("bench/pong"));
        let (tx_spec, rx_spec) = if side == Side::Initiator {
            (ping, pong)
        } else {
            (pong, ping)
        };
        Ok(match payload {
            Payload::RobotState => {
                let tx_service = node::open_pubsub::<RobotState>(&n, &tx_spec)?;
                let rx_service = node::open_pubsub::<RobotState>(&n, &rx_spec)?;
                Self::State {
                    tx: node::publisher(&tx_service, &tx_spec)?,
                    rx: node::subscriber(&rx_service, &rx_spec, 1)?,
                    _services: (tx_service, rx_service),
                    _node: n,
                }
            }
            Payload::Frame => {
                let tx_service = node::open_frames(&n, &tx_spec)?;
                let rx_service = node::open_frames(&n, &rx_spec)?;
                let tx = tx_service
                    .publisher_builder()
                    .initial_max_slice_len(FRAME_BYTES)
                    .create()
                    .map_err(|e| node::port_error(tx_spec.name, &e))?;
                let rx = rx_service
                    .subscriber_builder()
                    .buffer_size(1)
                    .create()
                    .map_err(|e| node::port_error(rx_spec.name, &e))?;
                Self::Frame {
                    tx,
                    rx,
                    source: (0..FRAME_BYTES).map(|i| (i * 7) as u8).collect(),
                    sent: 0,
                    _services: (tx_service, rx_service),
                    _node: n,
                }
            }
        })
    }

    /// Waits until a probe makes the round trip: both sides are connected, no ping is lost.
    fn wait_connected(&mut self) -> anyhow::Result<()> {
        self.probe()
    }

    fn probe(&mut self) -> anyhow::Result<()> {
        let start = Instant::now();
        loop {
            self.send(STOP_SEQ - 1)?;
            let until = Instant::now() + Duration::from_millis(50);
            while Instant::now() < until {
                if self.try_receive()? == Some(STOP_SEQ - 1) {
                    return Ok(());
                }
            }
            if start.elapsed() > PEER_TIMEOUT {
                bail!("the iceoryx2 peer never echoed a probe within {PEER_TIMEOUT:?}");
            }
        }
    }

    fn send(&mut self, seq: u64) -> anyhow::Result<()> {
        match self {
            Self::State { tx, .. } => {
                let mut state = RobotState::new(seq, 0);
                state.arms[0].q_rad[0] = seq as f64;
                node::publish(tx, &state)?;
            }
            Self::Frame {
                tx, source, sent, ..
            } => {
                let mut sample = tx
                    .loan_slice_uninit(FRAME_BYTES)
                    .map_err(|e| anyhow::anyhow!("loan: {e:?}"))?;
                *sample.user_header_mut() = FrameHeader::mono8(FRAME_W, FRAME_H, seq, 0);
                let sample = if *sent < FULL_WRITES {
                    sample.write_from_slice(source)
                } else {
                    let row = FRAME_W as usize;
                    for (dst, src) in sample.payload_mut()[..row].iter_mut().zip(&source[..row]) {
                        dst.write(src.wrapping_add(seq as u8));
                    }
                    // SAFETY: the first FULL_WRITES sends wrote every byte of every sample of
                    // the publisher's pool (far more sends than the pool has samples), and the
                    // pool's samples are reused in place; this send wrote the first row anew.
                    unsafe { sample.assume_init() }
                };
                sample.send().map_err(|e| anyhow::anyhow!("send: {e:?}"))?;
                *sent += 1;
            }
        }
        Ok(())
    }

    /// Echo side: answers with a message of the same size.
    fn echo(&mut self, seq: u64) -> anyhow::Result<()> {
        self.send(seq)
    }

    fn try_receive(&mut self) -> anyhow::Result<Option<u64>> {
        Ok(match self {
            Self::State { rx, .. } => node::newest(rx, 4)?.map(|s| s.seq),
            Self::Frame { rx, .. } => match rx
                .receive()
                .map_err(|e| anyhow::anyhow!("receive: {e:?}"))?
            {
                Some(sample) => {
                    if sample.payload().len() != FRAME_BYTES {
                        bail!(
                            "frame of {} bytes, expected {FRAME_BYTES}",
                            sample.payload().len()
                        );
                    }
                    // The initiator reads in place, as perception does: it touches the last
                    // byte so the mapping is really used, and copies nothing.
                    std::hint::black_box(sample.payload()[FRAME_BYTES - 1]);
                    Some(sample.user_header().seq)
                }
                None => None,
            },
        })
    }

    fn wait_echo(&mut self, seq: u64) -> anyhow::Result<()> {
        let start = Instant::now();
        loop {
            match self.try_receive()? {
                Some(s) if s == seq => return Ok(()),
                Some(_) => {}
                None if start.elapsed() > PEER_TIMEOUT => {
                    bail!("no echo of message {seq} within {PEER_TIMEOUT:?}")
                }
                None => std::hint::spin_loop(),
            }
        }
    }

    fn wait_any(&mut self) -> anyhow::Result<u64> {
        let start = Instant::now();
        loop {
            if let Some(seq) = self.try_receive()? {
                return Ok(seq);
            }
            if start.elapsed() > PEER_TIMEOUT {
                bail!("the initiator went silent for {PEER_TIMEOUT:?}");
            }
            std::hint::spin_loop();
        }
    }
}

/// One side of the socket ping-pong: a length-implied message of the payload's size.
struct UdsEnds {
    stream: UnixStream,
    buf: Vec<u8>,
}

impl UdsEnds {
    fn new(stream: UnixStream, payload: Payload) -> anyhow::Result<Self> {
        stream.set_nonblocking(true)?;
        Ok(Self {
            stream,
            buf: (0..payload.bytes()).map(|i| (i * 7) as u8).collect(),
        })
    }

    fn send(&mut self, seq: u64) -> anyhow::Result<()> {
        self.buf[..8].copy_from_slice(&seq.to_le_bytes());
        let mut off = 0;
        let start = Instant::now();
        while off < self.buf.len() {
            match self.stream.write(&self.buf[off..]) {
                Ok(0) => bail!("the peer closed the socket"),
                Ok(n) => off += n,
                Err(e) if e.kind() == ErrorKind::WouldBlock => {
                    if start.elapsed() > PEER_TIMEOUT {
                        bail!("socket full for {PEER_TIMEOUT:?}");
                    }
                    std::hint::spin_loop();
                }
                Err(e) => return Err(e.into()),
            }
        }
        Ok(())
    }

    fn wait_any(&mut self) -> anyhow::Result<u64> {
        let mut off = 0;
        let start = Instant::now();
        while off < self.buf.len() {
            match self.stream.read(&mut self.buf[off..]) {
                Ok(0) => bail!("the peer closed the socket"),
                Ok(n) => off += n,
                Err(e) if e.kind() == ErrorKind::WouldBlock => {
                    if start.elapsed() > PEER_TIMEOUT {
                        bail!("no message for {PEER_TIMEOUT:?}");
                    }
                    std::hint::spin_loop();
                }
                Err(e) => return Err(e.into()),
            }
        }
        let mut seq = [0u8; 8];
        seq.copy_from_slice(&self.buf[..8]);
        Ok(u64::from_le_bytes(seq))
    }

    fn wait_echo(&mut self, seq: u64) -> anyhow::Result<()> {
        let got = self.wait_any()?;
        if got != seq {
            bail!("echo of message {got}, expected {seq}");
        }
        Ok(())
    }
}
