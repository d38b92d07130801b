//! The Go2 link over CAN: the runtime's `CanLink` (dreamflow-io) against
//! the robot's side of the link (`RobotSide`, what `dreamflow stub robot
//! --can` runs), first on the in-process bus, then the same checks on
//! SocketCAN `vcan0` where the kernel has vcan (skipped, and said so,
//! where it has not).
//!
//! The checks are the serial path's (`robot_link.rs`): commands flow and
//! the robot walks; the state arrives decoded; corrupted, duplicated and
//! reordered segments, and duplicated and reordered packets, are rejected
//! and counted; heartbeats that cease stop the robot (LinkLost, zero
//! velocity) and it walks again when they return; the robot's e-stop
//! holds the runtime out of motion. Where vcan0 exists, the processes
//! too: `dreamflow run` with `io.can = "vcan0"` and `dreamflow stub robot
//! --can vcan0` until Active.

use dreamflow_control::controller::StepOutput;
use dreamflow_control::messages::StepInputs;
use dreamflow_control::robot::RobotIo;
use dreamflow_control::safety::Mode;
use dreamflow_core::TickStatus;
use dreamflow_io::can::{CanBus, CanLink, CanRx, CanTx, InProcessBus};
use dreamflow_io::robot_side::RobotSide;
use dreamflow_link::can::{segment, CanFrame, Direction};
use dreamflow_link::msg::{Message, RobotMode, RobotState};
use std::sync::Arc;
use std::time::Duration;

const TICK_NS: u64 = 20_000_000;

/// A way to open a port on the bus under test.
type Maker = Arc<dyn Fn() -> Box<dyn CanBus> + Send + Sync>;

/// What the robot does to its frames this tick.
#[derive(Clone, Copy, PartialEq, Debug)]
enum Fault {
    None,
    /// A flipped bit in one segment of the state.
    Corrupt,
    /// One segment of the state sent twice.
    DupSegment,
    /// Two segments of the state swapped.
    SwapSegments,
    /// The whole state train sent twice.
    DupPacket,
    /// This tick's state held back and sent after the next one.
    HoldBack,
    /// Nothing from the robot.
    Silent,
}

struct Rig {
    link: CanLink,
    side: RobotSide,
    robot_bus: Box<dyn CanBus>,
    held: Vec<CanFrame>,
    now: u64,
    settle: Option<Duration>,
    pos: [f32; 2],
}

fn output(mode: Mode, command: [f32; 3]) -> StepOutput {
    StepOutput {
        tick: 0,
        mode,
        command,
        policy_action: command,
        ran_policy: true,
        status: TickStatus::default(),
        reasons: 0,
    }
}

impl Rig {
    fn new(make: &Maker, settle: Option<Duration>) -> Self {
        let robot_bus = make();
        let opener = make.clone();
        let mut link = CanLink::new("can test", 0, Box::new(move || Ok(opener())));
        link.open().expect("open");
        Self {
            link,
            side: RobotSide::new(200_000_000),
            robot_bus,
            held: Vec::new(),
            now: 1_000_000_000,
            settle,
            pos: [0.0; 2],
        }
    }

    fn settle(&self) {
        if let Some(d) = self.settle {
            std::thread::sleep(d);
        }
    }

