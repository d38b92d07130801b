//! `dreamflow sim ...`: run the simulator's baseline driver on a scenario
//! and draw it, export scenarios as files, and write the byte trace of a
//! batch that the Rust/Python determinism test compares.

use clap::Subcommand;
use dreamflow_sim::batch::{BatchConfig, BatchEnv, ScenarioSource};
use dreamflow_sim::episode::metrics;
use dreamflow_sim::follower::run_episode;
use dreamflow_sim::scenario::{self, Scenario};
use dreamflow_sim::topview::{colour, TopView};
use dreamflow_sim::TrackingModel;
use std::path::{Path, PathBuf};

/// The simulator's subcommands.
#[derive(Subcommand)]
pub enum SimCommand {
    /// Drive a scenario with the privileged planner-following baseline;
    /// print the episode record, optionally draw it.
    Run {
        /// A named scenario: hallway, maze-easy, maze-hard, training-<density>,
        /// pits-<density>.
        #[arg(long, default_value = "maze-hard", conflicts_with = "file")]
        scenario: String,
        /// A scenario file (YAML + image) instead.
        #[arg(long)]
        file: Option<PathBuf>,
        /// Seed (generated scenarios, sampled start/goal, robot noise).
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Episodes (seeds seed, seed+1, ...); metrics over all.
        #[arg(long, default_value_t = 1)]
        episodes: u64,
        /// Top-view picture of the first episode (PNG).
        #[arg(long)]
        png: Option<PathBuf>,
    },
    /// Write a named scenario as a scenario file (YAML + 16-bit PNG).
    Export {
        /// Scenario name (as for `run`).
        #[arg(long)]
        scenario: String,
        /// Seed of generated scenarios.
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Output YAML path (the PNG goes beside it).
        #[arg(long)]
        out: PathBuf,
    },
    /// Step a batch under commands from a file and write every output,
    /// little-endian, step after step (the determinism test's trace).
    Trace {
        /// Environments.
        #[arg(long, default_value_t = 4)]
        envs: usize,
        /// Batch seed.
        #[arg(long, default_value_t = 7)]
        seed: u64,
        /// Obstacle density.
        #[arg(long, default_value_t = 0.2)]
        density: f32,
        /// training, pits, or a named scenario for every episode.
        #[arg(long, default_value = "training")]
        source: String,
        /// Commands: steps x envs x 3 little-endian f32.
        #[arg(long)]
        commands: PathBuf,
        /// Output trace.
        #[arg(long)]
        out: PathBuf,
    },
}

fn unknown(name: &str) -> String {
    format!(
        "unknown scenario `{name}` (hallway, maze-easy, maze-hard, training-<density>, pits-<density>; density 0..={})",
        scenario::MAX_DENSITY
    )
}

fn named(name: &str, seed: u64) -> Result<Scenario, String> {
    scenario::by_name(name, seed).ok_or_else(|| unknown(name))
}

/// The batch source for a `--source` value.
pub fn source(name: &str, seed: u64) -> Result<ScenarioSource, String> {
    ScenarioSource::by_name(name, seed).ok_or_else(|| unknown(name))
}

/// A scenario from a file, or by name.
pub fn load_scenario(file: &Option<PathBuf>, name: &str, seed: u64) -> Result<Scenario, String> {
    match file {
        Some(f) => scenario::from_file(f, seed).map_err(|e| e.to_string()),
        None => named(name, seed),
    }
}

