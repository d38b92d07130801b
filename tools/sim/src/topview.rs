//! A top-view picture of a world and what happened in it, as PNG: ground
//! in light grays (darker is lower), obstacles from amber (low) to dark
//! brown (high), pits in blue; paths, discs, circles and footprints drawn
//! over it. World +x points right and +y up.

use crate::robot::{Pose, TrackingModel};
use crate::world::World;
use std::path::Path;

/// RGB colour.
pub type Rgb = [u8; 3];

/// Colours used by the `dreamflow sim` pictures.
pub mod colour {
    use super::Rgb;
    /// The robot's trajectory.
    pub const TRAJECTORY: Rgb = [220, 30, 30];
    /// The planner's shortest path.
    pub const PLAN: Rgb = [40, 90, 230];
    /// The start.
    pub const START: Rgb = [20, 160, 60];
    /// The goal and its success radius.
    pub const GOAL: Rgb = [240, 140, 0];
    /// Footprint outlines.
    pub const FOOTPRINT: Rgb = [0, 0, 0];
}

/// An RGB picture of a world.
#[derive(Clone, Debug)]
pub struct TopView {
    /// Width (pixels).
    pub width: usize,
    /// Height (pixels).
    pub height: usize,
    /// Row-major pixels, row 0 at the top (max y).
    pub pixels: Vec<Rgb>,
    px_per_m: f32,
    origin: [f32; 2],
}

fn terrain_colour(h: f32, obstacle: f32) -> Rgb {
    if h > obstacle {
        let t = ((h - obstacle) / 1.0).clamp(0.0, 1.0);
        let mix = |a: f32, b: f32| (a + (b - a) * t) as u8;
        [mix(230.0, 90.0), mix(170.0, 50.0), mix(60.0, 20.0)]
    } else if h < -obstacle {
        let t = ((-h - obstacle) / 1.0).clamp(0.0, 1.0);
        let mix = |a: f32, b: f32| (a + (b - a) * t) as u8;
        [mix(120.0, 10.0), mix(170.0, 40.0), mix(240.0, 120.0)]
    } else {
        let g = (225.0 + h / obstacle * 25.0).clamp(190.0, 250.0) as u8;
        [g, g, g]
    }
}

impl TopView {
    /// The terrain of `world`, `px_per_cell` pixels per cell side.
    pub fn new(world: &World, model: &TrackingModel, px_per_cell: usize) -> Self {
        let k = px_per_cell.max(1);
        let (width, height) = (world.cols * k, world.rows * k);
        let mut pixels = vec![[0u8; 3]; width * height];
        for (y, row) in pixels.chunks_exact_mut(width).enumerate() {
            let r = world.rows - 1 - y / k;
            for (x, px) in row.iter_mut().enumerate() {
                let h = world.heights[r * world.cols + x / k];
                *px = terrain_colour(h, model.obstacle_height);
            }
        }
        Self {
            width,
            height,
            pixels,
            px_per_m: k as f32 / world.resolution,
            origin: world.origin,
        }
    }

    fn to_px(&self, p: [f32; 2]) -> [f32; 2] {
        [
            (p[0] - self.origin[0]) * self.px_per_m,
            self.height as f32 - (p[1] - self.origin[1]) * self.px_per_m,
        ]
    }

    fn put(&mut self, x: f32, y: f32, c: Rgb) {
        if x >= 0.0 && y >= 0.0 && (x as usize) < self.width && (y as usize) < self.height {
            self.pixels[y as usize * self.width + x as usize] = c;
        }
    }

    /// The colour at world point `p`, if inside.
    pub fn at(&self, p: [f32; 2]) -> Option<Rgb> {
        let [x, y] = self.to_px(p);
        (x >= 0.0 && y >= 0.0 && (x as usize) < self.width && (y as usize) < self.height)
            .then(|| self.pixels[y as usize * self.width + x as usize])
    }

