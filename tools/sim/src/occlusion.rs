//! Which cells of a robot-centric map the LiDAR cannot see.
//!
//! **Definition.** The sensor sits at height `hs` above the map centre.
//! The ray from it to the terrain at target cell `i` (body-frame distance
//! `d_i`, height `h_i`) is sampled every half cell, at distances
//! `s_k = k res / 2 < d_i`; the terrain under a sample is the map cell
//! nearest to it (samples outside the map or in the target's own cell do
//! not count). The target is hidden when at some sample the terrain rises
//! more than [`SLACK`] above the ray:
//! `h_o > hs + (s_k / d_i) (h_i - hs) + SLACK`, evaluated as
//! `(h_o - hs - SLACK) / s_k > (h_i - hs) / d_i` with the reciprocals
//! precomputed in f32.
//!
//! The samples depend only on the map geometry, so they are computed once.
//! Three evaluations give the same bits (property-tested):
//! - [`Method::Reference`]: target by target along its samples (the
//!   definition as written);
//! - [`Method::Shadows`]: occluder by occluder over the targets it can
//!   shadow, skipping cells too low to hide anything: cheap when few
//!   cells stand out (flat ground with some boxes);
//! - [`Method::Prefixes`]: rays in nearby directions share their first
//!   samples, so all rays, as runs of consecutive samples in one cell, form
//!   a prefix tree (2,056 nodes for the 30 x 20 map against 10,672
//!   samples) whose running maxima are computed once per step: bounded
//!   cost on any terrain (pits, rough ground);
//! - [`Method::Auto`] picks the cheaper of the last two from a count of the
//!   work each would do.

use dreamflow_core::MapGeometry;
use std::collections::HashMap;
use std::sync::{Arc, Mutex};

/// Slack of the occlusion test (m): an occluder must rise this much above
/// the ray.
pub const SLACK: f32 = 0.01;

/// Margin (m) of the skip rule of [`Method::Shadows`]: a cell lower than
/// `min(hs, lowest cell) + SLACK - FLOOR_MARGIN` cannot hide anything, with
/// room for f32 rounding.
const FLOOR_MARGIN: f32 = 1e-3;

/// How [`OcclusionTable::hidden`] evaluates the definition.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Method {
    /// Target by target (the definition).
    Reference,
    /// Occluder by occluder, skipping low cells.
    Shadows,
    /// Running maxima over the prefix tree of the rays.
    Prefixes,
    /// The cheaper of `Shadows` and `Prefixes` for the heights at hand.
    Auto,
}

/// One occluder-target pair: the target, and the largest and smallest
/// `1 / s_k` over the samples of the target's ray in the occluder's cell.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Shadow {
    target: u32,
    near: f32,
    far: f32,
}

/// The samples of every ray of one map geometry, in the three layouts.
#[derive(Clone, Debug, PartialEq)]
pub struct OcclusionTable {
    /// The geometry.
    pub spec: MapGeometry,
    /// `1 / d_i` per target.
    inv_d: Vec<f32>,
    /// `ray_starts[i]..ray_starts[i + 1]` index `samples` (cell, `1 / s_k`).
    ray_starts: Vec<u32>,
    samples: Vec<(u32, f32)>,
    /// `shadow_starts[o]..shadow_starts[o + 1]` index `shadows`.
    shadow_starts: Vec<u32>,
    shadows: Vec<Shadow>,
    /// Prefix tree in breadth-first order (a node's parent lies in the
    /// previous level, so a level's nodes are independent of each other and
    /// the walk is not one long dependency chain); node 0 is the root.
    nodes: Vec<Node>,
    /// The node of each target's last sample (0: no samples).
    leaf: Vec<u32>,
}

/// A node of the prefix tree: a run of consecutive samples of a ray in one
/// cell: its parent, the cell, and the largest and smallest `1 / s_k` of
/// the run (the run's largest `a / s_k` is `a * near` for `a >= 0`, else
/// `a * far`, exactly, as f32 multiplication is monotonic).
#[derive(Clone, Copy, Debug, PartialEq)]
struct Node {
    parent: u32,
    cell: u32,
    near: f32,
    far: f32,
}

/// Scratch space of one evaluation (reused across steps).
#[derive(Clone, Debug, Default)]
pub struct Scratch {
    a: Vec<f32>,
    max: Vec<f32>,
}

