//! Fuzz target: arbitrary bytes as a flight-recorder log. The log checks
//! (`replay::verify`: header, record CRCs, sequence, end record) and the
//! record decoder must return, never panic or read out of bounds. Each
//! input is tried twice: as given, and rebuilt into a log whose header and
//! record CRCs and end record are valid (first byte: map cells, second:
//! whether to append the end record, the rest: record bodies), so
//! mutations reach the sequence checks and the field decoder behind the
//! checksums.
//! Run: `cd runtime/control/fuzz && cargo +nightly fuzz run flight_log`.
#![no_main]

use dreamflow_control::recorder::{decode, record_len, record_tick, seal, EndRecord, LogHeader};
use dreamflow_control::replay::verify;
use dreamflow_core::weight_file::crc32::crc32;
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    check(data);
    if data.len() >= 2 {
        check(&rebuilt(data));
    }
});

fn check(log: &[u8]) {
    let _ = LogHeader::parse(log);
    if let Ok(v) = verify(log) {
        let len = v.header.record_len as usize;
        let cells = v.header.map_cells as usize;
        for k in 0..v.records as usize {
            let at = v.records_at + k * len;
            let r = decode(&log[at..at + len], cells).expect("verified records decode");
            assert_eq!(r.out.tick, k as u64, "verified ticks are 0, 1, 2, ...");
        }
    }
}

fn rebuilt(data: &[u8]) -> Vec<u8> {
    let cells = (data[0] % 32) as usize;
    let header = LogHeader {
        map_cells: cells as u32,
        record_len: record_len(cells) as u32,
        weights_crc32: 0,
        kernels: "portable".into(),
        config_toml: String::new(),
    };
    let mut log = header.to_bytes();
    let len = record_len(cells);
    let mut records = 0u64;
    let mut last = u64::MAX;
    for chunk in data[2..].chunks(len) {
        let mut rec = chunk.to_vec();
        rec.resize(len, 0);
        seal(&mut rec);
        last = record_tick(&rec).unwrap_or(u64::MAX);
        log.extend_from_slice(&rec);
        records += 1;
    }
    if data[1] & 1 == 1 {
        let end = EndRecord {
            records,
            last_tick: last,
            dropped: (data[1] >> 1) as u64 & 1,
            digest: crc32(&log),
        };
        log.extend_from_slice(&end.to_bytes());
    }
    log
}