    /// The robot's tick: read what came, update, send state + heartbeat
    /// (with `fault` applied).
    fn robot_tick(&mut self, fault: Fault) {
        loop {
            match self.robot_bus.recv() {
                CanRx::Frame(f) => self.side.on_can(&f, self.now),
                CanRx::Empty => break,
                CanRx::Failed => panic!("robot bus failed"),
            }
        }
        self.side.update(self.now);
        let v = self.side.applied(self.now);
        self.pos[0] += v[0] * 0.02;
        self.pos[1] += v[1] * 0.02;
        if fault == Fault::Silent {
            return;
        }
        let state = Message::State(RobotState {
            position: [self.pos[0], self.pos[1], 0.3],
            lin_vel: [v[0], v[1], 0.0],
            mode: self.side.mode,
            flags: self.side.state_flags(),
            ..Default::default()
        });
        let mut frames: Vec<CanFrame> = self
            .side
            .ep
            .can_frames(&state, self.now / 1000)
            .unwrap()
            .to_vec();
        match fault {
            Fault::Corrupt => frames[9].data[4] ^= 0x10,
            Fault::DupSegment => frames.insert(6, frames[5]),
            Fault::SwapSegments => frames.swap(3, 4),
            Fault::DupPacket => {
                let again = frames.clone();
                frames.extend(again);
            }
            Fault::HoldBack => {
                self.held = std::mem::take(&mut frames);
            }
            Fault::None | Fault::Silent => {
                if !self.held.is_empty() {
                    frames.append(&mut self.held);
                }
            }
        }
        let hb = self.side.heartbeat();
        frames.extend(self.side.ep.can_frames(&hb, self.now / 1000).unwrap());
        for f in &frames {
            assert_eq!(self.robot_bus.send(f), CanTx::Sent);
        }
    }

    /// The runtime's tick: receive, then send `out` unless `silent`.
    fn runtime_tick(&mut self, out: &StepOutput, silent: bool) -> Box<StepInputs> {
        let mut inputs = Box::<StepInputs>::default();
        inputs.operator.enable = true;
        self.link.receive(self.now, &mut inputs);
        if !silent {
            self.link.send(self.now, out);
        }
        inputs
    }

    /// One tick of both sides; the position of the state the runtime
    /// received, if one.
    fn step(&mut self, out: &StepOutput, fault: Fault, runtime_silent: bool) -> Option<[f32; 2]> {
        self.tick(out, fault, runtime_silent)
            .state
            .map(|s| s.position)
    }

    /// One tick of both sides.
    fn tick(&mut self, out: &StepOutput, fault: Fault, runtime_silent: bool) -> Box<StepInputs> {
        self.robot_tick(fault);
        self.settle();
        let got = self.runtime_tick(out, runtime_silent);
        self.settle();
        self.now += TICK_NS;
        got
    }
}

