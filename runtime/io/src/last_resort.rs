//! The zero command the panic hook puts on the wire by itself: when the
//! loop panicked, its link object may be mid-write or its state suspect,
//! so each link keeps, while it is open, a second handle on its device (a
//! cloned serial port, a send-only port on the CAN bus) and shares with
//! [`LastResort`] the sequence number of its next command packet.
//!
//! [`LastResort::send_zero`] frames one zero command (mode Fault, flag
//! ZERO) with that sequence number and writes it through the second
//! handle. It takes no lock it could wait for (a `try_lock`; a held lock
//! means the link is being armed or disarmed, and the hook skips), and the
//! link, on its next command, continues after the number the hook used,
//! so neither is dropped as a duplicate by the robot.

use crate::can::{CanBus, CanTx};
use dreamflow_control::safety::Mode;
use dreamflow_link::can::{segment, Direction};
use dreamflow_link::endpoint::Endpoint;
use dreamflow_link::msg::{Command, Message, MsgType};
use dreamflow_link::serial::{encode_frame, MAX_FRAME};
use serialport::SerialPort;
use std::sync::atomic::{AtomicU32, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

/// The zero command packet in runtime mode `mode`.
pub fn zero_command(mode: Mode) -> Message {
    Message::Command(Command {
        velocity: [0.0; 3],
        runtime_mode: mode as u8,
        flags: Command::FLAG_ZERO,
    })
}

/// The second handle on a link's device.
pub(crate) enum Sink {
    /// A clone of the serial port (same file description).
    Serial(Box<dyn SerialPort>),
    /// A send-only handle on the CAN bus.
    Can(Box<dyn CanBus>),
}

struct Shared {
    next_cmd_seq: AtomicU32,
    sink: Mutex<Option<Sink>>,
    sent: AtomicU64,
}

/// A handle for the panic hook: cheap to clone, `Send + Sync`.
#[derive(Clone)]
pub struct LastResort {
    shared: Arc<Shared>,
}

impl Default for LastResort {
    fn default() -> Self {
        Self::new()
    }
}

impl LastResort {
    /// A handle with no device yet (sends nothing until a link arms it).
    pub fn new() -> Self {
        Self {
            shared: Arc::new(Shared {
                next_cmd_seq: AtomicU32::new(0),
                sink: Mutex::new(None),
                sent: AtomicU64::new(0),
            }),
        }
    }

    /// Writes one zero command (mode Fault) through the armed device;
    /// `false` when no device is armed, the handle is busy, or the write
    /// failed. Never blocks on a lock, never panics.
    pub fn send_zero(&self) -> bool {
        let Ok(mut guard) = self.shared.sink.try_lock() else {
            return false;
        };
        let Some(sink) = guard.as_mut() else {
            return false;
        };
        let seq = self.shared.next_cmd_seq.fetch_add(1, Ordering::SeqCst);
        let m = zero_command(Mode::Fault);
        let stamp = crate::now_us();
        let ok = match sink {
            Sink::Serial(port) => {
                let mut frame = [0u8; MAX_FRAME + 1];
                let n = encode_frame(&m, seq, stamp, true, &mut frame);
                port.write_all(&frame[..n]).is_ok() && port.flush().is_ok()
            }
            Sink::Can(bus) => match segment(&m, seq, stamp, Direction::ToRobot) {
                Some(frames) => frames.iter().all(|f| bus.send(f) == CanTx::Sent),
                None => false,
            },
        };
        if ok {
            self.shared.sent.fetch_add(1, Ordering::SeqCst);
        }
        ok
    }

    /// Zero commands this handle has written.
    pub fn sent(&self) -> u64 {
        self.shared.sent.load(Ordering::SeqCst)
    }

    /// Whether a device is armed.
    pub fn armed(&self) -> bool {
        self.shared
            .sink
            .lock()
            .map(|g| g.is_some())
            .unwrap_or(false)
    }

    /// Arms the handle with `sink` (a link just opened its device).
    pub(crate) fn arm(&self, sink: Option<Sink>) {
        if let Ok(mut g) = self.shared.sink.lock() {
            *g = sink;
        }
    }

    /// Disarms the handle (the link let go of its device).
    pub(crate) fn disarm(&self) {
        self.arm(None);
    }

    /// Before the link frames a command: continue after any number the
    /// hook used.
    pub(crate) fn before_command(&self, ep: &mut Endpoint) {
        let hook = self.shared.next_cmd_seq.load(Ordering::SeqCst);
        let own = ep.tx_seq(MsgType::Command);
        // Serial numbers wrap: the later of the two in wrapping order.
        if hook.wrapping_sub(own) < u32::MAX / 2 {
            ep.set_tx_seq(MsgType::Command, hook);
        }
    }

    /// After the link framed a command: publish the next number.
    pub(crate) fn after_command(&self, ep: &Endpoint) {
        self.shared
            .next_cmd_seq
            .store(ep.tx_seq(MsgType::Command), Ordering::SeqCst);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::can::{CanLink, CanRx, InProcessBus};
    use dreamflow_control::controller::StepOutput;
    use dreamflow_control::guard::zero_output;
    use dreamflow_control::robot::RobotIo;
    use dreamflow_link::msg::Header;

    fn moving(tick: u64) -> StepOutput {
        StepOutput {
            mode: Mode::Active,
            command: [0.4, 0.0, 0.1],
            ..zero_output(tick)
        }
    }

    /// Every command packet the robot's side accepted: (seq, command).
    fn robot_commands(port: &mut dyn CanBus, ep: &mut Endpoint) -> Vec<(u32, Command)> {
        let mut got = Vec::new();
        while let CanRx::Frame(f) = port.recv() {
            if let Some((h, Message::Command(c))) = ep.on_can(&f, 0) {
                let Header { seq, .. } = h;
                got.push((seq, c));
            }
        }
        got
    }

    #[test]
    fn the_hook_zero_goes_out_between_the_links_commands_and_none_is_dropped() {
        let bus = InProcessBus::new(1024);
        let mut robot = bus.attach();
        let mut rep = Endpoint::new(Direction::ToRuntime, 0);
        let mut link = CanLink::in_process(&bus, 0);
        let lr = link.last_resort();
        assert!(!lr.armed());
        assert!(!lr.send_zero(), "nothing armed before the link opens");
        link.open().unwrap();
        assert!(lr.armed());
        link.send(0, &moving(0));
        link.send(0, &moving(1));
        assert!(lr.send_zero());
        assert!(lr.send_zero());
        link.send(0, &moving(2));
        let got = robot_commands(&mut robot, &mut rep);
        let seqs: Vec<u32> = got.iter().map(|g| g.0).collect();
        assert_eq!(seqs, [0, 1, 2, 3, 4]);
        for (k, (_, c)) in got.iter().enumerate() {
            let zero = k == 2 || k == 3;
            assert_eq!(c.flags & Command::FLAG_ZERO != 0, zero, "{k}: {c:?}");
            if zero {
                assert_eq!(c.velocity, [0.0; 3]);
                assert_eq!(c.runtime_mode, Mode::Fault as u8);
            } else {
                assert_eq!(c.velocity, [0.4, 0.0, 0.1]);
            }
        }
        assert_eq!(rep.counters.duplicates, 0);
        assert_eq!(rep.counters.reordered, 0);
        assert_eq!(lr.sent(), 2);
        // Closing disarms it: the link let go of the bus.
        link.close();
        assert!(!lr.armed());
        assert!(!lr.send_zero());
        assert_eq!(lr.sent(), 2);
    }

    #[test]
    fn a_failed_bus_disarms_and_a_reopen_rearms() {
        let bus = InProcessBus::new(1024);
        let mut robot = bus.attach();
        let mut rep = Endpoint::new(Direction::ToRuntime, 0);
        let mut link = CanLink::in_process(&bus, 0);
        let lr = link.last_resort();
        link.open().unwrap();
        bus.set_down(true);
        let mut inputs = Default::default();
        link.receive(0, &mut inputs);
        assert!(!lr.armed(), "a failed bus is let go of");
        bus.set_down(false);
        // The link reopens a second after the failure.
        link.receive(2_000_000_000, &mut inputs);
        assert!(lr.armed());
        assert!(lr.send_zero());
        let got = robot_commands(&mut robot, &mut rep);
        assert_eq!(got.len(), 1);
        assert_eq!(got[0].1.flags & Command::FLAG_ZERO, Command::FLAG_ZERO);
    }
}
