//! The panic hook's last-resort zero command on a real serial line: a
//! `SerialLink` on a pseudo-terminal, the hook registered as `dreamflow
//! run` registers it, a panic on another thread; the robot's side of the
//! pty must read a zero command (mode Fault) that follows the link's last
//! command in sequence, and the link's next command must follow it.

use dreamflow_control::controller::StepOutput;
use dreamflow_control::guard::{self, zero_output};
use dreamflow_control::robot::RobotIo;
use dreamflow_control::safety::Mode;
use dreamflow_firmware_tests::pty::{pty, read_fd};
use dreamflow_io::serial::SerialLink;
use dreamflow_link::can::Direction;
use dreamflow_link::endpoint::Endpoint;
use dreamflow_link::msg::{Command, Message};
use std::os::fd::OwnedFd;
use std::time::{Duration, Instant};

/// Reads what the master has for up to `wait` and returns the command
/// packets the robot's side accepts: (seq, command).
fn commands(master: &OwnedFd, ep: &mut Endpoint, wait: Duration) -> Vec<(u32, Command)> {
    let mut got = Vec::new();
    let t0 = Instant::now();
    let mut buf = [0u8; 4096];
    while t0.elapsed() < wait {
        let n = read_fd(master, &mut buf);
        if n > 0 {
            ep.on_bytes(&buf[..n], 0, |h, m| {
                if let Message::Command(c) = m {
                    got.push((h.seq, c));
                }
            });
        } else {
            std::thread::sleep(Duration::from_millis(5));
        }
    }
    got
}

#[test]
fn a_panic_anywhere_puts_a_zero_command_on_the_serial_line() {
    let tty = pty();
    let (master, path) = (&tty.master, &tty.path);
    let mut link = SerialLink::new(path, 921_600, 0);
    link.open().expect("open the pty");
    let lr = link.last_resort();
    assert!(lr.armed());
    let hook = lr.clone();
    guard::set_last_resort(move || {
        hook.send_zero();
    });
    guard::install_panic_hook();
    let moving = StepOutput {
        mode: Mode::Active,
        command: [0.5, 0.0, 0.2],
        ..zero_output(0)
    };
    link.send(0, &moving);
    let mut robot = Endpoint::new(Direction::ToRuntime, 0);
    let before = commands(master, &mut robot, Duration::from_millis(200));
    assert_eq!(before.len(), 1);
    assert_eq!(before[0].1.velocity, [0.5, 0.0, 0.2]);

    let joined = std::thread::spawn(|| panic!("injected panic off the loop thread")).join();
    assert!(joined.is_err());
    assert_eq!(guard::panics(), 1);
    assert_eq!(lr.sent(), 1);
    let zero = commands(master, &mut robot, Duration::from_millis(200));
    assert_eq!(zero.len(), 1, "{zero:?}");
    let (seq, c) = zero[0];
    assert_eq!(seq, before[0].0 + 1);
    assert_eq!(c.velocity, [0.0; 3]);
    assert_eq!(c.flags & Command::FLAG_ZERO, Command::FLAG_ZERO);
    assert_eq!(c.runtime_mode, Mode::Fault as u8);

    // The link's next command follows the hook's, accepted, not a duplicate.
    link.send(0, &moving);
    let after = commands(master, &mut robot, Duration::from_millis(200));
    assert_eq!(after.len(), 1);
    assert_eq!(after[0].0, seq + 1);
    assert_eq!(robot.counters.duplicates, 0);
    link.close();
    assert!(!lr.armed());
}
