//! The peers benchmark: the full DreamFlow tick at batch 1, one thread,
//! pinned to one CPU, on the seeded paper-size fixture's weights and the
//! same inputs, in this runtime (f32, f16, int8 on the detected kernel
//! path, plus the same on subnormal inputs), ONNX Runtime through its C API
//! (f32, and its dynamic int8 quantization of the f32 graph), tract (both
//! graphs), and PyTorch eager and TorchScript (a Python subprocess,
//! `tools/bench/python/peers.py`). The ONNX graphs come from
//! model_export's reference PyTorch modules fed with the fixture's
//! weights. The Rust configurations alternate in rounds in this process;
//! PyTorch's two alternate in rounds in their own process, driven by this
//! one: a PyTorch round runs after each Rust round, so every runtime meets
//! the same machine (this VM's speed drifts by up to 1.4x in minutes).
//!
//! It reports per configuration the median, p99, p99.9, max and stalls,
//! the ratio to this runtime (same dtype), the largest action difference
//! from an f64 reference of the tick, and the share of the bandwidth and
//! compute floors measured by this machine's probes; prints each target of
//! issue 14 as met or not met; and writes the `peers` section of
//! `docs/benchmarks.md` and `docs/img/peers-latency.svg`.
//!
//! Reproduce: `cargo bench -p dreamflow-bench --bench peers`
//! (`DREAMFLOW_BENCH_TICKS=N`: samples per configuration, default 10000;
//! `DREAMFLOW_VENV`: the Python venv, default `~/.cache/dreamflow/venv`;
//! `ORT_DYLIB_PATH`: libonnxruntime, default the venv's onnxruntime wheel).
//! A peer that cannot run prints a `SKIP` line with the reason.

use dreamflow_bench::disturbances::{time_sample, Disturbances, SplitSamples};
use dreamflow_bench::probes::{self, ClockRange, Peaks, Probe};
use dreamflow_bench::{
    cpu_model, macs_per_tick, pin_to_cpu, svg, us, weight_bytes_per_tick, write_section, Stats,
};
use dreamflow_core::{Dtype, KernelPath, Policy, WeightFile};
use dreamflow_testkit::fixture::{paper_spec, FloatModel, InputGen};
use dreamflow_testkit::{reference, AlignedBuf};
use std::hint::black_box;
use std::io::{BufRead, BufReader, Write};
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::time::{Duration, Instant};

const ROUNDS: usize = 10;
const CPU: usize = 1;
/// A sample slower than this many medians counts as a stall of the VM.
const STALL: u32 = 10;

/// Raw inputs of one tick: height map (m, NaN unknown) and observation.
type Input = (Vec<f32>, Vec<f32>);

/// One runtime executing the tick, holding its own observation history.
trait Runner {
    /// Back to the initial history.
    fn reset(&mut self);
    /// One tick; returns the action.
    fn tick(&mut self, map: &[f32], obs: &[f32]) -> [f32; 3];
}

struct Ours<'w> {
    policy: Box<Policy<'w>>,
    obs0: Vec<f32>,
}

impl Runner for Ours<'_> {
    fn reset(&mut self) {
        self.policy.reset_history(&self.obs0).unwrap();
    }
    fn tick(&mut self, map: &[f32], obs: &[f32]) -> [f32; 3] {
        self.policy.tick(map, obs).unwrap().action
    }
}

/// ONNX Runtime: one session, intra- and inter-op threads 1, all graph
/// optimizations; input tensors allocated once and refilled.
struct Ort {
    session: ort::session::Session,
    map: ort::value::Tensor<f32>,
    obs: ort::value::Tensor<f32>,
    hist: ort::value::Tensor<f32>,
    hist0: Vec<f32>,
    next: Vec<f32>,
}

impl Ort {
    fn new(
        env: &ort::environment::Environment,
        graph: &Path,
        dims: (usize, usize, usize),
        hist0: &[f32],
    ) -> Result<Self, String> {
        use ort::session::builder::GraphOptimizationLevel;
        let e = |e: ort::Error<_>| e.to_string();
        let session = ort::session::Session::builder(env)
            .map_err(|e| e.to_string())?
            .with_optimization_level(GraphOptimizationLevel::All)
            .map_err(e)?
            .with_intra_threads(1)
            .map_err(e)?
            .with_inter_threads(1)
            .map_err(e)?
            .commit_from_file(graph)
            .map_err(|e| e.to_string())?;
        let t = |n: usize| {
            ort::value::Tensor::from_array(([1usize, n], vec![0f32; n])).map_err(|e| e.to_string())
        };
        Ok(Self {
            session,
            map: t(dims.0)?,
            obs: t(dims.1)?,
            hist: t(dims.2)?,
            hist0: hist0.to_vec(),
            next: hist0.to_vec(),
        })
    }
}

impl Runner for Ort {
    fn reset(&mut self) {
        self.hist
            .extract_tensor_mut()
            .1
            .copy_from_slice(&self.hist0);
    }
    fn tick(&mut self, map: &[f32], obs: &[f32]) -> [f32; 3] {
        self.map.extract_tensor_mut().1.copy_from_slice(map);
        self.obs.extract_tensor_mut().1.copy_from_slice(obs);
        let out = self
            .session
            .run(ort::inputs![&self.map, &self.obs, &self.hist])
            .unwrap();
        let a = out[0].try_extract_tensor::<f32>().unwrap().1;
        let action = [a[0], a[1], a[2]];
        self.next
            .copy_from_slice(out[1].try_extract_tensor::<f32>().unwrap().1);
        drop(out);
        self.hist.extract_tensor_mut().1.copy_from_slice(&self.next);
        action
    }
}

