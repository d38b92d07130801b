//! Environment steps per second on one pinned core, producing both maps
//! every step (the local one with occlusion), in an 8 m x 8 m world with
//! random boxes. Prints the figure (recorded in `docs/simulator.md`).
//!
//! Reproduce: `cargo bench -p dreamflow-sim --bench sim_steps`

use dreamflow_sim::{MapSpec, Pose, Robot, Sensor, TrackingModel, World};
use dreamflow_testkit::rng::SplitMix64;
use std::time::Instant;

fn world(seed: u64) -> World {
    let mut w = World::flat(8.0, 8.0, 0.1);
    let mut rng = SplitMix64::new(seed);
    for _ in 0..25 {
        let (x, y) = (rng.uniform(0.5, 7.5), rng.uniform(0.5, 7.5));
        let (sx, sy) = (rng.uniform(0.2, 0.8), rng.uniform(0.2, 0.8));
        if (x - 4.0).abs() < 1.0 && (y - 4.0).abs() < 1.0 {
            continue;
        }
        w.set_box(
            [x - sx / 2.0, y - sy / 2.0],
            [x + sx / 2.0, y + sy / 2.0],
            rng.uniform(0.3, 1.0),
        );
    }
    w
}

fn main() {
    // One thread, so one core; `taskset -c 1` pins it if wanted.
    let w = world(1);
    let mut robot = Robot::new(
        Pose {
            x: 4.0,
            y: 4.0,
            yaw: 0.3,
        },
        TrackingModel::default(),
        1,
    );
    let mut sensor = Sensor::new(2);
    let mut local = vec![0f32; MapSpec::LOCAL.cells()];
    let mut ext = vec![0f32; MapSpec::EXTENDED.cells()];
    let mut rng = SplitMix64::new(3);
    let mut cmd = [0.5f32, 0.0, 0.3];
    let steps = 20_000;
    let t0 = Instant::now();
    for k in 0..steps {
        if k % 50 == 0 {
            cmd = [
                rng.uniform(-1.0, 1.0),
                rng.uniform(-0.5, 0.5),
                rng.uniform(-1.0, 1.0),
            ];
        }
        robot.step(&w, cmd, 0.02);
        sensor.observe(
            &w,
            &robot.pose,
            (&MapSpec::LOCAL, &MapSpec::EXTENDED),
            &mut local,
            &mut ext,
        );
        std::hint::black_box((&local, &ext));
    }
    let dt = t0.elapsed().as_secs_f64();
    println!(
        "{steps} environment steps (robot step + occluded 30x20 local map + 60x40 extended map): {:.0} steps/s on one core ({:.1} us/step); {} collisions",
        steps as f64 / dt,
        dt / steps as f64 * 1e6,
        robot.collisions
    );
}