impl OcclusionTable {
    /// The samples of `spec`'s rays.
    pub fn new(spec: MapGeometry) -> Self {
        let res = spec.resolution;
        let delta = res * 0.5;
        let cell_of = |x: f32, y: f32| -> Option<usize> {
            let r = ((x - spec.center[0]) / res + (spec.rows as f32 - 1.0) / 2.0).round();
            let c = ((y - spec.center[1]) / res + (spec.cols as f32 - 1.0) / 2.0).round();
            (r >= 0.0 && c >= 0.0 && (r as usize) < spec.rows && (c as usize) < spec.cols)
                .then_some(r as usize * spec.cols + c as usize)
        };
        let cells = spec.cells();
        let mut inv_d = Vec::with_capacity(cells);
        let mut ray_starts = vec![0u32];
        let mut samples = Vec::new();
        // Built in creation order with the sample index k as depth, then
        // renumbered breadth-first.
        let mut node_parent = vec![0u32];
        let mut node_cell = vec![0u32];
        let mut node_near = vec![0f32];
        let mut node_far = vec![0f32];
        let mut node_k = vec![0u32];
        let mut children: HashMap<(u32, u32, u32, u32), u32> = HashMap::new();
        let mut leaf = Vec::with_capacity(cells);
        let mut pairs: Vec<Vec<Shadow>> = vec![Vec::new(); cells];
        for r in 0..spec.rows {
            for c in 0..spec.cols {
                let me = r * spec.cols + c;
                let [x, y] = spec.cell_center(r, c);
                let d = (x * x + y * y).sqrt();
                inv_d.push(1.0 / d);
                // Runs of consecutive samples in one cell: (cell, first k,
                // last k, near, far).
                let mut runs: Vec<(u32, u32, u32, f32, f32)> = Vec::new();
                let mut k = 1u32;
                loop {
                    let s = k as f32 * delta;
                    if s >= d {
                        break;
                    }
                    let f = s / d;
                    if let Some(o) = cell_of(f * x, f * y).filter(|&o| o != me) {
                        let inv_s = 1.0 / s;
                        samples.push((o as u32, inv_s));
                        match runs.last_mut() {
                            Some(run) if run.0 == o as u32 && run.2 + 1 == k => {
                                run.2 = k;
                                run.4 = inv_s;
                            }
                            _ => runs.push((o as u32, k, k, inv_s, inv_s)),
                        }
                        let list = &mut pairs[o];
                        match list.last_mut() {
                            Some(p) if p.target == me as u32 => p.far = inv_s,
                            _ => list.push(Shadow {
                                target: me as u32,
                                near: inv_s,
                                far: inv_s,
                            }),
                        }
                    }
                    k += 1;
                }
                let mut node = 0u32;
                for (o, k0, k1, near, far) in runs {
                    let next = node_parent.len() as u32;
                    node = *children.entry((node, o, k0, k1)).or_insert_with(|| {
                        node_parent.push(node);
                        node_cell.push(o);
                        node_near.push(near);
                        node_far.push(far);
                        node_k.push(k0);
                        next
                    });
                }
                leaf.push(node);
                ray_starts.push(samples.len() as u32);
            }
        }
        let mut order: Vec<usize> = (0..node_parent.len()).collect();
        order.sort_by_key(|&n| node_k[n]); // stable: the root stays first
        let mut new_index = vec![0u32; order.len()];
        for (new, &old) in order.iter().enumerate() {
            new_index[old] = new as u32;
        }
        let nodes = order
            .iter()
            .map(|&old| Node {
                parent: new_index[node_parent[old] as usize],
                cell: node_cell[old],
                near: node_near[old],
                far: node_far[old],
            })
            .collect();
        let leaf = leaf.into_iter().map(|n| new_index[n as usize]).collect();
        let mut shadow_starts = vec![0u32];
        let mut shadows = Vec::new();
        for list in pairs {
            shadows.extend(list);
            shadow_starts.push(shadows.len() as u32);
        }
        Self {
            spec,
            inv_d,
            ray_starts,
            samples,
            shadow_starts,
            shadows,
            nodes,
            leaf,
        }
    }

    /// The table of `spec`, built once per process and shared.
    pub fn shared(spec: &MapGeometry) -> Arc<Self> {
        static TABLES: Mutex<Vec<Arc<OcclusionTable>>> = Mutex::new(Vec::new());
        let mut tables = TABLES.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(t) = tables.iter().find(|t| t.spec == *spec) {
            return t.clone();
        }
        let t = Arc::new(Self::new(*spec));
        tables.push(t.clone());
        t
    }

    /// Number of ray samples (the definition's work per step).
    pub fn samples(&self) -> usize {
        self.samples.len()
    }

    /// Number of prefix-tree nodes (the work of [`Method::Prefixes`]).
    pub fn nodes(&self) -> usize {
        self.nodes.len() - 1
    }

