//! Staleness of one input stream: the time since its last accepted message
//! on the loop's clock, against a timeout. Staleness is a property of the
//! input, asked every step.

/// Watchdog of one input.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Watchdog {
    timeout_ns: u64,
    last_ns: Option<u64>,
}

impl Watchdog {
    /// A watchdog that has seen nothing yet (stale).
    pub fn new(timeout_ns: u64) -> Self {
        Self {
            timeout_ns,
            last_ns: None,
        }
    }

    /// The timeout (ns).
    pub fn timeout_ns(&self) -> u64 {
        self.timeout_ns
    }

    /// Records an accepted message that counts from `stamp_ns` on the
    /// loop's clock (the controller passes `min(stamp, receipt)`, never a
    /// time later than the receipt). An older time than the newest seen
    /// does not move it back.
    pub fn feed(&mut self, stamp_ns: u64) {
        self.last_ns = Some(self.last_ns.map_or(stamp_ns, |l| l.max(stamp_ns)));
    }

    /// True when nothing arrived within the timeout before `now_ns` (or
    /// nothing ever arrived).
    pub fn is_stale(&self, now_ns: u64) -> bool {
        match self.last_ns {
            None => true,
            Some(t) => now_ns.saturating_sub(t) > self.timeout_ns,
        }
    }

    /// Age of the last message at `now_ns`, if any.
    pub fn age_ns(&self, now_ns: u64) -> Option<u64> {
        self.last_ns.map(|t| now_ns.saturating_sub(t))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stale_until_fed_then_after_timeout() {
        let mut w = Watchdog::new(100);
        assert!(w.is_stale(0));
        w.feed(50);
        assert!(!w.is_stale(50));
        assert!(!w.is_stale(150));
        assert!(w.is_stale(151));
        assert_eq!(w.age_ns(151), Some(101));
        w.feed(10); // an older stamp does not refresh it
        assert!(w.is_stale(151));
    }
}
