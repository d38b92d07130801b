//! Scenario files: a height image plus a YAML file, in the style of ROS
//! map_server, so anyone can add a map. The format is specified in
//! `docs/simulator.md` ("Scenario files"); in short:
//!
//! ```yaml
//! image: maze.png            # relative to this file; PNG (8/16-bit) or PGM (P5)
//! resolution: 0.1            # m per pixel (0.01 to 1)
//! origin: [0.0, 0.0, 0.0]    # world x, y (m) of the lower-left pixel's corner; yaw must be 0
//! height_scale: 1.0          # m between pixel value 0 and full scale (255, 65535 or the PGM maxval)
//! height_offset: 0.0         # height (m) of pixel value 0
//! negate: 0                  # 1: read value v as full-scale - v
//! # or a ROS map_server occupancy image: mode trinary, scale or raw (see MapMode),
//! # occupied_thresh / free_thresh; occupied cells at height_offset + height_scale
//! name: maze-easy            # optional; default: the file's stem
//! start: [1.0, 1.0, 1.5708]  # optional x, y (m), yaw (rad); both start and goal or neither
//! goal: [1.0, 5.5]           # optional x, y (m)
//! time_limit: 20.0           # optional episode settings (defaults that explicit values override)
//! success_radius: 0.4
//! robot: {tau_lin: 0.15, max_speed: [1.5, 1.0, 2.0]}  # optional robot constants
//! ```
//!
//! Decoding never panics on bad bytes: every failure is a [`MapFileError`]
//! (fuzzed by `tools/sim/fuzz`).

use crate::episode::{limits, ConfigError, EpisodeSettings, Limit, RobotSettings};
use crate::world::World;
use dreamflow_common::files::{self, FileError};
use serde::Deserialize;
use std::fmt;
use std::path::{Path, PathBuf};

/// Largest accepted image side (pixels): bounds the memory a file can ask for.
pub const MAX_SIDE: u32 = 4096;

/// Largest accepted pixel count (a 2048 x 2048 image): bounds the planner's
/// work on a loaded world.
pub const MAX_PIXELS: u64 = 1 << 22;

/// Largest accepted `|origin|` per axis (m).
pub const MAX_ORIGIN: f32 = 1000.0;

/// Largest accepted `|height_scale|` and `|height_offset|` (m): every
/// height stays finite.
pub const MAX_HEIGHT: f32 = 100.0;

/// Everything that can be wrong with a scenario file.
#[derive(Debug)]
pub enum MapFileError {
    /// A file could not be read or written.
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The YAML does not parse or has unknown, missing or mistyped keys.
    Yaml(String),
    /// A key has a value outside its domain.
    Field {
        /// The key.
        key: &'static str,
        /// What is wrong.
        reason: String,
    },
    /// The image is not a supported PNG or PGM.
    Image(ImageError),
    /// Start or goal is unusable (outside, in an obstacle, or unconnected).
    Placement(String),
    /// An explicit setting laid over the file's (a command-line or Python
    /// value) is out of range.
    Setting(ConfigError),
}

/// How the image's values become heights.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub enum MapMode {
    /// No `mode` key: the values are heights,
    /// `height_offset + height_scale * v / full_scale` (`negate`: read
    /// `full_scale - v`).
    #[default]
    Height,
    /// map_server's `trinary`: with the occupancy `p = (full - v) / full`
    /// (`negate`: `v / full`), a cell is occupied when `p > occupied`,
    /// free when `p < free`, unknown otherwise.
    Trinary {
        /// `occupied_thresh`.
        occupied: f32,
        /// `free_thresh`.
        free: f32,
    },
    /// map_server's `scale`: as trinary, but a cell between the thresholds
    /// gets the height in proportion, `(p - free) / (occupied - free)` of
    /// the way from free to occupied; a pixel that is not fully opaque is
    /// unknown.
    Scale {
        /// `occupied_thresh`.
        occupied: f32,
        /// `free_thresh`.
        free: f32,
    },
    /// map_server's `raw`: an 8-bit value `v` of 0 to 100 is the
    /// occupancy in percent (the height `v / 100` of the way from free to
    /// occupied); above 100 it is unknown. Needs an 8-bit image and
    /// `negate: 0`.
    Raw,
}

/// What a pixel is in an occupancy mode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Occupancy {
    /// Free: at `height_offset`.
    Free,
    /// Occupied: at `height_offset + height_scale`.
    Occupied,
    /// Unknown: not traversable, at `height_offset + height_scale` like an
    /// occupied cell.
    Unknown,
    /// Between (scale and raw modes): this fraction of the way from free
    /// to occupied.
    Partial(f64),
}

impl MapMode {
    /// The occupancy of value `v` of an image with full scale `full`
    /// (`opaque`: its alpha, if any, is full), map_server's way; None for
    /// heights. `p = (full - v) / full`, or `v / full` with `negate`.
    pub fn occupancy(&self, v: u16, full: u16, negate: bool, opaque: bool) -> Option<Occupancy> {
        let (v, full) = (v as f64, full as f64);
        let p = if negate { v / full } else { (full - v) / full };
        Some(match *self {
            Self::Height => return None,
            Self::Trinary { occupied, free } => {
                if p > occupied as f64 {
                    Occupancy::Occupied
                } else if p < free as f64 {
                    Occupancy::Free
                } else {
                    Occupancy::Unknown
                }
            }
            Self::Scale { occupied, free } => {
                let (occupied, free) = (occupied as f64, free as f64);
                if !opaque {
                    Occupancy::Unknown
                } else if p > occupied {
                    Occupancy::Occupied
                } else if p < free {
                    Occupancy::Free
                } else {
                    Occupancy::Partial((p - free) / (occupied - free))
                }
            }
            Self::Raw => match v {
                0.0 => Occupancy::Free,
                100.0 => Occupancy::Occupied,
                v if v < 100.0 => Occupancy::Partial(v / 100.0),
                _ => Occupancy::Unknown,
            },
        })
    }

    /// The `mode` key's value (None for heights).
    pub fn name(&self) -> Option<&'static str> {
        match self {
            Self::Height => None,
            Self::Trinary { .. } => Some("trinary"),
            Self::Scale { .. } => Some("scale"),
            Self::Raw => Some("raw"),
        }
    }
}

