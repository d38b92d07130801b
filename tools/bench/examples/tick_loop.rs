//! A loop of ticks for one dtype and kernel path, for profiling (`perf
//! record` on it) and for quick comparisons of kernel changes: the tick
//! median over a fixed time, then the median of each stage called in
//! sequence (as `benches/tick.rs` does), and the clock probed before and
//! after (`probes::clock`). Same fixture and inputs as the tick benchmark;
//! pinned to CPU 1.
//!
//! `cargo run --release -p dreamflow-bench --example tick_loop -- <f32|f16|int8> <path> [seconds]`
//! (path: a `KernelPath` name, e.g. `amx-int8`, `avx512-vnni`).

use dreamflow_bench::disturbances::{time_sample, Disturbances, SplitSamples};
use dreamflow_bench::pin_to_cpu;
use dreamflow_bench::probes::ClockRange;
use dreamflow_core::{Dtype, KernelPath, Policy, WeightFile};
use dreamflow_testkit::fixture::{paper_spec, FloatModel, InputGen};
use dreamflow_testkit::AlignedBuf;
use std::time::{Duration, Instant};

fn median_us(v: &mut [Duration]) -> f64 {
    v.sort();
    v[v.len() / 2].as_secs_f64() * 1e6
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let usage = "usage: tick_loop <f32|f16|int8> <kernel path> [seconds]";
    let dtype = match args.get(1).map(String::as_str) {
        Some("f32") => Dtype::F32,
        Some("f16") => Dtype::F16,
        Some("int8") => Dtype::I8,
        _ => return eprintln!("{usage}"),
    };
    let Some(path) = args.get(2).and_then(|n| KernelPath::from_name(n)) else {
        return eprintln!("{usage}");
    };
    let secs: f64 = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(2.0);
    pin_to_cpu(1);
    // The clock before and after (a shared VM's moves with its host).
    let mut clock = ClockRange::default();
    clock.probe();
    let model = FloatModel::seeded(paper_spec(1), 1);
    let buf = AlignedBuf::new(&model.to_dfw(dtype));
    let file = WeightFile::parse(buf.bytes()).expect("fixture parses");
    let mut arena = vec![0u8; Policy::arena_len_for(&file, path).expect("binds")];
    let mut p = Policy::with_arena(&file, path, &mut arena).expect("packs");
    let cfg = p.config().clone();
    let mut gen = InputGen::new(5);
    let (map, obs) = (gen.height_map(cfg.map.cells(), 0.2), gen.obs(cfg.obs_dim));
    p.reset_history(&obs).expect("sizes");
    let (mut counters, counted) = Disturbances::open_described();
    if counters.is_none() {
        eprintln!("{counted}");
    }
    let mut ticks = SplitSamples::default();
    let end = Instant::now() + Duration::from_secs_f64(secs);
    while Instant::now() < end {
        let (dt, disturbed) = time_sample(&mut counters, || p.tick(&map, &obs).expect("sizes"));
        ticks.push(dt, disturbed);
    }
    let n = ticks.all.len();
    let tick = median_us(&mut ticks.all);
    let p99 = ticks.all[n * 99 / 100].as_secs_f64() * 1e6;
    // The undisturbed tail only where the counters counted it
    // (`SplitSamples::quiet_stats`, as the benches print it).
    let undisturbed = match ticks.quiet_stats(counters.is_some()) {
        Some((q, disturbed)) => {
            let quiet_p99 = q.p99.as_secs_f64() * 1e6;
            format!(
                "undisturbed p99 {quiet_p99:.1} us ({:.2}x; {disturbed} ticks disturbed)",
                quiet_p99 / tick
            )
        }
        None => "undisturbed p99 not counted".to_string(),
    };
    let (ld, cd) = (cfg.latent_dim, cfg.context_dim);
    let mut cond = vec![0f32; cfg.map.cells()];
    let hist = p.history().to_vec();
    let (mut z_e, mut c, mut z_hat, mut act) =
        (vec![0f32; ld], vec![0f32; cd], vec![0f32; ld], [0f32; 3]);
    let mut stages: Vec<Vec<Duration>> = vec![Vec::new(); 4];
    for _ in 0..3000 {
        p.condition_map(&map, &mut cond).expect("sizes");
        let t1 = Instant::now();
        p.encode(&cond, &mut z_e).expect("sizes");
        let t2 = Instant::now();
        p.context(&hist, &mut c).expect("sizes");
        let t3 = Instant::now();
        p.predict(&c, &z_e, &mut z_hat).expect("sizes");
        let t4 = Instant::now();
        p.act(&c, &z_e, &z_hat, &mut act).expect("sizes");
        let t5 = Instant::now();
        for (v, d) in stages.iter_mut().zip([t2 - t1, t3 - t2, t4 - t3, t5 - t4]) {
            v.push(d);
        }
    }
    let s: Vec<String> = stages
        .iter_mut()
        .map(|v| format!("{:.2}", median_us(v)))
        .collect();
    clock.probe();
    println!(
        "{} {}: tick median {tick:.2} us, p99 {p99:.1} us ({:.2}x; {n} ticks), {undisturbed} | encode / context / predict / act medians {} us | clock {}",
        dtype.name(),
        path.name(),
        p99 / tick,
        s.join(" / "),
        clock.range()
    );
}
