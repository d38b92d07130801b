//! Loop configuration (TOML): rates, limits, timeouts, real-time settings,
//! devices and the weight file. Every field has a documented default;
//! unknown keys are refused; validation errors name the key.

use serde::Deserialize;
use std::fmt;
use std::path::{Path, PathBuf};

/// A configuration that does not validate; `key` is the dotted TOML path.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfigError {
    /// Dotted key, e.g. `limits.vx_max`.
    pub key: String,
    /// What is wrong.
    pub message: String,
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.key, self.message)
    }
}

impl std::error::Error for ConfigError {}

/// Rates.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct Rates {
    /// Loop rate (Hz).
    pub loop_hz: f64,
    /// Run the policy every N-th tick (hold its command in between).
    pub policy_every: u32,
}

impl Default for Rates {
    fn default() -> Self {
        Self {
            loop_hz: 50.0,
            policy_every: 1,
        }
    }
}

/// Command limits (Go2 navigation defaults).
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct Limits {
    /// |vx| limit (m/s).
    pub vx_max: f32,
    /// |vy| limit (m/s).
    pub vy_max: f32,
    /// |wz| limit (rad/s).
    pub wz_max: f32,
    /// Linear acceleration limit per axis (m/s^2), also the stopping ramp.
    pub lin_acc_max: f32,
    /// Angular acceleration limit (rad/s^2), also the stopping ramp.
    pub ang_acc_max: f32,
    /// Goal counts as reached within this distance (m).
    pub goal_tolerance: f32,
    /// Largest plausible |body velocity| in a robot state (m/s); beyond it
    /// the state is rejected.
    pub state_speed_max: f32,
    /// Fewest known (non-NaN) cells, as a share of the grid, for a height
    /// map to count as fresh; a sparser map (and any all-unknown map)
    /// counts as a stale map.
    pub map_min_known: f32,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            vx_max: 1.0,
            vy_max: 1.0,
            wz_max: 1.0,
            lin_acc_max: 2.0,
            ang_acc_max: 4.0,
            goal_tolerance: 0.4,
            state_speed_max: 5.0,
            map_min_known: 0.1,
        }
    }
}

/// Staleness timeouts (s) of each input.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct Timeouts {
    /// Height map (elevation mapping runs at a few Hz).
    pub map_s: f64,
    /// Robot state.
    pub state_s: f64,
    /// Goal.
    pub goal_s: f64,
    /// How far a message's stamp may lie after the loop's clock at
    /// receipt (clock granularity between a device and the step); beyond
    /// it the message is rejected.
    pub future_tolerance_s: f64,
}

impl Default for Timeouts {
    fn default() -> Self {
        Self {
            map_s: 0.5,
            state_s: 0.1,
            goal_s: 5.0,
            future_tolerance_s: 0.005,
        }
    }
}

/// Real-time settings; each is attempted and reported, never silently
/// skipped.
#[derive(Debug, Clone, Deserialize, PartialEq, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Realtime {
    /// SCHED_FIFO priority (1..=99), 0 for none.
    pub fifo_priority: i32,
    /// Lock all memory (`mlockall`).
    pub lock_memory: bool,
    /// Pin the loop thread to this CPU.
    pub cpu: Option<usize>,
    /// Spin the last `spin_us` microseconds before each deadline instead of
    /// sleeping (0: sleep only). Costs CPU; helps where timer wake-ups are
    /// late.
    pub spin_us: u32,
}

/// Devices and files.
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct Io {
    /// The `.dfw` weight file.
    pub weights: Option<PathBuf>,
    /// Flight-recorder log file.
    pub log: Option<PathBuf>,
    /// Serial device of the low-level controller link.
    pub serial: Option<String>,
    /// Serial baud rate.
    pub baud: u32,
    /// CAN interface of the low-level controller link (`vcan0`, `can0`;
    /// `inproc` for the in-process test bus).
    pub can: Option<String>,
    /// Lateness bound of link frames (ms; 0: no lateness check).
    pub late_ms: f64,
    /// UDP address to receive height-map datagrams on (`0.0.0.0:7411`).
    pub map_udp: Option<String>,
    /// A file of height-map datagrams (a fixed map, instead of UDP).
    pub map_file: Option<PathBuf>,
    /// The grid_map layer holding the elevation.
    pub map_layer: String,
    /// Fewest known cells (fraction) for a transformed map to be
    /// delivered; below it the map is withheld (counted) and its watchdog
    /// ages.
    pub map_min_known: f32,
}

impl Default for Io {
    fn default() -> Self {
        Self {
            weights: None,
            log: None,
            serial: None,
            baud: 921_600,
            can: None,
            late_ms: 50.0,
            map_udp: None,
            map_file: None,
            map_layer: "elevation".into(),
            map_min_known: 0.2,
        }
    }
}