/// tract: the graph optimized for its fixed input shapes, one reused state.
struct Tract {
    state: tract_onnx::prelude::TypedSimpleState,
    dims: (usize, usize, usize),
    hist: Vec<f32>,
    hist0: Vec<f32>,
}

impl Tract {
    fn new(graph: &Path, dims: (usize, usize, usize), hist0: &[f32]) -> Result<Self, String> {
        use tract_onnx::prelude::*;
        let fact = |n: usize| InferenceFact::from(f32::fact([1, n]));
        let plan = tract_onnx::onnx()
            .model_for_path(graph)
            .and_then(|m| m.with_input_fact(0, fact(dims.0)))
            .and_then(|m| m.with_input_fact(1, fact(dims.1)))
            .and_then(|m| m.with_input_fact(2, fact(dims.2)))
            .and_then(|m| m.into_optimized())
            .and_then(|m| m.into_runnable())
            .map_err(|e| format!("{e:#}"))?;
        let state = plan.spawn().map_err(|e| format!("{e:#}"))?;
        Ok(Self {
            state,
            dims,
            hist: hist0.to_vec(),
            hist0: hist0.to_vec(),
        })
    }
}

impl Runner for Tract {
    fn reset(&mut self) {
        self.hist.copy_from_slice(&self.hist0);
    }
    fn tick(&mut self, map: &[f32], obs: &[f32]) -> [f32; 3] {
        use tract_onnx::prelude::*;
        let (cells, d, h) = self.dims;
        let t = |n: usize, v: &[f32]| Tensor::from_shape(&[1, n], v).unwrap().into_tvalue();
        let out = self
            .state
            .run(tvec!(t(cells, map), t(d, obs), t(h, &self.hist)))
            .unwrap();
        let view = |i: usize| out[i].try_as_plain_ram().and_then(|v| v.as_slice::<f32>());
        let a = view(0).unwrap();
        let action = [a[0], a[1], a[2]];
        self.hist.copy_from_slice(view(1).unwrap());
        action
    }
}

/// Which runtime a configuration is, for ratios and floors.
#[derive(Clone, Copy, PartialEq, Eq)]
enum Who {
    Ours,
    Peer,
}

struct Config<'w> {
    label: String,
    who: Who,
    dtype: Dtype,
    subnormal: bool,
    runner: Box<dyn Runner + 'w>,
    samples: SplitSamples,
    /// Largest |action - f64 reference| over the accuracy sequence.
    err: f64,
}

/// A measured configuration (Rust or Python).
struct Row {
    label: String,
    who: Who,
    dtype: Dtype,
    subnormal: bool,
    stats: Stats,
    stalls: usize,
    /// The tail of the samples no interrupt or context switch touched, and
    /// how many were touched (None where not counted: PyTorch's process).
    quiet: Option<(Stats, usize)>,
    err: f64,
    sorted: Vec<Duration>,
}

/// Adds a peer's configuration, or its SKIP line when it could not load.
fn add_peer<'w>(
    configs: &mut Vec<Config<'w>>,
    skips: &mut Vec<String>,
    label: String,
    dtype: Dtype,
    runner: Result<Box<dyn Runner + 'w>, String>,
    ticks: usize,
) {
    match runner {
        Ok(runner) => configs.push(Config {
            label,
            who: Who::Peer,
            dtype,
            subnormal: false,
            runner,
            samples: SplitSamples {
                all: Vec::with_capacity(ticks),
                quiet: Vec::with_capacity(ticks),
            },
            err: 0.0,
        }),
        Err(e) => skips.push(format!("SKIP {label}: {e}")),
    }
}

fn row(
    label: String,
    who: Who,
    dtype: Dtype,
    subnormal: bool,
    mut samples: SplitSamples,
    counted: bool,
    err: f64,
) -> Row {
    let quiet = samples.quiet_stats(counted);
    let mut samples = samples.all;
    let stats = Stats::of(&mut samples);
    let stalls = samples
        .iter()
        .filter(|&&s| s > stats.median * STALL)
        .count();
    Row {
        label,
        who,
        dtype,
        subnormal,
        stats,
        stalls,
        quiet,
        err,
        sorted: samples,
    }
}