/// Why an image was refused.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ImageError {
    /// Neither the PNG signature nor `P5`.
    UnknownFormat,
    /// The PNG decoder's error.
    Png(String),
    /// A PNG colour type or bit depth other than 8/16-bit gray, gray+alpha,
    /// RGB or RGBA.
    UnsupportedPng(String),
    /// A malformed PGM header or too few pixel bytes.
    Pgm(String),
    /// Zero width or height.
    Empty,
    /// Wider or higher than [`MAX_SIDE`].
    TooLarge {
        /// Width (pixels).
        width: u32,
        /// Height (pixels).
        height: u32,
    },
    /// `mode: raw` with an image that is not 8-bit (its full scale).
    RawNeeds8Bit(u16),
}

impl fmt::Display for MapFileError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Io { path, source } => write!(f, "{}: {source}", path.display()),
            Self::Yaml(e) => write!(f, "scenario YAML: {e}"),
            Self::Field { key, reason } => write!(f, "scenario YAML key '{key}': {reason}"),
            Self::Image(e) => write!(f, "scenario image: {e}"),
            Self::Placement(e) => write!(f, "scenario start/goal: {e}"),
            Self::Setting(e) => write!(f, "{e}"),
        }
    }
}

impl fmt::Display for ImageError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::UnknownFormat => write!(f, "not a PNG or binary PGM (P5) file"),
            Self::Png(e) => write!(f, "PNG: {e}"),
            Self::UnsupportedPng(e) => write!(f, "unsupported PNG: {e}"),
            Self::Pgm(e) => write!(f, "PGM: {e}"),
            Self::Empty => write!(f, "the image has no pixels"),
            Self::TooLarge { width, height } => write!(
                f,
                "{width} x {height} pixels exceeds {MAX_SIDE} per side or {MAX_PIXELS} in all"
            ),
            Self::RawNeeds8Bit(full) => write!(
                f,
                "mode raw reads 8-bit values (0 to 100, above 100 unknown); this image's full scale is {full}"
            ),
        }
    }
}

impl std::error::Error for MapFileError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Self::Io { source, .. } => Some(source),
            _ => None,
        }
    }
}

impl std::error::Error for ImageError {}

impl From<ImageError> for MapFileError {
    fn from(e: ImageError) -> Self {
        Self::Image(e)
    }
}

/// The YAML half of a scenario file, checked.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct MapMeta {
    /// Image path as written (relative to the YAML file).
    pub image: String,
    /// Metres per pixel.
    pub resolution: f32,
    /// World position of the lower-left pixel's corner (m).
    pub origin: [f32; 2],
    /// Metres between value 0 and full scale (heights), or from a free to
    /// an occupied cell (occupancy modes).
    pub height_scale: f32,
    /// Height of value 0 (m).
    pub height_offset: f32,
    /// Read values as full scale minus value (heights); map_server's
    /// `negate` (occupancy modes: white is occupied).
    pub negate: bool,
    /// How the values become heights: the `mode` key and the thresholds.
    pub mode: MapMode,
    /// Scenario name, if given.
    pub name: Option<String>,
    /// Start pose `(x, y, yaw)`, if given.
    pub start: Option<[f32; 3]>,
    /// Goal `(x, y)`, if given.
    pub goal: Option<[f32; 2]>,
    /// The episode settings the file gives (`time_limit`,
    /// `success_radius`, `robot:`), each in its range.
    pub settings: EpisodeSettings,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawMeta {
    image: String,
    resolution: f64,
    origin: Vec<f64>,
    #[serde(default)]
    height_scale: Option<f64>,
    #[serde(default)]
    height_offset: f64,
    #[serde(default)]
    negate: u8,
    #[serde(default)]
    name: Option<String>,
    #[serde(default)]
    start: Option<Vec<f64>>,
    #[serde(default)]
    goal: Option<Vec<f64>>,
    #[serde(default)]
    time_limit: Option<f64>,
    #[serde(default)]
    success_radius: Option<f64>,
    #[serde(default)]
    robot: Option<RawRobot>,
    // map_server's keys: without `mode`, the thresholds are accepted and
    // ignored (the image is heights).
    #[serde(default)]
    occupied_thresh: Option<f64>,
    #[serde(default)]
    free_thresh: Option<f64>,
    #[serde(default)]
    mode: Option<String>,
}

/// The `mode` key and its thresholds.
fn map_mode(raw: &RawMeta) -> Result<MapMode, MapFileError> {
    let Some(name) = raw.mode.as_deref() else {
        return Ok(MapMode::Height);
    };
    let threshold = |key: &'static str, v: Option<f64>| -> Result<f32, MapFileError> {
        let v = v.ok_or_else(|| MapFileError::Field {
            key,
            reason: format!("required with mode {name}"),
        })?;
        let f = finite(key, v)?;
        if !(0.0..=1.0).contains(&f) {
            return Err(MapFileError::Field {
                key,
                reason: format!("{f} is outside [0, 1]"),
            });
        }
        Ok(f)
    };
    let thresholds = || -> Result<(f32, f32), MapFileError> {
        let occupied = threshold("occupied_thresh", raw.occupied_thresh)?;
        let free = threshold("free_thresh", raw.free_thresh)?;
        if free >= occupied {
            return Err(MapFileError::Field {
                key: "free_thresh",
                reason: format!("{free} is not below occupied_thresh {occupied}"),
            });
        }
        Ok((occupied, free))
    };
    match name {
        "trinary" => thresholds().map(|(occupied, free)| MapMode::Trinary { occupied, free }),
        "scale" => thresholds().map(|(occupied, free)| MapMode::Scale { occupied, free }),
        "raw" => {
            if raw.negate != 0 {
                // map_server implementations disagree on it (ROS 1 applies
                // it to raw values, Nav2 ignores it).
                return Err(MapFileError::Field {
                    key: "negate",
                    reason: "mode raw takes the values as they are: negate must be 0".into(),
                });
            }
            Ok(MapMode::Raw)
        }
        other => Err(MapFileError::Field {
            key: "mode",
            reason: format!("`{other}` is not trinary, scale or raw"),
        }),
    }
}

