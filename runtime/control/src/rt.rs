//! The fixed-rate loop: sleeps to absolute deadlines on CLOCK_MONOTONIC
//! (`clock_nanosleep` with `TIMER_ABSTIME`, never relative sleeps), counts
//! deadline misses and overruns, records every wake-up error; and the
//! real-time settings (SCHED_FIFO, `mlockall`, CPU pinning), each attempted
//! only when asked and reported with the OS's answer.

use crate::config::Realtime;
use std::fmt;

/// Monotonic time (ns) from CLOCK_MONOTONIC.
pub fn monotonic_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: valid pointer to a timespec on this frame.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

/// Sleeps until the absolute monotonic time `deadline_ns` (retries on
/// signals).
pub fn sleep_until(deadline_ns: u64) {
    let ts = libc::timespec {
        tv_sec: (deadline_ns / 1_000_000_000) as libc::time_t,
        tv_nsec: (deadline_ns % 1_000_000_000) as libc::c_long,
    };
    loop {
        // SAFETY: valid timespec; no remaining-time pointer with TIMER_ABSTIME.
        let r = unsafe {
            libc::clock_nanosleep(
                libc::CLOCK_MONOTONIC,
                libc::TIMER_ABSTIME,
                &ts,
                std::ptr::null_mut(),
            )
        };
        if r != libc::EINTR {
            return;
        }
    }
}

/// What each real-time setting did.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RtReport {
    /// SCHED_FIFO at the priority, or why not.
    pub fifo: Setting,
    /// `mlockall(MCL_CURRENT | MCL_FUTURE)`, or why not.
    pub lock_memory: Setting,
    /// Pinned to the CPU, or why not.
    pub affinity: Setting,
}

/// The outcome of one setting.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum Setting {
    /// Not requested by the configuration.
    NotRequested,
    /// Applied.
    Applied(String),
    /// The OS refused (its error text).
    Refused(String),
}

impl fmt::Display for Setting {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::NotRequested => write!(f, "not requested"),
            Self::Applied(s) => write!(f, "applied ({s})"),
            Self::Refused(s) => write!(f, "REFUSED by the OS: {s}"),
        }
    }
}

impl fmt::Display for RtReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "SCHED_FIFO: {}; mlockall: {}; CPU pinning: {}",
            self.fifo, self.lock_memory, self.affinity
        )
    }
}

fn os_error() -> String {
    std::io::Error::last_os_error().to_string()
}

/// Applies the requested settings to the calling thread (and process, for
/// `mlockall`).
pub fn apply_realtime(cfg: &Realtime) -> RtReport {
    let fifo = if cfg.fifo_priority > 0 {
        let p = libc::sched_param {
            sched_priority: cfg.fifo_priority,
        };
        // SAFETY: plain syscall on the calling thread with a valid param.
        if unsafe { libc::pthread_setschedparam(libc::pthread_self(), libc::SCHED_FIFO, &p) } == 0 {
            Setting::Applied(format!("priority {}", cfg.fifo_priority))
        } else {
            Setting::Refused(os_error())
        }
    } else {
        Setting::NotRequested
    };
    let lock_memory = if cfg.lock_memory {
        // SAFETY: plain syscall.
        if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } == 0 {
            Setting::Applied("current and future pages".into())
        } else {
            Setting::Refused(os_error())
        }
    } else {
        Setting::NotRequested
    };
    let affinity = match cfg.cpu {
        Some(cpu) => {
            // SAFETY: a zeroed cpu_set_t owned by this frame.
            let ok = unsafe {
                let mut set: libc::cpu_set_t = std::mem::zeroed();
                libc::CPU_SET(cpu, &mut set);
                libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) == 0
            };
            if ok {
                Setting::Applied(format!("CPU {cpu}"))
            } else {
                Setting::Refused(os_error())
            }
        }
        None => Setting::NotRequested,
    };
    RtReport {
        fifo,
        lock_memory,
        affinity,
    }
}

/// Deadline accounting of a run.
#[derive(Clone, Debug, Default)]
pub struct LoopStats {
    /// Ticks run.
    pub ticks: u64,
    /// Steps whose work ended after the next deadline.
    pub overruns: u64,
    /// Deadlines skipped because of overruns.
    pub missed_deadlines: u64,
    /// Largest overrun past the next deadline (ns).
    pub worst_overrun_ns: u64,
    /// Wake-up errors (actual wake minus deadline, ns), preallocated.
    pub wake_errors_ns: Vec<i64>,
}

