//! The Go2 link over classic CAN (`docs/robot-link.md`, "CAN"), runtime
//! side, on any [`CanBus`]:
//!
//! - [`InProcessBus`]: a bus inside one process (tests, and the stubs run
//!   in-process): every frame one port sends reaches every other port, in
//!   order, like a bus with no arbitration losses;
//! - `SocketCanBus` (cargo feature `socketcan`, Linux): a raw SocketCAN
//!   socket on an interface (`can0`, `vcan0`), non-blocking.
//!
//! [`CanLink`] frames the same packets as the serial link into segments
//! (`dreamflow_link::can`) with the same accounting, and like it never
//! blocks, counts what fails, and reopens the bus once a second after a
//! failure.

use crate::last_resort::{zero_command, LastResort, Sink};
use crate::serial::{take_robot_packet, tick_messages};
use dreamflow_control::controller::StepOutput;
use dreamflow_control::messages::StepInputs;
use dreamflow_control::robot::{Health, IoError, RobotIo};
use dreamflow_control::safety::Mode;
use dreamflow_link::can::{CanFrame, Direction};
use dreamflow_link::endpoint::Endpoint;
use dreamflow_link::msg::RobotMode;
use std::collections::VecDeque;
use std::sync::{Arc, Mutex};

/// What one non-blocking send did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CanTx {
    /// Queued for the bus.
    Sent,
    /// Not: the transmit queue is full.
    Full,
    /// The bus failed (interface down, socket gone).
    Failed,
}

/// What one non-blocking receive gave.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CanRx {
    /// A classic data frame with an 11-bit identifier.
    Frame(CanFrame),
    /// Nothing now.
    Empty,
    /// The bus failed.
    Failed,
}

/// A classic CAN bus as one node sees it. Neither call blocks.
pub trait CanBus: Send {
    /// Sends one frame.
    fn send(&mut self, frame: &CanFrame) -> CanTx;
    /// Takes the next received frame (frames of other formats, remote and
    /// error frames are skipped).
    fn recv(&mut self) -> CanRx;
    /// A second, send-only handle on the same bus, for the panic hook's
    /// last-resort zero command ([`crate::last_resort`]); `None` when the
    /// bus cannot give one.
    fn sender(&self) -> Option<Box<dyn CanBus>> {
        None
    }
}

impl<B: CanBus + ?Sized> CanBus for Box<B> {
    fn send(&mut self, frame: &CanFrame) -> CanTx {
        (**self).send(frame)
    }
    fn recv(&mut self) -> CanRx {
        (**self).recv()
    }
    fn sender(&self) -> Option<Box<dyn CanBus>> {
        (**self).sender()
    }
}

struct Hub {
    queues: Vec<Option<VecDeque<CanFrame>>>,
    capacity: usize,
    down: bool,
    overflows: u64,
}

/// A CAN bus inside one process: ports attached to it see every frame the
/// others send. Each port's receive queue holds `capacity` frames (a
/// controller's receive buffer); a frame for a full queue is lost for
/// that port and counted ([`InProcessBus::overflows`]). Sending and
/// receiving allocate nothing (the queues are allocated when a port
/// attaches).
#[derive(Clone)]
pub struct InProcessBus {
    hub: Arc<Mutex<Hub>>,
}

impl InProcessBus {
    /// A bus whose ports queue up to `capacity` frames each.
    pub fn new(capacity: usize) -> Self {
        Self {
            hub: Arc::new(Mutex::new(Hub {
                queues: Vec::new(),
                capacity: capacity.max(1),
                down: false,
                overflows: 0,
            })),
        }
    }

    fn hub(&self) -> std::sync::MutexGuard<'_, Hub> {
        self.hub.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// A new port on the bus.
    pub fn attach(&self) -> BusPort {
        let mut h = self.hub();
        let q = Some(VecDeque::with_capacity(h.capacity));
        let index = match h.queues.iter().position(Option::is_none) {
            Some(k) => {
                h.queues[k] = q;
                k
            }
            None => {
                h.queues.push(q);
                h.queues.len() - 1
            }
        };
        BusPort {
            hub: self.hub.clone(),
            index: Some(index),
        }
    }