/// The navigation goal of a deployment run (odometry frame).
#[derive(Debug, Clone, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct GoalConfig {
    /// Goal position (m); none: no goal (the loop stays in Ready).
    pub position: Option<[f32; 2]>,
    /// Goal id.
    pub id: u32,
}

impl Default for GoalConfig {
    fn default() -> Self {
        Self {
            position: None,
            id: 1,
        }
    }
}

/// Operator levels of a deployment run.
#[derive(Debug, Clone, Deserialize, PartialEq, Default)]
#[serde(deny_unknown_fields, default)]
pub struct OperatorConfig {
    /// Enable motion from the start (otherwise the loop stays in Idle).
    pub enable: bool,
}

/// The whole configuration.
#[derive(Debug, Clone, Deserialize, PartialEq, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Rates.
    pub rates: Rates,
    /// Limits.
    pub limits: Limits,
    /// Timeouts.
    pub timeouts: Timeouts,
    /// Real-time settings.
    pub realtime: Realtime,
    /// Devices and files.
    pub io: Io,
    /// Goal.
    pub goal: GoalConfig,
    /// Operator.
    pub operator: OperatorConfig,
}

fn err(key: &str, message: impl Into<String>) -> ConfigError {
    ConfigError {
        key: key.into(),
        message: message.into(),
    }
}

/// The dotted key of the TOML line holding byte `at`: the enclosing
/// `[table]` and the key before `=` (for errors of the TOML decoder, which
/// give a byte span).
fn key_at(text: &str, at: usize) -> String {
    let before = &text[..at.min(text.len())];
    let line_start = before.rfind('\n').map_or(0, |i| i + 1);
    let line = text[line_start..].lines().next().unwrap_or("");
    let key = line.split('=').next().unwrap_or("").trim();
    let table = before[..line_start]
        .lines()
        .rev()
        .map(str::trim)
        .find(|l| l.starts_with('['))
        .map(|l| l.trim_matches(|c| c == '[' || c == ']').trim());
    match (table, key.is_empty() || key.starts_with('[')) {
        (_, true) => line
            .trim()
            .trim_matches(|c| c == '[' || c == ']')
            .to_string(),
        (Some(t), false) => format!("{t}.{key}"),
        (None, false) => key.to_string(),
    }
}

