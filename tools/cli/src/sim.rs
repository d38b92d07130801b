//! `dreamflow sim ...`: run the simulator's baseline driver on a scenario
//! and draw it, export scenarios as files, and write the byte trace of a
//! batch that the Rust/Python determinism test compares.

use clap::{Args, Subcommand};
use dreamflow_sim::batch::{BatchConfig, BatchEnv, ScenarioSource};
use dreamflow_sim::episode::{metrics, EpisodeConfig, EpisodeSettings, RobotSettings};
use dreamflow_sim::follower::run_episode;
use dreamflow_sim::scenario::{self, Scenario};
use dreamflow_sim::topview::{colour, TopView};
use dreamflow_sim::TrackingModel;
use std::path::{Path, PathBuf};

/// Episode settings on the command line: each given value overrides the
/// scenario file's, which overrides the default (`docs/simulator.md`,
/// "Episode settings").
#[derive(Args, Clone, Debug, Default)]
pub struct EpisodeArgs {
    /// Episode time limit (s), in (0, 600]; default 20 or the scenario
    /// file's `time_limit`.
    #[arg(long, allow_negative_numbers = true)]
    pub time_limit: Option<f32>,
    /// Success radius around the goal (m), in [0.05, 5]; default 0.4 or
    /// the scenario file's `success_radius`.
    #[arg(long, allow_negative_numbers = true)]
    pub success_radius: Option<f32>,
    /// Robot footprint LENGTH,WIDTH (m): length in [0.2, 1.5], width in
    /// [0.1, 1]; default 0.7,0.31.
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    pub footprint: Option<Vec<f32>>,
    /// Linear velocity tracking time constant (s), in [0, 2]; default 0.15.
    #[arg(long, allow_negative_numbers = true)]
    pub tau_lin: Option<f32>,
    /// Yaw-rate tracking time constant (s), in [0, 2]; default 0.1.
    #[arg(long, allow_negative_numbers = true)]
    pub tau_ang: Option<f32>,
    /// Linear acceleration limit (m/s^2), in (0, 20]; default 3.
    #[arg(long, allow_negative_numbers = true)]
    pub acc_lin: Option<f32>,
    /// Angular acceleration limit (rad/s^2), in (0, 50]; default 6.
    #[arg(long, allow_negative_numbers = true)]
    pub acc_ang: Option<f32>,
    /// Speed limits VX,VY,WZ (m/s, m/s, rad/s): vx in (0, 4], vy in
    /// [0, 2], wz in (0, 4]; default 1.5,1,2.
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    pub max_speed: Option<Vec<f32>>,
    /// Relative velocity noise (uniform half-width), in [0, 0.5]; default
    /// 0.05.
    #[arg(long, allow_negative_numbers = true)]
    pub noise_rel: Option<f32>,
    /// Terrain steps higher than this (or pits deeper) are obstacles (m),
    /// in [0.02, 0.5]; default 0.15.
    #[arg(long, allow_negative_numbers = true)]
    pub obstacle_height: Option<f32>,
}

fn fixed<const N: usize>(flag: &str, v: &Option<Vec<f32>>) -> Result<Option<[f32; N]>, String> {
    v.as_ref()
        .map(|v| {
            <[f32; N]>::try_from(v.as_slice()).map_err(|_| {
                format!(
                    "--{flag} takes {N} comma-separated numbers, got {}",
                    v.len()
                )
            })
        })
        .transpose()
}

impl EpisodeArgs {
    /// The settings given, each checked against its range.
    pub fn settings(&self) -> Result<EpisodeSettings, String> {
        let s = EpisodeSettings {
            time_limit: self.time_limit,
            success_radius: self.success_radius,
            robot: RobotSettings {
                footprint: fixed("footprint", &self.footprint)?,
                tau_lin: self.tau_lin,
                tau_ang: self.tau_ang,
                acc_lin: self.acc_lin,
                acc_ang: self.acc_ang,
                max_speed: fixed("max-speed", &self.max_speed)?,
                noise_rel: self.noise_rel,
                obstacle_height: self.obstacle_height,
            },
        };
        s.check().map_err(|e| format!("episode setting: {e}"))?;
        Ok(s)
    }
}

