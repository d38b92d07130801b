//! The tick executes the same number of instructions whatever the input
//! values: counted with callgrind (deterministic), for every dtype on the
//! portable path and on the best SIMD path valgrind emulates (packed at
//! load, as the runtime binds it), over ordinary, zero, extreme, NaN,
//! infinite and subnormal inputs. (The subnormal classes prove the code
//! path has no value-dependent branch around subnormals, whatever
//! valgrind does with the flush-to-zero mode the tick sets; their timing
//! is in `cargo bench --bench tick`.) Skips with a message when
//! valgrind is absent (`.ci/run` installs it, so CI always runs it).

use dreamflow_core::Dtype;
use dreamflow_firmware_tests::INPUT_CLASSES;
use dreamflow_testkit::fixture::{paper_spec, FloatModel};
use std::path::Path;
use std::process::Command;

fn have_valgrind() -> bool {
    Command::new("valgrind")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success())
}

/// Instructions counted inside `measured_ticks` for one run.
fn count(file: &Path, path: &str, class: &str, ticks: usize, out_dir: &Path) -> u64 {
    let out = out_dir.join(format!("callgrind.{path}.{class}.{ticks}.out"));
    let status = Command::new("valgrind")
        .args([
            "--tool=callgrind",
            "--toggle-collect=*measured_ticks*",
            &format!("--callgrind-out-file={}", out.display()),
        ])
        .arg(env!("CARGO_BIN_EXE_tick_count"))
        .arg(file)
        .args([path, class, &ticks.to_string()])
        .output()
        .expect("run valgrind");
    assert!(
        status.status.success(),
        "valgrind failed: {}",
        String::from_utf8_lossy(&status.stderr)
    );
    let text = std::fs::read_to_string(&out).unwrap();
    text.lines()
        .find_map(|l| {
            l.strip_prefix("summary: ")
                .or_else(|| l.strip_prefix("totals: "))
        })
        .and_then(|v| v.split_whitespace().next()?.parse().ok())
        .expect("callgrind summary line")
}

#[test]
fn tick_instruction_count_is_input_independent() {
    if !have_valgrind() {
        eprintln!(
            "SKIP: valgrind not found; install it (apt-get install valgrind) to run this test"
        );
        return;
    }
    let dir = std::env::temp_dir().join(format!("dreamflow-icount-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let model = FloatModel::seeded(paper_spec(1), 1);
    let mut report = Vec::new();
    for dtype in [Dtype::F32, Dtype::F16, Dtype::I8] {
        let file = dir.join(format!("fixture-paper-{}.dfw", dtype.name()));
        std::fs::write(&file, model.to_dfw(dtype)).unwrap();
        // Valgrind emulates AVX2 but not AVX-512: the SIMD path here is AVX2.
        let paths: &[&str] = if cfg!(target_arch = "x86_64") {
            &["portable", "avx2"]
        } else {
            &["portable", "neon"]
        };
        for &path in paths {
            let counts: Vec<u64> = INPUT_CLASSES
                .iter()
                .map(|c| count(&file, path, c, 2, &dir))
                .collect();
            report.push(format!("{:>5} {:>8}: {:?}", dtype.name(), path, counts));
            assert!(counts[0] > 1_000_000, "implausibly small count {counts:?}");
            assert!(
                counts.iter().all(|&c| c == counts[0]),
                "{} {path}: instruction counts differ across {INPUT_CLASSES:?}: {counts:?}",
                dtype.name()
            );
        }
    }
    let _ = std::fs::remove_dir_all(&dir);
    println!("instructions for 2 ticks, per input class {INPUT_CLASSES:?}:");
    for line in report {
        println!("  {line}");
    }
}