/// The `robot:` mapping: robot constants (`TrackingModel` fields).
#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct RawRobot {
    #[serde(default)]
    footprint: Option<Vec<f64>>,
    #[serde(default)]
    tau_lin: Option<f64>,
    #[serde(default)]
    tau_ang: Option<f64>,
    #[serde(default)]
    acc_lin: Option<f64>,
    #[serde(default)]
    acc_ang: Option<f64>,
    #[serde(default)]
    max_speed: Option<Vec<f64>>,
    #[serde(default)]
    noise_rel: Option<f64>,
    #[serde(default)]
    obstacle_height: Option<f64>,
}

/// A setting of the file, checked against its range.
fn setting(limit: &Limit, v: f64) -> Result<f32, MapFileError> {
    let f = finite(limit.yaml_key, v)?;
    limit.check(f).map_err(|e| MapFileError::Field {
        key: limit.yaml_key,
        reason: format!("{} is outside {}", e.value, limit),
    })
}

/// A vector setting of the file, each component against its range.
fn settings<const N: usize>(
    key: &'static str,
    limits: [&Limit; N],
    v: &[f64],
) -> Result<[f32; N], MapFileError> {
    let raw: [f32; N] = vector(key, v)?;
    let mut out = [0f32; N];
    for ((o, l), x) in out.iter_mut().zip(limits).zip(raw) {
        *o = setting(l, x as f64)?;
    }
    Ok(out)
}

fn episode_settings(raw: &RawMeta) -> Result<EpisodeSettings, MapFileError> {
    use limits::*;
    let one = |l: &Limit, v: Option<f64>| v.map(|v| setting(l, v)).transpose();
    let mut out = EpisodeSettings {
        time_limit: one(&TIME_LIMIT, raw.time_limit)?,
        success_radius: one(&SUCCESS_RADIUS, raw.success_radius)?,
        robot: RobotSettings::default(),
    };
    if let Some(r) = &raw.robot {
        out.robot = RobotSettings {
            footprint: r
                .footprint
                .as_deref()
                .map(|v| settings("robot.footprint", [&FOOTPRINT_LENGTH, &FOOTPRINT_WIDTH], v))
                .transpose()?,
            tau_lin: one(&TAU_LIN, r.tau_lin)?,
            tau_ang: one(&TAU_ANG, r.tau_ang)?,
            acc_lin: one(&ACC_LIN, r.acc_lin)?,
            acc_ang: one(&ACC_ANG, r.acc_ang)?,
            max_speed: r
                .max_speed
                .as_deref()
                .map(|v| settings("robot.max_speed", [&MAX_VX, &MAX_VY, &MAX_WZ], v))
                .transpose()?,
            noise_rel: one(&NOISE_REL, r.noise_rel)?,
            obstacle_height: one(&OBSTACLE_HEIGHT, r.obstacle_height)?,
        };
    }
    Ok(out)
}

fn finite(key: &'static str, v: f64) -> Result<f32, MapFileError> {
    let f = v as f32;
    if f.is_finite() {
        Ok(f)
    } else {
        Err(MapFileError::Field {
            key,
            reason: format!("{v} is not a finite f32"),
        })
    }
}

fn vector<const N: usize>(key: &'static str, v: &[f64]) -> Result<[f32; N], MapFileError> {
    if v.len() != N {
        return Err(MapFileError::Field {
            key,
            reason: format!("expected {N} numbers, found {}", v.len()),
        });
    }
    let mut out = [0f32; N];
    for (o, &x) in out.iter_mut().zip(v) {
        *o = finite(key, x)?;
    }
    Ok(out)
}