fn protocol_checks(make: Maker, settle: Option<Duration>, label: &str) {
    let mut rig = Rig::new(&make, settle);
    let walk = output(Mode::Active, [0.4, 0.0, 0.1]);

    // Commands flow, the robot walks, the state arrives decoded.
    let mut last = None;
    for _ in 0..25 {
        if let Some(p) = rig.step(&walk, Fault::None, false) {
            last = Some(p);
        }
    }
    assert_eq!(rig.side.mode, RobotMode::Walk, "{label}: robot walks");
    assert_eq!(rig.side.last_command(), [0.4, 0.0, 0.1]);
    let p = last.expect("state decoded");
    assert!(p[0] > 0.05, "{label}: the robot moved: {p:?}");
    assert!(
        (p[0] - rig.pos[0]).abs() < 0.05,
        "{label}: {p:?} vs {:?}",
        rig.pos
    );
    let h = rig.link.health(rig.now);
    assert!(h.open && h.link.ok > 20, "{label}: {h:?}");
    assert_eq!(h.link.rejected(), 0, "{label}: {h:?}");
    assert_eq!(rig.link.robot_mode, RobotMode::Walk);
    // The robot side counted nothing bad either.
    assert_eq!(rig.side.ep.counters.rejected(), 0);

    // Broken trains: each a framing or CRC error, never a state.
    for (fault, what) in [
        (Fault::Corrupt, "crc"),
        (Fault::DupSegment, "framing"),
        (Fault::SwapSegments, "framing"),
    ] {
        let before = rig.link.health(rig.now).link;
        let got = rig.step(&walk, fault, false);
        let after = rig.link.health(rig.now).link;
        assert!(got.is_none(), "{label}: {fault:?} delivered a state");
        match what {
            "crc" => assert_eq!(
                after.crc_errors,
                before.crc_errors + 1,
                "{label}: {fault:?}"
            ),
            _ => assert!(
                after.framing_errors > before.framing_errors,
                "{label}: {fault:?}: {after:?}"
            ),
        }
        assert_eq!(after.ok, before.ok + 1, "{label}: only the heartbeat");
        assert!(
            rig.step(&walk, Fault::None, false).is_some(),
            "{label}: recovers"
        );
    }

    // Duplicated and reordered packets.
    let before = rig.link.health(rig.now).link;
    rig.step(&walk, Fault::DupPacket, false);
    let after = rig.link.health(rig.now).link;
    assert_eq!(
        after.duplicates,
        before.duplicates + 1,
        "{label}: {after:?}"
    );
    let before = after;
    rig.step(&walk, Fault::HoldBack, false);
    rig.step(&walk, Fault::None, false);
    let after = rig.link.health(rig.now).link;
    assert_eq!(after.reordered, before.reordered + 1, "{label}: {after:?}");
    assert!(after.gaps > before.gaps);
    // A stale train (an old sequence number), injected by hand: rejected
    // as reordered.
    let before = rig.link.health(rig.now).link;
    let stale = segment(
        &Message::State(RobotState::default()),
        3,
        0,
        Direction::ToRuntime,
    )
    .unwrap();
    for f in &stale {
        assert_eq!(rig.robot_bus.send(f), CanTx::Sent);
    }
    rig.settle();
    let mut inputs = Box::<StepInputs>::default();
    rig.link.receive(rig.now, &mut inputs);
    assert!(inputs.state.is_none(), "{label}: stale state delivered");
    let after = rig.link.health(rig.now).link;
    assert_eq!(after.reordered, before.reordered + 1, "{label}: {after:?}");

    // Heartbeats cease: the robot stops by itself, and walks again when
    // they return.
    for _ in 0..15 {
        rig.step(&walk, Fault::None, true);
    }
    assert_eq!(rig.side.mode, RobotMode::LinkLost, "{label}: robot stopped");
    assert_eq!(rig.side.applied(rig.now), [0.0; 3]);
    for _ in 0..5 {
        rig.step(&walk, Fault::None, false);
    }
    assert_eq!(rig.side.mode, RobotMode::Walk, "{label}: walks again");

    // The robot silent: no state, the runtime's state age grows.
    let h0 = rig.link.health(rig.now).last_rx_ns;
    for _ in 0..5 {
        assert!(rig.step(&walk, Fault::Silent, false).is_none());
    }
    assert_eq!(rig.link.health(rig.now).last_rx_ns, h0);

    // The robot's own e-stop: the runtime sees EStop and withdraws the
    // enable; the robot applies zero.
    rig.side.press_estop();
    let mut enabled = true;
    for _ in 0..3 {
        enabled = rig.tick(&walk, Fault::None, false).operator.enable;
    }
    assert_eq!(
        rig.side.mode,
        RobotMode::EStop,
        "{label}: robot e-stop holds"
    );
    assert_eq!(rig.link.robot_mode, RobotMode::EStop);
    assert!(!enabled, "{label}: the robot's e-stop withdraws the enable");
    assert_eq!(rig.side.applied(rig.now), [0.0; 3]);
    // Released: the robot stands only on the runtime's Stand request.
    rig.side.release_estop();
    rig.step(&walk, Fault::None, false);
    assert_eq!(rig.side.mode, RobotMode::EStop);
    for _ in 0..3 {
        rig.step(&output(Mode::Idle, [0.0; 3]), Fault::None, false);
    }
    assert_eq!(rig.side.mode, RobotMode::Stand, "{label}: released");
    rig.link.close();
    println!("{label}: CAN link protocol checks passed");
}

#[test]
fn can_link_on_the_in_process_bus() {
    let bus = InProcessBus::new(4096);
    protocol_checks(
        Arc::new(move || Box::new(bus.attach()) as Box<dyn CanBus>),
        None,
        "in-process bus",
    );
}

