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
