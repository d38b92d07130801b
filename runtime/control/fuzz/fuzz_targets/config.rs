//! Fuzz target: arbitrary bytes as the loop configuration (TOML). Parsing
//! and validation must return, never panic; an accepted configuration is
//! within every range, and its stop bounds are finite and within the
//! ceilings `Config` states.
//! Run: `cd runtime/control/fuzz && cargo +nightly fuzz run config`.
#![no_main]

use dreamflow_control::config::{Config, RANGES};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    if let Ok(c) = Config::from_toml(text) {
        c.validate().expect("an accepted configuration validates");
        for r in RANGES {
            if let Some(v) = c.numeric(r.key) {
                assert!(v.is_finite(), "{}", r.key);
            }
        }
        let stop = c.stop_time_bound_s();
        assert!(stop.is_finite() && stop <= 4.1 + 1e-6, "{stop}");
        assert!(c.stop_ticks_bound() <= 4 * 2000 + 2);
        assert!(c.silence_stop_bound_s() <= 5.2 + 1e-6);
        assert!(c.period_ns() > 0);
    }
});