#[test]
fn segment_counts_and_last_lengths_are_the_documented_ones() {
    use dreamflow_link::msg::{Command, Heartbeat, ModeRequest};
    let cases = [
        (
            Message::Mode(ModeRequest::default()),
            Direction::ToRobot,
            0x101,
            4,
            4,
        ),
        (
            Message::Command(Command::default()),
            Direction::ToRobot,
            0x102,
            6,
            2,
        ),
        (
            Message::Heartbeat(Heartbeat::default()),
            Direction::ToRobot,
            0x103,
            4,
            8,
        ),
        (
            Message::Heartbeat(Heartbeat::default()),
            Direction::ToRuntime,
            0x183,
            4,
            8,
        ),
        (
            Message::State(RobotState::default()),
            Direction::ToRuntime,
            0x190,
            27,
            3,
        ),
    ];
    for (m, dir, id, n, last) in cases {
        let f = segment(&m, 0, 0, dir).unwrap();
        assert_eq!(
            (f[0].id, f.len(), f[f.len() - 1].len),
            (id, n, last),
            "{m:?}"
        );
    }
}

#[test]
fn in_process_bus_delivers_to_the_others_and_fails_when_down() {
    let bus = InProcessBus::new(2);
    let (mut a, mut b, mut c) = (bus.attach(), bus.attach(), bus.attach());
    let f = CanFrame {
        id: 0x102,
        len: 3,
        data: [1, 2, 3, 0, 0, 0, 0, 0],
    };
    assert_eq!(a.send(&f), CanTx::Sent);
    assert_eq!(a.recv(), CanRx::Empty, "no echo to the sender");
    assert_eq!(b.recv(), CanRx::Frame(f));
    assert_eq!(c.recv(), CanRx::Frame(f));
    for _ in 0..3 {
        a.send(&f);
    }
    assert_eq!(bus.overflows(), 2, "a third frame overflows both queues");
    bus.set_down(true);
    assert_eq!(a.send(&f), CanTx::Failed);
    assert_eq!(b.recv(), CanRx::Failed);
    bus.set_down(false);
    drop(c);
    let mut d = bus.attach();
    a.send(&f);
    assert_eq!(d.recv(), CanRx::Frame(f));
}

#[test]
fn can_link_reopens_after_the_bus_fails() {
    let bus = InProcessBus::new(1024);
    let mut link = CanLink::in_process(&bus, 0);
    link.open().unwrap();
    let out = output(Mode::Idle, [0.0; 3]);
    let mut inputs = Box::<StepInputs>::default();
    bus.set_down(true);
    link.receive(1_000, &mut inputs);
    assert!(!link.health(0).open);
    assert_eq!(link.health(0).io_errors, 1);
    link.send(2_000, &out); // closed: nothing, no panic
    bus.set_down(false);
    link.receive(2_000_000_000, &mut inputs);
    let h = link.health(0);
    assert!(h.open && h.reopens == 1, "{h:?}");
}

/// The vcan0 tests take turns: frames of one would disturb the other.
static VCAN: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// Whether `vcan0` exists, creating it (as root, with the vcan module)
/// where it can.
fn vcan0() -> bool {
    let exists = || std::path::Path::new("/sys/class/net/vcan0").exists();
    if !exists() {
        let run = |args: &[&str]| {
            std::process::Command::new("ip")
                .args(args)
                .stdout(std::process::Stdio::null())
                .stderr(std::process::Stdio::null())
                .status()
                .is_ok_and(|s| s.success())
        };
        let _ = run(&["link", "add", "dev", "vcan0", "type", "vcan"]);
        let _ = run(&["link", "set", "up", "vcan0"]);
    }
    exists()
}

#[cfg(target_os = "linux")]
#[test]
fn can_link_on_socketcan_vcan0() {
    use dreamflow_io::can::SocketCanBus;
    let _turn = VCAN.lock().unwrap_or_else(|e| e.into_inner());
    if !vcan0() || SocketCanBus::open("vcan0").is_err() {
        let msg = "SKIPPED: no vcan0 on this kernel (can_link_on_socketcan_vcan0; \
                   `ip link add dev vcan0 type vcan` needs the vcan module)";
        eprintln!("{msg}");
        println!("{msg}");
        return;
    }
    protocol_checks(
        Arc::new(|| Box::new(SocketCanBus::open("vcan0").expect("vcan0")) as Box<dyn CanBus>),
        Some(Duration::from_millis(3)),
        "SocketCAN vcan0",
    );
}

