//! # dreamflow-bench
//!
//! Shared pieces of the benchmarks: latency statistics, CPU pinning, the
//! weights and bytes a tick reads, the section writer for `docs/benchmarks.md`,
//! machine probes ([`probes`]), the per-sample interrupt counters
//! ([`disturbances`]) and the latency picture ([`svg`]).
//! Benchmarks time; tests count.

pub mod disturbances;
pub mod probes;
pub mod svg;

use dreamflow_core::kernels::Weights;
use dreamflow_core::{NetworkId, Policy};
use std::time::Duration;

/// Latency statistics over a set of samples.
#[derive(Clone, Copy, Debug)]
pub struct Stats {
    /// Number of samples.
    pub n: usize,
    /// Median.
    pub median: Duration,
    /// 99th percentile.
    pub p99: Duration,
    /// 99.9th percentile.
    pub p999: Duration,
    /// Maximum.
    pub max: Duration,
    /// Mean.
    pub mean: Duration,
}

impl Stats {
    /// Statistics of `samples` (sorted in place).
    pub fn of(samples: &mut [Duration]) -> Self {
        assert!(!samples.is_empty());
        samples.sort_unstable();
        let n = samples.len();
        let at = |q: f64| samples[((n as f64 - 1.0) * q).round() as usize];
        let total: Duration = samples.iter().sum();
        Self {
            n,
            median: at(0.5),
            p99: at(0.99),
            p999: at(0.999),
            max: samples[n - 1],
            mean: total / n as u32,
        }
    }
}

/// Microseconds with two decimals.
pub fn us(d: Duration) -> String {
    format!("{:.2}", d.as_secs_f64() * 1e6)
}

/// Pins the calling thread to one CPU; returns a description of what
/// happened (pinning may be refused in containers).
pub fn pin_to_cpu(cpu: usize) -> String {
    // SAFETY: plain libc calls on a zeroed cpu_set_t owned by this frame.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0 {
            format!("pinned to CPU {cpu}")
        } else {
            format!("not pinned ({})", std::io::Error::last_os_error())
        }
    }
}

/// Replaces (or appends) the section between `<!-- BEGIN name -->` and
/// `<!-- END name -->` of a markdown file.
pub fn write_section(path: &std::path::Path, name: &str, body: &str) -> std::io::Result<()> {
    let begin = format!("<!-- BEGIN {name} -->");
    let end = format!("<!-- END {name} -->");
    let old = std::fs::read_to_string(path).unwrap_or_else(|_| "# Benchmarks\n".into());
    let block = format!("{begin}\n{body}\n{end}");
    let new = match (old.find(&begin), old.find(&end)) {
        (Some(a), Some(b)) if b > a => format!("{}{}{}", &old[..a], block, &old[b + end.len()..]),
        _ => format!("{}\n{}\n", old.trim_end(), block),
    };
    std::fs::write(path, new)
}

/// Size in KiB of the level-2 cache of `cpu` (Linux sysfs,
/// `/sys/devices/system/cpu/cpuN/cache/index*/`), or `None` where it is not
/// listed.
pub fn l2_kib(cpu: usize) -> Option<usize> {
    let dir = std::path::PathBuf::from(format!("/sys/devices/system/cpu/cpu{cpu}/cache"));
    std::fs::read_dir(dir).ok()?.flatten().find_map(|e| {
        let read = |f: &str| std::fs::read_to_string(e.path().join(f)).ok();
        let level = read("level")?;
        let kind = read("type")?;
        if level.trim() != "2" || kind.trim() == "Instruction" {
            return None;
        }
        read("size")?.trim().strip_suffix('K')?.parse().ok()
    })
}

/// A short description of the CPU (model name from /proc/cpuinfo).
pub fn cpu_model() -> String {
    std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|s| s.trim().to_string())
        })
        .unwrap_or_else(|| std::env::consts::ARCH.to_string())
}

/// Bytes of weights one tick reads: every layer once, the CFM's K times,
/// except the context columns of the CFM's first layer, which the tick
/// multiplies once (`W_c c` before the Euler steps, `Policy::predict`).
/// The tau columns count K times (as the `W_tau` column or, packed, the
/// tau table's row of the same size).
pub fn weight_bytes_per_tick(p: &Policy<'_>) -> u64 {
    weights_per_tick(p, true)
}

/// Multiply-adds one tick executes: one per weight read
/// ([`weight_bytes_per_tick`] in weights, not bytes). Fewer than
/// `ModelConfig::macs_per_tick`, which counts the CFM's first layer whole
/// on every step.
pub fn macs_per_tick(p: &Policy<'_>) -> u64 {
    weights_per_tick(p, false)
}

/// Weights (or their bytes) one tick reads.
fn weights_per_tick(p: &Policy<'_>, bytes: bool) -> u64 {
    let k = p.config().cfm_steps as u64;
    let cd = p.config().context_dim as u64;
    let mut total = 0u64;
    for id in NetworkId::ALL {
        for (i, l) in p.network(id).layers.iter().enumerate() {
            let (r, c) = l.weights.shape();
            let (r, c) = (r as u64, c as u64);
            let size = match (bytes, &l.weights) {
                (false, _) => 1,
                (true, Weights::F32(_)) => 4,
                (true, Weights::F16(_)) => 2,
                (true, Weights::I8 { .. }) => 1,
            };
            total += size
                * r
                * match (id, i) {
                    (NetworkId::Cfm, 0) => (c - cd) * k + cd,
                    (NetworkId::Cfm, _) => c * k,
                    _ => c,
                };
        }
    }
    total
}