impl MapMeta {
    /// Parses and checks the YAML text.
    pub fn from_yaml(text: &str) -> Result<Self, MapFileError> {
        let raw: RawMeta =
            serde_yaml_ng::from_str(text).map_err(|e| MapFileError::Yaml(e.to_string()))?;
        let resolution = finite("resolution", raw.resolution)?;
        if !(0.01..=1.0).contains(&resolution) {
            return Err(MapFileError::Field {
                key: "resolution",
                reason: format!("{resolution} m is outside 0.01..=1"),
            });
        }
        let origin: [f32; 3] = vector("origin", &raw.origin)?;
        if origin[2] != 0.0 {
            return Err(MapFileError::Field {
                key: "origin",
                reason: "the yaw must be 0: worlds are axis-aligned".into(),
            });
        }
        if raw.negate > 1 {
            return Err(MapFileError::Field {
                key: "negate",
                reason: format!("{} is not 0 or 1", raw.negate),
            });
        }
        let start = raw
            .start
            .as_deref()
            .map(|v| vector("start", v))
            .transpose()?;
        let goal = raw.goal.as_deref().map(|v| vector("goal", v)).transpose()?;
        if start.is_some() != goal.is_some() {
            return Err(MapFileError::Field {
                key: if start.is_some() { "goal" } else { "start" },
                reason: "give both start and goal, or neither".into(),
            });
        }
        if raw.image.is_empty() {
            return Err(MapFileError::Field {
                key: "image",
                reason: "empty path".into(),
            });
        }
        let bounded = |key: &'static str, v: f64| -> Result<f32, MapFileError> {
            let f = finite(key, v)?;
            if f.abs() > MAX_HEIGHT {
                return Err(MapFileError::Field {
                    key,
                    reason: format!("|{f}| m exceeds {MAX_HEIGHT} m"),
                });
            }
            Ok(f)
        };
        // f32 poses stay exact to well under a millimetre this close to 0.
        if origin[0].abs() > MAX_ORIGIN || origin[1].abs() > MAX_ORIGIN {
            return Err(MapFileError::Field {
                key: "origin",
                reason: format!("farther than {MAX_ORIGIN} m from 0"),
            });
        }
        let settings = episode_settings(&raw)?;
        let mode = map_mode(&raw)?;
        // Heights need their scale; the occupancy modes default to 1 m
        // walls, so map_server's own YAML files load with `mode` alone.
        let height_scale = match (raw.height_scale, mode) {
            (Some(v), _) => v,
            (None, MapMode::Height) => {
                return Err(MapFileError::Yaml(
                    "missing field `height_scale` (required without `mode`)".into(),
                ))
            }
            (None, _) => 1.0,
        };
        Ok(Self {
            settings,
            image: raw.image,
            resolution,
            origin: [origin[0], origin[1]],
            height_scale: bounded("height_scale", height_scale)?,
            height_offset: bounded("height_offset", raw.height_offset)?,
            negate: raw.negate == 1,
            mode,
            name: raw.name,
            start,
            goal,
        })
    }

    /// The YAML text of these fields (what [`Self::from_yaml`] reads back).
    pub fn to_yaml(&self) -> String {
        let mut s = format!(
            "# DreamFlow scenario file (docs/simulator.md, \"Scenario files\")\nimage: {}\nresolution: {}\norigin: [{}, {}, 0.0]\nheight_scale: {}\nheight_offset: {}\nnegate: {}\n",
            self.image,
            self.resolution,
            self.origin[0],
            self.origin[1],
            self.height_scale,
            self.height_offset,
            self.negate as u8
        );
        match self.mode {
            MapMode::Height => {}
            MapMode::Trinary { occupied, free } | MapMode::Scale { occupied, free } => {
                s += &format!(
                    "mode: {}\noccupied_thresh: {occupied}\nfree_thresh: {free}\n",
                    self.mode.name().unwrap_or_default()
                );
            }
            MapMode::Raw => s += "mode: raw\n",
        }
        if let Some(n) = &self.name {
            // A YAML string scalar, quoted as needed.
            let quoted = serde_yaml_ng::to_string(n).unwrap_or_else(|_| format!("{n:?}"));
            s += &format!("name: {}", quoted);
            if !s.ends_with('\n') {
                s.push('\n');
            }
        }
        if let (Some(st), Some(g)) = (self.start, self.goal) {
            s += &format!(
                "start: [{}, {}, {}]\ngoal: [{}, {}]\n",
                st[0], st[1], st[2], g[0], g[1]
            );
        }
        let e = &self.settings;
        if let Some(t) = e.time_limit {
            s += &format!("time_limit: {t}\n");
        }
        if let Some(r) = e.success_radius {
            s += &format!("success_radius: {r}\n");
        }
        let r = &e.robot;
        let mut robot = Vec::new();
        if let Some([l, w]) = r.footprint {
            robot.push(format!("footprint: [{l}, {w}]"));
        }
        for (key, v) in [
            ("tau_lin", r.tau_lin),
            ("tau_ang", r.tau_ang),
            ("acc_lin", r.acc_lin),
            ("acc_ang", r.acc_ang),
        ] {
            if let Some(v) = v {
                robot.push(format!("{key}: {v}"));
            }
        }
        if let Some([x, y, z]) = r.max_speed {
            robot.push(format!("max_speed: [{x}, {y}, {z}]"));
        }
        for (key, v) in [
            ("noise_rel", r.noise_rel),
            ("obstacle_height", r.obstacle_height),
        ] {
            if let Some(v) = v {
                robot.push(format!("{key}: {v}"));
            }
        }
        if !robot.is_empty() {
            s += &format!("robot: {{{}}}\n", robot.join(", "));
        }
        s
    }
}

/// A decoded single-channel image, row 0 at the top (as stored).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct GrayImage {
    /// Width (pixels).
    pub width: u32,
    /// Height (pixels).
    pub height: u32,
    /// Full-scale value: 255 or 65535 for PNG, the maxval for PGM.
    pub full_scale: u16,
    /// `height` rows of `width` values.
    pub pixels: Vec<u16>,
    /// The alpha channel, when the image has one (same layout and full
    /// scale as `pixels`).
    pub alpha: Option<Vec<u16>>,
}

fn check_size(width: u32, height: u32) -> Result<(), ImageError> {
    if width == 0 || height == 0 {
        return Err(ImageError::Empty);
    }
    if width > MAX_SIDE || height > MAX_SIDE || width as u64 * height as u64 > MAX_PIXELS {
        return Err(ImageError::TooLarge { width, height });
    }
    Ok(())
}

/// Decodes a PNG (8/16-bit gray, gray+alpha, RGB or RGBA; colour is
/// averaged over the channels, alpha ignored) or a binary PGM (`P5`,
/// maxval up to 65535) image.
pub fn decode_image(bytes: &[u8]) -> Result<GrayImage, ImageError> {
    if bytes.starts_with(b"\x89PNG\r\n\x1a\n") {
        decode_png(bytes)
    } else if bytes.starts_with(b"P5") {
        decode_pgm(bytes)
    } else {
        Err(ImageError::UnknownFormat)
    }
}

fn decode_png(bytes: &[u8]) -> Result<GrayImage, ImageError> {
    use png::{BitDepth, ColorType};
    let mut decoder = png::Decoder::new(std::io::Cursor::new(bytes));
    // Palette images and bit depths below 8 become 8-bit; 16 stays 16.
    decoder.set_transformations(png::Transformations::EXPAND);
    let mut reader = decoder
        .read_info()
        .map_err(|e| ImageError::Png(e.to_string()))?;
    let (width, height) = (reader.info().width, reader.info().height);
    check_size(width, height)?;
    let (color, depth) = reader.output_color_type();
    let channels = match color {
        ColorType::Grayscale => 1,
        ColorType::GrayscaleAlpha => 2,
        ColorType::Rgb => 3,
        ColorType::Rgba => 4,
        ColorType::Indexed => {
            return Err(ImageError::UnsupportedPng("indexed colour".into()));
        }
    };
    let wide = match depth {
        BitDepth::Eight => false,
        BitDepth::Sixteen => true,
        d => return Err(ImageError::UnsupportedPng(format!("bit depth {d:?}"))),
    };
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| ImageError::Png("image too large".into()))?;
    let mut buf = vec![0u8; size];
    let frame = reader
        .next_frame(&mut buf)
        .map_err(|e| ImageError::Png(e.to_string()))?;
    let line = frame.line_size;
    let bytes_per = if wide { 2 } else { 1 };
    let mut pixels = Vec::with_capacity(width as usize * height as usize);
    let has_alpha = matches!(color, ColorType::GrayscaleAlpha | ColorType::Rgba);
    let mut alpha = Vec::with_capacity(if has_alpha { pixels.capacity() } else { 0 });
    for row in buf.chunks_exact(line).take(height as usize) {
        for px in row.chunks_exact(channels * bytes_per).take(width as usize) {
            let value = |k: usize| -> u32 {
                if wide {
                    u16::from_be_bytes([px[2 * k], px[2 * k + 1]]) as u32
                } else {
                    px[k] as u32
                }
            };
            let colour = if channels >= 3 { 3 } else { 1 };
            let sum: u32 = (0..colour).map(value).sum();
            pixels.push(((sum + colour as u32 / 2) / colour as u32) as u16);
            if has_alpha {
                alpha.push(value(channels - 1) as u16);
            }
        }
    }
    Ok(GrayImage {
        width,
        height,
        full_scale: if wide { u16::MAX } else { 255 },
        pixels,
        alpha: has_alpha.then_some(alpha),
    })
}