impl Config {
    /// Parses and validates TOML text.
    pub fn from_toml(text: &str) -> Result<Self, ConfigError> {
        let cfg: Config = toml::from_str(text).map_err(|e| {
            let key = e
                .span()
                .map_or_else(|| "config".to_string(), |s| key_at(text, s.start));
            err(&key, e.message().to_string())
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Reads and validates a file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path)
            .map_err(|e| err(&path.display().to_string(), e.to_string()))?;
        Self::from_toml(&text)
    }

    /// Checks every value; the error names the first bad key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let r = &self.rates;
        if !(r.loop_hz.is_finite() && r.loop_hz > 0.0 && r.loop_hz <= 2000.0) {
            return Err(err(
                "rates.loop_hz",
                format!("must be in (0, 2000], got {}", r.loop_hz),
            ));
        }
        if r.policy_every == 0 {
            return Err(err("rates.policy_every", "must be >= 1"));
        }
        let l = &self.limits;
        for (k, v) in [
            ("limits.vx_max", l.vx_max),
            ("limits.vy_max", l.vy_max),
            ("limits.wz_max", l.wz_max),
            ("limits.lin_acc_max", l.lin_acc_max),
            ("limits.ang_acc_max", l.ang_acc_max),
            ("limits.goal_tolerance", l.goal_tolerance),
            ("limits.state_speed_max", l.state_speed_max),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(err(k, format!("must be finite and > 0, got {v}")));
            }
        }
        let mk = l.map_min_known;
        if !(mk.is_finite() && (0.01..=1.0).contains(&mk)) {
            return Err(err(
                "limits.map_min_known",
                format!("must be in [0.01, 1], got {mk}"),
            ));
        }
        let t = &self.timeouts;
        for (k, v) in [
            ("timeouts.map_s", t.map_s),
            ("timeouts.state_s", t.state_s),
            ("timeouts.goal_s", t.goal_s),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(err(k, format!("must be finite and > 0, got {v}")));
            }
        }
        let tol = t.future_tolerance_s;
        if !(tol.is_finite() && (0.0..=0.1).contains(&tol)) {
            return Err(err(
                "timeouts.future_tolerance_s",
                format!("must be in [0, 0.1], got {tol}"),
            ));
        }
        if !(self.io.late_ms.is_finite() && self.io.late_ms >= 0.0) {
            return Err(err("io.late_ms", "must be finite and >= 0"));
        }
        if self.io.baud == 0 {
            return Err(err("io.baud", "must be > 0"));
        }
        if !(0.0..=1.0).contains(&self.io.map_min_known) {
            return Err(err("io.map_min_known", "must be in [0, 1]"));
        }
        if self
            .goal
            .position
            .is_some_and(|p| !p.iter().all(|v| v.is_finite()))
        {
            return Err(err("goal.position", "must be finite"));
        }
        if !(0..=99).contains(&self.realtime.fifo_priority) {
            return Err(err("realtime.fifo_priority", "must be 0 (off) or 1..=99"));
        }
        if self.realtime.spin_us as u64 * 1000 >= self.period_ns() {
            return Err(err(
                "realtime.spin_us",
                "must be shorter than the loop period",
            ));
        }
        Ok(())
    }

    /// The loop period (ns).
    pub fn period_ns(&self) -> u64 {
        (1e9 / self.rates.loop_hz).round() as u64
    }

    /// Upper bound of the stopping ramp (s): the time to bring the largest
    /// allowed command to zero at the acceleration limits.
    pub fn stop_time_bound_s(&self) -> f64 {
        let l = &self.limits;
        let lin = (l.vx_max.max(l.vy_max) / l.lin_acc_max) as f64;
        let ang = (l.wz_max / l.ang_acc_max) as f64;
        lin.max(ang) + 1.0 / self.rates.loop_hz
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid() {
        let c = Config::from_toml("").unwrap();
        assert_eq!(c.rates.loop_hz, 50.0);
        assert_eq!(c.period_ns(), 20_000_000);
        assert!((c.stop_time_bound_s() - 0.52).abs() < 1e-9);
    }

    #[test]
    fn errors_name_the_key() {
        let e = Config::from_toml("[limits]\nvx_max = -1.0\n").unwrap_err();
        assert_eq!(e.key, "limits.vx_max");
        let e = Config::from_toml("[rates]\npolicy_every = 0\n").unwrap_err();
        assert_eq!(e.key, "rates.policy_every");
        let e = Config::from_toml("[timeouts]\nmap_s = 0.0\n").unwrap_err();
        assert_eq!(e.key, "timeouts.map_s");
        let e = Config::from_toml("[realtime]\nfifo_priority = 120\n").unwrap_err();
        assert_eq!(e.key, "realtime.fifo_priority");
    }

    #[test]
    fn type_errors_name_the_key() {
        let e = Config::from_toml("[rates]\nloop_hz = 50.0\n[limits]\nvx_max = \"fast\"\n")
            .unwrap_err();
        assert_eq!(e.key, "limits.vx_max", "{e}");
        let e = Config::from_toml("[realtime]\ncpu = -1\n").unwrap_err();
        assert_eq!(e.key, "realtime.cpu", "{e}");
    }

    #[test]
    fn unknown_keys_are_refused() {
        let e = Config::from_toml("[limits]\nvx_maxx = 1.0\n").unwrap_err();
        assert!(e.message.contains("vx_maxx"), "{e}");
        let e = Config::from_toml("[rate]\nloop_hz = 1.0\n").unwrap_err();
        assert!(e.message.contains("rate"), "{e}");
    }

    #[test]
    fn full_file_parses() {
        let c = Config::from_toml(
            r#"
            [rates]
            loop_hz = 100.0
            policy_every = 2
            [limits]
            vx_max = 0.8
            [timeouts]
            state_s = 0.05
            [realtime]
            fifo_priority = 80
            lock_memory = true
            cpu = 1
            [io]
            weights = "weights/go2.dfw"
            serial = "/dev/ttyUSB0"
            "#,
        )
        .unwrap();
        assert_eq!(c.rates.policy_every, 2);
        assert_eq!(c.limits.vx_max, 0.8);
        assert_eq!(c.limits.vy_max, 1.0);
        assert_eq!(c.realtime.cpu, Some(1));
        assert_eq!(c.io.serial.as_deref(), Some("/dev/ttyUSB0"));
    }
}

#[cfg(test)]
mod deploy_examples {
    use super::Config;

    #[test]
    fn the_shipped_deployment_examples_parse() {
        for f in ["nuc-x86_64.toml", "jetson-aarch64.toml"] {
            let p = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
                .join("../../deploy")
                .join(f);
            let c = Config::load(&p).unwrap_or_else(|e| panic!("{f}: {e}"));
            assert!(c.io.serial.is_some() && c.io.map_udp.is_some() && c.operator.enable);
        }
    }
}