fn main() {
    let pin = pin_to_cpu(CPU);
    let ticks: usize = std::env::var("DREAMFLOW_BENCH_TICKS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(10_000);
    let per_round = (ticks / ROUNDS).max(1);
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let model = FloatModel::seeded(paper_spec(1), 1);
    let dtypes = [Dtype::F32, Dtype::F16, Dtype::I8];
    let dfw: Vec<Vec<u8>> = dtypes.iter().map(|&d| model.to_dfw(d)).collect();
    let bufs: Vec<AlignedBuf> = dfw.iter().map(|b| AlignedBuf::new(b)).collect();
    let files: Vec<WeightFile> = bufs
        .iter()
        .map(|b| WeightFile::parse(b.bytes()).unwrap())
        .collect();
    let path = KernelPath::detect();
    let f32_policy = Policy::with_path(&files[0], path).unwrap();
    let cfg = f32_policy.config().clone();
    let dims = (cfg.map.cells(), cfg.obs_dim, cfg.obs_dim * cfg.history_len);

    // Inputs as tick.rs draws them, and the same scaled into subnormals.
    let mut gen = InputGen::new(5);
    let normal: Vec<Input> = (0..16)
        .map(|_| (gen.height_map(dims.0, 0.2), gen.obs(dims.1)))
        .collect();
    let tiny = |v: &[f32]| v.iter().map(|x| x * 1e-39).collect::<Vec<f32>>();
    let subnormal: Vec<Input> = normal.iter().map(|(m, o)| (tiny(m), tiny(o))).collect();
    let mut probe_policy = Policy::with_path(&files[0], path).unwrap();
    probe_policy.reset_history(&normal[0].1).unwrap();
    let hist0 = probe_policy.history().to_vec();

    // The Python side: venv, the ONNX graphs (cached by fixture and script).
    let venv = std::env::var_os("DREAMFLOW_VENV")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| Path::new(&h).join(".cache/dreamflow/venv")))
        .unwrap_or_default();
    let python = venv.join("bin/python");
    let script = root.join("tools/bench/python/peers.py");
    let target = std::env::var_os("CARGO_TARGET_DIR")
        .map(PathBuf::from)
        .unwrap_or_else(|| root.join("target"));
    let script_bytes = std::fs::read(&script).unwrap_or_default();
    let key = fnv64(&[&dfw[0], &script_bytes]);
    let cache = target.join(format!("peers/{}-{key:016x}", cfg.model_id_str()));
    let graphs = export_graphs(&python, &script, &cache, &dfw[0]);

    // Ours packed at load (`Policy::with_arena`), as the runtime binds its
    // policies; the arenas are allocated first (they outlive the policies).
    let mut arenas: Vec<Vec<u8>> = (0..2 * dtypes.len())
        .map(|k| vec![0u8; Policy::arena_len_for(&files[k / 2], path).unwrap()])
        .collect();
    let mut skips: Vec<String> = Vec::new();
    let mut configs: Vec<Config> = Vec::new();
    let mut arena_iter = arenas.iter_mut();
    for (i, &dtype) in dtypes.iter().enumerate() {
        for (sub, inputs) in [(false, &normal), (true, &subnormal)] {
            let arena = arena_iter.next().unwrap();
            configs.push(Config {
                label: format!(
                    "DreamFlow {} ({}){}",
                    dtype.name(),
                    path.name(),
                    if sub { ", subnormal inputs" } else { "" }
                ),
                who: Who::Ours,
                dtype,
                subnormal: sub,
                runner: Box::new(Ours {
                    policy: Box::new(Policy::with_arena(&files[i], path, arena).unwrap()),
                    obs0: inputs[0].1.clone(),
                }),
                samples: SplitSamples {
                    all: Vec::with_capacity(ticks),
                    quiet: Vec::with_capacity(ticks),
                },
                err: 0.0,
            });
        }
    }
    // ONNX Runtime.
    let ort_lib = find_ort(&venv);
    let mut ort_version = String::from("not loaded");
    let ort_env = match (&graphs, &ort_lib) {
        (Err(e), _) => {
            skips.push(format!("SKIP ONNX Runtime: no ONNX graph ({e})"));
            None
        }
        (_, Err(e)) => {
            skips.push(format!("SKIP ONNX Runtime: {e}"));
            None
        }
        (Ok(_), Ok(lib)) => match ort::init_from(lib)
            .map_err(|e| e.to_string())
            .and_then(|b| b.build().map_err(|e| e.to_string()))
        {
            Ok(env) => {
                ort_version = format!("{} ({})", ort_version_of(lib), lib.display());
                Some(env)
            }
            Err(e) => {
                skips.push(format!(
                    "SKIP ONNX Runtime: cannot load {}: {e}",
                    lib.display()
                ));
                None
            }
        },
    };
    if let (Ok(g), Some(env)) = (&graphs, &ort_env) {
        for (dtype, file, what) in [
            (Dtype::F32, &g.f32, "f32"),
            (Dtype::I8, &g.int8, "int8 (quantize_dynamic)"),
        ] {
            let r = Ort::new(env, file, dims, &hist0).map(|r| Box::new(r) as Box<dyn Runner>);
            add_peer(
                &mut configs,
                &mut skips,
                format!("ONNX Runtime {what}"),
                dtype,
                r,
                ticks,
            );
        }
    }
    // tract.
    match &graphs {
        Err(e) => skips.push(format!("SKIP tract: no ONNX graph ({e})")),
        Ok(g) => {
            for (dtype, file, what) in [
                (Dtype::F32, &g.f32, "f32"),
                (Dtype::I8, &g.int8, "int8 (the quantize_dynamic graph)"),
            ] {
                let r = Tract::new(file, dims, &hist0).map(|r| Box::new(r) as Box<dyn Runner>);
                add_peer(
                    &mut configs,
                    &mut skips,
                    format!("tract {what}"),
                    dtype,
                    r,
                    ticks,
                );
            }
        }
    }
    for s in &skips {
        println!("{s}");
    }

    // Accuracy: the 16 inputs in order from the initial history, against
    // an f64 reference of the tick on the fixture's float weights.
    let want_normal = reference_actions(&f32_policy, &normal);
    let want_sub = reference_actions(&f32_policy, &subnormal);
    for c in configs.iter_mut() {
        let (inputs, want) = if c.subnormal {
            (&subnormal, &want_sub)
        } else {
            (&normal, &want_normal)
        };
        c.runner.reset();
        let got: Vec<[f32; 3]> = inputs.iter().map(|(m, o)| c.runner.tick(m, o)).collect();
        c.err = max_diff(&got, want);
    }

    // Probes, then warm-up, then the interleaved rounds.
    // Probes before the rounds and after each, best kept. The bandwidth
    // probe's buffer is half the pinned CPU's L2 (inside it, beyond L1;
    // 1 MiB where sysfs does not list the L2).
    let l2 = dreamflow_bench::l2_kib(CPU);
    let probe_kib = l2.map_or(1024, |k| k / 2);
    let mut peaks = Peaks::measure(probe_kib);
    for c in configs.iter_mut() {
        let inputs = if c.subnormal { &subnormal } else { &normal };
        c.runner.reset();
        for (m, o) in inputs.iter().cycle().take(300) {
            black_box(c.runner.tick(m, o));
        }
    }
    // Interrupts and context switches on this thread, counted per sample.
    let (mut counters, counted_text) = Disturbances::open_described();
    let counted = counters.is_some();
    // PyTorch in its own process, one of its rounds after each of ours.
    println!("starting PyTorch ({ROUNDS} rounds x {per_round} ticks per configuration, between the Rust rounds) ...");
    let mut torch = Torch::start(
        &python, &script, &cache, &dfw[0], &normal, &hist0, per_round,
    );
    let t_rounds = Instant::now();
    let mut clock = ClockRange::default();
    clock.probe();
    for _ in 0..ROUNDS {
        for c in configs.iter_mut() {
            let inputs = if c.subnormal { &subnormal } else { &normal };
            for (m, o) in inputs.iter().cycle().take(per_round) {
                let (dt, disturbed) =
                    time_sample(&mut counters, || c.runner.tick(black_box(m), black_box(o)));
                c.samples.push(dt, disturbed);
            }
        }
        if let Ok(t) = torch.as_mut() {
            if let Err(e) = t.round() {
                torch = Err(e);
            }
        }
        peaks.keep_best(Peaks::measure(probe_kib));
        clock.probe();
    }
    // Read bandwidth against buffer size: where the L2 runs out (the f32
    // tick's unique weights are close to its size).
    let sweep: Vec<(usize, f64)> = [128, 256, 512, 1024, 1536, 2048, 3072, 4096]
        .into_iter()
        .map(|kib| {
            let best = (0..3)
                .map(|_| probes::read_bandwidth(kib).rate)
                .fold(0.0, f64::max);
            (kib, best)
        })
        .collect();
    let sweep_text: Vec<String> = sweep
        .iter()
        .map(|(kib, r)| format!("{kib} KiB {:.0}", r / 1e9))
        .collect();
    let Peaks {
        read: bw,
        fma,
        vnni,
        f16: f16_cvt,
    } = peaks;
    let f16_text = f16_cvt.map_or("not measured (no AVX-512)".into(), |(z, y)| {
        format!(
            "{:.1} G values/s on 16 lanes ({}), {:.1} on 8 lanes ({})",
            z.rate / 1e9,
            z.how,
            y.rate / 1e9,
            y.how
        )
    });
    let rust_secs = t_rounds.elapsed().as_secs_f64();
    let mut rows: Vec<Row> = configs
        .into_iter()
        .map(|c| {
            row(
                c.label,
                c.who,
                c.dtype,
                c.subnormal,
                c.samples,
                counted,
                c.err,
            )
        })
        .collect();

    let (torch_rows, torch_info) = match torch {
        Ok(t) => t.finish(&want_normal),
        Err(e) => (Err(e), "PyTorch: not run".into()),
    };
    match torch_rows {
        Ok(r) => rows.extend(r),
        Err(e) => {
            let s = format!("SKIP PyTorch eager and TorchScript: {e}");
            println!("{s}");
            skips.push(s);
        }
    }

    // Floors.
    let bytes: Vec<u64> = files
        .iter()
        .map(|f| weight_bytes_per_tick(&Policy::with_path(f, path).unwrap()))
        .collect();
    // The f32 policy's packed arena (files[0] is f32): its weights, each read at least once a tick.
    let unique_f32 = Policy::arena_len_for(&files[0], path).unwrap();
    let macs = macs_per_tick(&f32_policy);
    let dtype_ix = |d: Dtype| dtypes.iter().position(|&x| x == d).unwrap();
    let bw_floor = |d: Dtype| bytes[dtype_ix(d)] as f64 / bw.rate;
    let compute_floor = |d: Dtype| match d {
        Dtype::I8 => vnni.as_ref().map(|p| macs as f64 / p.rate),
        _ => fma.as_ref().map(|p| macs as f64 / p.rate),
    };
    let ours = |d: Dtype, sub: bool| {
        rows.iter()
            .find(|r| r.who == Who::Ours && r.dtype == d && r.subnormal == sub)
            .map(|r| r.stats.median)
    };

    let l2_text = match l2 {
        Some(k) => format!("half the {k} KiB L2"),
        None => "the L2 size is not listed by sysfs".to_string(),
    };
    let mut t = String::new();
    t.push_str(&format!(
        "Full tick at batch 1 on the seeded paper-size fixture (`FloatModel::seeded(paper_spec(1), 1)`, \
         {macs} multiply-adds executed), the 16 inputs of `benches/tick.rs` cycled, one thread, {pin}. \
         Rust configurations: {} ticks each in {ROUNDS} interleaved rounds in one process; \
         PyTorch: the same inputs, its two configurations interleaved in its own process, one of its {ROUNDS} rounds after each Rust round \
         ({rust_secs:.0} s for all rounds with the probes), \
         pinned to the same CPU.\n\n\
         CPU: {}. Kernel path: {}. ONNX Runtime: {ort_version}. tract-onnx 0.23.10. {torch_info}.\n\n\
         {}\n\n\
         Command: `cargo bench -p dreamflow-bench --bench peers`\n\n\
         Probes (this run, on the pinned CPU, the best of 11 runs of each: one before the rounds and one after each; each run the best of 5): L2-resident read bandwidth {:.1} GB/s ({probe_kib} KiB buffer, {l2_text}, {}); \
         f32 FMA peak {}; int8 peak {}; f16 conversion with an FMA {f16_text}. Bandwidth floor = weight bytes read per tick / read bandwidth \
         (f32 {:.2} MB: {:.1} us; f16 {:.2} MB: {:.1} us; int8 {:.2} MB: {:.1} us); compute floor = \
         multiply-adds / peak (f32 and f16 on the FMA peak: {}; int8 on the int8 peak: {}). \
         Share = floor / median. Read bandwidth by buffer size (GB/s, best of 3, after the rounds): {}; \
         against the f32 tick's unique weights ({:.2} MB): where they do not fit the L2, part of them comes from L3 every tick.\n\n\
         {counted_text}\n\n\
         | configuration | median (us) | p99 (us) | p99.9 (us) | max (us) | stalls (> {STALL}x median) | \
         undisturbed p99 (us) | disturbed samples | \
         median vs ours (same dtype) | max abs action error vs f64 | bandwidth-floor share | compute-floor share |\n\
         |---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n",
        per_round * ROUNDS,
        cpu_model(),
        path.name(),
        clock.describe(),
        bw.rate / 1e9,
        bw.how,
        gmacs(&fma),
        gmacs(&vnni),
        bytes[0] as f64 / 1e6,
        bw_floor(Dtype::F32) * 1e6,
        bytes[1] as f64 / 1e6,
        bw_floor(Dtype::F16) * 1e6,
        bytes[2] as f64 / 1e6,
        bw_floor(Dtype::I8) * 1e6,
        floor_us(compute_floor(Dtype::F32)),
        floor_us(compute_floor(Dtype::I8)),
        sweep_text.join(", "),
        unique_f32 as f64 / 1e6,
    ));
    for r in &rows {
        let s = &r.stats;
        let ratio = match (r.who, ours(r.dtype, false)) {
            (Who::Peer, Some(m)) => format!("{:.2}x", s.median.as_secs_f64() / m.as_secs_f64()),
            (Who::Ours, Some(m)) if r.subnormal => {
                format!(
                    "{:.2}x (vs ordinary inputs)",
                    s.median.as_secs_f64() / m.as_secs_f64()
                )
            }
            _ => "1".into(),
        };
        let med = s.median.as_secs_f64();
        t.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {ratio} | {:.2e} | {:.0}% | {} |\n",
            r.label,
            us(s.median),
            us(s.p99),
            us(s.p999),
            us(s.max),
            r.stalls,
            r.quiet.map_or("not counted".into(), |(q, _)| us(q.p99)),
            r.quiet.map_or("not counted".into(), |(_, n)| n.to_string()),
            r.err,
            100.0 * bw_floor(r.dtype) / med,
            compute_floor(r.dtype).map_or("n/a".into(), |f| format!("{:.0}%", 100.0 * f / med)),
        ));
    }
    for s in &skips {
        t.push_str(&format!("\n{s}\n"));
    }

    // Targets.
    let find = |label: &str| {
        rows.iter()
            .find(|r| r.label.starts_with(label))
            .map(|r| r.stats.median)
    };
    let mut targets = String::from("\nTargets of issue 14 (medians of this run):\n\n");
    let mut mark = |what: String, ok: Option<bool>| {
        let verdict = match ok {
            Some(true) => "met",
            Some(false) => "not met",
            None => "not measured",
        };
        targets.push_str(&format!("- {what}: **{verdict}**\n"));
    };
    // The medians' targets were set on another CPU; beside each, this
    // CPU's floors, so a target below them reads as out of this CPU's reach
    // rather than as a kernel's shortfall.
    for (d, limit) in [(Dtype::F32, 55.0), (Dtype::F16, 45.0), (Dtype::I8, 18.0)] {
        let m = ours(d, false);
        let floor = compute_floor(d).map_or(bw_floor(d), |c| c.max(bw_floor(d)));
        let reach = if floor * 1e6 > limit {
            format!("; below this CPU's floor of {:.1} us", floor * 1e6)
        } else {
            String::new()
        };
        mark(
            format!(
                "{} <= {limit} us (measured {} us{reach})",
                d.name(),
                m.map_or("-".into(), us)
            ),
            m.map(|m| m.as_secs_f64() * 1e6 <= limit),
        );
    }
    for (peer, d, factor) in [
        ("ONNX Runtime f32", Dtype::F32, 2.5),
        ("ONNX Runtime int8", Dtype::I8, 4.0),
        ("tract f32", Dtype::F32, 6.0),
        ("TorchScript", Dtype::F32, 6.0),
        ("PyTorch eager", Dtype::F32, 10.0),
    ] {
        let r = find(peer)
            .zip(ours(d, false))
            .map(|(p, o)| p.as_secs_f64() / o.as_secs_f64());
        mark(
            format!(
                ">= {factor}x faster than {peer} (measured {})",
                r.map_or("-".into(), |r| format!("{r:.2}x"))
            ),
            r.map(|r| r >= factor),
        );
    }
    for d in dtypes {
        let r = ours(d, true)
            .zip(ours(d, false))
            .map(|(s, o)| s.as_secs_f64() / o.as_secs_f64());
        mark(
            format!(
                "{} tick on subnormal inputs within 10% of an ordinary tick (measured {})",
                d.name(),
                r.map_or("-".into(), |r| format!("{:+.1}%", 100.0 * (r - 1.0)))
            ),
            r.map(|r| (r - 1.0).abs() <= 0.10),
        );
    }
    for r in rows.iter().filter(|r| r.who == Who::Ours && !r.subnormal) {
        let med = r.stats.median.as_secs_f64();
        let q = r.stats.p99.as_secs_f64() / med;
        // On an idle core: the samples no interrupt or context switch of
        // this thread touched. The tail of all samples is printed beside.
        let (idle, verdict) = match r.quiet {
            Some((quiet, n)) => {
                let qq = quiet.p99.as_secs_f64() / med;
                (
                    format!(
                        "undisturbed samples {qq:.2}x ({n} of {} samples disturbed and left out)",
                        r.stats.n
                    ),
                    qq <= 2.0,
                )
            }
            None => ("undisturbed samples not counted".into(), q <= 2.0),
        };
        mark(
            format!(
                "{}: p99 <= 2x median on an idle core (measured: {idle}; all samples {q:.2}x, {} stalls > {STALL}x median, max {} us)",
                r.label,
                r.stalls,
                us(r.stats.max)
            ),
            Some(verdict),
        );
    }
    t.push_str(&targets);
    t.push_str("\n![Latency distribution of every configuration](img/peers-latency.svg)\n");
    println!("{t}");

    let series: Vec<(String, &[Duration])> = rows
        .iter()
        .map(|r| (r.label.clone(), &r.sorted[..]))
        .collect();
    let picture = svg::latency_cdf(
        "DreamFlow tick, batch 1, one pinned core: latency CDF",
        &series,
    );
    let img = root.join("docs/img/peers-latency.svg");
    let doc = root.join("docs/benchmarks.md");
    for (what, res) in [
        (img.display().to_string(), std::fs::write(&img, picture)),
        (doc.display().to_string(), write_section(&doc, "peers", &t)),
    ] {
        match res {
            Ok(()) => println!("written to {what}"),
            Err(e) => println!("could not write {what}: {e}"),
        }
    }
}

