//! Every file the command line reads is opened only if it is a regular file
//! within its kind's cap; every output path that is not a regular file is
//! refused, and outputs are written atomically (no temporary file left)
//! (`docs/input-surfaces.md`, "Files the tools read and write").

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn dreamflow(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_dreamflow"))
        .args(args)
        .output()
        .expect("the dreamflow binary runs")
}

fn refused(args: &[&str], want: &str) {
    let out = dreamflow(args);
    assert!(!out.status.success(), "{args:?} was accepted");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(want), "{args:?}: {err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{args:?}: {err}");
}

fn temp_dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("dreamflow-files-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn names(d: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(d)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    v.sort();
    v
}

#[test]
fn inputs_that_are_not_regular_files_are_refused_on_one_line() {
    let d = temp_dir("in");
    let dir = d.to_str().unwrap();
    for args in [
        vec!["inspect", "/dev/zero"],
        vec!["inspect", dir],
        vec!["run", "/dev/zero", "--ticks", "1"],
        vec!["maps", "decode", "/dev/zero"],
        vec!["run", "--config", "/dev/zero", "--seconds", "1"],
        vec![
            "sim",
            "trace",
            "--commands",
            "/dev/zero",
            "--out",
            "/tmp/never",
        ],
        vec!["sim", "run", "--file", "/dev/zero"],
    ] {
        refused(&args, "not a regular file");
    }
    let fx = d.join("w.dfw");
    let fxs = fx.to_str().unwrap();
    let out = dreamflow(&["fixture", "--size", "small", "--out", fxs]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    refused(
        &["stages", fxs, "/dev/zero", "--out", "/tmp/never"],
        "not a regular file",
    );
    refused(
        &["stages", "/dev/zero", fxs, "--out", "/tmp/never"],
        "not a regular file",
    );
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn outputs_are_atomic_and_never_a_device_or_a_directory() {
    let d = temp_dir("out");
    let fx = d.join("w.dfw");
    let fxs = fx.to_str().unwrap();
    for _ in 0..2 {
        let out = dreamflow(&["fixture", "--size", "small", "--out", fxs]);
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    assert_eq!(names(&d), ["w.dfw"]);
    assert!(dreamflow(&["inspect", fxs]).status.success());
    refused(
        &["fixture", "--size", "small", "--out", "/dev/null"],
        "not a regular file",
    );
    refused(
        &["fixture", "--size", "small", "--out", d.to_str().unwrap()],
        "not a regular file",
    );
    let sub = d.join("scen.yaml");
    std::fs::create_dir_all(d.join("scen.png")).unwrap();
    refused(
        &[
            "sim",
            "export",
            "--scenario",
            "hallway",
            "--out",
            sub.to_str().unwrap(),
        ],
        "not a regular file",
    );
    std::fs::remove_dir_all(&d).unwrap();
}