    /// A segment, 2 pixels wide.
    pub fn line(&mut self, a: [f32; 2], b: [f32; 2], c: Rgb) {
        let (pa, pb) = (self.to_px(a), self.to_px(b));
        let n = ((pb[0] - pa[0]).abs().max((pb[1] - pa[1]).abs()).ceil() as usize).max(1);
        for k in 0..=n {
            let t = k as f32 / n as f32;
            let (x, y) = (pa[0] + (pb[0] - pa[0]) * t, pa[1] + (pb[1] - pa[1]) * t);
            for (dx, dy) in [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)] {
                self.put(x + dx - 0.5, y + dy - 0.5, c);
            }
        }
    }

    /// A polyline.
    pub fn path(&mut self, points: &[[f32; 2]], c: Rgb) {
        for w in points.windows(2) {
            self.line(w[0], w[1], c);
        }
    }

    /// A filled disc of radius `r` (m).
    pub fn disc(&mut self, p: [f32; 2], r: f32, c: Rgb) {
        let [cx, cy] = self.to_px(p);
        let rp = r * self.px_per_m;
        let n = rp.ceil() as i64;
        for dy in -n..=n {
            for dx in -n..=n {
                if ((dx * dx + dy * dy) as f32) <= rp * rp {
                    self.put(cx + dx as f32, cy + dy as f32, c);
                }
            }
        }
    }

    /// A circle of radius `r` (m).
    pub fn circle(&mut self, p: [f32; 2], r: f32, c: Rgb) {
        let n = 64;
        let pts: Vec<[f32; 2]> = (0..=n)
            .map(|k| {
                let a = k as f32 / n as f32 * std::f32::consts::TAU;
                [p[0] + r * a.cos(), p[1] + r * a.sin()]
            })
            .collect();
        self.path(&pts, c);
    }

    /// The footprint's outline at `pose`.
    pub fn footprint(&mut self, pose: &Pose, model: &TrackingModel, c: Rgb) {
        let [l, w] = [model.footprint[0] / 2.0, model.footprint[1] / 2.0];
        let (s, co) = pose.yaw.sin_cos();
        let corner = |bx: f32, by: f32| [pose.x + co * bx - s * by, pose.y + s * bx + co * by];
        let pts = [
            corner(l, w),
            corner(-l, w),
            corner(-l, -w),
            corner(l, -w),
            corner(l, w),
            corner(l * 1.3, 0.0),
        ];
        self.path(&pts[..5], c);
        self.line(corner(0.0, 0.0), pts[5], c);
    }

    /// Writes the picture as an 8-bit RGB PNG.
    pub fn write_png(&self, path: &Path) -> std::io::Result<()> {
        let file = std::fs::File::create(path)?;
        let mut enc = png::Encoder::new(
            std::io::BufWriter::new(file),
            self.width as u32,
            self.height as u32,
        );
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let data: Vec<u8> = self.pixels.iter().flatten().copied().collect();
        enc.write_header()
            .and_then(|mut w| w.write_image_data(&data))
            .map_err(|e| std::io::Error::other(e.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn draws_terrain_and_paths_where_they_are() {
        let mut w = World::flat(4.0, 2.0, 0.1);
        w.set_box([3.0, 1.0], [3.5, 1.5], 0.8);
        w.set_box([0.5, 0.2], [0.8, 0.5], -0.5);
        let m = TrackingModel::default();
        let mut v = TopView::new(&w, &m, 4);
        assert_eq!((v.width, v.height), (160, 80));
        assert_eq!(v.at([1.0, 1.0]), Some([225, 225, 225]), "flat ground");
        let boxc = v.at([3.25, 1.25]).unwrap();
        assert!(boxc[0] > boxc[2], "box is brown: {boxc:?}");
        let pit = v.at([0.65, 0.35]).unwrap();
        assert!(pit[2] > pit[0], "pit is blue: {pit:?}");
        v.path(&[[0.2, 1.8], [2.0, 1.8]], colour::TRAJECTORY);
        assert_eq!(v.at([1.1, 1.8]), Some(colour::TRAJECTORY));
        v.disc([2.0, 0.5], 0.2, colour::GOAL);
        assert_eq!(v.at([2.1, 0.5]), Some(colour::GOAL));
        let path = std::env::temp_dir().join(format!("dfsim-top-{}.png", std::process::id()));
        v.write_png(&path).unwrap();
        let img = crate::map_file::decode_image(&std::fs::read(&path).unwrap()).unwrap();
        assert_eq!((img.width, img.height), (160, 80));
        std::fs::remove_file(&path).unwrap();
    }
}