fn decode_pgm(bytes: &[u8]) -> Result<GrayImage, ImageError> {
    // Header: "P5", whitespace, width, height, maxval (comments from '#'
    // to the end of the line), then exactly one whitespace byte.
    let mut pos = 2;
    let mut fields = [0u32; 3];
    for field in &mut fields {
        loop {
            match bytes.get(pos) {
                Some(b) if b.is_ascii_whitespace() => pos += 1,
                Some(b'#') => {
                    while bytes.get(pos).is_some_and(|&b| b != b'\n') {
                        pos += 1;
                    }
                }
                _ => break,
            }
        }
        let start = pos;
        while bytes.get(pos).is_some_and(u8::is_ascii_digit) {
            pos += 1;
        }
        let digits = std::str::from_utf8(&bytes[start..pos]).expect("ASCII digits");
        *field = digits
            .parse()
            .map_err(|_| ImageError::Pgm(format!("bad header number at byte {start}")))?;
    }
    if !bytes.get(pos).is_some_and(u8::is_ascii_whitespace) {
        return Err(ImageError::Pgm("no whitespace after the header".into()));
    }
    pos += 1;
    let [width, height, maxval] = fields;
    check_size(width, height)?;
    if maxval == 0 || maxval > 65535 {
        return Err(ImageError::Pgm(format!(
            "maxval {maxval} outside 1..=65535"
        )));
    }
    let bytes_per = if maxval > 255 { 2 } else { 1 };
    let n = width as usize * height as usize;
    let data = &bytes[pos..];
    if data.len() < n * bytes_per {
        return Err(ImageError::Pgm(format!(
            "{} pixel bytes, {} needed",
            data.len(),
            n * bytes_per
        )));
    }
    let mut pixels = Vec::with_capacity(n);
    for k in 0..n {
        let v = if bytes_per == 2 {
            u16::from_be_bytes([data[2 * k], data[2 * k + 1]]) as u32
        } else {
            data[k] as u32
        };
        if v > maxval {
            return Err(ImageError::Pgm(format!(
                "pixel {k}: {v} exceeds maxval {maxval}"
            )));
        }
        pixels.push(v as u16);
    }
    Ok(GrayImage {
        width,
        height,
        full_scale: maxval as u16,
        pixels,
        alpha: None,
    })
}

/// The world of a checked YAML and its image: pixel `(row, col)` of the
/// image (row 0 at the top) is world cell `(height - 1 - row, col)`. Its
/// height, computed in f64, depends on the mode ([`MapMode`]):
/// - heights: `offset + scale * v / full_scale`;
/// - occupancy modes: a free cell is at `offset`, an occupied one at
///   `offset + scale`, a scale or raw cell in between at `offset + scale *
///   fraction`; an unknown cell is not traversable: it is at
///   `offset + scale`, like an occupied one.
///
/// Refused: `mode: raw` with an image that is not 8-bit.
pub fn world_from(meta: &MapMeta, image: &GrayImage) -> Result<World, ImageError> {
    let (w, h) = (image.width as usize, image.height as usize);
    let full = image.full_scale as f64;
    if meta.mode == MapMode::Raw && image.full_scale != 255 {
        return Err(ImageError::RawNeeds8Bit(image.full_scale));
    }
    let (offset, scale) = (meta.height_offset as f64, meta.height_scale as f64);
    let mut heights = vec![0f32; w * h];
    for r in 0..h {
        let row = (h - 1 - r) * w..(h - r) * w;
        let src = &image.pixels[row.clone()];
        let alpha = image.alpha.as_ref().map(|a| &a[row]);
        for (c, (dst, &v)) in heights[r * w..(r + 1) * w].iter_mut().zip(src).enumerate() {
            *dst = if meta.mode == MapMode::Height {
                let v = if meta.negate {
                    full - v as f64
                } else {
                    v as f64
                };
                (offset + scale * v / full) as f32
            } else {
                let opaque = alpha.is_none_or(|a| a[c] == image.full_scale);
                let f = match meta
                    .mode
                    .occupancy(v, image.full_scale, meta.negate, opaque)
                {
                    Some(Occupancy::Free) => 0.0,
                    Some(Occupancy::Partial(f)) => f,
                    // Occupied, or unknown: not traversable either way.
                    _ => 1.0,
                };
                (offset + scale * f) as f32
            };
        }
    }
    Ok(World {
        resolution: meta.resolution,
        cols: w,
        rows: h,
        origin: meta.origin,
        heights,
    })
}

/// Heights are relative to the ground plane at 0 m: a world where fewer
/// than a tenth of the cells are ground (|h| within `obstacle_height`) has
/// its floor elsewhere, which is refused with a hint at `height_offset`.
pub fn check_ground(world: &World, obstacle_height: f32) -> Result<(), MapFileError> {
    let ground = world
        .heights
        .iter()
        .filter(|h| h.abs() <= obstacle_height)
        .count();
    if ground * 10 < world.heights.len() {
        return Err(MapFileError::Field {
            key: "height_offset",
            reason: format!(
                "only {ground} of {} cells are within {obstacle_height} m of 0: heights are relative to the ground plane at 0 m",
                world.heights.len()
            ),
        });
    }
    Ok(())
}

/// Largest scenario YAML read (bytes).
pub const MAX_YAML_BYTES: u64 = 1 << 20;
/// Largest scenario image read (bytes).
pub const MAX_IMAGE_BYTES: u64 = 256 << 20;