/// The simulator's subcommands.
#[derive(Subcommand)]
pub enum SimCommand {
    /// Evaluate policies (`.dfw`) through the control step in the simulator:
    /// SR, SPL, CR with 95% confidence intervals, side by side.
    Eval(crate::eval::EvalArgs),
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
        #[command(flatten)]
        settings: EpisodeArgs,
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
        #[arg(long, default_value = "training", conflicts_with = "file")]
        source: String,
        /// A scenario file (YAML + image) for every episode instead, as
        /// `BatchEnv(file=...)` loads it (start and goal, when the file has
        /// none, sampled from the batch seed; its episode settings are
        /// defaults the flags override).
        #[arg(long)]
        file: Option<PathBuf>,
        /// Commands: steps x envs x 3 little-endian f32.
        #[arg(long)]
        commands: PathBuf,
        /// Output trace.
        #[arg(long)]
        out: PathBuf,
        #[command(flatten)]
        settings: EpisodeArgs,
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

/// The batch source for a `--source` value, generated scenarios for the
/// robot of `model`.
pub fn source(name: &str, seed: u64, model: &TrackingModel) -> Result<ScenarioSource, String> {
    ScenarioSource::by_name_with(name, seed, model).ok_or_else(|| unknown(name))
}

/// A scenario from a file, or by name, and its episode settings: the
/// `explicit` ones over the file's over the defaults. The scenario suits
/// the configured robot (generated or [`scenario::fit`] for it).
pub fn load_scenario(
    file: &Option<PathBuf>,
    name: &str,
    seed: u64,
    explicit: &EpisodeSettings,
) -> Result<(Scenario, EpisodeConfig), String> {
    match file {
        Some(f) => scenario::from_file_with(f, seed, explicit).map_err(|e| e.to_string()),
        None => {
            let config = explicit.resolve().map_err(|e| e.to_string())?;
            let s =
                scenario::by_name_with(name, seed, &config.model).ok_or_else(|| unknown(name))?;
            if config.model == TrackingModel::default() {
                return Ok((s, config));
            }
            let s = scenario::fit(s, &config.model)
                .map_err(|e| format!("{name} for this robot: {e}"))?;
            Ok((s, config))
        }
    }
}

/// Draws `poses` in scenario `s` to a PNG (footprint and success radius
/// from `config`).
pub fn draw(
    s: &Scenario,
    poses: &[dreamflow_sim::Pose],
    out: &Path,
    config: &EpisodeConfig,
) -> Result<(), String> {
    let model = config.model;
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
    v.circle(s.goal, config.success_radius, colour::GOAL);
    v.disc(s.goal, 0.08, colour::GOAL);
    v.disc([s.start.x, s.start.y], 0.08, colour::START);
    crate::files::write_atomic_with(out, |tmp| v.write_png(tmp))
}

/// Runs a `sim` subcommand.
pub fn run(cmd: SimCommand) -> Result<(), String> {
    match cmd {
        SimCommand::Eval(a) => crate::eval::run(&a).map(|_| ()),
        SimCommand::Run {
            scenario,
            file,
            seed,
            episodes,
            png,
            settings,
        } => {
            let explicit = settings.settings()?;
            let mut records = Vec::new();
            for k in 0..episodes.max(1) {
                let (s, config) = load_scenario(&file, &scenario, seed.wrapping_add(k), &explicit)?;
                if k == 0 && config != EpisodeConfig::default() {
                    println!(
                        "episode settings: time limit {} s, success radius {} m, robot {:?}",
                        config.time_limit, config.success_radius, config.model
                    );
                }
                let (rec, poses) = run_episode(&s, seed.wrapping_add(k), 0.02, &config)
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
                        draw(&s, &poses, out, &config)?;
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
            file,
            commands,
            out,
            settings,
        } => {
            let explicit = settings.settings()?;
            let bytes = crate::files::read_capped(
                &commands,
                crate::files::MAX_COMMANDS_BYTES,
                "command file",
            )?;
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
            let (source, config) = match &file {
                Some(f) => {
                    let (s, config) =
                        scenario::from_file_with(f, seed, &explicit).map_err(|e| e.to_string())?;
                    (ScenarioSource::Fixed(s), config)
                }
                None => {
                    let config = explicit.resolve().map_err(|e| e.to_string())?;
                    (source(&src, seed, &config.model)?, config)
                }
            };
            let mut batch = BatchEnv::try_new(BatchConfig {
                envs,
                seed,
                density,
                source,
                episode: config,
                ..BatchConfig::default()
            })
            .map_err(|e| e.to_string())?;
            let mut trace = Vec::new();
            batch.outputs().append_le_bytes(&mut trace);
            for step in cmds.chunks_exact(envs * 3) {
                batch.step(step).append_le_bytes(&mut trace);
            }
            crate::files::write_atomic(&out, &trace)?;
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
