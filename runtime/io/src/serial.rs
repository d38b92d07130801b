//! The Go2 link over a serial line (`docs/robot-link.md`), runtime side:
//! every tick it reads what arrived without blocking, decodes and judges
//! it, delivers the newest accepted robot state; and it sends the command,
//! a heartbeat and the mode request. A failing device is closed, counted,
//! and reopened once a second; meanwhile the loop goes on.

use crate::last_resort::{zero_command, LastResort, Sink};
use dreamflow_control::controller::StepOutput;
use dreamflow_control::messages::{RobotState, StepInputs};
use dreamflow_control::robot::{Health, IoError, RobotIo};
use dreamflow_control::safety::Mode;
use dreamflow_link::can::Direction;
use dreamflow_link::endpoint::Endpoint;
use dreamflow_link::msg::{self, Command, Heartbeat, Message, ModeRequest, RobotMode};
use dreamflow_link::serial::MAX_FRAME;
use serialport::SerialPort;
use std::io::{ErrorKind, Write};
use std::time::Duration;

/// An open serial device.
pub type Port = Box<dyn SerialPort>;

/// Opens a serial device raw (8N1, no flow control) with reads and writes
/// that never wait.
pub fn open_port(path: &str, baud: u32) -> Result<Box<dyn SerialPort>, IoError> {
    serialport::new(path, baud)
        .timeout(Duration::ZERO)
        .data_bits(serialport::DataBits::Eight)
        .parity(serialport::Parity::None)
        .stop_bits(serialport::StopBits::One)
        .flow_control(serialport::FlowControl::None)
        .open()
        .map_err(|e| IoError {
            device: path.to_string(),
            message: format!("cannot open serial device: {e}"),
        })
}

/// What one non-blocking read gave.
pub enum ReadOutcome {
    /// This many bytes.
    Bytes(usize),
    /// Nothing now.
    Empty,
    /// The device failed.
    Failed,
}

/// One non-blocking read.
pub fn read_some(port: &mut dyn SerialPort, buf: &mut [u8]) -> ReadOutcome {
    match port.read(buf) {
        Ok(0) => ReadOutcome::Empty,
        Ok(n) => ReadOutcome::Bytes(n),
        Err(e)
            if matches!(
                e.kind(),
                ErrorKind::TimedOut | ErrorKind::WouldBlock | ErrorKind::Interrupted
            ) =>
        {
            ReadOutcome::Empty
        }
        Err(_) => ReadOutcome::Failed,
    }
}

/// What one non-blocking write did.
pub enum WriteOutcome {
    /// Written whole.
    Sent,
    /// Not (whole): the device buffer is full.
    Dropped,
    /// The device failed.
    Failed,
}

/// One non-blocking write of a whole frame.
pub fn write_frame(port: &mut dyn SerialPort, bytes: &[u8]) -> WriteOutcome {
    match port.write(bytes) {
        Ok(n) if n == bytes.len() => WriteOutcome::Sent,
        Ok(_) => WriteOutcome::Dropped,
        Err(e)
            if matches!(
                e.kind(),
                ErrorKind::TimedOut | ErrorKind::WouldBlock | ErrorKind::Interrupted
            ) =>
        {
            WriteOutcome::Dropped
        }
        Err(_) => WriteOutcome::Failed,
    }
}

/// The runtime's view of a decoded robot state.
pub fn to_robot_state(s: &msg::RobotState, now_ns: u64) -> RobotState {
    RobotState {
        stamp_ns: now_ns,
        base_lin_vel: s.lin_vel,
        base_ang_vel: s.gyro,
        projected_gravity: s.projected_gravity(),
        joint_pos: s.joint_pos,
        joint_vel: s.joint_vel,
        position: [s.position[0], s.position[1]],
        yaw: s.yaw(),
    }
}

/// The mode request for the runtime's mode: Walk while the loop may move
/// (Ready, Active, Stopping), Stand otherwise.
pub fn mode_request(mode: Mode, estop: bool) -> ModeRequest {
    ModeRequest {
        mode: match mode {
            Mode::Ready | Mode::Active | Mode::Stopping => RobotMode::Walk,
            Mode::Idle | Mode::Fault => RobotMode::Stand,
        },
        estop,
    }
}

/// What the runtime takes from one accepted robot packet: the newest
/// state, and the robot's mode (from the state or its heartbeat).
pub fn take_robot_packet(
    m: &Message,
    newest: &mut Option<msg::RobotState>,
    mode: &mut Option<RobotMode>,
) {
    match m {
        Message::State(s) => {
            *newest = Some(*s);
            *mode = Some(s.mode);
        }
        Message::Heartbeat(h) => *mode = RobotMode::from_u8(h.mode).or(*mode),
        _ => {}
    }
}