/// GMAC/s of a probe, with its instructions.
fn gmacs(p: &Option<Probe>) -> String {
    p.as_ref()
        .map_or("not measured (no such instructions)".into(), |p| {
            format!("{:.1} GMAC/s ({})", p.rate / 1e9, p.how)
        })
}

fn floor_us(f: Option<f64>) -> String {
    f.map_or("n/a".into(), |f| format!("{:.1} us", f * 1e6))
}

/// FNV-1a over several byte strings (the graph cache's key).
fn fnv64(parts: &[&[u8]]) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for p in parts {
        for &b in p.iter() {
            h = (h ^ b as u64).wrapping_mul(0x100_0000_01b3);
        }
        h = (h ^ 0xff).wrapping_mul(0x100_0000_01b3);
    }
    h
}

struct Graphs {
    f32: PathBuf,
    int8: PathBuf,
}

/// The cached ONNX graphs of the fixture, exported by the Python script if
/// missing.
fn export_graphs(python: &Path, script: &Path, cache: &Path, dfw: &[u8]) -> Result<Graphs, String> {
    let g = Graphs {
        f32: cache.join("tick-f32.onnx"),
        int8: cache.join("tick-int8.onnx"),
    };
    if g.f32.exists() && g.int8.exists() {
        println!("ONNX graphs: {} (cached)", cache.display());
        return Ok(g);
    }
    if !python.exists() {
        return Err(format!(
            "no Python at {} (set DREAMFLOW_VENV)",
            python.display()
        ));
    }
    std::fs::create_dir_all(cache).map_err(|e| e.to_string())?;
    let fixture = cache.join("fixture-f32.dfw");
    std::fs::write(&fixture, dfw).map_err(|e| e.to_string())?;
    println!("exporting the ONNX graphs into {} ...", cache.display());
    let out = Command::new(python)
        .arg(script)
        .arg("export")
        .arg(&fixture)
        .arg("--out")
        .arg(cache)
        .env("OMP_NUM_THREADS", "1")
        .output()
        .map_err(|e| format!("cannot run {}: {e}", python.display()))?;
    if !out.status.success() || !g.f32.exists() || !g.int8.exists() {
        let err = String::from_utf8_lossy(&out.stderr);
        let last: Vec<&str> = err.lines().rev().take(3).collect();
        return Err(format!("export failed: {}", last.join(" | ")));
    }
    println!("export: {}", String::from_utf8_lossy(&out.stdout).trim());
    Ok(g)
}

