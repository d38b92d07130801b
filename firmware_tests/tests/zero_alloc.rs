//! Zero heap allocations over 10,000 ticks after load, for every dtype,
//! packed at load or not, on ordinary, unknown-heavy, non-finite and
//! subnormal inputs.

use dreamflow_core::{Dtype, KernelPath, Policy, WeightFile};
use dreamflow_firmware_tests::{allocations, input_class, CountingAlloc, INPUT_CLASSES};
use dreamflow_testkit::fixture::{paper_spec, FloatModel};
use dreamflow_testkit::AlignedBuf;

#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc;

#[test]
fn ten_thousand_ticks_allocate_nothing() {
    let model = FloatModel::seeded(paper_spec(1), 1);
    for (dtype, packed) in [Dtype::F32, Dtype::F16, Dtype::I8]
        .into_iter()
        .flat_map(|d| [(d, false), (d, true)])
    {
        let buf = AlignedBuf::new(&model.to_dfw(dtype));
        let file = WeightFile::parse(buf.bytes()).unwrap();
        let path = KernelPath::detect();
        // The arena is allocated at load, before the count starts.
        let mut arena = vec![0u8; Policy::arena_len_for(&file, path).unwrap()];
        let mut p = Box::new(if packed {
            Policy::with_arena(&file, path, &mut arena).unwrap()
        } else {
            Policy::new(&file).unwrap()
        });
        let cfg = p.config().clone();
        let inputs: Vec<_> = INPUT_CLASSES
            .iter()
            .map(|c| input_class(c, cfg.map.cells(), cfg.obs_dim).unwrap())
            .collect();
        p.reset_history(&inputs[0].1).unwrap();
        let before = allocations();
        let mut finite = true;
        for t in 0..10_000 {
            let (map, obs) = &inputs[t % inputs.len()];
            let out = p.tick(map, obs).unwrap();
            finite &= out.action.iter().all(|a| a.is_finite());
        }
        let during = allocations() - before;
        assert!(finite);
        assert_eq!(
            during, 0,
            "{dtype:?} (packed {packed}): {during} allocations in 10,000 ticks"
        );
        println!(
            "{:?} on {:?} (packed {packed}): 0 allocations in 10,000 ticks",
            dtype,
            p.kernel_path()
        );
    }
}

#[test]
fn the_counter_counts() {
    let before = allocations();
    let v: Vec<u8> = Vec::with_capacity(64);
    assert_eq!(allocations() - before, 1);
    drop(v);
}

#[test]
fn ten_thousand_loop_steps_with_recorder_allocate_nothing() {
    use dreamflow_control::config::Config;
    use dreamflow_control::controller::Controller;
    use dreamflow_control::messages::{Goal, HeightMap, Operator, RobotState, StepInputs};
    use dreamflow_control::recorder::{record_len, LogHeader, Recorder, Timing};
    use dreamflow_control::safety::Mode;

    let model = FloatModel::seeded(paper_spec(1), 1);
    let buf = AlignedBuf::new(&model.to_dfw(Dtype::I8));
    let file = WeightFile::parse(buf.bytes()).unwrap();
    let cells = 600;
    let mut ctl = Box::new(Controller::new(
        Config::default(),
        Policy::new(&file).unwrap(),
    ));
    let header = LogHeader {
        map_cells: cells as u32,
        record_len: record_len(cells) as u32,
        weights_crc32: file.crc32,
        kernels: ctl.policy().kernel_path().name().into(),
        config_toml: String::new(),
    };
    let rec = Recorder::start(
        std::io::sink(),
        &header,
        1024,
        std::time::Duration::from_millis(1),
    )
    .unwrap();
    let mut inputs = Box::new(StepInputs {
        state: Some(RobotState {
            projected_gravity: [0.0, 0.0, -1.0],
            ..Default::default()
        }),
        goal: Some(Goal {
            position: [5.0, 1.0],
            id: 1,
            ..Default::default()
        }),
        // Flat known ground: an all-unknown map counts as stale.
        map: Some(HeightMap {
            len: cells as u16,
            cells: [0.0; dreamflow_core::capacity::MAX_MAP_CELLS],
            ..Default::default()
        }),
        operator: Operator {
            enable: true,
            estop: false,
            reset: false,
        },
    });
    let before = allocations();
    let mut active = 0;
    for t in 0..10_000u64 {
        let now = 1_000_000_000 + t * 20_000_000;
        inputs.restamp(now);
        // Exercise Fault and reset too: e-stop for one step, then hold
        // reset (honoured once the command has ramped to rest).
        let phase = t % 2500;
        inputs.operator.estop = phase == 1000;
        inputs.operator.reset = (1001..1100).contains(&phase);
        let out = ctl.step(now, &inputs);
        active += (out.mode == Mode::Active) as u32;
        rec.push(now, &inputs, &out, Timing::default());
    }
    let during = allocations() - before;
    assert!(active > 9_000, "the loop was active for {active} steps");
    assert_eq!(
        during, 0,
        "{during} allocations in 10,000 loop steps with recorder push"
    );
    let dropped = rec.dropped();
    let written = rec.finish().unwrap();
    assert_eq!(written + dropped, 10_000);
    println!("10,000 loop steps: 0 allocations, {written} records written, {dropped} dropped");
}

