//! What interrupted a timed sample: per-thread counts of the interrupts the
//! kernel took on this thread's CPU while it ran (local timer, IPIs,
//! device IRQs, IRQ work) and of its context switches, read before and
//! after each sample, so the benchmarks can report the latency tail of
//! undisturbed samples beside the tail of all of them.
//!
//! The counters are Linux perf events on the kernel's tracepoints
//! (`irq_vectors:*_entry`, `irq:irq_handler_entry`) and the software
//! context-switch event, opened for the calling thread only, in one group
//! read by one `read(2)`. Opening tracepoints needs root or
//! `perf_event_paranoid <= -1` and a mounted tracefs; where that fails,
//! [`Disturbances::open`] says why and the benchmarks report all samples
//! only. What no guest can see is not counted: a hypervisor that
//! deschedules the virtual CPU leaves no event here.

use std::fs;
use std::io;

/// The tracepoints counted, where the running kernel has them.
const TRACEPOINTS: [&str; 8] = [
    "irq_vectors/local_timer_entry",
    "irq_vectors/call_function_entry",
    "irq_vectors/call_function_single_entry",
    "irq_vectors/reschedule_entry",
    "irq_vectors/irq_work_entry",
    "irq_vectors/x86_platform_ipi_entry",
    "irq_vectors/thermal_apic_entry",
    "irq/irq_handler_entry",
];

const PERF_TYPE_SOFTWARE: u32 = 1;
const PERF_TYPE_TRACEPOINT: u32 = 2;
const PERF_COUNT_SW_CONTEXT_SWITCHES: u64 = 3;
const PERF_FORMAT_GROUP: u64 = 1 << 3;
const PERF_FLAG_FD_CLOEXEC: libc::c_ulong = 8;

/// `struct perf_event_attr` up to `config1` (`PERF_ATTR_SIZE_VER0`, 64
/// bytes): the kernel accepts this size and zero-extends the rest.
#[repr(C)]
#[derive(Default)]
struct PerfEventAttr {
    type_: u32,
    size: u32,
    config: u64,
    sample_period: u64,
    sample_type: u64,
    read_format: u64,
    /// Bit field: disabled (0), inherit (1), ..., exclude_user (4), ...
    flags: u64,
    wakeup_events: u32,
    bp_type: u32,
    config1: u64,
}

/// A group of per-thread counters of what can interrupt a sample.
pub struct Disturbances {
    fds: Vec<libc::c_int>,
    names: Vec<String>,
    buf: Vec<u64>,
}

impl Disturbances {
    /// Opens the counters for the calling thread (all of them that this
    /// kernel has and lets this process open). Fails when not one
    /// tracepoint can be opened.
    pub fn open() -> Result<Self, String> {
        let mut d = Self {
            fds: Vec::new(),
            names: Vec::new(),
            buf: Vec::new(),
        };
        let mut last_err = String::from("no tracefs found");
        for tp in TRACEPOINTS {
            let Some(id) = tracepoint_id(tp) else {
                continue;
            };
            match d.add(PERF_TYPE_TRACEPOINT, id) {
                Ok(()) => d.names.push(tp.replace('/', ":")),
                Err(e) => last_err = format!("perf_event_open({tp}): {e}"),
            }
        }
        if d.fds.is_empty() {
            return Err(last_err);
        }
        if d.add(PERF_TYPE_SOFTWARE, PERF_COUNT_SW_CONTEXT_SWITCHES)
            .is_ok()
        {
            d.names.push("context-switches".into());
        }
        d.buf = vec![0; 1 + d.fds.len()];
        Ok(d)
    }

    /// [`Self::open`], and one sentence for a benchmark's report saying
    /// what "undisturbed" means in it (the counters), or why it is not
    /// measured.
    pub fn open_described() -> (Option<Self>, String) {
        match Self::open() {
            Ok(d) => {
                let text = format!(
                    "Undisturbed: the samples during which none of these per-thread counters moved: {}.",
                    d.names().join(", ")
                );
                (Some(d), text)
            }
            Err(e) => (
                None,
                format!("Undisturbed: not measured (the counters could not be opened: {e})."),
            ),
        }
    }