/// `ORT_DYLIB_PATH`, else libonnxruntime.so* of the venv's onnxruntime wheel.
fn find_ort(venv: &Path) -> Result<PathBuf, String> {
    if let Some(p) = std::env::var_os("ORT_DYLIB_PATH") {
        let p = PathBuf::from(p);
        return if p.exists() {
            Ok(p)
        } else {
            Err(format!("ORT_DYLIB_PATH {} does not exist", p.display()))
        };
    }
    let lib = venv.join("lib");
    let found = std::fs::read_dir(&lib)
        .ok()
        .into_iter()
        .flatten()
        .flatten()
        .find_map(|py| {
            let capi = py.path().join("site-packages/onnxruntime/capi");
            std::fs::read_dir(capi)
                .ok()?
                .flatten()
                .map(|e| e.path())
                .find(|p| {
                    p.file_name()
                        .and_then(|n| n.to_str())
                        .is_some_and(|n| n.starts_with("libonnxruntime.so"))
                })
        });
    found.ok_or_else(|| format!("no libonnxruntime.so under {}/python*/site-packages/onnxruntime/capi (set ORT_DYLIB_PATH)", lib.display()))
}

/// The version in a `libonnxruntime.so.X.Y.Z` name, else the name.
fn ort_version_of(lib: &Path) -> String {
    let name = lib.file_name().and_then(|n| n.to_str()).unwrap_or_default();
    name.strip_prefix("libonnxruntime.so.")
        .map_or(name.to_string(), |v| {
            format!("{v} (C API via the ort crate 2.0.0-rc.15, load-dynamic)")
        })
}

