//! `dreamflow sim eval` and the trained `dreamflow demo`: a policy judged
//! the way the robot runs it. Each episode drives the simulated Go2
//! (`sim_robot::SimRobot`, the stub `dreamflow loop --sim` uses) with the
//! deterministic control step of `dreamflow-control` (observation
//! assembly, safety modes, command shaping) around the inference core, at
//! the loop rate, until the episode ends. Episodes are spread over worker
//! threads; each depends only on `(seed, index)`, so the figures do not
//! depend on the thread count.

use crate::sim::draw;
use crate::sim_robot::SimRobot;
use clap::Args;
use dreamflow_common::rng::SplitMix64;
use dreamflow_control::config::Config;
use dreamflow_control::controller::Controller;
use dreamflow_control::messages::StepInputs;
use dreamflow_core::{Policy, WeightFile};
use dreamflow_sim::episode::{metrics, EpisodeConfig, EpisodeRecord};
use dreamflow_sim::scenario::Scenario;
use dreamflow_sim::{planner, Pose, Robot};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;
use std::time::Instant;

/// `dreamflow sim eval` arguments.
#[derive(Args, Clone, Debug)]
pub struct EvalArgs {
    /// Weight file(s) (`.dfw`), or a published policy folder (then
    /// `--dtype` picks its `*-<dtype>.dfw`). Two or more print side by side.
    #[arg(long, required = true)]
    pub weights: Vec<PathBuf>,
    /// Scenario(s): maze-easy, maze-hard, hallway, training-<density>,
    /// pits-<density>, or a scenario file (`.yaml`). Repeatable.
    #[arg(long, default_value = "maze-easy")]
    pub scenario: Vec<String>,
    /// Episodes per scenario and weight file (1..=100000).
    #[arg(long, default_value_t = 100)]
    pub episodes: usize,
    /// Seed of the episodes (start jitter, robot and sensor noise).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// With a policy folder: which file (`f32`, `f16`, `int8`).
    #[arg(long, default_value = "f32")]
    pub dtype: String,
    /// Loop configuration (TOML, as `dreamflow loop --config`); default the
    /// built-in one.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Run the policy every N-th loop tick (overrides the configuration's
    /// `rates.policy_every`; the shipped policies were trained at 5).
    #[arg(long)]
    pub policy_every: Option<u32>,
    /// Start jitter: the start moves up to this far (m, 0..=1) from the
    /// scenario's in x and y, its heading up to ±90°; 0 keeps the
    /// scenario's start.
    #[arg(long, default_value_t = 0.25)]
    pub start_jitter: f32,
    /// Worker threads (default: the machine's cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// Write the figures as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Write top views of the episodes `--png-episodes` into this folder.
    #[arg(long)]
    pub png_dir: Option<PathBuf>,
    /// Episode indices to draw (with `--png-dir`).
    #[arg(long, value_delimiter = ',', default_value = "0")]
    pub png_episodes: Vec<usize>,
}

/// An episode drawn for a picture: its index, scenario and poses.
pub type Drawn = (usize, Scenario, Vec<Pose>);

/// An episode's record and its policy tick times (us).
type EpisodeOutcome = (EpisodeRecord, Vec<f64>);

/// One (weights, scenario) evaluation.
pub struct Evaluation {
    /// The weights' model id.
    pub model_id: String,
    /// The weight file.
    pub weights: PathBuf,
    /// Scenario name.
    pub scenario: String,
    /// Records, in episode order.
    pub records: Vec<EpisodeRecord>,
    /// Control-step times (us) of the ticks that ran the policy, sorted.
    pub policy_tick_us: Vec<f64>,
}

/// Mean and 95% confidence interval (normal approximation) of `v`.
fn mean_ci(v: &[f64]) -> (f64, [f64; 2]) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    if v.len() < 2 {
        return (m, [m, m]);
    }
    let var = v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (n - 1.0);
    let h = 1.96 * (var / n).sqrt();
    (m, [m - h, m + h])
}

/// Wilson score interval (95%) of `k` successes in `n`.
fn wilson(k: usize, n: usize) -> [f64; 2] {
    let (k, n, z) = (k as f64, n as f64, 1.96f64);
    let p = k / n;
    let d = 1.0 + z * z / n;
    let c = (p + z * z / (2.0 * n)) / d;
    let h = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / d;
    [(c - h).max(0.0), (c + h).min(1.0)]
}

fn pct(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v[((v.len() - 1) as f64 * q).round() as usize]
}