impl LoopStats {
    /// Stats with room for `ticks` wake-up errors (allocated here, once).
    pub fn with_capacity(ticks: usize) -> Self {
        Self {
            wake_errors_ns: Vec::with_capacity(ticks),
            ..Self::default()
        }
    }

    /// `(p50, p99, p99.9, max)` of the wake-up errors (ns).
    pub fn percentiles(&self) -> Option<(i64, i64, i64, i64)> {
        let mut v = self.wake_errors_ns.clone();
        if v.is_empty() {
            return None;
        }
        v.sort_unstable();
        let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
        Some((at(0.5), at(0.99), at(0.999), *v.last().expect("non-empty")))
    }
}

/// Sleeps until `deadline_ns - spin_ns`, then spins on the clock until the
/// deadline: trades CPU time for a smaller wake-up error where the OS's
/// timer wake-ups are late (virtual machines).
pub fn wait_until(deadline_ns: u64, spin_ns: u64) {
    if spin_ns == 0 {
        sleep_until(deadline_ns);
        return;
    }
    sleep_until(deadline_ns.saturating_sub(spin_ns));
    while monotonic_ns() < deadline_ns {
        std::hint::spin_loop();
    }
}

/// Runs `body(tick, deadline_ns, wake_error_ns)` every `period_ns` on
/// absolute deadlines until it returns false or `max_ticks` ran. A step
/// that overruns the next deadline is counted, and the deadlines it ate
/// are skipped (counted as missed) rather than run late in a burst.
/// `spin_ns` > 0 spins the last part of each wait ([`wait_until`]).
pub fn run_fixed_rate(
    period_ns: u64,
    spin_ns: u64,
    max_ticks: u64,
    stats: &mut LoopStats,
    mut body: impl FnMut(u64, u64, i64) -> bool,
) {
    run_fixed_rate_with_stats(period_ns, spin_ns, max_ticks, stats, |t, d, w, _| {
        body(t, d, w)
    })
}

/// [`run_fixed_rate`] whose body also sees the accounting so far.
pub fn run_fixed_rate_with_stats(
    period_ns: u64,
    spin_ns: u64,
    max_ticks: u64,
    stats: &mut LoopStats,
    mut body: impl FnMut(u64, u64, i64, &LoopStats) -> bool,
) {
    let mut deadline = monotonic_ns() + period_ns;
    for tick in 0..max_ticks {
        wait_until(deadline, spin_ns);
        let woke = monotonic_ns();
        let wake_error = woke as i64 - deadline as i64;
        if stats.wake_errors_ns.len() < stats.wake_errors_ns.capacity() {
            stats.wake_errors_ns.push(wake_error);
        }
        let go_on = body(tick, deadline, wake_error, stats);
        stats.ticks += 1;
        let end = monotonic_ns();
        let next = deadline + period_ns;
        if end > next {
            stats.overruns += 1;
            stats.worst_overrun_ns = stats.worst_overrun_ns.max(end - next);
            let skipped = (end - next) / period_ns + 1;
            stats.missed_deadlines += skipped;
            deadline = next + skipped * period_ns;
        } else {
            deadline = next;
        }
        if !go_on {
            break;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn overruns_are_counted_and_skipped() {
        let mut stats = LoopStats::with_capacity(10);
        let period = 2_000_000;
        run_fixed_rate(period, 0, 4, &mut stats, |tick, _, _| {
            if tick == 1 {
                std::thread::sleep(std::time::Duration::from_nanos(3 * period));
            }
            true
        });
        assert_eq!(stats.ticks, 4);
        assert_eq!(stats.wake_errors_ns.len(), 4);
        // Lower bounds only: the sleep guarantees one overrun of at least
        // two periods, and a shared machine may stall other ticks too.
        assert!(stats.overruns >= 1, "{stats:?}");
        assert!(stats.missed_deadlines >= 2, "{stats:?}");
        assert!(stats.worst_overrun_ns >= 2 * period, "{stats:?}");
    }

    #[test]
    fn settings_not_requested_are_reported_so() {
        let r = apply_realtime(&Realtime::default());
        assert_eq!(r.fifo, Setting::NotRequested);
        assert_eq!(r.lock_memory, Setting::NotRequested);
        assert_eq!(r.affinity, Setting::NotRequested);
    }
}