    /// Takes the bus down (every send and receive fails) or up again.
    pub fn set_down(&self, down: bool) {
        self.hub().down = down;
    }

    /// Frames lost to full receive queues so far.
    pub fn overflows(&self) -> u64 {
        self.hub().overflows
    }
}

/// One node's port on an [`InProcessBus`]; detaches when dropped. A
/// send-only port ([`CanBus::sender`]) has no receive queue.
pub struct BusPort {
    hub: Arc<Mutex<Hub>>,
    index: Option<usize>,
}

impl BusPort {
    fn hub(&self) -> std::sync::MutexGuard<'_, Hub> {
        self.hub.lock().unwrap_or_else(|e| e.into_inner())
    }
}

impl Drop for BusPort {
    fn drop(&mut self) {
        if let Some(index) = self.index {
            self.hub().queues[index] = None;
        }
    }
}

impl CanBus for BusPort {
    fn send(&mut self, frame: &CanFrame) -> CanTx {
        let index = self.index;
        let mut h = self.hub();
        if h.down {
            return CanTx::Failed;
        }
        let cap = h.capacity;
        let mut lost = 0;
        for (k, q) in h.queues.iter_mut().enumerate() {
            if let (true, Some(q)) = (Some(k) != index, q.as_mut()) {
                if q.len() < cap {
                    q.push_back(*frame);
                } else {
                    lost += 1;
                }
            }
        }
        h.overflows += lost;
        CanTx::Sent
    }

    fn recv(&mut self) -> CanRx {
        let index = self.index;
        let mut h = self.hub();
        if h.down {
            return CanRx::Failed;
        }
        let Some(index) = index else {
            return CanRx::Empty;
        };
        match h.queues[index].as_mut().and_then(VecDeque::pop_front) {
            Some(f) => CanRx::Frame(f),
            None => CanRx::Empty,
        }
    }

    fn sender(&self) -> Option<Box<dyn CanBus>> {
        Some(Box::new(BusPort {
            hub: self.hub.clone(),
            index: None,
        }))
    }
}

#[cfg(all(feature = "socketcan", target_os = "linux"))]
pub use self::socket::SocketCanBus;

#[cfg(all(feature = "socketcan", target_os = "linux"))]
mod socket {
    use super::{CanBus, CanRx, CanTx};
    use dreamflow_link::can::CanFrame;
    use socketcan::{EmbeddedFrame, Id, Socket, SocketOptions, StandardId};
    use std::io::ErrorKind;

    /// A raw SocketCAN socket on one interface, non-blocking. Frames this
    /// socket sends are not received back by it (the kernel's default);
    /// other sockets on the host see them (on `vcan` as on real
    /// hardware with local loopback).
    pub struct SocketCanBus {
        sock: socketcan::CanSocket,
        iface: String,
    }

    impl SocketCanBus {
        /// Opens `iface` (`can0`, `vcan0`).
        pub fn open(iface: &str) -> std::io::Result<Self> {
            let sock = socketcan::CanSocket::open(iface)?;
            sock.set_nonblocking(true)?;
            Ok(Self {
                sock,
                iface: iface.to_string(),
            })
        }
    }

