//! `dreamflow sim ...` end to end: the episode-setting flags (and their
//! precedence over a scenario file's values), their range errors, and the
//! byte trace of `sim trace`.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn dreamflow(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_dreamflow"))
        .args(args)
        .output()
        .expect("the dreamflow binary runs")
}

fn ok(args: &[&str]) -> String {
    let out = dreamflow(args);
    assert!(
        out.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8(out.stdout).unwrap()
}

fn refused(args: &[&str]) -> String {
    let out = dreamflow(args);
    assert!(!out.status.success(), "{args:?} was accepted");
    String::from_utf8(out.stderr).unwrap()
}

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("dreamflow-cli-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn run_takes_episode_settings_and_checks_their_ranges() {
    let base = ["sim", "run", "--scenario", "hallway"];
    fn with<'a>(base: &[&'a str], extra: &[&'a str]) -> Vec<&'a str> {
        [base, extra].concat()
    }
    let with = |extra: &[&'static str]| with(&base, extra);
    assert!(ok(&base).contains("hallway: success"));
    // 1 s is too short for the 9 m hallway; a 5 m radius ends it early.
    let out = ok(&with(&["--time-limit", "1"]));
    assert!(out.contains("hallway: failure in 1.02 s"), "{out}");
    let out = ok(&with(&["--success-radius", "5"]));
    assert!(out.contains("hallway: success in 4."), "{out}");
    // A slower robot takes longer.
    let out = ok(&with(&["--max-speed", "0.5,0.5,2", "--time-limit", "60"]));
    assert!(out.contains("hallway: success in 1"), "{out}");
    for (args, want) in [
        (
            &["--time-limit", "700"][..],
            "time_limit = 700 is outside (0, 600] s",
        ),
        (&["--time-limit", "-1"], "time_limit = -1 is outside"),
        (
            &["--success-radius", "0"],
            "success_radius = 0 is outside [0.05, 5] m",
        ),
        (&["--tau-lin", "3"], "tau_lin = 3 is outside [0, 2] s"),
        (
            &["--max-speed", "1,2"],
            "--max-speed takes 3 comma-separated numbers",
        ),
        (&["--footprint", "0.9,0.6"], "hallway for this robot"),
    ] {
        let e = refused(&with(args));
        assert!(e.contains(want), "{args:?}: {e}");
    }
}

#[test]
fn explicit_flags_override_a_scenario_files_settings() {
    let dir = temp_dir("settings");
    let scenarios = root().join("tools/sim/scenarios");
    std::fs::copy(scenarios.join("hallway.png"), dir.join("hallway.png")).unwrap();
    let yaml = std::fs::read_to_string(scenarios.join("hallway.yaml")).unwrap();
    let file = dir.join("short.yaml");
    std::fs::write(&file, format!("{yaml}time_limit: 2\n")).unwrap();
    let f = file.to_str().unwrap();
    let out = ok(&["sim", "run", "--file", f]);
    assert!(out.contains("hallway: failure in 2.0"), "{out}");
    let out = ok(&["sim", "run", "--file", f, "--time-limit", "20"]);
    assert!(out.contains("hallway: success"), "{out}");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Steps of `envs` zero commands, as `sim trace --commands` reads them.
fn zero_commands(dir: &Path, steps: usize, envs: usize) -> PathBuf {
    let p = dir.join("cmds.f32");
    std::fs::write(&p, vec![0u8; steps * envs * 12]).unwrap();
    p
}

#[test]
fn trace_takes_episode_settings() {
    let dir = temp_dir("trace-settings");
    let cmds = zero_commands(&dir, 120, 2);
    let trace = |extra: &[&str]| {
        let out = dir.join("t.bin");
        let args = [
            &["sim", "trace", "--envs", "2", "--source", "hallway"][..],
            &[
                "--commands",
                cmds.to_str().unwrap(),
                "--out",
                out.to_str().unwrap(),
            ],
            extra,
        ]
        .concat();
        ok(&args);
        std::fs::read(out).unwrap()
    };
    let (a, b) = (trace(&[]), trace(&["--time-limit", "1"]));
    assert_eq!(a.len(), b.len());
    assert_ne!(a, b, "a 1 s limit resets the environments");
    assert_eq!(trace(&["--time-limit", "20"]), a, "the default, explicitly");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn trace_takes_a_scenario_file() {
    let dir = temp_dir("trace-file");
    let cmds = zero_commands(&dir, 60, 3);
    let cmd_arg = cmds.to_str().unwrap().to_string();
    let trace = |args: &[&str]| {
        let out = dir.join("t.bin");
        let mut all = vec!["sim", "trace", "--envs", "3", "--seed", "4"];
        all.extend_from_slice(args);
        all.extend_from_slice(&["--commands", &cmd_arg, "--out", out.to_str().unwrap()]);
        ok(&all);
        std::fs::read(out).unwrap()
    };
    let scenarios = root().join("tools/sim/scenarios");
    // The shipped maze file holds the generated maze's heights exactly (0
    // and 1 m are the PNG's end points): the same bytes as by name.
    let maze = scenarios.join("maze-hard.yaml");
    let by_file = trace(&["--file", maze.to_str().unwrap()]);
    assert_eq!(by_file, trace(&["--source", "maze-hard"]));
    // A file without start and goal: they come from the batch seed.
    let rooms = scenarios.join("rooms.yaml");
    let a = trace(&["--file", rooms.to_str().unwrap()]);
    assert_eq!(a, trace(&["--file", rooms.to_str().unwrap()]));
    assert_ne!(a, by_file);
    // --file and --source exclude each other; a bad file is an error.
    let e = refused(&[
        "sim",
        "trace",
        "--file",
        "x.yaml",
        "--source",
        "pits",
        "--commands",
        &cmd_arg,
        "--out",
        "/dev/null",
    ]);
    assert!(e.contains("cannot be used with"), "{e}");
    let e = refused(&[
        "sim",
        "trace",
        "--envs",
        "3",
        "--file",
        "/no/such.yaml",
        "--commands",
        &cmd_arg,
        "--out",
        "/dev/null",
    ]);
    assert!(e.contains("/no/such.yaml"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}