/// Reads `path`: only a regular file of at most `cap` bytes, read with that
/// bound (`dreamflow_common::files`).
fn read(path: &Path, cap: u64) -> Result<Vec<u8>, MapFileError> {
    files::read_capped(path, cap).map_err(|e| file_error(path, e, "not a regular file"))
}

/// Writes through `write` to a temporary file beside `path`, fsyncs it and
/// renames it over `path`; refuses a `path` that exists and is not a
/// regular file. No temporary file is left on error.
fn write_atomic(
    path: &Path,
    write: impl FnOnce(&Path) -> std::io::Result<()>,
) -> Result<(), MapFileError> {
    files::write_atomic_with(path, write)
        .map_err(|e| file_error(path, e, "output is not a regular file (refused)"))
}

/// A shared file error as this module's I/O error on `path`.
fn file_error(path: &Path, e: FileError, not_regular: &str) -> MapFileError {
    let source = match e {
        FileError::Io(e) => e,
        FileError::NotRegular => std::io::Error::other(not_regular.to_string()),
        FileError::TooBig { cap, .. } => {
            std::io::Error::other(format!("larger than the cap of {cap} bytes"))
        }
        FileError::NoFileName => std::io::Error::other("not a file name"),
    };
    MapFileError::Io {
        path: path.into(),
        source,
    }
}

/// Reads a scenario file: the YAML at `path` and the image it names.
pub fn load(path: &Path) -> Result<(MapMeta, World), MapFileError> {
    let text = String::from_utf8(read(path, MAX_YAML_BYTES)?)
        .map_err(|_| MapFileError::Yaml("the file is not UTF-8".into()))?;
    let meta = MapMeta::from_yaml(&text)?;
    let image_path = path.parent().unwrap_or(Path::new(".")).join(&meta.image);
    let image = decode_image(&read(&image_path, MAX_IMAGE_BYTES)?)?;
    let world = world_from(&meta, &image)?;
    Ok((meta, world))
}

/// Writes `world` as a 16-bit gray PNG spanning its height range exactly
/// (lowest cell value 0, highest 65535; heights within `range / 131070` of
/// the original) and the YAML beside it; `meta.image` is set to the PNG's
/// file name, `resolution`, `origin` and the height mapping from the world.
pub fn save(path: &Path, world: &World, mut meta: MapMeta) -> Result<(), MapFileError> {
    let lo = world.heights.iter().copied().fold(f32::INFINITY, f32::min);
    let hi = world
        .heights
        .iter()
        .copied()
        .fold(f32::NEG_INFINITY, f32::max);
    let scale = if hi > lo { hi - lo } else { 1.0 };
    let png_path = path.with_extension("png");
    meta.image = png_path
        .file_name()
        .and_then(|n| n.to_str())
        .ok_or_else(|| MapFileError::Field {
            key: "image",
            reason: format!("{} has no UTF-8 file name", png_path.display()),
        })?
        .to_string();
    meta.resolution = world.resolution;
    meta.origin = world.origin;
    meta.height_offset = lo;
    meta.height_scale = scale;
    meta.negate = false;
    meta.mode = MapMode::Height;
    let (w, h) = (world.cols, world.rows);
    let mut data = Vec::with_capacity(w * h * 2);
    for row in (0..h).rev() {
        for &z in &world.heights[row * w..(row + 1) * w] {
            let v = ((z - lo) as f64 / scale as f64 * 65535.0).round() as u16;
            data.extend_from_slice(&v.to_be_bytes());
        }
    }
    write_atomic(&png_path, |tmp| {
        let file = std::fs::File::create(tmp)?;
        let mut enc = png::Encoder::new(std::io::BufWriter::new(file), w as u32, h as u32);
        enc.set_color(png::ColorType::Grayscale);
        enc.set_depth(png::BitDepth::Sixteen);
        enc.write_header()
            .and_then(|mut wr| wr.write_image_data(&data))
            .map_err(|e| std::io::Error::other(e.to_string()))
    })?;
    let yaml = meta.to_yaml();
    write_atomic(path, |tmp| std::fs::write(tmp, yaml.as_bytes()))
}

#[cfg(test)]
mod tests {
    use super::*;

    const YAML: &str = "image: m.png\nresolution: 0.1\norigin: [1.0, -2.0, 0.0]\nheight_scale: 2.0\nheight_offset: -1.0\n";

    #[test]
    fn yaml_fields_and_errors() {
        let m = MapMeta::from_yaml(YAML).unwrap();
        assert_eq!(
            (m.resolution, m.origin, m.negate),
            (0.1, [1.0, -2.0], false)
        );
        assert_eq!(MapMeta::from_yaml(&m.to_yaml()).unwrap(), m);
        let bad = |extra: &str, key: &str| {
            let e = MapMeta::from_yaml(&format!("{YAML}{extra}")).unwrap_err();
            assert!(e.to_string().contains(key), "{e}");
        };
        bad("colour: red\n", "unknown field `colour`");
        bad("negate: 2\n", "'negate'");
        bad("start: [1, 2, 0]\n", "'goal'");
        bad("goal: [1, 2, 3]\nstart: [1, 2, 0]\n", "expected 2 numbers");
        let e = MapMeta::from_yaml(&YAML.replace("0.0]", "0.5]")).unwrap_err();
        assert!(e.to_string().contains("yaw must be 0"), "{e}");
        let e = MapMeta::from_yaml(&YAML.replace("0.1", "-0.1")).unwrap_err();
        assert!(e.to_string().contains("'resolution'"), "{e}");
        let e = MapMeta::from_yaml("image: m.png\n").unwrap_err();
        assert!(e.to_string().contains("missing field"), "{e}");
        // A ROS occupancy map's extra keys are accepted.
        let ros = format!("{YAML}occupied_thresh: 0.65\nfree_thresh: 0.196\nmode: trinary\n");
        assert!(MapMeta::from_yaml(&ros).is_ok());
        let e = MapMeta::from_yaml(&YAML.replace("height_scale: 2.0", "height_scale: 1e30"))
            .unwrap_err();
        assert!(e.to_string().contains("'height_scale'"), "{e}");
        // Episode settings: in range, round trip, typed errors naming the key.
        let with = format!(
            "{YAML}time_limit: 30\nsuccess_radius: 0.5\nrobot: {{footprint: [0.6, 0.3], tau_lin: 0.2, max_speed: [1, 0, 1.5]}}\n"
        );
        let m2 = MapMeta::from_yaml(&with).unwrap();
        let e = &m2.settings;
        assert_eq!((e.time_limit, e.success_radius), (Some(30.0), Some(0.5)));
        assert_eq!(e.robot.footprint, Some([0.6, 0.3]));
        assert_eq!(e.robot.max_speed, Some([1.0, 0.0, 1.5]));
        assert_eq!((e.robot.tau_lin, e.robot.tau_ang), (Some(0.2), None));
        assert_eq!(MapMeta::from_yaml(&m2.to_yaml()).unwrap(), m2);
        bad("time_limit: 0\n", "'time_limit': 0 is outside (0, 600] s");
        bad("success_radius: 9\n", "'success_radius'");
        bad(
            "robot: {tau_lin: -1}\n",
            "'robot.tau_lin': -1 is outside [0, 2] s",
        );
        bad("robot: {max_speed: [1, 1, 40]}\n", "'robot.max_speed[2]'");
        bad("robot: {max_speed: [1, 1]}\n", "expected 3 numbers");
        bad("robot: {footprint: [0.01, 0.3]}\n", "'robot.footprint[0]'");
        bad("robot: {wings: 2}\n", "unknown field `wings`");
        // Names that need quoting survive the round trip.
        let mut named = m.clone();
        named.name = Some("a: b # c".into());
        assert_eq!(MapMeta::from_yaml(&named.to_yaml()).unwrap(), named);
    }

