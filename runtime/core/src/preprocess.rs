//! Input conditioning on the tick path: height-map unknown-cell fill, clip
//! and scale; observation scale and clip; non-finite values replaced and
//! counted. Every function is branch-free per element (selects by bit
//! mask), so NaN, infinities and ordinary values take the same path.

use crate::weight_file::config::{MapConfig, ObsTerm};
use crate::weight_file::layout::UnknownPolicy;

/// True when `x` is finite, computed from the bits (no branch).
#[inline(always)]
pub fn finite_bits(x: f32) -> bool {
    (x.to_bits() & 0x7FFF_FFFF) < 0x7F80_0000
}

/// `x` if finite, else `fill`; second value is 1 when replaced.
#[inline(always)]
pub fn sanitize(x: f32, fill: f32) -> (f32, u32) {
    let ok = finite_bits(x);
    let m = (ok as u32).wrapping_neg();
    (
        f32::from_bits((x.to_bits() & m) | (fill.to_bits() & !m)),
        !ok as u32,
    )
}

/// Map conditioning: `out = scale * clamp(h finite ? h : fill, lo, hi)`.
/// Returns the number of unknown (non-finite) cells.
pub fn condition_map(cfg: &MapConfig, raw: &[f32], out: &mut [f32]) -> u32 {
    let UnknownPolicy::Fill(fill) = cfg.unknown;
    let [lo, hi] = cfg.clip;
    let mut unknown = 0;
    for (o, &h) in out.iter_mut().zip(raw) {
        let (v, bad) = sanitize(h, fill);
        unknown += bad;
        *o = cfg.scale * v.max(lo).min(hi);
    }
    unknown
}

/// Per-element scale and clip of one observation vector, expanded from the
/// term table once at load.
#[derive(Clone, Copy, Debug)]
pub struct ObsScaling<const N: usize> {
    /// Multiplier per element.
    pub scale: [f32; N],
    /// Symmetric clip per element.
    pub clip: [f32; N],
    /// Elements in use.
    pub len: usize,
}

impl<const N: usize> ObsScaling<N> {
    /// Expands the term table (the caller checked the total fits `N`).
    pub fn from_terms(terms: &[ObsTerm]) -> Self {
        let mut s = Self {
            scale: [0.0; N],
            clip: [0.0; N],
            len: 0,
        };
        for t in terms {
            for _ in 0..t.size {
                if s.len < N {
                    s.scale[s.len] = t.scale;
                    s.clip[s.len] = t.clip;
                    s.len += 1;
                }
            }
        }
        s
    }

    /// `out = clamp(raw * scale, -clip, clip)`, non-finite raw values
    /// replaced by 0. Returns the number replaced.
    pub fn apply(&self, raw: &[f32], out: &mut [f32]) -> u32 {
        let mut invalid = 0;
        for (((o, &r), &s), &c) in out.iter_mut().zip(raw).zip(&self.scale).zip(&self.clip) {
            let (v, bad) = sanitize(r, 0.0);
            invalid += bad;
            *o = (v * s).max(-c).min(c);
        }
        invalid
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::weight_file::layout::ObsTermKind;

    #[test]
    fn sanitize_replaces_only_non_finite() {
        assert_eq!(sanitize(1.5, 9.0), (1.5, 0));
        assert_eq!(sanitize(-0.0, 9.0).1, 0);
        assert_eq!(sanitize(f32::NAN, 9.0), (9.0, 1));
        assert_eq!(sanitize(f32::INFINITY, 9.0), (9.0, 1));
        assert_eq!(sanitize(f32::NEG_INFINITY, 9.0), (9.0, 1));
        assert_eq!(sanitize(f32::MAX, 9.0), (f32::MAX, 0));
        assert_eq!(sanitize(f32::MIN_POSITIVE / 2.0, 9.0).1, 0);
    }

    #[test]
    fn map_fill_clip_scale() {
        let cfg = MapConfig {
            rows: 1,
            cols: 5,
            resolution: 0.1,
            center: [0.0, 0.0],
            unknown: UnknownPolicy::Fill(-0.5),
            clip: [-1.0, 1.0],
            scale: 2.0,
        };
        let mut out = [0.0; 5];
        let n = condition_map(&cfg, &[0.25, f32::NAN, 3.0, -7.0, f32::INFINITY], &mut out);
        assert_eq!(n, 2);
        assert_eq!(out, [0.5, -1.0, 2.0, -2.0, -1.0]);
    }

    #[test]
    fn obs_scale_and_clip() {
        let terms = [
            ObsTerm {
                kind: ObsTermKind::GoalPosition,
                size: 2,
                scale: 0.5,
                clip: 1.0,
            },
            ObsTerm {
                kind: ObsTermKind::GoalDistance,
                size: 1,
                scale: 10.0,
                clip: 5.0,
            },
        ];
        let s = ObsScaling::<8>::from_terms(&terms);
        assert_eq!(s.len, 3);
        let mut out = [0.0; 3];
        let n = s.apply(&[1.0, 4.0, f32::NAN], &mut out);
        assert_eq!(n, 1);
        assert_eq!(out, [0.5, 1.0, 0.0]);
    }
}