/// Draws `poses` in scenario `s` to a PNG.
pub fn draw(s: &Scenario, poses: &[dreamflow_sim::Pose], out: &Path) -> Result<(), String> {
    let model = TrackingModel::default();
    let mut v = TopView::new(&s.world, &model, 8);
    if let Some(p) = dreamflow_sim::planner::plan(&s.world, &model, [s.start.x, s.start.y], s.goal)
    {
        v.path(&p.waypoints, colour::PLAN);
    }
    let track: Vec<[f32; 2]> = poses.iter().map(|p| [p.x, p.y]).collect();
    v.path(&track, colour::TRAJECTORY);
    for p in poses.iter().step_by(50) {
        v.footprint(p, &model, colour::FOOTPRINT);
    }
    if let Some(last) = poses.last() {
        v.footprint(last, &model, colour::FOOTPRINT);
    }
    v.circle(s.goal, dreamflow_sim::episode::SUCCESS_RADIUS, colour::GOAL);
    v.disc(s.goal, 0.08, colour::GOAL);
    v.disc([s.start.x, s.start.y], 0.08, colour::START);
    v.write_png(out)
        .map_err(|e| format!("{}: {e}", out.display()))
}

/// Runs a `sim` subcommand.
pub fn run(cmd: SimCommand) -> Result<(), String> {
    match cmd {
        SimCommand::Run {
            scenario,
            file,
            seed,
            episodes,
            png,
        } => {
            let mut records = Vec::new();
            for k in 0..episodes.max(1) {
                let s = load_scenario(&file, &scenario, seed.wrapping_add(k))?;
                let (rec, poses) = run_episode(&s, seed.wrapping_add(k), 0.02)
                    .ok_or_else(|| format!("{}: the planner finds no path", s.name))?;
                println!(
                    "{}: {} in {:.2} s, path {:.2} m (shortest {:.2} m), {} collisions",
                    s.name,
                    if rec.success { "success" } else { "failure" },
                    rec.time_s,
                    rec.path,
                    rec.shortest,
                    rec.collisions
                );
                if k == 0 {
                    if let Some(out) = &png {
                        draw(&s, &poses, out)?;
                        println!("wrote {}", out.display());
                    }
                }
                records.push(rec);
            }
            let (sr, spl, cr) = metrics(&records);
            println!(
                "baseline (privileged planner + pure pursuit), {} episodes: SR {sr:.3}, SPL {spl:.3}, CR {cr:.3}",
                records.len()
            );
            Ok(())
        }
        SimCommand::Export {
            scenario: name,
            seed,
            out,
        } => {
            let s = named(&name, seed)?;
            scenario::to_file(&s, &out).map_err(|e| e.to_string())?;
            println!("wrote {} and its image", out.display());
            Ok(())
        }
        SimCommand::Trace {
            envs,
            seed,
            density,
            source: src,
            commands,
            out,
        } => {
            let bytes =
                std::fs::read(&commands).map_err(|e| format!("{}: {e}", commands.display()))?;
            if !(1..=dreamflow_sim::batch::MAX_ENVS).contains(&envs) {
                return Err(format!(
                    "--envs {envs} outside 1..={}",
                    dreamflow_sim::batch::MAX_ENVS
                ));
            }
            let step_bytes = envs.checked_mul(12).filter(|&b| b > 0);
            if step_bytes.is_none_or(|b| bytes.len() % b != 0) {
                return Err(format!(
                    "{}: {} bytes is not a whole number of steps of {envs} x 3 f32",
                    commands.display(),
                    bytes.len()
                ));
            }
            if !(0.0..=scenario::MAX_DENSITY).contains(&density) {
                return Err(format!(
                    "--density {density} outside 0..={}",
                    scenario::MAX_DENSITY
                ));
            }
            let cmds: Vec<f32> = bytes
                .chunks_exact(4)
                .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
                .collect();
            let mut batch = BatchEnv::new(BatchConfig {
                envs,
                seed,
                density,
                source: source(&src, seed)?,
                ..BatchConfig::default()
            });
            let mut trace = Vec::new();
            batch.outputs().append_le_bytes(&mut trace);
            for step in cmds.chunks_exact(envs * 3) {
                batch.step(step).append_le_bytes(&mut trace);
            }
            std::fs::write(&out, &trace).map_err(|e| format!("{}: {e}", out.display()))?;
            println!(
                "{} steps of {envs} environments: {} bytes to {}",
                cmds.len() / (envs * 3),
                trace.len(),
                out.display()
            );
            Ok(())
        }
    }
}