    #[test]
    fn pgm_decodes_and_maps_rows_bottom_up() {
        let mut pgm = b"P5\n# a comment\n3 2\n255\n".to_vec();
        pgm.extend_from_slice(&[0, 255, 51, 10, 20, 30]);
        let img = decode_image(&pgm).unwrap();
        assert_eq!((img.width, img.height, img.full_scale), (3, 2, 255));
        let meta = MapMeta::from_yaml(YAML).unwrap();
        let w = world_from(&meta, &img).unwrap();
        // The image's top row is the world's last row (max y).
        assert_eq!(
            w.heights[3..6],
            [-1.0, 1.0, (-1.0f64 + 2.0 * 51.0 / 255.0) as f32]
        );
        assert_eq!(w.heights[0], (-1.0 + 2.0 * 10.0 / 255.0f64) as f32);
        assert_eq!(w.cell(1.05, -1.95), Some((0, 0)));
        for (bytes, want) in [
            (&b"P5 3 2 255\n\x00"[..], "pixel bytes"),
            (b"P5 3 x 255\n", "bad header"),
            (b"P5 3 2 0\n", "maxval"),
            (b"P5 3 2 255", "no whitespace"),
        ] {
            let e = decode_image(bytes).unwrap_err();
            assert!(e.to_string().contains(want), "{e}");
        }
        assert_eq!(decode_image(b"P5 0 2 255\n"), Err(ImageError::Empty));
        assert_eq!(
            decode_image(b"P5 5000 2 255\n"),
            Err(ImageError::TooLarge {
                width: 5000,
                height: 2
            })
        );
        assert_eq!(
            decode_image(b"P5 4096 4096 255\n"),
            Err(ImageError::TooLarge {
                width: 4096,
                height: 4096
            })
        );
        assert_eq!(decode_image(b"GIF89a"), Err(ImageError::UnknownFormat));
    }

    /// A one-row 8-bit gray PGM of `values`.
    fn pgm(values: &[u8]) -> GrayImage {
        let mut bytes = format!("P5 {} 1 255\n", values.len()).into_bytes();
        bytes.extend_from_slice(values);
        decode_image(&bytes).unwrap()
    }

    const ROS: &str = "image: m.pgm\nresolution: 0.1\norigin: [0, 0, 0]\noccupied_thresh: 0.65\nfree_thresh: 0.196\n";

