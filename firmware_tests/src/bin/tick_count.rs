//! Runs ticks of a weight file on one input class, for callgrind:
//! `valgrind --tool=callgrind --toggle-collect='*measured_ticks*'
//! tick_count FILE.dfw PATH CLASS TICKS`. Only `measured_ticks` is counted,
//! so loading and input generation do not enter the figure.

use dreamflow_core::{KernelPath, Policy, TickOutput, WeightFile};
use dreamflow_firmware_tests::input_class;
use dreamflow_testkit::AlignedBuf;
use std::hint::black_box;

#[inline(never)]
fn measured_ticks(p: &mut Policy<'_>, map: &[f32], obs: &[f32], n: usize) -> TickOutput {
    let mut last = None;
    for _ in 0..n {
        last = Some(
            p.tick(black_box(map), black_box(obs))
                .expect("lengths match"),
        );
    }
    last.expect("n > 0")
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.len() != 5 {
        eprintln!("usage: tick_count FILE.dfw KERNEL_PATH INPUT_CLASS TICKS");
        std::process::exit(2);
    }
    let buf = AlignedBuf::read(&args[1]).expect("read weight file");
    let file = WeightFile::parse(buf.bytes()).expect("parse weight file");
    let path = KernelPath::from_name(&args[2]).expect("kernel path name");
    // Packed at load, as the runtime binds it (the tick's fast path).
    let mut arena = vec![0u8; Policy::arena_len_for(&file, path).expect("bind")];
    let mut p = Policy::with_arena(&file, path, &mut arena).expect("bind");
    let cfg = p.config().clone();
    let (map, obs) = input_class(&args[3], cfg.map.cells(), cfg.obs_dim).expect("input class");
    let n: usize = args[4].parse().expect("tick count");
    p.reset_history(&obs).expect("obs length");
    let out = measured_ticks(&mut p, &map, &obs, n);
    println!(
        "path={} action={:?} status={:?}",
        p.kernel_path().name(),
        out.action,
        out.status
    );
}