impl Evaluation {
    /// The weight file's stem (model id and dtype for the shipped files).
    pub fn label(&self) -> String {
        self.weights.file_stem().map_or_else(
            || self.model_id.clone(),
            |s| s.to_string_lossy().into_owned(),
        )
    }

    /// SR with its Wilson interval; SPL and CR with normal intervals.
    pub fn figures(&self) -> serde_json::Value {
        let n = self.records.len();
        let k = self.records.iter().filter(|r| r.success).count();
        let (sr, spl, cr) = metrics(&self.records);
        let spl_i: Vec<f64> = self.records.iter().map(|r| r.spl() as f64).collect();
        let cr_i: Vec<f64> = self.records.iter().map(|r| r.collisions as f64).collect();
        let t = &self.policy_tick_us;
        serde_json::json!({
            "model_id": self.model_id,
            "label": self.label(),
            "weights": self.weights.display().to_string(),
            "scenario": self.scenario,
            "episodes": n,
            "successes": k,
            "sr": sr,
            "sr_ci": wilson(k, n),
            "spl": spl,
            "spl_ci": mean_ci(&spl_i).1,
            "cr": cr,
            "cr_ci": mean_ci(&cr_i).1,
            "policy_tick_us": {"median": pct(t, 0.5), "p99": pct(t, 0.99), "max": pct(t, 1.0), "ticks": t.len()},
        })
    }
}

