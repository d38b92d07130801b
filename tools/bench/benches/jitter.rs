//! Loop period jitter: wake-up error (actual wake minus the absolute
//! deadline) of the 50 Hz loop running the full controller step on the
//! paper-size int8 test fixture, without and with a competing load (a busy
//! thread on the other core), with SCHED_FIFO, mlockall and pinning where
//! the OS permits them. Writes the table to `docs/benchmarks.md`.
//!
//! Reproduce: `cargo bench -p dreamflow-bench --bench jitter`
//! (`DREAMFLOW_JITTER_SECONDS=N` per condition, default 60).

use dreamflow_bench::{cpu_model, write_section};
use dreamflow_control::config::{Config, Realtime};
use dreamflow_control::controller::Controller;
use dreamflow_control::messages::{Goal, HeightMap, Operator, RobotState, StepInputs};
use dreamflow_control::rt::{apply_realtime, run_fixed_rate, LoopStats};
use dreamflow_core::{Dtype, Policy, WeightFile};
use dreamflow_testkit::fixture::{paper_spec, FloatModel};
use dreamflow_testkit::AlignedBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

fn busy_load(stop: Arc<AtomicBool>) -> std::thread::JoinHandle<u64> {
    std::thread::spawn(move || {
        // Pin the load to CPU 0, the loop runs on CPU 1.
        let _ = apply_realtime(&Realtime {
            cpu: Some(0),
            ..Default::default()
        });
        let mut x = 0u64;
        let mut v = vec![0u64; 1 << 20]; // 8 MB: also loads the shared caches and memory
        while !stop.load(Ordering::Relaxed) {
            for (i, e) in v.iter_mut().enumerate().step_by(8) {
                *e = e.wrapping_add(i as u64 ^ x);
                x = x.wrapping_mul(6364136223846793005).wrapping_add(*e);
            }
        }
        x
    })
}

fn run(seconds: u64, spin_us: u32, cfg: &Config, file: &WeightFile<'_>) -> LoopStats {
    let ticks = seconds * cfg.rates.loop_hz as u64;
    let kernels = dreamflow_core::KernelPath::detect();
    let mut arena = vec![0u8; Policy::arena_len_for(file, kernels).unwrap()];
    let policy = Policy::with_arena(file, kernels, &mut arena).unwrap();
    let mut ctl = Box::new(Controller::new(cfg.clone(), policy));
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
        map: Some(HeightMap {
            len: 600,
            ..Default::default()
        }),
        operator: Operator {
            enable: true,
            estop: false,
            reset: false,
        },
    });
    let mut stats = LoopStats::with_capacity(ticks as usize);
    run_fixed_rate(
        cfg.period_ns(),
        spin_us as u64 * 1000,
        ticks,
        &mut stats,
        |_, deadline, _| {
            inputs.restamp(deadline);
            std::hint::black_box(ctl.step(deadline, &inputs));
            true
        },
    );
    stats
}

fn us(ns: i64) -> String {
    format!("{:.1}", ns as f64 / 1e3)
}

fn main() {
    let seconds: u64 = std::env::var("DREAMFLOW_JITTER_SECONDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(60);
    let cfg = Config {
        realtime: Realtime {
            fifo_priority: 80,
            lock_memory: true,
            cpu: Some(1),
            spin_us: 0,
        },
        ..Config::default()
    };
    let report = apply_realtime(&cfg.realtime);
    println!("real-time settings: {report}");
    let buf = AlignedBuf::new(&FloatModel::seeded(paper_spec(1), 1).to_dfw(Dtype::I8));
    let file = WeightFile::parse(buf.bytes()).unwrap();

    const SPIN_US: u32 = 500;
    let quiet = run(seconds, 0, &cfg, &file);
    let quiet_spin = run(seconds, SPIN_US, &cfg, &file);
    let stop = Arc::new(AtomicBool::new(false));
    let load = busy_load(stop.clone());
    let loaded = run(seconds, 0, &cfg, &file);
    let loaded_spin = run(seconds, SPIN_US, &cfg, &file);
    stop.store(true, Ordering::Relaxed);
    let _ = load.join();

    let mut table = format!(
        "50 Hz loop running the full controller step (paper-size int8 test fixture), {seconds} s per condition, \
         wake-up error = actual wake - absolute deadline (`clock_nanosleep`, `TIMER_ABSTIME`).\n\n\
         CPU: {}. Real-time settings: {report}.\n\n\
         Command: `cargo bench -p dreamflow-bench --bench jitter`\n\n\
         | condition | wait | ticks | p50 (us) | p99 (us) | p99.9 (us) | max (us) | overruns | missed deadlines |\n\
         |---|---|---:|---:|---:|---:|---:|---:|---:|\n",
        cpu_model()
    );
    let spin = format!("sleep + {SPIN_US} us spin");
    for (name, wait, s) in [
        ("idle other core", "sleep", &quiet),
        ("idle other core", spin.as_str(), &quiet_spin),
        ("busy thread on the other core", "sleep", &loaded),
        ("busy thread on the other core", spin.as_str(), &loaded_spin),
    ] {
        let (p50, p99, p999, max) = s.percentiles().unwrap();
        table.push_str(&format!(
            "| {name} | {wait} | {} | {} | {} | {} | {} | {} | {} |\n",
            s.ticks,
            us(p50),
            us(p99),
            us(p999),
            us(max),
            s.overruns,
            s.missed_deadlines
        ));
    }
    let verdict = |s: &LoopStats| {
        if s.percentiles().unwrap().2 <= 50_000 {
            "met"
        } else {
            "NOT met"
        }
    };
    table.push_str(&format!(
        "\nGoal p99.9 <= 50 us (SCHED_FIFO {}): sleeping: {} without load, {} with load; \
         with the spin: {} without load, {} with load.\n",
        if matches!(report.fifo, dreamflow_control::rt::Setting::Applied(_)) {
            "permitted"
        } else {
            "NOT permitted"
        },
        verdict(&quiet),
        verdict(&loaded),
        verdict(&quiet_spin),
        verdict(&loaded_spin)
    ));
    println!("{table}");
    let doc = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs/benchmarks.md");
    match write_section(&doc, "jitter", &table) {
        Ok(()) => println!("written to {}", doc.display()),
        Err(e) => println!("could not write {}: {e}", doc.display()),
    }
}