/// The f64 reference's actions for `inputs` in order, from the history
/// filled with the first observation (as every runner starts).
fn reference_actions(policy: &Policy<'_>, inputs: &[Input]) -> Vec<[f64; 3]> {
    let cfg = policy.config();
    let (cells, d) = (cfg.map.cells(), cfg.obs_dim);
    let mut obs = vec![0f32; d];
    policy.condition_obs(&inputs[0].1, &mut obs).unwrap();
    let mut hist: Vec<f32> = obs.repeat(cfg.history_len);
    let mut map = vec![0f32; cells];
    inputs
        .iter()
        .map(|(m, o)| {
            policy.condition_map(m, &mut map).unwrap();
            policy.condition_obs(o, &mut obs).unwrap();
            hist.copy_within(d.., 0);
            let n = hist.len();
            hist[n - d..].copy_from_slice(&obs);
            let f = |v: &[f32]| v.iter().map(|&x| x as f64).collect::<Vec<f64>>();
            let a = reference::run(policy, &f(&map), &f(&hist)).action;
            [a[0], a[1], a[2]]
        })
        .collect()
}

fn max_diff(got: &[[f32; 3]], want: &[[f64; 3]]) -> f64 {
    got.iter()
        .zip(want)
        .flat_map(|(g, w)| g.iter().zip(w).map(|(&g, &w)| (g as f64 - w).abs()))
        .fold(
            0.0,
            |a: f64, e| if e.is_nan() { f64::INFINITY } else { a.max(e) },
        )
}

