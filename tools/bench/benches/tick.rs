//! Full-tick latency at the paper's sizes (map 30x20, latent 128, context
//! 32, CFM 3x256, K = 10) for f32, f16 and int8 weights on every kernel
//! path this CPU supports (weights packed at load, `Policy::with_arena`),
//! plus each dtype on subnormal inputs on the detected path, one pinned
//! core, all configurations interleaved in one run. Writes the table to
//! `docs/benchmarks.md`.
//!
//! Reproduce: `cargo bench -p dreamflow-bench --bench tick`
//! (`DREAMFLOW_BENCH_TICKS=N` changes the samples per configuration).

use dreamflow_bench::disturbances::{time_sample, Disturbances, SplitSamples};
use dreamflow_bench::probes::ClockRange;
use dreamflow_bench::{
    cpu_model, macs_per_tick, pin_to_cpu, us, weight_bytes_per_tick, write_section, Stats,
};
use dreamflow_core::{Dtype, KernelPath, Policy, WeightFile};
use dreamflow_testkit::fixture::{paper_spec, FloatModel, InputGen};
use dreamflow_testkit::AlignedBuf;
use std::hint::black_box;
use std::time::{Duration, Instant};

const ROUNDS: usize = 20;

fn main() {
    let pin = pin_to_cpu(1);
    let ticks: usize = std::env::var("DREAMFLOW_BENCH_TICKS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(20_000);
    let per_round = (ticks / ROUNDS).max(1);
    let model = FloatModel::seeded(paper_spec(1), 1);
    let dtypes = [Dtype::F32, Dtype::F16, Dtype::I8];
    let bufs: Vec<AlignedBuf> = dtypes
        .iter()
        .map(|&d| AlignedBuf::new(&model.to_dfw(d)))
        .collect();
    let files: Vec<WeightFile> = bufs
        .iter()
        .map(|b| WeightFile::parse(b.bytes()).unwrap())
        .collect();
    // Every optimized path this CPU runs (the scalar reference is timed
    // separately below: it is far slower).
    let paths: Vec<KernelPath> = KernelPath::ALL
        .into_iter()
        .filter(|&p| p != KernelPath::Reference && p.is_supported())
        .collect();

    struct Config<'w> {
        dtype: Dtype,
        path: KernelPath,
        /// Inputs with every other value subnormal (the time must not move).
        subnormal: bool,
        policy: Box<Policy<'w>>,
        samples: SplitSamples,
    }
    // Every policy packed at load (`Policy::with_arena`), as the runtime
    // binds them; the arenas are allocated first (they outlive the policies).
    // Each dtype also runs on subnormal inputs on the detected path.
    let runs: Vec<(usize, KernelPath, bool)> = (0..files.len())
        .flat_map(|f| {
            paths
                .iter()
                .map(move |&p| (f, p, false))
                .chain([(f, KernelPath::detect(), true)])
        })
        .collect();
    let mut arenas: Vec<Vec<u8>> = runs
        .iter()
        .map(|&(f, p, _)| vec![0u8; Policy::arena_len_for(&files[f], p).unwrap()])
        .collect();
    let mut configs: Vec<Config> = Vec::new();
    for (&(f, path, subnormal), arena) in runs.iter().zip(arenas.iter_mut()) {
        configs.push(Config {
            dtype: dtypes[f],
            path,
            subnormal,
            policy: Box::new(Policy::with_arena(&files[f], path, arena).unwrap()),
            samples: SplitSamples {
                all: Vec::with_capacity(ticks),
                quiet: Vec::with_capacity(ticks),
            },
        });
    }
    let cfg = configs[0].policy.config().clone();
    let mut gen = InputGen::new(5);
    let inputs: Vec<(Vec<f32>, Vec<f32>)> = (0..16)
        .map(|_| (gen.height_map(cfg.map.cells(), 0.2), gen.obs(cfg.obs_dim)))
        .collect();
    // The same inputs with every other value (map and observation)
    // replaced by a subnormal of either sign.
    let subnormal_inputs: Vec<(Vec<f32>, Vec<f32>)> = inputs
        .iter()
        .map(|(m, o)| {
            let sub = |v: &Vec<f32>| -> Vec<f32> {
                v.iter()
                    .enumerate()
                    .map(|(i, &x)| match i % 4 {
                        0 => f32::MIN_POSITIVE / 3.0,
                        2 => -f32::MIN_POSITIVE / 7.0,
                        _ => x,
                    })
                    .collect()
            };
            (sub(m), sub(o))
        })
        .collect();
    for c in configs.iter_mut() {
        let inputs = if c.subnormal {
            &subnormal_inputs
        } else {
            &inputs
        };
        c.policy.reset_history(&inputs[0].1).unwrap();
        for (map, obs) in inputs.iter().cycle().take(500) {
            black_box(c.policy.tick(map, obs).unwrap());
        }
    }
    // Interrupts and context switches on this thread, counted per sample.
    let (mut counters, counted) = Disturbances::open_described();
    // Interleave: every round runs each configuration for `per_round` ticks;
    // the clock is probed before the rounds, after each, and after the
    // reference and the stage breakdown below.
    let mut clock = ClockRange::default();
    clock.probe();
    for _ in 0..ROUNDS {
        for c in configs.iter_mut() {
            let inputs = if c.subnormal {
                &subnormal_inputs
            } else {
                &inputs
            };
            for (map, obs) in inputs.iter().cycle().take(per_round) {
                let (dt, disturbed) = time_sample(&mut counters, || {
                    c.policy.tick(black_box(map), black_box(obs)).unwrap()
                });
                c.samples.push(dt, disturbed);
            }
        }
        clock.probe();
    }
    // The scalar reference, for scale (fewer samples: it is slow).
    let mut reference = Policy::with_path(&files[0], KernelPath::Reference).unwrap();
    reference.reset_history(&inputs[0].1).unwrap();
    let mut ref_samples: Vec<Duration> = inputs
        .iter()
        .cycle()
        .take(500)
        .map(|(map, obs)| {
            let t0 = Instant::now();
            black_box(reference.tick(map, obs).unwrap());
            t0.elapsed()
        })
        .collect();
    let ref_stats = Stats::of(&mut ref_samples);

    let macs = macs_per_tick(&configs[0].policy);
    let bytes: Vec<u64> = configs
        .iter()
        .map(|c| weight_bytes_per_tick(&c.policy))
        .collect();
    let stage_table = stage_breakdown(&files, &dtypes, &inputs, per_round * ROUNDS / 4);
    // The reference and the stages ran after the rounds: one more probe.
    clock.probe();
    let quiet: Vec<Option<(Stats, usize)>> = configs
        .iter_mut()
        .map(|c| c.samples.quiet_stats(counters.is_some()))
        .collect();
    let stats: Vec<(Dtype, KernelPath, bool, Stats)> = configs
        .iter_mut()
        .map(|c| (c.dtype, c.path, c.subnormal, Stats::of(&mut c.samples.all)))
        .collect();
    let base = stats
        .iter()
        .find(|s| s.0 == Dtype::F32 && s.1 == KernelPath::Portable)
        .map(|s| s.3.median)
        .unwrap();
    let mut table = String::new();
    table.push_str(&format!(
        "Full tick at the paper's sizes ({macs} multiply-adds: map 30x20, latent 128, context 32, \
         history 10x14, CFM 161-256-256-128 x K=10 with its 32 context columns once a tick, actor 160-256-128-3), seeded test-fixture \
         weights, {} ticks per configuration in {ROUNDS} interleaved rounds, {pin}.\n\n\
         CPU: {}. {}\n\n\
         Command: `cargo bench -p dreamflow-bench --bench tick`\n\n\
         {counted}\n\n\
         | weights | kernels | median (us) | p99 (us) | max (us) | mean (us) | undisturbed p99 (us) | disturbed samples | GMAC/s | weight bytes read | GB/s | median vs f32 portable |\n\
         |---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n",
        per_round * ROUNDS,
        cpu_model(),
        clock.describe()
    ));
    for (((dtype, path, subnormal, s), b), q) in stats.iter().zip(&bytes).zip(&quiet) {
        let kernels = if *subnormal {
            let ordinary = stats
                .iter()
                .find(|o| o.0 == *dtype && o.1 == *path && !o.2)
                .map_or(s.median, |o| o.3.median);
            format!(
                "{}, subnormal inputs ({:+.1}% vs ordinary)",
                path.name(),
                (s.median.as_secs_f64() / ordinary.as_secs_f64() - 1.0) * 100.0
            )
        } else {
            path.name().to_string()
        };
        table.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {:.1} | {:.2} MB | {:.1} | {:.2}x |\n",
            dtype.name(),
            kernels,
            us(s.median),
            us(s.p99),
            us(s.max),
            us(s.mean),
            q.map_or("not counted".into(), |(q, _)| format!(
                "{} ({:.2}x median)",
                us(q.p99),
                q.p99.as_secs_f64() / s.median.as_secs_f64()
            )),
            q.map_or("not counted".into(), |(_, n)| n.to_string()),
            macs as f64 / s.median.as_secs_f64() / 1e9,
            *b as f64 / 1e6,
            *b as f64 / s.median.as_secs_f64() / 1e9,
            base.as_secs_f64() / s.median.as_secs_f64(),
        ));
    }
    table.push_str(&format!(
        "| f32 | reference (scalar loops, {} ticks) | {} | {} | {} | {} | | | {:.1} | | | {:.2}x |\n",
        ref_stats.n,
        us(ref_stats.median),
        us(ref_stats.p99),
        us(ref_stats.max),
        us(ref_stats.mean),
        macs as f64 / ref_stats.median.as_secs_f64() / 1e9,
        base.as_secs_f64() / ref_stats.median.as_secs_f64(),
    ));
    table.push_str(&stage_table);
    println!("{table}");
    let doc = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs/benchmarks.md");
    match write_section(&doc, "tick", &table) {
        Ok(()) => println!("written to {}", doc.display()),
        Err(e) => println!("could not write {}: {e}", doc.display()),
    }
}

