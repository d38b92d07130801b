//! Zero heap allocations over 10,000 ticks after load, for every dtype, on
//! ordinary, unknown-heavy and non-finite inputs.

use dreamflow_core::{Dtype, Policy, WeightFile};
use dreamflow_firmware_tests::{allocations, input_class, CountingAlloc, INPUT_CLASSES};
use dreamflow_testkit::fixture::{paper_spec, FloatModel};
use dreamflow_testkit::AlignedBuf;

#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc;

#[test]
fn ten_thousand_ticks_allocate_nothing() {
    let model = FloatModel::seeded(paper_spec(1), 1);
    for dtype in [Dtype::F32, Dtype::F16, Dtype::I8] {
        let buf = AlignedBuf::new(&model.to_dfw(dtype));
        let file = WeightFile::parse(buf.bytes()).unwrap();
        let mut p = Box::new(Policy::new(&file).unwrap());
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
        assert_eq!(during, 0, "{dtype:?}: {during} allocations in 10,000 ticks");
        println!(
            "{:?} on {:?}: 0 allocations in 10,000 ticks",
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
