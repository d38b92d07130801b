//! The robot's side of the Go2 link, transport aside: what a low-level
//! controller does with the runtime's packets. It tracks the requested
//! mode, the e-stop and the last command, and stops the robot by itself
//! (mode LinkLost, zero velocity) when the runtime's heartbeats cease for
//! the timeout (`docs/robot-link.md`, "The robot's duty"). The stub robot
//! (`dreamflow stub robot`) and the link tests drive it over serial, CAN
//! or the in-process bus.

use dreamflow_link::can::{CanFrame, Direction};
use dreamflow_link::endpoint::Endpoint;
use dreamflow_link::msg::{Heartbeat, Message, RobotMode, RobotState};

/// The robot side: an endpoint sending to the runtime, and the mode
/// machine.
pub struct RobotSide {
    /// The link endpoint (numbers what the robot sends, judges what
    /// arrives).
    pub ep: Endpoint,
    /// The robot's mode now.
    pub mode: RobotMode,
    m: Machine,
}

struct Machine {
    requested: RobotMode,
    estop: bool,
    button: bool,
    last_hb_ns: Option<u64>,
    last_cmd_ns: Option<u64>,
    cmd: [f32; 3],
    timeout_ns: u64,
}

impl Machine {
    fn on_message(&mut self, now_ns: u64, m: &Message) {
        match m {
            Message::Command(c) => {
                self.cmd = c.velocity;
                self.last_cmd_ns = Some(now_ns);
            }
            Message::Heartbeat(_) => self.last_hb_ns = Some(now_ns),
            Message::Mode(m) => {
                self.requested = m.mode;
                self.estop = m.estop;
            }
            Message::State(_) => {}
        }
    }
}

impl RobotSide {
    /// A robot standing, stopping itself after `timeout_ns` without
    /// heartbeats (and ignoring commands older than that).
    pub fn new(timeout_ns: u64) -> Self {
        Self {
            ep: Endpoint::new(Direction::ToRuntime, 0),
            mode: RobotMode::Stand,
            m: Machine {
                requested: RobotMode::Stand,
                estop: false,
                button: false,
                last_hb_ns: None,
                last_cmd_ns: None,
                cmd: [0.0; 3],
                timeout_ns,
            },
        }
    }

    /// Takes one accepted packet from the runtime, received at `now_ns`.
    pub fn on_message(&mut self, now_ns: u64, m: &Message) {
        self.m.on_message(now_ns, m);
    }

    /// Feeds received serial bytes at `now_ns`.
    pub fn on_bytes(&mut self, bytes: &[u8], now_ns: u64) {
        let m = &mut self.m;
        self.ep
            .on_bytes(bytes, now_ns / 1000, |_, msg| m.on_message(now_ns, &msg));
    }

    /// Feeds one received CAN frame at `now_ns`.
    pub fn on_can(&mut self, frame: &CanFrame, now_ns: u64) {
        if let Some((_, msg)) = self.ep.on_can(frame, now_ns / 1000) {
            self.m.on_message(now_ns, &msg);
        }
    }

    /// Presses the robot's own e-stop button: EStop while pressed (the
    /// runtime's Mode packets cannot clear it).
    pub fn press_estop(&mut self) {
        self.m.button = true;
    }

    /// Releases the robot's own e-stop button; the mode stays EStop until
    /// the runtime requests Stand.
    pub fn release_estop(&mut self) {
        self.m.button = false;
    }

    /// The last command received (whatever the mode).
    pub fn last_command(&self) -> [f32; 3] {
        self.m.cmd
    }

    /// Whether the runtime's heartbeats are fresh at `now_ns`.
    pub fn heartbeat_fresh(&self, now_ns: u64) -> bool {
        self.m
            .last_hb_ns
            .is_some_and(|t| now_ns.saturating_sub(t) <= self.m.timeout_ns)
    }

    /// Advances the mode machine to `now_ns`; returns `(old, new)` when the
    /// mode changed. E-stop (the runtime's or the button) wins; a released e-stop holds until the runtime
    /// requests Stand; heartbeats that ceased give LinkLost; otherwise the
    /// requested mode.
    pub fn update(&mut self, now_ns: u64) -> Option<(RobotMode, RobotMode)> {
        let m = &self.m;
        let next = if m.estop || m.button {
            RobotMode::EStop
        } else if self.mode == RobotMode::EStop {
            if m.requested == RobotMode::Stand {
                RobotMode::Stand
            } else {
                RobotMode::EStop
            }
        } else if !self.heartbeat_fresh(now_ns) {
            if m.last_hb_ns.is_some() {
                RobotMode::LinkLost
            } else {
                RobotMode::Stand
            }
        } else {
            m.requested
        };
        let old = self.mode;
        self.mode = next;
        (old != next).then_some((old, next))
    }

    /// The velocity the robot applies at `now_ns`: the last command while
    /// walking and the command is fresh, zero otherwise.
    pub fn applied(&self, now_ns: u64) -> [f32; 3] {
        let fresh = self
            .m
            .last_cmd_ns
            .is_some_and(|t| now_ns.saturating_sub(t) <= self.m.timeout_ns);
        if self.mode == RobotMode::Walk && fresh {
            self.m.cmd
        } else {
            [0.0; 3]
        }
    }

    /// The state flags of the current mode.
    pub fn state_flags(&self) -> u8 {
        (u8::from(self.mode == RobotMode::EStop) * RobotState::FLAG_ESTOP)
            | (u8::from(self.mode == RobotMode::LinkLost) * RobotState::FLAG_LINK_LOST)
    }

    /// The robot's heartbeat now.
    pub fn heartbeat(&self) -> Message {
        Message::Heartbeat(Heartbeat {
            mode: self.mode as u8,
            ack_seq: self.ep.last_rx_seq,
        })
    }
}
