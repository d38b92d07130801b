//! `dreamflow demo` on the shipped weights: its figures agree with the
//! model card's (`weights/dreamflow-go2-v1/results.json`, written by
//! `dreamflow-train part2` from 1,000-episode evaluations) within their
//! confidence intervals. The demo runs a few episodes per scenario, so
//! its intervals are wide; for SPL and CR an all-equal sample would give
//! a point interval, so the demo's half-width is at least the card's
//! spread scaled to the demo's episode count
//! (`h_card * sqrt(N_card / N_demo)`).

use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn f(v: &serde_json::Value, k: &str) -> f64 {
    v[k].as_f64()
        .unwrap_or_else(|| panic!("{k} missing in {v}"))
}

fn ci(v: &serde_json::Value, k: &str) -> [f64; 2] {
    [v[k][0].as_f64().unwrap(), v[k][1].as_f64().unwrap()]
}

#[test]
fn the_demo_on_the_shipped_policy_matches_its_model_card() {
    let folder = root().join("weights/dreamflow-go2-v1");
    let card: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(folder.join("results.json"))
            .expect("the shipped model card results"),
    )
    .unwrap();
    let dir = std::env::temp_dir().join(format!("dreamflow-demo-test-{}", std::process::id()));
    let json = dir.join("demo.json");
    let out = Command::new(env!("CARGO_BIN_EXE_dreamflow"))
        .args([
            "demo",
            "--weights",
            folder.to_str().unwrap(),
            "--out",
            dir.to_str().unwrap(),
        ])
        .args(["--json", json.to_str().unwrap()])
        .output()
        .expect("the dreamflow binary runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let demo: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let rows = demo["results"].as_array().unwrap();
    assert_eq!(rows.len(), 3, "Maze Easy, Maze Hard, Hallway");
    let card_rows = card["eval"]["f32"]["results"]
        .as_array()
        .expect("f32 results in the card");
    for d in rows {
        let sc = d["scenario"].as_str().unwrap();
        assert!(
            dir.join(format!("dreamflow-go2-v1-f32-{sc}-ep0.png"))
                .is_file(),
            "{sc}: top view"
        );
        let c = card_rows
            .iter()
            .find(|c| c["scenario"] == d["scenario"])
            .unwrap_or_else(|| panic!("{sc}: not in the card"));
        let (nd, nc) = (f(d, "episodes"), f(c, "episodes"));
        for (k, kci) in [("sr", "sr_ci"), ("spl", "spl_ci"), ("cr", "cr_ci")] {
            let [clo, chi] = ci(c, kci);
            let hc = (chi - clo) / 2.0;
            let [dlo, dhi] = ci(d, kci);
            let hd = ((dhi - dlo) / 2.0).max(hc * (nc / nd).sqrt());
            let (dv, cv) = (f(d, k), f(c, k));
            assert!(
                (dv - cv).abs() <= hd + hc + 1e-9,
                "{sc} {k}: demo {dv:.3} (±{hd:.3}) vs card {cv:.3} (±{hc:.3})"
            );
        }
        assert!(d["policy_tick_us"]["ticks"].as_u64().unwrap() > 0);
    }
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("maze-hard") && text.contains("policy tick us"),
        "{text}"
    );
}
