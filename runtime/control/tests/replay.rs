//! Record a simulated run with the flight recorder, replay it bit for bit;
//! replay with changed weights and find the divergence at the first policy
//! tick.

mod common;

use common::*;
use dreamflow_control::config::Config;
use dreamflow_control::recorder::{decode, record_len, LogHeader, Recorder, Timing};
use dreamflow_control::replay::replay;
use dreamflow_core::WeightFile;
use std::time::Duration;

fn record_run(path: &std::path::Path, weights: &[u8], steps: usize) -> (u64, Option<u64>) {
    let file = WeightFile::parse(weights).unwrap();
    let cfg = Config::default();
    let mut ctl = controller(&file, cfg.clone());
    let header = LogHeader {
        map_cells: 24,
        record_len: record_len(24) as u32,
        weights_crc32: file.crc32,
        kernels: ctl.policy().kernel_path().name().into(),
        config_toml: String::new(), // defaults
    };
    let sink = std::io::BufWriter::new(std::fs::File::create(path).unwrap());
    let rec = Recorder::start(sink, &header, 512, Duration::from_millis(1)).unwrap();
    let mut w = World::new(24);
    let mut first_policy = None;
    for i in 0..steps {
        if i == 150 {
            w.operator.enable = false; // a stop in the middle
        }
        if i == 200 {
            w.operator.enable = true;
        }
        let inputs = w.inputs();
        let out = ctl.step(w.t_ns, &inputs);
        if out.ran_policy && first_policy.is_none() {
            first_policy = Some(out.tick);
        }
        assert!(rec.push(
            w.t_ns,
            &inputs,
            &out,
            Timing {
                wake_error_ns: i as i64,
                compute_ns: 7
            }
        ));
        w.advance(out.command);
    }
    assert_eq!(rec.dropped() as usize, 0);
    (rec.finish().unwrap(), first_policy)
}

