//! `dreamflow demo`, README's first command: the shipped DreamFlow policy
//! (`weights/dreamflow-go2-v1`) drives the simulated Go2 through Maze Easy,
//! Maze Hard and Hallway, a few episodes each, through the same control
//! step as `dreamflow loop` (the evaluation of `dreamflow sim eval`). It
//! prints SR, SPL, CR and the policy tick latency and writes a top view of
//! the first episode of each scenario. Without shipped weights it says so
//! and runs `demo-fixture`.

use crate::eval;
use clap::Args;
use std::path::{Path, PathBuf};

/// The scenarios of the demo (the paper's Table II).
pub const SCENARIOS: [&str; 3] = ["maze-easy", "maze-hard", "hallway"];

/// `dreamflow demo` arguments.
#[derive(Args, Clone, Debug)]
pub struct DemoArgs {
    /// Policy folder or `.dfw` (default: `weights/dreamflow-go2-v1`).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Which file of a policy folder.
    #[arg(long, default_value = "f32")]
    pub dtype: String,
    /// Episodes per scenario (1..=1000).
    #[arg(long, default_value_t = 5)]
    pub episodes: usize,
    /// Seed of the episodes.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Folder of the top views.
    #[arg(long, default_value = "dreamflow-demo")]
    pub out: PathBuf,
    /// Also write the figures as JSON.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// The shipped policy folder: under the working directory, else under
/// this checkout.
fn default_weights() -> Option<PathBuf> {
    let rel = Path::new("weights").join("dreamflow-go2-v1");
    let checkout = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .join(&rel);
    [rel, checkout].into_iter().find(|p| p.is_dir())
}

/// Runs the demo.
pub fn run(a: &DemoArgs) -> Result<(), String> {
    if !(1..=1000).contains(&a.episodes) {
        return Err(format!("--episodes {} outside 1..=1000", a.episodes));
    }
    let Some(folder) = a.weights.clone().or_else(default_weights) else {
        println!("no trained policy in weights/dreamflow-go2-v1: running the test fixture instead (demo-fixture)\n");
        return crate::demo_fixture(2000);
    };
    let file = eval::resolve_weights(&folder, &a.dtype)?;
    let loop_toml = folder.join("loop.toml");
    let (config, policy_every) = if loop_toml.is_file() {
        (Some(loop_toml), None)
    } else {
        (None, Some(5))
    };
    let args = eval::EvalArgs {
        weights: vec![file],
        scenario: SCENARIOS.iter().map(|s| s.to_string()).collect(),
        episodes: a.episodes,
        seed: a.seed,
        dtype: a.dtype.clone(),
        config,
        policy_every,
        start_jitter: 0.25,
        threads: None,
        json: a.json.clone(),
        png_dir: Some(a.out.clone()),
        png_episodes: vec![0],
    };
    println!(
        "DreamFlow demo: {} -> top views in {}",
        folder.display(),
        a.out.display()
    );
    eval::run(&args).map(|_| ())
}