/// The three packets the runtime sends every tick.
pub fn tick_messages(out: &StepOutput, estop: bool, ack_seq: u32) -> [Message; 3] {
    [
        Message::Mode(mode_request(out.mode, estop)),
        Message::Command(Command {
            velocity: out.command,
            runtime_mode: out.mode as u8,
            flags: u8::from(out.command == [0.0; 3]) * Command::FLAG_ZERO,
        }),
        Message::Heartbeat(Heartbeat {
            mode: out.mode as u8,
            ack_seq,
        }),
    ]
}

/// The serial link, runtime side.
pub struct SerialLink {
    path: String,
    name: String,
    baud: u32,
    port: Option<Box<dyn SerialPort>>,
    ep: Endpoint,
    buf: Box<[u8; 4096]>,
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

impl SerialLink {
    /// A link on `path` at `baud`, judging lateness against `late_us`.
    pub fn new(path: &str, baud: u32, late_us: u64) -> Self {
        Self {
            path: path.to_string(),
            name: format!("serial {path}"),
            baud,
            port: None,
            ep: Endpoint::new(Direction::ToRobot, late_us),
            buf: Box::new([0; 4096]),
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
    /// while the port is open).
    pub fn last_resort(&self) -> LastResort {
        self.last_resort.clone()
    }

    fn opened(&mut self, port: Box<dyn SerialPort>) {
        self.last_resort
            .arm(port.try_clone().ok().map(Sink::Serial));
        self.port = Some(port);
    }

    fn fail(&mut self, now_ns: u64) {
        self.io_errors += 1;
        self.last_resort.disarm();
        self.port = None;
        self.next_reopen_ns = now_ns + 1_000_000_000;
    }
}

impl RobotIo for SerialLink {
    fn name(&self) -> &str {
        &self.name
    }

    fn open(&mut self) -> Result<(), IoError> {
        let port = open_port(&self.path, self.baud)?;
        self.opened(port);
        Ok(())
    }

    fn receive(&mut self, now_ns: u64, inputs: &mut StepInputs) {
        if self.port.is_none() && now_ns >= self.next_reopen_ns {
            self.reopens += 1;
            match open_port(&self.path, self.baud) {
                Ok(p) => {
                    self.opened(p);
                    self.ep.reset_rx();
                }
                Err(_) => self.next_reopen_ns = now_ns + 1_000_000_000,
            }
        }
        let mut newest = None;
        // At most 16 reads (64 KiB) per tick: a flood cannot hold the loop.
        for _ in 0..16 {
            let Some(port) = self.port.as_mut() else {
                break;
            };
            match read_some(port.as_mut(), &mut self.buf[..]) {
                ReadOutcome::Bytes(n) => {
                    let mut mode = None;
                    self.ep.on_bytes(&self.buf[..n], now_ns / 1000, |_, m| {
                        take_robot_packet(&m, &mut newest, &mut mode)
                    });
                    if let Some(m) = mode {
                        self.robot_mode = m;
                    }
                    if n < self.buf.len() {
                        break;
                    }
                }
                ReadOutcome::Empty => break,
                ReadOutcome::Failed => {
                    self.fail(now_ns);
                    break;
                }
            }
        }
        if let Some(s) = newest {
            self.last_rx_ns = Some(now_ns);
            inputs.state = Some(to_robot_state(&s, now_ns));
        }
        self.estop = inputs.operator.estop;
        // A robot that latched its own e-stop holds the loop out of
        // Active (disabled, not faulted: it recovers when the robot does).
        if self.robot_mode == RobotMode::EStop {
            inputs.operator.enable = false;
        }
    }

    fn send(&mut self, now_ns: u64, out: &StepOutput) {
        let msgs = tick_messages(out, self.estop, self.ep.last_rx_seq);
        let mut frame = [0u8; MAX_FRAME + 1];
        for m in &msgs {
            let Some(port) = self.port.as_mut() else {
                return;
            };
            self.last_resort.before_command(&mut self.ep);
            let n = self.ep.frame(m, now_ns / 1000, &mut frame);
            self.last_resort.after_command(&self.ep);
            match write_frame(port.as_mut(), &frame[..n]) {
                WriteOutcome::Sent => {}
                WriteOutcome::Dropped => self.tx_dropped += 1,
                WriteOutcome::Failed => {
                    self.fail(now_ns);
                    return;
                }
            }
        }
    }

    fn health(&self, _now_ns: u64) -> Health {
        Health {
            open: self.port.is_some(),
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
        if let Some(port) = self.port.as_mut() {
            // A last zero command, then let go.
            let mut frame = [0u8; MAX_FRAME + 1];
            self.last_resort.before_command(&mut self.ep);
            let n = self
                .ep
                .frame(&zero_command(Mode::Idle), crate::now_us(), &mut frame);
            let _ = write_frame(port.as_mut(), &frame[..n]);
            let _ = port.flush();
        }
        self.port = None;
    }
}