    fn add(&mut self, type_: u32, config: u64) -> io::Result<()> {
        let attr = PerfEventAttr {
            type_,
            size: std::mem::size_of::<PerfEventAttr>() as u32,
            config,
            read_format: PERF_FORMAT_GROUP,
            ..Default::default()
        };
        let group = self.fds.first().copied().unwrap_or(-1);
        // SAFETY: perf_event_open reads `attr` (a valid, initialised
        // struct of the size it is told) and returns a new fd or -1.
        let fd = unsafe {
            libc::syscall(
                libc::SYS_perf_event_open,
                &attr as *const PerfEventAttr,
                0 as libc::pid_t,
                -1 as libc::c_int,
                group,
                PERF_FLAG_FD_CLOEXEC,
            )
        };
        if fd < 0 {
            return Err(io::Error::last_os_error());
        }
        self.fds.push(fd as libc::c_int);
        Ok(())
    }

    /// What is counted, e.g. `irq_vectors:local_timer_entry`.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// The sum of all counters so far (one `read(2)`); a sample is
    /// undisturbed when this is the same before and after it.
    pub fn total(&mut self) -> u64 {
        let bytes = self.buf.len() * 8;
        // SAFETY: reads at most `bytes` into the owned buffer of that size.
        let n = unsafe { libc::read(self.fds[0], self.buf.as_mut_ptr().cast(), bytes) };
        if n < 8 {
            return 0;
        }
        let nr = (self.buf[0] as usize).min(self.buf.len() - 1);
        self.buf[1..=nr].iter().sum()
    }
}

impl Drop for Disturbances {
    fn drop(&mut self) {
        for &fd in self.fds.iter().rev() {
            // SAFETY: closes fds this value opened and owns.
            unsafe { libc::close(fd) };
        }
    }
}

/// The numeric id of a tracepoint (`system/name`) from tracefs.
fn tracepoint_id(tp: &str) -> Option<u64> {
    [
        "/sys/kernel/tracing/events",
        "/sys/kernel/debug/tracing/events",
    ]
    .iter()
    .find_map(|root| fs::read_to_string(format!("{root}/{tp}/id")).ok())
    .and_then(|s| s.trim().parse().ok())
}

/// Timed samples split by whether anything was counted while they ran.
#[derive(Default, Clone)]
pub struct SplitSamples {
    /// Every sample.
    pub all: Vec<std::time::Duration>,
    /// The samples during which no interrupt or context switch was counted
    /// (equal to `all` where the counters could not be opened: see
    /// [`Self::quiet_stats`]).
    pub quiet: Vec<std::time::Duration>,
}

impl SplitSamples {
    /// Records one sample; `disturbed` says whether a counter moved.
    pub fn push(&mut self, d: std::time::Duration, disturbed: bool) {
        self.all.push(d);
        if !disturbed {
            self.quiet.push(d);
        }
    }

    /// Samples during which something was counted.
    pub fn disturbed(&self) -> usize {
        self.all.len() - self.quiet.len()
    }

    /// Statistics of the undisturbed samples and the disturbed count, when
    /// the counters ran (`counted`) and left any sample undisturbed; `None`
    /// otherwise, so no tail of all samples is reported as undisturbed.
    pub fn quiet_stats(&mut self, counted: bool) -> Option<(crate::Stats, usize)> {
        let disturbed = self.disturbed();
        (counted && !self.quiet.is_empty()).then(|| (crate::Stats::of(&mut self.quiet), disturbed))
    }
}

/// Times `f` once; the flag says whether any counter of `d` moved while it
/// ran (always false without counters). The counter reads are outside the
/// timed span.
pub fn time_sample<R>(
    d: &mut Option<Disturbances>,
    f: impl FnOnce() -> R,
) -> (std::time::Duration, bool) {
    let before = d.as_mut().map_or(0, Disturbances::total);
    let t0 = std::time::Instant::now();
    std::hint::black_box(f());
    let dt = t0.elapsed();
    let after = d.as_mut().map_or(0, Disturbances::total);
    (dt, after != before)
}
