//! The writer thread: drains the ring, seals each record with its CRC-32,
//! writes it, keeps the digest of the whole file, and at the end writes the
//! end record. A write error (disk full, I/O error) does not end it: the
//! error is counted and kept, the log is marked failed (it will lack its
//! end record, which replay reports), and every later record is drained
//! and counted as lost, so the loop's pushes never back up behind a dead
//! disk.

use super::codec::{record_tick, seal};
use super::header::EndRecord;
use super::ring::Consumer;
use dreamflow_core::weight_file::crc32::Crc32;
use std::io::{self, Write};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Mutex;
use std::time::Duration;

/// Counters shared between the loop, the writer thread and readers of
/// the recorder's health.
#[derive(Debug, Default)]
pub struct Shared {
    /// Set by the loop side to stop after draining.
    pub stop: AtomicBool,
    /// Records written to the sink.
    pub written: AtomicU64,
    /// Records the ring had no room for (overruns), counted by the loop.
    pub dropped: AtomicU64,
    /// Records drained but not written because the log had failed.
    pub lost: AtomicU64,
    /// Write or flush errors.
    pub write_errors: AtomicU64,
    /// The log failed (an error happened); no end record will be written.
    pub failed: AtomicBool,
    /// The first error's text.
    pub first_error: Mutex<Option<String>>,
}

impl Shared {
    fn fail(&self, e: &io::Error) {
        self.write_errors.fetch_add(1, Ordering::Relaxed);
        if !self.failed.swap(true, Ordering::AcqRel) {
            if let Ok(mut g) = self.first_error.lock() {
                *g = Some(e.to_string());
            }
        }
    }

    /// The first error's text, if any (never waits: `None` while the
    /// writer holds the lock to set it).
    pub fn error(&self) -> Option<String> {
        self.first_error.try_lock().ok().and_then(|g| g.clone())
    }
}

/// The thread's body: `header` is what was already written first (the
/// start of the digest).
pub fn run<S: Write>(
    mut sink: S,
    mut ring: Consumer,
    header: &[u8],
    shared: &Shared,
    poll: Duration,
) {
    let mut digest = Crc32::new();
    digest.update(header);
    let mut buf = vec![0u8; ring.slot_len()];
    let mut last_tick = u64::MAX;
    let mut records = 0u64;
    loop {
        let done = shared.stop.load(Ordering::Acquire);
        let mut wrote = false;
        while ring.pop(&mut buf) {
            if shared.failed.load(Ordering::Relaxed) {
                shared.lost.fetch_add(1, Ordering::Relaxed);
                continue;
            }
            seal(&mut buf);
            match sink.write_all(&buf) {
                Ok(()) => {
                    digest.update(&buf);
                    last_tick = record_tick(&buf).unwrap_or(u64::MAX);
                    records += 1;
                    shared.written.fetch_add(1, Ordering::Relaxed);
                    wrote = true;
                }
                Err(e) => {
                    shared.fail(&e);
                    shared.lost.fetch_add(1, Ordering::Relaxed);
                }
            }
        }
        if wrote && !shared.failed.load(Ordering::Relaxed) {
            // Surfaces a full disk while the loop runs, not at the end.
            if let Err(e) = sink.flush() {
                shared.fail(&e);
            }
        }
        if done {
            if !shared.failed.load(Ordering::Relaxed) {
                let end = EndRecord {
                    records,
                    last_tick,
                    dropped: shared.dropped.load(Ordering::Relaxed),
                    digest: digest.finish(),
                };
                if let Err(e) = sink.write_all(&end.to_bytes()).and_then(|_| sink.flush()) {
                    shared.fail(&e);
                }
            }
            return;
        }
        std::thread::sleep(poll);
    }
}