    fn transient(e: &std::io::Error) -> bool {
        // ENOBUFS: the interface's transmit queue is full.
        matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::Interrupted)
            || e.raw_os_error() == Some(libc_enobufs())
    }

    const fn libc_enobufs() -> i32 {
        105
    }

    impl CanBus for SocketCanBus {
        fn send(&mut self, frame: &CanFrame) -> CanTx {
            let Some(id) = StandardId::new(frame.id) else {
                return CanTx::Failed;
            };
            let Some(f) = socketcan::CanFrame::new(id, frame.bytes()) else {
                return CanTx::Failed;
            };
            match self.sock.write_frame(&f) {
                Ok(()) => CanTx::Sent,
                Err(e) if transient(&e) => CanTx::Full,
                Err(_) => CanTx::Failed,
            }
        }

        fn recv(&mut self) -> CanRx {
            loop {
                match self.sock.read_frame() {
                    Ok(socketcan::CanFrame::Data(d)) => {
                        let Id::Standard(id) = d.id() else {
                            continue;
                        };
                        let data = d.data();
                        let mut f = CanFrame {
                            id: id.as_raw(),
                            len: data.len().min(8) as u8,
                            data: [0; 8],
                        };
                        f.data[..f.len as usize].copy_from_slice(&data[..f.len as usize]);
                        return CanRx::Frame(f);
                    }
                    Ok(_) => continue,
                    Err(e)
                        if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::Interrupted) =>
                    {
                        return CanRx::Empty
                    }
                    Err(_) => return CanRx::Failed,
                }
            }
        }

        /// A second socket on the interface that receives nothing (its
        /// filter drops every frame), opened while the link opens.
        fn sender(&self) -> Option<Box<dyn CanBus>> {
            let s = SocketCanBus::open(&self.iface).ok()?;
            s.sock.set_filter_drop_all().ok()?;
            Some(Box::new(s))
        }
    }
}

/// Opens (and reopens) the bus of a [`CanLink`].
pub type BusOpener = Box<dyn FnMut() -> Result<Box<dyn CanBus>, IoError> + Send>;

/// Frames read per tick at most (a flood cannot hold the loop): the
/// robot's 31 frames per tick several times over.
pub const MAX_RX_PER_TICK: usize = 1024;

/// The CAN link, runtime side.
pub struct CanLink {
    name: String,
    opener: BusOpener,
    bus: Option<Box<dyn CanBus>>,
    ep: Endpoint,
    last_rx_ns: Option<u64>,
    io_errors: u64,
    reopens: u64,
    tx_dropped: u64,
    next_reopen_ns: u64,
    /// The robot's last reported mode.
    pub robot_mode: RobotMode,
    estop: bool,
    last_resort: LastResort,
}

impl CanLink {
    /// A link named `name` on the bus `opener` opens, judging lateness
    /// against `late_us` (0: none).
    pub fn new(name: &str, late_us: u64, opener: BusOpener) -> Self {
        Self {
            name: name.to_string(),
            opener,
            bus: None,
            ep: Endpoint::new(Direction::ToRobot, late_us),
            last_rx_ns: None,
            io_errors: 0,
            reopens: 0,
            tx_dropped: 0,
            next_reopen_ns: 0,
            robot_mode: RobotMode::Damp,
            estop: false,
            last_resort: LastResort::new(),
        }
    }

    /// The handle the panic hook writes its zero command through (armed
    /// while the bus is open).
    pub fn last_resort(&self) -> LastResort {
        self.last_resort.clone()
    }

    fn opened(&mut self, bus: Box<dyn CanBus>) {
        self.last_resort.arm(bus.sender().map(Sink::Can));
        self.bus = Some(bus);
    }

    /// A link on a new port of `bus`.
    pub fn in_process(bus: &InProcessBus, late_us: u64) -> Self {
        let bus = bus.clone();
        Self::new(
            "can in-process",
            late_us,
            Box::new(move || Ok(Box::new(bus.attach()) as Box<dyn CanBus>)),
        )
    }

    /// A link on the SocketCAN interface `iface` (an error when this
    /// binary was built without the `socketcan` feature or not for Linux).
    pub fn socketcan(iface: &str, late_us: u64) -> Self {
        let dev = iface.to_string();
        Self::new(
            &format!("can {iface}"),
            late_us,
            Box::new(move || open_socketcan(&dev)),
        )
    }

    fn fail(&mut self, now_ns: u64) {
        self.io_errors += 1;
        self.last_resort.disarm();
        self.bus = None;
        self.next_reopen_ns = now_ns + 1_000_000_000;
    }
}