/// How long `peers.py torch --serve` may take to load, trace and warm up.
const READY_TIMEOUT: Duration = Duration::from_secs(600);
/// How long one PyTorch round may take (a round is about 1 s here).
const ROUND_TIMEOUT: Duration = Duration::from_secs(300);

/// Whether `r`'s pipe has data (or has closed) within `timeout`.
fn readable_within(r: &BufReader<ChildStdout>, timeout: Duration) -> bool {
    let mut p = libc::pollfd {
        fd: r.get_ref().as_raw_fd(),
        events: libc::POLLIN,
        revents: 0,
    };
    let ms = timeout.as_millis().min(i32::MAX as u128) as i32;
    // SAFETY: one valid pollfd, owned by this frame, for the call's length.
    unsafe { libc::poll(&mut p, 1, ms) > 0 }
}

/// PyTorch eager and TorchScript in their own process (`peers.py torch
/// --serve`) on the same inputs, driven round by round between the Rust
/// rounds so that both meet the same machine.
struct Torch {
    child: Child,
    stdin: ChildStdin,
    stdout: BufReader<ChildStdout>,
    out_file: PathBuf,
    err_file: PathBuf,
}

impl Torch {
    /// Writes the fixture and the inputs, starts the process and waits
    /// until it has loaded, traced and warmed up (`ready`).
    #[allow(clippy::too_many_arguments)]
    fn start(
        python: &Path,
        script: &Path,
        cache: &Path,
        dfw: &[u8],
        inputs: &[Input],
        hist0: &[f32],
        per_round: usize,
    ) -> Result<Self, String> {
        if !python.exists() {
            return Err(format!(
                "no Python at {} (set DREAMFLOW_VENV)",
                python.display()
            ));
        }
        std::fs::create_dir_all(cache).map_err(|e| e.to_string())?;
        let fixture = cache.join("fixture-f32.dfw");
        std::fs::write(&fixture, dfw).map_err(|e| e.to_string())?;
        let input_file = cache.join("inputs.f32");
        let mut bytes = Vec::new();
        for (m, o) in inputs {
            for v in m.iter().chain(o) {
                bytes.extend_from_slice(&v.to_le_bytes());
            }
        }
        for v in hist0 {
            bytes.extend_from_slice(&v.to_le_bytes());
        }
        std::fs::write(&input_file, bytes).map_err(|e| e.to_string())?;
        let (out_file, err_file) = (cache.join("torch.txt"), cache.join("torch.err"));
        let err = std::fs::File::create(&err_file).map_err(|e| e.to_string())?;
        let mut child = Command::new(python)
            .arg(script)
            .args([
                "torch".as_ref(),
                fixture.as_os_str(),
                "--inputs".as_ref(),
                input_file.as_os_str(),
            ])
            .args(["--out".as_ref(), out_file.as_os_str()])
            .args([
                "--per-round",
                &per_round.to_string(),
                "--cpu",
                &CPU.to_string(),
                "--serve",
            ])
            .env("OMP_NUM_THREADS", "1")
            .env("MKL_NUM_THREADS", "1")
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .stderr(err)
            .spawn()
            .map_err(|e| format!("cannot run {}: {e}", python.display()))?;
        let (Some(stdin), Some(stdout)) = (child.stdin.take(), child.stdout.take()) else {
            let _ = child.kill();
            return Err("no pipes to peers.py".into());
        };
        let mut t = Self {
            child,
            stdin,
            stdout: BufReader::new(stdout),
            out_file,
            err_file,
        };
        t.expect("ready", READY_TIMEOUT)?;
        Ok(t)
    }