    #[test]
    fn occupancy_modes_follow_map_server() {
        // p = (255 - v) / 255: 0 -> 1 (occupied), 80 -> 0.686 (occupied),
        // 100 -> 0.608 (between), 205 -> 0.19608 (between: map_server's
        // unknown grey), 210 -> 0.176 (free), 254 -> 0.004 (free).
        let img = pgm(&[0, 80, 100, 205, 210, 254]);
        let tri = MapMeta::from_yaml(&format!("{ROS}mode: trinary\n")).unwrap();
        assert_eq!(
            tri.mode,
            MapMode::Trinary {
                occupied: 0.65,
                free: 0.196
            }
        );
        assert_eq!(tri.height_scale, 1.0, "1 m walls by default");
        let kinds: Vec<_> = img
            .pixels
            .iter()
            .map(|&v| tri.mode.occupancy(v, 255, false, true).unwrap())
            .collect();
        use Occupancy::*;
        assert_eq!(kinds, [Occupied, Occupied, Unknown, Unknown, Free, Free]);
        // Unknown is not traversable: a wall, like occupied (not the 0.2 m
        // step that reading the grey as a height gives).
        assert_eq!(
            world_from(&tri, &img).unwrap().heights,
            [1.0, 1.0, 1.0, 1.0, 0.0, 0.0]
        );
        let heights = MapMeta::from_yaml(&format!("{ROS}height_scale: 1\nnegate: 1\n")).unwrap();
        assert_eq!(
            heights.mode,
            MapMode::Height,
            "no mode: heights, thresholds ignored"
        );
        let legacy = world_from(&heights, &img).unwrap().heights;
        assert!((legacy[3] - 50.0 / 255.0).abs() < 1e-6);
        // negate: p = v / 255, so white is occupied (and 80, p = 0.31, is
        // unknown); height_scale and height_offset place the two levels
        // (here pits 0.5 m deep).
        let neg = MapMeta::from_yaml(&format!(
            "{ROS}mode: trinary\nnegate: 1\nheight_scale: -0.5\nheight_offset: 0.0\n"
        ))
        .unwrap();
        assert_eq!(
            world_from(&neg, &img).unwrap().heights,
            [0.0, -0.5, -0.5, -0.5, -0.5, -0.5]
        );
        // scale: between the thresholds, the height in proportion.
        let sc = MapMeta::from_yaml(&format!("{ROS}mode: scale\nheight_scale: 2\n")).unwrap();
        let h = world_from(&sc, &img).unwrap().heights;
        let frac =
            |v: f64| ((255.0 - v) / 255.0 - 0.196f32 as f64) / (0.65f32 as f64 - 0.196f32 as f64);
        assert_eq!(h[..2], [2.0, 2.0]);
        assert_eq!(h[2], (2.0 * frac(100.0)) as f32);
        assert_eq!(h[3], (2.0 * frac(205.0)) as f32);
        assert_eq!(h[4..], [0.0, 0.0]);
        // ... and a pixel that is not fully opaque is unknown.
        assert_eq!(sc.mode.occupancy(254, 255, false, false), Some(Unknown));
        // Through an RGBA PNG: the alpha channel is decoded.
        let mut bytes = Vec::new();
        let mut enc = png::Encoder::new(&mut bytes, 2, 1);
        enc.set_color(png::ColorType::Rgba);
        enc.set_depth(png::BitDepth::Eight);
        let mut wr = enc.write_header().unwrap();
        wr.write_image_data(&[254, 254, 254, 255, 254, 254, 254, 0])
            .unwrap();
        wr.finish().unwrap();
        let rgba = decode_image(&bytes).unwrap();
        assert_eq!(rgba.alpha.as_deref(), Some(&[255u16, 0][..]));
        assert_eq!(world_from(&sc, &rgba).unwrap().heights, [0.0, 2.0]);
        assert_eq!(world_from(&tri, &rgba).unwrap().heights, [0.0, 0.0]);
        // raw: 0 to 100 is the occupancy in percent, above is unknown.
        let raw = MapMeta::from_yaml(&format!("{ROS}mode: raw\n")).unwrap();
        let h = world_from(&raw, &pgm(&[0, 50, 100, 101, 255]))
            .unwrap()
            .heights;
        assert_eq!(h, [0.0, 0.5, 1.0, 1.0, 1.0]);
        let wide = decode_image(b"P5 1 1 1000\n\x00\x05").unwrap();
        assert_eq!(world_from(&raw, &wide), Err(ImageError::RawNeeds8Bit(1000)));
        // Round trips, and the typed errors.
        for m in [&tri, &neg, &sc, &raw] {
            let back = MapMeta::from_yaml(&m.to_yaml()).unwrap();
            assert_eq!(
                back,
                MapMeta {
                    settings: back.settings,
                    ..m.clone()
                }
            );
        }
        let bad = |yaml: String, key: &str| {
            let e = MapMeta::from_yaml(&yaml).unwrap_err();
            assert!(e.to_string().contains(key), "{e}");
        };
        bad(
            format!("{ROS}mode: binary\n"),
            "'mode': `binary` is not trinary",
        );
        bad(format!("{ROS}mode: raw\nnegate: 1\n"), "'negate'");
        bad(
            format!(
                "{}mode: trinary\n",
                ROS.replace("occupied_thresh: 0.65\n", "")
            ),
            "'occupied_thresh': required with mode trinary",
        );
        bad(
            format!("{}mode: scale\n", ROS.replace("0.65", "1.5")),
            "'occupied_thresh': 1.5 is outside [0, 1]",
        );
        bad(
            format!("{}mode: trinary\n", ROS.replace("0.196", "0.7")),
            "'free_thresh': 0.7 is not below occupied_thresh",
        );
        bad(ROS.into(), "missing field `height_scale`");
    }

    #[test]
    fn png_round_trip_within_one_level() {
        let mut w = World::flat(2.0, 1.0, 0.1);
        w.origin = [0.5, 0.25];
        w.set_box([0.2 + 0.5, 0.2 + 0.25], [0.6 + 0.5, 0.5 + 0.25], 0.8);
        w.set_box([1.2 + 0.5, 0.1 + 0.25], [1.5 + 0.5, 0.4 + 0.25], -0.4);
        let dir = std::env::temp_dir().join(format!("dfsim-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("t.yaml");
        let meta = MapMeta::from_yaml(YAML).unwrap();
        save(&path, &w, meta).unwrap();
        let (m, back) = load(&path).unwrap();
        assert_eq!(m.image, "t.png");
        assert_eq!(
            (back.cols, back.rows, back.origin),
            (w.cols, w.rows, w.origin)
        );
        for (a, b) in w.heights.iter().zip(&back.heights) {
            assert!((a - b).abs() <= 1.2 / 131070.0 + 1e-6, "{a} vs {b}");
        }
        // Truncated PNG bytes are a typed error, not a panic.
        let bytes = std::fs::read(dir.join("t.png")).unwrap();
        assert!(matches!(
            decode_image(&bytes[..bytes.len() / 2]),
            Err(ImageError::Png(_))
        ));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn scenario_files_are_regular_files_and_written_atomically() {
        let e = load(Path::new("/dev/zero")).unwrap_err().to_string();
        assert!(e.contains("not a regular file"), "{e}");
        let e = load(Path::new("/")).unwrap_err().to_string();
        assert!(e.contains("not a regular file"), "{e}");
        let dir = std::env::temp_dir().join(format!("dfsim-atomic-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        let w = World::flat(1.0, 1.0, 0.1);
        let path = dir.join("s.yaml");
        save(&path, &w, MapMeta::from_yaml(YAML).unwrap()).unwrap();
        save(&path, &w, MapMeta::from_yaml(YAML).unwrap()).unwrap();
        load(&path).unwrap();
        let mut names: Vec<_> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().into_string().unwrap())
            .collect();
        names.sort();
        assert_eq!(names, ["s.png", "s.yaml"]);
        // An output that is not a regular file is refused.
        std::fs::create_dir_all(dir.join("d.png")).unwrap();
        let e = save(&dir.join("d.yaml"), &w, MapMeta::from_yaml(YAML).unwrap())
            .unwrap_err()
            .to_string();
        assert!(e.contains("not a regular file"), "{e}");
        // A YAML over its cap is refused.
        let big = dir.join("big.yaml");
        std::fs::write(&big, vec![b' '; MAX_YAML_BYTES as usize + 1]).unwrap();
        let e = load(&big).unwrap_err().to_string();
        assert!(e.contains("larger than the cap"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