/// Opens a SocketCAN interface as a [`CanBus`]; the error names it.
pub fn open_socketcan(iface: &str) -> Result<Box<dyn CanBus>, IoError> {
    #[cfg(all(feature = "socketcan", target_os = "linux"))]
    {
        SocketCanBus::open(iface)
            .map(|b| Box::new(b) as Box<dyn CanBus>)
            .map_err(|e| IoError {
                device: iface.to_string(),
                message: format!("cannot open CAN interface: {e}"),
            })
    }
    #[cfg(not(all(feature = "socketcan", target_os = "linux")))]
    {
        Err(IoError {
            device: iface.to_string(),
            message: "SocketCAN is not built into this binary (Linux, feature `socketcan` of dreamflow-io)".into(),
        })
    }
}

impl RobotIo for CanLink {
    fn name(&self) -> &str {
        &self.name
    }

    fn open(&mut self) -> Result<(), IoError> {
        let bus = (self.opener)()?;
        self.opened(bus);
        Ok(())
    }

    fn receive(&mut self, now_ns: u64, inputs: &mut StepInputs) {
        if self.bus.is_none() && now_ns >= self.next_reopen_ns {
            self.reopens += 1;
            match (self.opener)() {
                Ok(b) => {
                    self.opened(b);
                    self.ep.reset_rx();
                }
                Err(_) => self.next_reopen_ns = now_ns + 1_000_000_000,
            }
        }
        let mut newest = None;
        let mut mode = None;
        for _ in 0..MAX_RX_PER_TICK {
            let Some(bus) = self.bus.as_mut() else {
                break;
            };
            match bus.recv() {
                CanRx::Frame(f) => {
                    if let Some((_, m)) = self.ep.on_can(&f, now_ns / 1000) {
                        take_robot_packet(&m, &mut newest, &mut mode);
                    }
                }
                CanRx::Empty => break,
                CanRx::Failed => {
                    self.fail(now_ns);
                    break;
                }
            }
        }
        if let Some(m) = mode {
            self.robot_mode = m;
        }
        if let Some(s) = newest {
            self.last_rx_ns = Some(now_ns);
            inputs.state = Some(crate::serial::to_robot_state(&s, now_ns));
        }
        self.estop = inputs.operator.estop;
        if self.robot_mode == RobotMode::EStop {
            inputs.operator.enable = false;
        }
    }

    fn send(&mut self, now_ns: u64, out: &StepOutput) {
        let msgs = tick_messages(out, self.estop, self.ep.last_rx_seq);
        for m in &msgs {
            if self.bus.is_none() {
                return;
            }
            self.last_resort.before_command(&mut self.ep);
            let frames = self.ep.can_frames(m, now_ns / 1000);
            self.last_resort.after_command(&self.ep);
            let Some(frames) = frames else {
                continue;
            };
            for f in &frames {
                let Some(bus) = self.bus.as_mut() else {
                    return;
                };
                match bus.send(f) {
                    CanTx::Sent => {}
                    CanTx::Full => {
                        // The rest of this train would be a broken train.
                        self.tx_dropped += 1;
                        break;
                    }
                    CanTx::Failed => {
                        self.fail(now_ns);
                        return;
                    }
                }
            }
        }
    }

    fn health(&self, _now_ns: u64) -> Health {
        Health {
            open: self.bus.is_some(),
            last_rx_ns: self.last_rx_ns,
            link: self.ep.counters,
            io_errors: self.io_errors,
            reopens: self.reopens,
            tx_dropped: self.tx_dropped,
            withheld: 0,
        }
    }

    fn close(&mut self) {
        self.last_resort.disarm();
        if let Some(bus) = self.bus.as_mut() {
            self.last_resort.before_command(&mut self.ep);
            if let Some(frames) = self
                .ep
                .can_frames(&zero_command(Mode::Idle), crate::now_us())
            {
                for f in &frames {
                    if bus.send(f) != CanTx::Sent {
                        break;
                    }
                }
            }
        }
        self.bus = None;
    }
}
