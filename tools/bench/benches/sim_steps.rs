//! Simulator environment steps per second on one core, producing both maps
//! every step (the local one with occlusion), side by side in one run:
//!
//! - the plain twin of the observation (each map sampled point by point,
//!   occlusion decided along every ray) against the fast one, on the same
//!   robot, world and commands;
//! - the batched API (8 environments, episodes with resets, rewards) on
//!   training worlds of two densities and on the pit worlds, where every
//!   ground cell next to a pit can occlude, so the shadow walk does the
//!   most work.
//!
//! Rounds interleave the configurations; the median round is reported.
//! Writes the section "sim" of `docs/benchmarks.md`.
//!
//! Reproduce: `cargo bench -p dreamflow-bench --bench sim_steps`
//! (`DREAMFLOW_BENCH_ONLY=pit` runs only the configurations whose name
//! contains "pit", for profiling; the docs are then left alone).

use dreamflow_bench::{cpu_model, pin_to_cpu, write_section};
use dreamflow_sim::batch::{BatchConfig, BatchEnv, ScenarioSource};
use dreamflow_sim::scenario;
use dreamflow_sim::{MapSpec, Robot, Sensor, TrackingModel};
use dreamflow_testkit::rng::SplitMix64;
use std::time::Instant;

const ROUNDS: usize = 7;
const STEPS: usize = 4_000;
/// Steps per environment in a batch round: past the 20 s (1,000-step)
/// episode limit, so every environment resets at least once per round.
const BATCH_STEPS: usize = 1_100;

/// One robot in a training world, random commands; `fast` picks the
/// observation path. Returns steps/s.
fn single(fast: bool, round: u64) -> f64 {
    let s = scenario::training(round, 0.4);
    let mut robot = Robot::new(s.start, TrackingModel::default(), 1);
    let mut sensor = Sensor::new(2);
    let mut local = vec![0f32; MapSpec::LOCAL.cells()];
    let mut ext = vec![0f32; MapSpec::EXTENDED.cells()];
    let mut rng = SplitMix64::new(3);
    let mut cmd = [0.5f32, 0.0, 0.3];
    let specs = (&MapSpec::LOCAL, &MapSpec::EXTENDED);
    let t0 = Instant::now();
    for k in 0..STEPS {
        if k % 50 == 0 {
            cmd = [
                rng.uniform(-1.0, 1.0),
                rng.uniform(-0.5, 0.5),
                rng.uniform(-1.0, 1.0),
            ];
        }
        robot.step(&s.world, cmd, 0.02);
        if fast {
            sensor.observe(&s.world, &robot.pose, specs, &mut local, &mut ext);
        } else {
            sensor.observe_reference(&s.world, &robot.pose, specs, &mut local, &mut ext);
        }
        std::hint::black_box((&local, &ext));
    }
    STEPS as f64 / t0.elapsed().as_secs_f64()
}

/// A batch of 8 environments for BATCH_STEPS steps each; the resets of
/// ended episodes (new scenario, planner) are included, the construction
/// of the batch is not (training builds it once). Returns env-steps/s.
fn batch(source: ScenarioSource, density: f32, round: u64) -> f64 {
    let envs = 8;
    let mut b = BatchEnv::new(BatchConfig {
        envs,
        seed: round,
        density,
        source,
        ..BatchConfig::default()
    });
    let mut rng = SplitMix64::new(round);
    let mut cmds = vec![0f32; envs * 3];
    let t0 = Instant::now();
    for k in 0..BATCH_STEPS {
        if k % 50 == 0 {
            cmds.iter_mut().for_each(|c| *c = rng.uniform(-1.0, 1.0));
        }
        std::hint::black_box(b.step(&cmds));
    }
    let rate = (BATCH_STEPS * envs) as f64 / t0.elapsed().as_secs_f64();
    let reset: std::collections::BTreeSet<usize> =
        b.take_records().iter().map(|(i, _)| *i).collect();
    assert_eq!(reset.len(), envs, "every environment reset");
    rate
}

/// A named configuration: round number to steps/s.
type Config = (&'static str, Box<dyn Fn(u64) -> f64>);

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    let pin = pin_to_cpu(1);
    let configs: Vec<Config> = vec![
        (
            "one robot, plain twin (point sampling, ray walk)",
            Box::new(|r| single(false, r)),
        ),
        ("one robot, fast observation", Box::new(|r| single(true, r))),
        (
            "batch of 8, training worlds, density 0.2",
            Box::new(|r| batch(ScenarioSource::Training, 0.2, r)),
        ),
        (
            "batch of 8, training worlds, density 0.5",
            Box::new(|r| batch(ScenarioSource::Training, 0.5, r)),
        ),
        (
            "batch of 8, pit worlds, density 0.3",
            Box::new(|r| batch(ScenarioSource::Pits, 0.3, r)),
        ),
    ];
    let only = std::env::var("DREAMFLOW_BENCH_ONLY").ok();
    let configs: Vec<_> = configs
        .into_iter()
        .filter(|(name, _)| only.as_deref().is_none_or(|o| name.contains(o)))
        .collect();
    let mut results = vec![Vec::new(); configs.len()];
    for round in 0..ROUNDS {
        for (k, (_, f)) in configs.iter().enumerate() {
            results[k].push(f(round as u64 + 1));
        }
    }
    let med: Vec<f64> = results.into_iter().map(median).collect();
    let mut table = format!(
        "Measured on {} ({pin}), {ROUNDS} interleaved rounds; median round. A round: {STEPS} steps \
         of one robot, or {BATCH_STEPS} steps of each of 8 environments (every one resets at least \
         once). A step: robot tracking and collision step, the 60 x 40 extended map, the occluded \
         30 x 20 local map (plus, in batches, episode bookkeeping, reward and resets).\n\n\
         | configuration | steps/s | us/step | vs plain twin |\n|---|---:|---:|---:|\n",
        cpu_model()
    );
    for ((name, _), v) in configs.iter().zip(&med) {
        table += &format!(
            "| {name} | {v:.0} | {:.1} | {:.2}x |\n",
            1e6 / v,
            v / med[0]
        );
    }
    table += "\nTarget (issue 5): >= 50,000 steps/s per core.";
    println!("{table}");
    if only.is_some() {
        return;
    }
    let doc = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../docs/benchmarks.md");
    match write_section(&doc, "sim", &table) {
        Ok(()) => println!("written to {}", doc.display()),
        Err(e) => println!("could not write {}: {e}", doc.display()),
    }
}