/// The deployment loop as `dreamflow run` drives it, minus the OS devices:
/// `drive()` over the CAN link on the in-process bus (with the robot's
/// side of the link answering on the same bus), a map source, the fixed
/// goal, the flight recorder, and the status snapshot handed to a printer
/// thread every 10 ticks. A probe device, first in the list, reads this
/// thread's allocation counter every tick: from tick 50 on, not one
/// allocation in the loop thread (the printer thread formats and
/// allocates; its allocations are its own).
#[test]
fn drive_iterations_with_the_can_link_and_the_status_handoff_allocate_nothing() {
    use dreamflow_control::config::Config;
    use dreamflow_control::controller::{Controller, StepOutput};
    use dreamflow_control::messages::{HeightMap, Operator, StepInputs};
    use dreamflow_control::recorder::{record_len, LogHeader, Recorder};
    use dreamflow_control::robot::{drive, open_all, DriveOptions, Health, IoError, RobotIo};
    use dreamflow_control::safety::Mode;
    use dreamflow_control::status::{device_names, spawn_printer, Snapshot, StatusHandoff};
    use dreamflow_io::can::{BusPort, CanBus, CanLink, CanRx, InProcessBus};
    use dreamflow_io::robot_side::RobotSide;
    use dreamflow_io::GoalSource;
    use dreamflow_link::msg::{Message, RobotState as WireState};
    use std::sync::atomic::{AtomicU64, Ordering};
    use std::sync::Arc;

    const TICKS: usize = 400;

    struct Probe(Arc<Vec<AtomicU64>>, usize);
    impl RobotIo for Probe {
        fn name(&self) -> &str {
            "probe"
        }
        fn open(&mut self) -> Result<(), IoError> {
            Ok(())
        }
        fn receive(&mut self, _: u64, _: &mut StepInputs) {
            if let Some(c) = self.0.get(self.1) {
                c.store(allocations(), Ordering::Relaxed);
            }
            self.1 += 1;
        }
        fn send(&mut self, _: u64, _: &StepOutput) {}
        fn health(&self, _: u64) -> Health {
            Health::default()
        }
        fn close(&mut self) {}
    }

    /// The robot, on the same bus: answers every tick with its state and
    /// heartbeat, as the stub does.
    struct Robot {
        side: RobotSide,
        bus: BusPort,
    }
    impl RobotIo for Robot {
        fn name(&self) -> &str {
            "robot side"
        }
        fn open(&mut self) -> Result<(), IoError> {
            Ok(())
        }
        fn receive(&mut self, now: u64, _: &mut StepInputs) {
            while let CanRx::Frame(f) = self.bus.recv() {
                self.side.on_can(&f, now);
            }
            self.side.update(now);
            let state = Message::State(WireState {
                orientation: WireState::orientation_from_yaw(0.0),
                mode: self.side.mode,
                ..Default::default()
            });
            for m in [state, self.side.heartbeat()] {
                for f in &self.side.ep.can_frames(&m, now / 1000).unwrap() {
                    self.bus.send(f);
                }
            }
        }
        fn send(&mut self, _: u64, _: &StepOutput) {}
        fn health(&self, _: u64) -> Health {
            Health::default()
        }
        fn close(&mut self) {}
    }

    /// Flat known ground, fresh every tick.
    struct Flat(Box<HeightMap>);
    impl RobotIo for Flat {
        fn name(&self) -> &str {
            "flat map"
        }
        fn open(&mut self) -> Result<(), IoError> {
            Ok(())
        }
        fn receive(&mut self, now: u64, inputs: &mut StepInputs) {
            self.0.stamp_ns = now;
            inputs.map = Some(*self.0);
        }
        fn send(&mut self, _: u64, _: &StepOutput) {}
        fn health(&self, now: u64) -> Health {
            Health::open(Some(now))
        }
        fn close(&mut self) {}
    }

    let model = FloatModel::seeded(paper_spec(1), 1);
    let buf = AlignedBuf::new(&model.to_dfw(Dtype::I8));
    let file = WeightFile::parse(buf.bytes()).unwrap();
    let cells = 600;
    let mut cfg = Config::default();
    // Wall-clock deadlines: a stall of the test thread on a busy machine
    // must not make the state stale (and the loop leave Active) or trip
    // the robot side's link timeout; this test counts allocations.
    cfg.timeouts.state_s = 1.0;
    cfg.rates.loop_hz = 400.0; // the test's duration only
    let mut ctl = Box::new(Controller::new(cfg, Policy::new(&file).unwrap()));
    let header = LogHeader {
        map_cells: cells as u32,
        record_len: record_len(cells) as u32,
        weights_crc32: file.crc32,
        kernels: ctl.policy().kernel_path().name().into(),
        config_toml: String::new(),
    };
    let rec = Recorder::start(
        std::io::sink(),
        &header,
        1024,
        std::time::Duration::from_millis(1),
    )
    .unwrap();
    let bus = InProcessBus::new(4096);
    let counts: Arc<Vec<AtomicU64>> = Arc::new((0..TICKS).map(|_| AtomicU64::new(0)).collect());
    let mut map = Box::<HeightMap>::default();
    map.len = cells as u16;
    map.cells[..cells].fill(0.0);
    let mut devices: Vec<Box<dyn RobotIo>> = vec![
        Box::new(Probe(counts.clone(), 0)),
        Box::new(CanLink::in_process(&bus, 0)),
        Box::new(Robot {
            side: RobotSide::new(2_000_000_000),
            bus: bus.attach(),
        }),
        Box::new(Flat(map)),
        Box::new(GoalSource::new([5.0, 1.0], 1)),
    ];
    open_all(&mut devices).unwrap();
    let handoff = Arc::new(StatusHandoff::default());
    let printer = spawn_printer(
        handoff.clone(),
        device_names(&devices),
        std::time::Duration::from_millis(5),
        std::io::sink,
    );
    let opts = DriveOptions {
        max_ticks: TICKS as u64,
        operator: Operator {
            enable: true,
            estop: false,
            reset: false,
        },
        stop: None,
        status_every: 10,
    };
    let mut active = 0u64;
    let (stats, last) = drive(&mut ctl, &mut devices, Some(&rec), &opts, |st| {
        active += u64::from(st.out.mode == Mode::Active);
        handoff.publish(Snapshot::capture(st));
    });
    let printed = printer.finish();
    let link = devices[1].health(0);
    for d in devices.iter_mut() {
        d.close();
    }
    rec.finish().unwrap();
    let c: Vec<u64> = counts.iter().map(|c| c.load(Ordering::Relaxed)).collect();
    let during = c[TICKS - 1] - c[50];
    assert_eq!(stats.ticks, TICKS as u64);
    assert!(
        link.link.ok > 300,
        "the CAN link carried the state: {link:?}"
    );
    assert_eq!(link.link.rejected(), 0, "{link:?}");
    assert!(active > 10, "the loop was Active at {active} status calls");
    assert_eq!(last.unwrap().mode, Mode::Active);
    assert!(printed.lines.load(Ordering::Relaxed) > 0);
    assert_eq!(
        during, 0,
        "{during} allocations in the loop thread over ticks 50..{TICKS} of drive()"
    );
    println!(
        "drive(): 0 allocations in ticks 50..{TICKS} (CAN link, robot side, map, goal, recorder, status handoff); {} status lines printed, {} handoffs skipped",
        printed.lines.load(Ordering::Relaxed),
        handoff.skipped.load(Ordering::Relaxed)
    );
}