fn bin() -> std::path::PathBuf {
    if let Ok(p) = std::env::var("DREAMFLOW_BIN") {
        return p.into();
    }
    let exe = std::env::current_exe().unwrap();
    let p = exe.parent().unwrap().parent().unwrap().join("dreamflow");
    if !p.exists() {
        let status = std::process::Command::new(env!("CARGO"))
            .args(["build", "-p", "dreamflow-cli"])
            .status()
            .unwrap();
        assert!(status.success());
    }
    p
}

/// The processes over SocketCAN: `dreamflow stub robot --can vcan0` and
/// `dreamflow run` with `io.can = "vcan0"` (the map from a file) until
/// the loop is Active and the stub walks. Skipped, and said so, without
/// vcan0.
#[cfg(target_os = "linux")]
#[test]
fn dreamflow_run_and_the_stub_robot_over_vcan0() {
    use dreamflow_io::can::SocketCanBus;
    use std::io::{BufRead, BufReader};
    use std::process::{Command, Stdio};
    use std::sync::Mutex;
    use std::time::Instant;
    let _turn = VCAN.lock().unwrap_or_else(|e| e.into_inner());
    if !vcan0() || SocketCanBus::open("vcan0").is_err() {
        let msg = "SKIPPED: no vcan0 on this kernel (dreamflow_run_and_the_stub_robot_over_vcan0)";
        eprintln!("{msg}");
        println!("{msg}");
        return;
    }
    let dir = std::env::temp_dir().join(format!("dreamflow-vcan-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let weights = dir.join("w.dfw").display().to_string();
    let map = dir.join("map.dfhm").display().to_string();
    for args in [
        &["fixture", "--dtype", "int8", "--out", &weights][..],
        &["stub", "maps", "--out", &map, "--size", "80", "--seed", "3"][..],
    ] {
        let out = Command::new(bin()).args(args).output().unwrap();
        assert!(out.status.success(), "{args:?}: {out:?}");
    }
    let cfg = dir.join("c.toml");
    std::fs::write(
        &cfg,
        format!(
            "[io]\nweights = {weights:?}\ncan = \"vcan0\"\nmap_file = {map:?}\n[goal]\nposition = [1.0, 5.5]\n[operator]\nenable = true\n"
        ),
    )
    .unwrap();
    let spawn = |args: &[&str]| {
        let mut c = Command::new(bin())
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let lines = Arc::new(Mutex::new(Vec::<String>::new()));
        let l = lines.clone();
        let out = c.stdout.take().unwrap();
        std::thread::spawn(move || {
            for line in BufReader::new(out).lines().map_while(Result::ok) {
                l.lock().unwrap().push(line);
            }
        });
        (c, lines)
    };
    let (mut robot, robot_lines) = spawn(&[
        "stub",
        "robot",
        "--can",
        "vcan0",
        "--scenario",
        "maze-easy",
        "--seed",
        "3",
    ]);
    let cfg = cfg.display().to_string();
    let (mut runtime, runtime_lines) = spawn(&["run", "--config", &cfg, "--seconds", "120"]);
    let wait = |lines: &Mutex<Vec<String>>, what: &str, pred: &dyn Fn(&str) -> bool| {
        let t0 = Instant::now();
        loop {
            if let Some(l) = lines.lock().unwrap().iter().find(|l| pred(l)) {
                return l.clone();
            }
            assert!(
                t0.elapsed() < Duration::from_secs(90),
                "timed out waiting for {what}: {:?}",
                lines.lock().unwrap()
            );
            std::thread::sleep(Duration::from_millis(50));
        }
    };
    let status = wait(&runtime_lines, "Active over vcan0", &|l| {
        l.starts_with("status") && l.contains("mode Active")
    });
    assert!(status.contains("can vcan0: open"), "{status}");
    wait(&robot_lines, "the stub walking", &|l| l.contains("-> Walk"));
    println!("over vcan0: {status}");
    let _ = runtime.kill();
    let _ = robot.kill();
    let _ = runtime.wait();
    let _ = robot.wait();
    let _ = std::fs::remove_dir_all(&dir);
}