    /// Marks the hidden cells of `heights` (clean terrain, `spec.cells()`)
    /// for a sensor at `hs`.
    pub fn hidden(
        &self,
        heights: &[f32],
        hs: f32,
        method: Method,
        scratch: &mut Scratch,
        hidden: &mut [bool],
    ) {
        let n = self.spec.cells();
        assert!(
            heights.len() == n && hidden.len() == n,
            "one value per cell"
        );
        scratch.a.clear();
        scratch.a.extend(heights.iter().map(|&h| h - hs - SLACK));
        let a = &scratch.a;
        let threshold = |i: usize| (heights[i] - hs) * self.inv_d[i];
        match method {
            Method::Reference => {
                for (i, h) in hidden.iter_mut().enumerate() {
                    let range = self.ray_starts[i] as usize..self.ray_starts[i + 1] as usize;
                    let t = threshold(i);
                    *h = self.samples[range]
                        .iter()
                        .any(|&(o, inv_s)| a[o as usize] * inv_s > t);
                }
            }
            Method::Shadows | Method::Prefixes | Method::Auto => {
                let floor = heights.iter().fold(hs, |m, &h| m.min(h)) + SLACK - FLOOR_MARGIN;
                // The shadow walk's work, counted up to the prefix tree's.
                let budget = self.nodes();
                let mut walk = 0usize;
                for (o, &h) in heights.iter().enumerate() {
                    if h > floor {
                        walk += (self.shadow_starts[o + 1] - self.shadow_starts[o]) as usize;
                        if walk > budget {
                            break;
                        }
                    }
                }
                let use_shadows = match method {
                    Method::Shadows => true,
                    Method::Prefixes => false,
                    _ => walk <= budget,
                };
                if use_shadows {
                    self.walk_shadows(heights, floor, a, hs, hidden);
                } else {
                    self.walk_prefixes(heights, a, hs, &mut scratch.max, hidden);
                }
            }
        }
    }

    fn walk_shadows(&self, heights: &[f32], floor: f32, a: &[f32], hs: f32, hidden: &mut [bool]) {
        hidden.fill(false);
        for (o, &h_o) in heights.iter().enumerate() {
            if h_o <= floor {
                continue;
            }
            let a_o = a[o];
            let range = self.shadow_starts[o] as usize..self.shadow_starts[o + 1] as usize;
            for s in &self.shadows[range] {
                let i = s.target as usize;
                // The largest a_o / s_k over this cell's samples.
                let v = if a_o >= 0.0 {
                    a_o * s.near
                } else {
                    a_o * s.far
                };
                hidden[i] |= v > (heights[i] - hs) * self.inv_d[i];
            }
        }
    }

    fn walk_prefixes(
        &self,
        heights: &[f32],
        a: &[f32],
        hs: f32,
        max: &mut Vec<f32>,
        hidden: &mut [bool],
    ) {
        max.clear();
        max.resize(self.nodes.len(), f32::NEG_INFINITY);
        for (n, node) in self.nodes.iter().enumerate().skip(1) {
            let a_o = a[node.cell as usize];
            let v = a_o * if a_o >= 0.0 { node.near } else { node.far };
            let m = max[node.parent as usize];
            // Heights are finite: no NaN handling needed.
            max[n] = if v > m { v } else { m };
        }
        for (i, h) in hidden.iter_mut().enumerate() {
            *h = max[self.leaf[i] as usize] > (heights[i] - hs) * self.inv_d[i];
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use dreamflow_common::rng::SplitMix64;
    use proptest::prelude::*;

    fn all_methods(h: &[f32], hs: f32) -> Vec<Vec<bool>> {
        let table = OcclusionTable::shared(&MapGeometry::LOCAL);
        let mut scratch = Scratch::default();
        [
            Method::Reference,
            Method::Shadows,
            Method::Prefixes,
            Method::Auto,
        ]
        .into_iter()
        .map(|m| {
            let mut out = vec![false; h.len()];
            table.hidden(h, hs, m, &mut scratch, &mut out);
            out
        })
        .collect()
    }

    #[test]
    fn table_sizes() {
        let t = OcclusionTable::new(MapGeometry::LOCAL);
        assert!(
            t.nodes() < t.samples() / 2,
            "{} nodes, {} samples",
            t.nodes(),
            t.samples()
        );
    }

    #[test]
    fn flat_ground_hides_nothing_and_a_wall_hides_what_is_behind() {
        let spec = MapGeometry::LOCAL;
        let mut h = vec![0f32; spec.cells()];
        assert!(all_methods(&h, 0.45).iter().all(|m| m.iter().all(|&x| !x)));
        // A 1 m wall across row 20 (1.05 m ahead).
        h[20 * spec.cols..21 * spec.cols].fill(1.0);
        for m in all_methods(&h, 0.45) {
            assert!(m[25 * spec.cols..].iter().all(|&x| x), "behind the wall");
            assert!(m[..20 * spec.cols].iter().all(|&x| !x), "in front of it");
        }
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(96))]
        /// Every method gives the definition's bits, on terrains of boxes,
        /// pits and rough ground, for sensor heights around the Go2's.
        #[test]
        fn every_method_equals_the_definition(
            seed in any::<u64>(),
            rough in 0.0f32..0.3,
            pit in any::<bool>(),
            bumps in 0usize..40,
            hs in 0.2f32..0.8,
        ) {
            let spec = MapGeometry::LOCAL;
            let mut rng = SplitMix64::new(seed);
            let mut h: Vec<f32> = (0..spec.cells()).map(|_| rng.uniform(-rough, rough)).collect();
            for _ in 0..bumps {
                let i = (rng.next_u64() % spec.cells() as u64) as usize;
                h[i] = if pit { -rng.uniform(0.2, 1.0) } else { rng.uniform(0.2, 1.5) };
            }
            let m = all_methods(&h, hs);
            for other in &m[1..] {
                prop_assert_eq!(other, &m[0]);
            }
        }
    }
}