#[test]
fn replay_is_bit_exact_and_finds_changed_weights() {
    let dir = std::env::temp_dir().join(format!("dreamflow-replay-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let log_path = dir.join("run.dflog");
    let weights = fixture(1, |_| {});
    let (written, first_policy) = record_run(&log_path, weights.bytes(), 300);
    assert_eq!(written, 300);
    let log = std::fs::read(&log_path).unwrap();

    let same = replay(&log, weights.bytes()).unwrap();
    assert_eq!(same.records, 300);
    assert!(same.same_weights);
    assert_eq!(
        same.divergence, None,
        "replay must reproduce every output bit for bit"
    );

    let other = fixture(2, |_| {});
    let diff = replay(&log, other.bytes()).unwrap();
    assert!(!diff.same_weights);
    let d = diff.divergence.expect("changed weights must diverge");
    assert_eq!(
        Some(d.tick),
        first_policy,
        "diverges at the first policy tick"
    );
    assert_eq!(d.field, "policy_action");
    println!(
        "changed weights detected at tick {} ({}): recorded {:?}, replayed {:?}",
        d.tick, d.field, d.recorded.policy_action, d.replayed.policy_action
    );

    // A corrupted record is refused, not replayed.
    let mut bad = log.clone();
    let (_, hl) = LogHeader::parse(&log).unwrap();
    bad[hl + record_len(24) * 10 + 20] ^= 0x10;
    let err = replay(&bad, weights.bytes()).unwrap_err();
    assert!(err.to_string().contains("record 10"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn records_round_trip() {
    let weights = fixture(1, |_| {});
    let file = WeightFile::parse(weights.bytes()).unwrap();
    let mut ctl = controller(&file, Config::default());
    let mut w = World::new(24);
    for _ in 0..3 {
        w.step(&mut ctl);
    }
    let inputs = w.inputs();
    let out = ctl.step(w.t_ns, &inputs);
    let mut buf = vec![0u8; record_len(24)];
    let timing = Timing {
        wake_error_ns: -1234,
        compute_ns: 99,
    };
    dreamflow_control::recorder::encode(&mut buf, 24, w.t_ns, &inputs, &out, timing);
    let r = decode(&buf, 24).unwrap();
    assert_eq!(r.now_ns, w.t_ns);
    assert_eq!(r.out, out);
    assert_eq!(r.timing, timing);
    assert_eq!(r.inputs.state, inputs.state);
    assert_eq!(r.inputs.goal, inputs.goal);
    let (a, b) = (r.inputs.map.unwrap(), inputs.map.unwrap());
    assert_eq!(a.len, b.len);
    assert!(a.cells[..24]
        .iter()
        .zip(&b.cells[..24])
        .all(|(x, y)| x.to_bits() == y.to_bits()));
}

#[test]
fn a_damaged_log_is_reported_as_such_never_as_a_divergence() {
    use dreamflow_control::recorder::{EndRecord, END_LEN};
    use dreamflow_control::replay::{verify, ReplayError};
    let dir = std::env::temp_dir().join(format!("dreamflow-integrity-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let log_path = dir.join("run.dflog");
    let weights = fixture(1, |_| {});
    record_run(&log_path, weights.bytes(), 50);
    let log = std::fs::read(&log_path).unwrap();
    let v = verify(&log).unwrap();
    assert_eq!((v.records, v.end.records, v.end.last_tick), (50, 50, 49));
    let (hl, rl) = (v.records_at, record_len(24));
    let body_end = log.len() - END_LEN;

    // Header damaged: its own CRC.
    let mut bad = log.clone();
    bad[hl - 6] ^= 1; // inside the config string length or text
    let e = replay(&bad, weights.bytes()).unwrap_err();
    assert!(e.is_integrity() && e.to_string().contains("header"), "{e}");

    // Truncated inside a record, and inside the end record.
    for cut in [hl + 10 * rl + 7, log.len() - 5] {
        let e = replay(&log[..cut], weights.bytes()).unwrap_err();
        assert!(matches!(e, ReplayError::Truncated { .. }), "{e}");
        assert!(e.to_string().contains("truncated"), "{e}");
    }
    // Cut on a record boundary: no end record.
    let e = replay(&log[..hl + 10 * rl], weights.bytes()).unwrap_err();
    assert!(matches!(e, ReplayError::MissingEnd { records: 10 }), "{e}");
    let e = replay(&log[..body_end], weights.bytes()).unwrap_err();
    assert!(matches!(e, ReplayError::MissingEnd { records: 50 }), "{e}");

    // A gap: record 20 removed (the end record rebuilt to match, so only
    // the gap is wrong).
    let rebuild = |records: &[u8], n: u64, last: u64| {
        let mut b = log[..hl].to_vec();
        b.extend_from_slice(records);
        let end = EndRecord {
            records: n,
            last_tick: last,
            dropped: 0,
            digest: dreamflow_core::weight_file::crc32::crc32(&b),
        };
        b.extend_from_slice(&end.to_bytes());
        b
    };
    let recs = &log[hl..body_end];
    let mut gap = recs[..20 * rl].to_vec();
    gap.extend_from_slice(&recs[21 * rl..]);
    let e = replay(&rebuild(&gap, 49, 49), weights.bytes()).unwrap_err();
    assert!(
        matches!(
            e,
            ReplayError::Gap {
                after: Some(19),
                next: 21
            }
        ),
        "{e}"
    );
    // A duplicate: record 20 twice.
    let mut dup = recs[..21 * rl].to_vec();
    dup.extend_from_slice(&recs[20 * rl..]);
    let e = replay(&rebuild(&dup, 51, 49), weights.bytes()).unwrap_err();
    assert!(
        matches!(
            e,
            ReplayError::Duplicate {
                tick: 20,
                after: 20,
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("duplicate"), "{e}");
    // The log's start missing.
    let e = replay(&rebuild(&recs[rl..], 49, 49), weights.bytes()).unwrap_err();
    assert!(
        matches!(
            e,
            ReplayError::Gap {
                after: None,
                next: 1
            }
        ),
        "{e}"
    );
    // An end record that lies about the count, or a changed byte that the
    // record CRC cannot see (none: every record byte is covered; the digest
    // covers the header too).
    let e = replay(&rebuild(recs, 49, 49), weights.bytes()).unwrap_err();
    assert!(matches!(e, ReplayError::EndMismatch(_)), "{e}");
    let mut tail = log.clone();
    tail.push(0);
    assert!(replay(&tail, weights.bytes()).is_err());
    let _ = std::fs::remove_dir_all(&dir);
}
