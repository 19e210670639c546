//! The other end of `hal::can`: simulated ATI force/torque sensors on an in-memory CAN bus.
//!
//! This kernel has no SocketCAN (docs/design.md section 8), so the CAN master
//! ([`hal::can::CanFt`]) is tested against [`MemoryCan`], a [`CanTransport`] whose far end is
//! a set of [`AtiFtNode`]s: the frames the master sends reach every node when the master next
//! looks at the bus (`recv`), and what the nodes answer queues for it. [`SensorsOnCan`] wraps
//! the world's bus so that after every exchange each sensor node holds the world's F/T
//! reading, as the real sensor samples the wrist. `CanFt` sends its requests, runs the
//! world's exchange, then collects: the nodes answer with the sample of that same cycle, as
//! a real sensor answering a request that reached it during the drive bus's exchange does.
//!
//! Faults for tests: a node can be silenced or made to send a short reply, and frames of other
//! nodes (or late replies) can be put on the bus.

use std::collections::VecDeque;
use std::convert::Infallible;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use hal::CellBus;
use hal::can::{CanTransport, Frame, ati};
use ipc_types::bus::{BusInputs, BusOutputs, FtInput};

/// How a simulated sensor misbehaves.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum NodeFault {
    #[default]
    None,
    /// Answers nothing.
    Silent,
    /// Its second reply has 6 bytes instead of 8.
    ShortReply,
    /// Reports a gauge error in its status (as it does for the world's sensor errors).
    GaugeError,
}

/// One simulated ATI F/T sensor.
#[derive(Debug, Clone)]
pub struct AtiFtNode {
    pub base_id: u16,
    pub scaling: ati::Scaling,
    pub fault: NodeFault,
    reading: FtInput,
    /// The sensor's own bias (request 0x04), subtracted from what it sends.
    bias: ipc_types::Wrench,
    counter: u16,
    requests: u64,
}

impl AtiFtNode {
    pub fn new(base_id: u16, scaling: ati::Scaling) -> Self {
        Self {
            base_id,
            scaling,
            fault: NodeFault::None,
            reading: FtInput::default(),
            bias: ipc_types::Wrench::default(),
            counter: 0,
            requests: 0,
        }
    }

    /// What the gauges read now (the world's sample).
    pub fn set_reading(&mut self, ft: &FtInput) {
        self.reading = *ft;
    }

    /// What the gauges read now.
    pub fn reading(&self) -> &FtInput {
        &self.reading
    }

    /// Sets the 16-bit sample counter the next reply counts on from.
    pub fn set_counter(&mut self, counter: u16) {
        self.counter = counter;
    }

    /// Sample requests answered.
    pub fn requests(&self) -> u64 {
        self.requests
    }

    /// Handles one frame from the bus, pushing any answer to `tx`.
    pub fn on_frame(&mut self, f: &Frame, tx: &mut impl FnMut(Frame)) {
        if f.id() != self.base_id || self.fault == NodeFault::Silent {
            return;
        }
        match f.data().first() {
            Some(&ati::REQUEST_SAMPLE) => {
                self.requests += 1;
                self.counter = self.counter.wrapping_add(1);
                let mut w = self.reading.wrench;
                for k in 0..3 {
                    w.force_n[k] -= self.bias.force_n[k];
                    w.torque_nm[k] -= self.bias.torque_nm[k];
                }
                let status = if self.reading.status & ati::FT_INPUT_ERROR != 0
                    || self.fault == NodeFault::GaugeError
                {
                    ati::STATUS_ERROR
                } else {
                    0
                };
                let [a, b] = ati::Sample::from_wrench(&w, &self.scaling, status, self.counter)
                    .encode(self.base_id);
                tx(a);
                if self.fault == NodeFault::ShortReply {
                    let short = Frame::new(b.id(), &b.data()[..6]).unwrap_or(b);
                    tx(short);
                } else {
                    tx(b);
                }
            }
            Some(&ati::REQUEST_BIAS) => self.bias = self.reading.wrench,
            _ => {}
        }
    }
}

#[derive(Debug)]
struct Inner {
    nodes: Vec<AtiFtNode>,
    /// Frames the master sent that the nodes have not seen yet.
    to_nodes: VecDeque<Frame>,
    to_master: VecDeque<Frame>,
    sent: u64,
}

impl Inner {
    /// The nodes handle what the master sent.
    fn deliver(&mut self) {
        let Self {
            nodes,
            to_nodes,
            to_master,
            ..
        } = self;
        while let Some(frame) = to_nodes.pop_front() {
            for n in nodes.iter_mut() {
                n.on_frame(&frame, &mut |f| to_master.push_back(f));
            }
        }
    }
}

/// An in-memory CAN bus: the master's [`CanTransport`], with simulated nodes on the far end.
/// Clones share the bus (one for the master, one for the test or the world's feed).
#[derive(Debug, Clone)]
pub struct MemoryCan {
    inner: Arc<Mutex<Inner>>,
}

impl MemoryCan {
    pub fn new(nodes: Vec<AtiFtNode>) -> Self {
        Self {
            inner: Arc::new(Mutex::new(Inner {
                nodes,
                to_nodes: VecDeque::new(),
                to_master: VecDeque::new(),
                sent: 0,
            })),
        }
    }

    /// The cell's sensors, one on each of `base_ids`, with the simulator's scaling.
    pub fn cell(base_ids: &[u16]) -> Self {
        Self::new(
            base_ids
                .iter()
                .map(|b| AtiFtNode::new(*b, ati::Scaling::SIM))
                .collect(),
        )
    }

    fn lock(&self) -> MutexGuard<'_, Inner> {
        // A test that panicked while holding the bus poisons it; the data is still whole.
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Runs `f` on node `i`.
    pub fn with_node<R>(&self, i: usize, f: impl FnOnce(&mut AtiFtNode) -> R) -> R {
        f(&mut self.lock().nodes[i])
    }

    /// Puts a frame from some other node on the bus.
    pub fn inject(&self, frame: Frame) {
        self.lock().to_master.push_back(frame);
    }

    /// Frames the master sent.
    pub fn sent(&self) -> u64 {
        self.lock().sent
    }

    /// Every node samples `ft[node]`.
    pub fn set_readings(&self, ft: &[FtInput]) {
        let mut g = self.lock();
        for (n, r) in g.nodes.iter_mut().zip(ft) {
            n.set_reading(r);
        }
    }
}

impl CanTransport for MemoryCan {
    type Error = Infallible;

    fn send(&mut self, frame: &Frame) -> Result<(), Infallible> {
        let mut g = self.lock();
        g.sent += 1;
        g.to_nodes.push_back(*frame);
        Ok(())
    }

    /// Nothing arrives later on an in-memory bus: an empty queue answers at once.
    fn recv(&mut self, _timeout: Duration) -> Result<Option<Frame>, Infallible> {
        let mut g = self.lock();
        g.deliver();
        Ok(g.to_master.pop_front())
    }
}

/// A [`CellBus`] that feeds the sensors of a [`MemoryCan`] from `bus`'s F/T readings after
/// every exchange: the world's wrists, read over CAN.
#[derive(Debug)]
pub struct SensorsOnCan<B> {
    pub bus: B,
    pub can: MemoryCan,
}

impl<B: CellBus> CellBus for SensorsOnCan<B> {
    type Error = B::Error;

    fn exchange(&mut self, outputs: &BusOutputs, inputs: &mut BusInputs) -> Result<(), B::Error> {
        self.bus.exchange(outputs, inputs)?;
        self.can.set_readings(&inputs.ft);
        Ok(())
    }
}