    /// Reads the next line within `timeout`; it must be `want`. On anything
    /// else (another line, end of output, an error, the timeout) the
    /// process is killed and the error names what came and the last lines
    /// of its stderr.
    fn expect(&mut self, want: &str, timeout: Duration) -> Result<(), String> {
        let mut line = String::new();
        let got = if self.stdout.buffer().is_empty() && !readable_within(&self.stdout, timeout) {
            Err(format!("nothing within {} s", timeout.as_secs()))
        } else {
            self.stdout
                .read_line(&mut line)
                .map_err(|e| e.to_string())
                .map(|n| {
                    if n == 0 {
                        "end of output".into()
                    } else {
                        line.trim().to_string()
                    }
                })
        };
        match got {
            Ok(l) if l == want => Ok(()),
            r => {
                let _ = self.child.kill();
                let _ = self.child.wait();
                let err = std::fs::read_to_string(&self.err_file).unwrap_or_default();
                let last: Vec<&str> = err.lines().rev().take(3).collect();
                Err(format!(
                    "peers.py torch: expected '{want}', got {r:?} ({})",
                    last.join(" | ")
                ))
            }
        }
    }

    /// One round of both configurations.
    fn round(&mut self) -> Result<(), String> {
        writeln!(self.stdin, "round")
            .and_then(|_| self.stdin.flush())
            .map_err(|e| format!("peers.py torch: {e}"))?;
        self.expect("done", ROUND_TIMEOUT)
    }

    /// Ends the process and parses its samples and the actions of the
    /// accuracy sequence.
    fn finish(mut self, want: &[[f64; 3]]) -> (Result<Vec<Row>, String>, String) {
        let info = "PyTorch: not run".to_string();
        let _ = writeln!(self.stdin, "end").and_then(|_| self.stdin.flush());
        drop(self.stdin);
        match self.child.wait() {
            Ok(st) if st.success() => {}
            r => {
                let err = std::fs::read_to_string(&self.err_file).unwrap_or_default();
                let last: Vec<&str> = err.lines().rev().take(3).collect();
                return (
                    Err(format!(
                        "peers.py torch failed ({r:?}): {}",
                        last.join(" | ")
                    )),
                    info,
                );
            }
        }
        let out_file = self.out_file;
        let text = match std::fs::read_to_string(&out_file) {
            Ok(t) => t,
            Err(e) => return (Err(format!("{}: {e}", out_file.display())), info),
        };
        let mut info = info;
        let mut samples: Vec<(String, Vec<Duration>)> = Vec::new();
        let mut actions: Vec<(String, Vec<f32>)> = Vec::new();
        for line in text.lines() {
            let mut it = line.split_whitespace();
            match (it.next(), it.next()) {
                (Some("info"), _) => {
                    info = format!(
                        "PyTorch: {}",
                        line.trim_start_matches("info ")
                            .trim_start_matches("torch ")
                    )
                }
                (Some("samples"), Some(name)) => samples.push((
                    name.replace('_', " "),
                    it.filter_map(|v| v.parse::<u64>().ok())
                        .map(Duration::from_nanos)
                        .collect(),
                )),
                (Some("actions"), Some(name)) => actions.push((
                    name.replace('_', " "),
                    it.filter_map(|v| v.parse::<f32>().ok()).collect(),
                )),
                _ => {}
            }
        }
        let rows: Vec<Row> = samples
            .into_iter()
            .filter(|(_, s)| !s.is_empty())
            .map(|(name, s)| {
                let err = actions
                    .iter()
                    .find(|(n, _)| *n == name)
                    .map(|(_, a)| {
                        let got: Vec<[f32; 3]> =
                            a.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
                        if got.len() == want.len() {
                            max_diff(&got, want)
                        } else {
                            f64::NAN
                        }
                    })
                    .unwrap_or(f64::NAN);
                let samples = SplitSamples {
                    all: s,
                    quiet: Vec::new(),
                };
                row(
                    format!("{name} f32"),
                    Who::Peer,
                    Dtype::F32,
                    false,
                    samples,
                    false,
                    err,
                )
            })
            .collect();
        if rows.is_empty() {
            return (Err(format!("no samples in {}", out_file.display())), info);
        }
        (Ok(rows), info)
    }
}