/// The `.dfw` a `--weights` value names.
pub fn resolve_weights(p: &Path, dtype: &str) -> Result<PathBuf, String> {
    if !p.is_dir() {
        return Ok(p.to_path_buf());
    }
    let want = format!("-{dtype}.dfw");
    let mut found: Vec<PathBuf> = std::fs::read_dir(p)
        .map_err(|e| format!("{}: {e}", p.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|f| f.to_string_lossy().ends_with(&want))
        .collect();
    found.sort();
    found
        .into_iter()
        .next()
        .ok_or_else(|| format!("{}: no *{want} in this folder", p.display()))
}

/// The scenario of episode `k`: the base one with its start jittered
/// (a free pose within `jitter` m in x and y, heading within ±90° of the
/// scenario's; 100 draws, else the scenario's start) and its shortest
/// path re-planned.
fn episode_scenario(
    base: &Scenario,
    config: &EpisodeConfig,
    seed: u64,
    k: usize,
    jitter: f32,
) -> Scenario {
    let mut s = base.clone();
    if jitter <= 0.0 {
        return s;
    }
    let mut rng = SplitMix64::new(seed ^ (k as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0xE7A1);
    for _ in 0..100 {
        let pose = Pose {
            x: base.start.x + rng.uniform(-jitter, jitter),
            y: base.start.y + rng.uniform(-jitter, jitter),
            yaw: base.start.yaw
                + rng.uniform(-std::f32::consts::FRAC_PI_2, std::f32::consts::FRAC_PI_2),
        };
        if Robot::collides(&s.world, &config.model, &pose) {
            continue;
        }
        if let Some(p) = planner::plan(&s.world, &config.model, [pose.x, pose.y], s.goal) {
            s.start = pose;
            s.shortest = p.length;
            return s;
        }
    }
    s
}

/// One episode: the control step against the simulated robot until the
/// episode ends. Returns the record, the poses and the policy tick times.
fn episode(
    file: &WeightFile<'_>,
    cfg: &Config,
    s: Scenario,
    econfig: &EpisodeConfig,
    seed: u64,
) -> Result<(EpisodeRecord, Vec<Pose>, Vec<f64>), String> {
    let kernels = dreamflow_core::KernelPath::detect();
    let mut arena = vec![0u8; Policy::arena_len_for(file, kernels).map_err(|e| e.to_string())?];
    let policy = Policy::with_arena(file, kernels, &mut arena).map_err(|e| e.to_string())?;
    let geo = policy.config().map;
    let mut ctl = Box::new(Controller::new(cfg.clone(), policy));
    let mut robot = SimRobot::new(s, seed, &geo, econfig);
    let mut inputs = Box::<StepInputs>::default();
    let period = cfg.period_ns();
    let dt = 1.0 / cfg.rates.loop_hz as f32;
    let max_ticks = ((econfig.time_limit as f64 * cfg.rates.loop_hz) as u64) + 10;
    let mut times = Vec::with_capacity(max_ticks as usize / cfg.rates.policy_every as usize + 1);
    for t in 0..max_ticks {
        let now = (t + 1) * period;
        robot.inputs(now, &mut inputs);
        let t0 = Instant::now();
        let out = ctl.step(now, &inputs);
        let us = t0.elapsed().as_secs_f64() * 1e6;
        if out.ran_policy {
            times.push(us);
        }
        robot.apply(out.command, dt);
        if let Some(rec) = robot.ended() {
            return Ok((rec, std::mem::take(&mut robot.poses), times));
        }
    }
    Err(format!(
        "{}: the episode did not end within its time limit",
        robot.scenario().name
    ))
}

/// Evaluates one weight file on one scenario.
#[allow(clippy::too_many_arguments)]
pub fn evaluate(
    weights: &Path,
    base: &Scenario,
    econfig: &EpisodeConfig,
    cfg: &Config,
    episodes: usize,
    seed: u64,
    jitter: f32,
    threads: usize,
    bar: Option<&ProgressBar>,
    keep_poses: &[usize],
) -> Result<(Evaluation, Vec<Drawn>), String> {
    let buf = crate::files::read_weights(weights)?;
    let file = WeightFile::parse(buf.bytes()).map_err(|e| format!("{}: {e}", weights.display()))?;
    let model_id = file.config.model_id_str().to_string();
    let next = AtomicUsize::new(0);
    let results: Mutex<Vec<Option<EpisodeOutcome>>> = Mutex::new(vec![None; episodes]);
    let drawn: Mutex<Vec<Drawn>> = Mutex::new(Vec::new());
    let failure: Mutex<Option<String>> = Mutex::new(None);
    std::thread::scope(|sc| {
        for _ in 0..threads.max(1) {
            sc.spawn(|| loop {
                let k = next.fetch_add(1, Ordering::Relaxed);
                if k >= episodes || failure.lock().unwrap().is_some() {
                    break;
                }
                let s = episode_scenario(base, econfig, seed, k, jitter);
                let ep_seed = seed.wrapping_mul(0xBF58_476D_1CE4_E5B9) ^ k as u64;
                match episode(&file, cfg, s.clone(), econfig, ep_seed) {
                    Ok((rec, poses, times)) => {
                        if keep_poses.contains(&k) {
                            drawn.lock().unwrap().push((k, s, poses));
                        }
                        results.lock().unwrap()[k] = Some((rec, times));
                        if let Some(b) = bar {
                            b.inc(1);
                        }
                    }
                    Err(e) => *failure.lock().unwrap() = Some(e),
                }
            });
        }
    });
    if let Some(e) = failure.into_inner().unwrap() {
        return Err(e);
    }
    let mut records = Vec::with_capacity(episodes);
    let mut times = Vec::new();
    for r in results.into_inner().unwrap() {
        let (rec, t) = r.ok_or("an episode did not run")?;
        records.push(rec);
        times.extend(t);
    }
    times.sort_by(f64::total_cmp);
    let mut drawn = drawn.into_inner().unwrap();
    drawn.sort_by_key(|d| d.0);
    Ok((
        Evaluation {
            model_id,
            weights: weights.to_path_buf(),
            scenario: base.name.clone(),
            records,
            policy_tick_us: times,
        },
        drawn,
    ))
}

/// The loop configuration of an evaluation.
pub fn loop_config(config: &Option<PathBuf>, policy_every: Option<u32>) -> Result<Config, String> {
    let mut cfg = match config {
        Some(p) => Config::load(p).map_err(|e| format!("{}: {e}", p.display()))?,
        None => Config::default(),
    };
    if let Some(n) = policy_every {
        if !(1..=1000).contains(&n) {
            return Err(format!("--policy-every {n} outside 1..=1000"));
        }
        cfg.rates.policy_every = n;
    }
    cfg.validate().map_err(|e| e.to_string())?;
    Ok(cfg)
}

/// Prints the results side by side: one row per scenario and weight file.
pub fn print_table(evals: &[serde_json::Value]) {
    println!(
        "{:<12} {:<28} {:>5} {:>22} {:>20} {:>20} {:>18}",
        "scenario",
        "weights",
        "eps",
        "SR % [95% CI]",
        "SPL [95% CI]",
        "CR [95% CI]",
        "policy tick us p50/p99"
    );
    for e in evals {
        let f = |k: &str| e[k].as_f64().unwrap_or(f64::NAN);
        let ci = |k: &str, i: usize| e[k][i].as_f64().unwrap_or(f64::NAN);
        println!(
            "{:<12} {:<28} {:>5} {:>22} {:>20} {:>20} {:>18}",
            e["scenario"].as_str().unwrap_or(""),
            e["label"].as_str().unwrap_or(""),
            e["episodes"],
            format!(
                "{:.1} [{:.1}, {:.1}]",
                100.0 * f("sr"),
                100.0 * ci("sr_ci", 0),
                100.0 * ci("sr_ci", 1)
            ),
            format!(
                "{:.3} [{:.3}, {:.3}]",
                f("spl"),
                ci("spl_ci", 0),
                ci("spl_ci", 1)
            ),
            format!(
                "{:.2} [{:.2}, {:.2}]",
                f("cr"),
                ci("cr_ci", 0),
                ci("cr_ci", 1)
            ),
            format!(
                "{:.1}/{:.1}",
                e["policy_tick_us"]["median"].as_f64().unwrap_or(f64::NAN),
                e["policy_tick_us"]["p99"].as_f64().unwrap_or(f64::NAN)
            ),
        );
    }
}

/// Runs `dreamflow sim eval`; returns the figures.
pub fn run(a: &EvalArgs) -> Result<Vec<serde_json::Value>, String> {
    if !(1..=100_000).contains(&a.episodes) {
        return Err(format!("--episodes {} outside 1..=100000", a.episodes));
    }
    if !(0.0..=1.0).contains(&a.start_jitter) {
        return Err(format!("--start-jitter {} outside 0..=1 m", a.start_jitter));
    }
    let threads = a
        .threads
        .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
        .clamp(1, 256);
    let cfg = loop_config(&a.config, a.policy_every)?;
    let weights: Vec<PathBuf> = a
        .weights
        .iter()
        .map(|w| resolve_weights(w, &a.dtype))
        .collect::<Result<_, _>>()?;
    let mut scenarios = Vec::new();
    for name in &a.scenario {
        let file = name.ends_with(".yaml").then(|| PathBuf::from(name));
        let (s, ec) = crate::sim::load_scenario(&file, name, a.seed, &Default::default())?;
        scenarios.push((s, ec));
    }
    let total = (weights.len() * scenarios.len() * a.episodes) as u64;
    let bar = ProgressBar::new(total);
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} episodes  {elapsed} (eta {eta})  {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let keep: Vec<usize> = if a.png_dir.is_some() {
        a.png_episodes.clone()
    } else {
        Vec::new()
    };
    let mut out = Vec::new();
    for (s, ec) in &scenarios {
        for w in &weights {
            bar.set_message(format!("{} on {}", w.display(), s.name));
            let (ev, drawn) = evaluate(
                w,
                s,
                ec,
                &cfg,
                a.episodes,
                a.seed,
                a.start_jitter,
                threads,
                Some(&bar),
                &keep,
            )?;
            if let Some(dir) = &a.png_dir {
                std::fs::create_dir_all(dir).map_err(|e| format!("{}: {e}", dir.display()))?;
                for (k, sk, poses) in &drawn {
                    let f = dir.join(format!("{}-{}-ep{k}.png", ev.label(), s.name));
                    draw(sk, poses, &f, ec)?;
                }
            }
            out.push(ev.figures());
        }
    }
    bar.finish_and_clear();
    println!(
        "{} episodes per row, seed {}, start jitter {} m, loop {} Hz, policy every {} ticks, {} threads",
        a.episodes, a.seed, a.start_jitter, cfg.rates.loop_hz, cfg.rates.policy_every, threads
    );
    print_table(&out);
    if let Some(j) = &a.json {
        let doc = serde_json::json!({"results": out, "episodes": a.episodes, "seed": a.seed,
            "start_jitter": a.start_jitter, "loop_hz": cfg.rates.loop_hz, "policy_every": cfg.rates.policy_every});
        let text = serde_json::to_string_pretty(&doc).map_err(|e| e.to_string())?;
        crate::files::write_atomic(j, text.as_bytes())?;
        println!("wrote {}", j.display());
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wilson_interval_brackets_the_rate() {
        let [lo, hi] = wilson(90, 100);
        assert!(lo < 0.9 && hi > 0.9 && lo > 0.8 && hi < 0.96);
        assert_eq!(wilson(0, 10)[0], 0.0);
        assert_eq!(wilson(10, 10)[1], 1.0);
    }

    #[test]
    fn mean_ci_of_constants_is_a_point() {
        let (m, ci) = mean_ci(&[2.0, 2.0, 2.0]);
        assert_eq!((m, ci), (2.0, [2.0, 2.0]));
    }
}