/// Median time of each stage on the detected path, per dtype.
fn stage_breakdown(
    files: &[WeightFile<'_>],
    dtypes: &[Dtype],
    inputs: &[(Vec<f32>, Vec<f32>)],
    n: usize,
) -> String {
    let mut out = format!(
        "\nStages on the detected path ({}), median of {n} calls each (us):\n\n\
         | weights | condition map | encode | context | predict (K steps) | act |\n|---|---:|---:|---:|---:|---:|\n",
        KernelPath::detect().name()
    );
    for (file, dtype) in files.iter().zip(dtypes) {
        let path = KernelPath::detect();
        let mut arena = vec![0u8; Policy::arena_len_for(file, path).unwrap()];
        let mut p = Box::new(Policy::with_arena(file, path, &mut arena).unwrap());
        let cfg = p.config().clone();
        let (cells, ld, cd) = (cfg.map.cells(), cfg.latent_dim, cfg.context_dim);
        p.reset_history(&inputs[0].1).unwrap();
        let mut cond = vec![0f32; cells];
        let hist = p.history().to_vec();
        let (mut z_e, mut c, mut z_hat, mut a) =
            (vec![0f32; ld], vec![0f32; cd], vec![0f32; ld], [0f32; 3]);
        let mut t: Vec<Vec<Duration>> = (0..5).map(|_| Vec::with_capacity(n)).collect();
        for k in 0..n {
            let (map, _) = &inputs[k % inputs.len()];
            let t0 = Instant::now();
            p.condition_map(map, &mut cond).unwrap();
            let t1 = Instant::now();
            p.encode(&cond, &mut z_e).unwrap();
            let t2 = Instant::now();
            p.context(&hist, &mut c).unwrap();
            let t3 = Instant::now();
            p.predict(&c, &z_e, &mut z_hat).unwrap();
            let t4 = Instant::now();
            p.act(&c, &z_e, &z_hat, &mut a).unwrap();
            let t5 = Instant::now();
            black_box(a);
            for (i, d) in [t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4]
                .into_iter()
                .enumerate()
            {
                t[i].push(d);
            }
        }
        let med: Vec<String> = t.iter_mut().map(|v| us(Stats::of(v).median)).collect();
        out.push_str(&format!("| {} | {} |\n", dtype.name(), med.join(" | ")));
    }
    out
}
