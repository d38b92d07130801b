//! The simulator's promises: no penetration ever (property test over random
//! commands and worlds), occlusion hides what lies behind an obstacle and
//! nothing else, the extended map is exact, and the same seed gives the
//! same bits.

use dreamflow_sim::{MapSpec, Pose, Robot, Sensor, TrackingModel, World};
use proptest::prelude::*;

fn boxes_world(boxes: &[(f32, f32, f32, f32, f32)]) -> World {
    let mut w = World::flat(8.0, 8.0, 0.1);
    for &(x, y, sx, sy, h) in boxes {
        // Keep the start free: skip boxes reaching into [3.5, 4.5] x [3.7, 4.3].
        if x + sx / 2.0 > 3.5 && x - sx / 2.0 < 4.5 && y + sy / 2.0 > 3.7 && y - sy / 2.0 < 4.3 {
            continue;
        }
        w.set_box(
            [x - sx / 2.0, y - sy / 2.0],
            [x + sx / 2.0, y + sy / 2.0],
            h,
        );
    }
    w
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]
    #[test]
    fn no_penetration_ever(
        boxes in proptest::collection::vec((0.3f32..7.7, 0.3f32..7.7, 0.1f32..1.5, 0.1f32..1.5, prop_oneof![0.2f32..1.0, -1.0f32..-0.2]), 0..30),
        cmds in proptest::collection::vec((-1.5f32..1.5, -1.0f32..1.0, -2.0f32..2.0), 1..40),
        seed in 0u64..1000,
    ) {
        let w = boxes_world(&boxes);
        let model = TrackingModel::default();
        let mut r = Robot::new(Pose { x: 4.0, y: 4.0, yaw: 0.0 }, model, seed);
        prop_assert!(!Robot::collides(&w, &model, &r.pose));
        for (vx, vy, wz) in cmds {
            for _ in 0..10 {
                r.step(&w, [vx, vy, wz], 0.02);
                prop_assert!(!Robot::collides(&w, &model, &r.pose), "penetrated at {:?}", r.pose);
            }
        }
    }
}

#[test]
fn walls_block_and_count_one_collision_per_contact() {
    let mut w = World::flat(8.0, 8.0, 0.1);
    w.set_box([5.0, 0.0], [5.3, 8.0], 1.0); // a wall across x = 5..5.3
    let mut r = Robot::new(
        Pose {
            x: 4.0,
            y: 4.0,
            yaw: 0.0,
        },
        TrackingModel::default(),
        1,
    );
    for _ in 0..200 {
        r.step(&w, [1.0, 0.0, 0.0], 0.02);
    }
    assert!(
        r.pose.x < 5.0 - 0.35 + 0.06,
        "stopped at the wall: {:?}",
        r.pose
    );
    assert!(r.pose.x > 4.5, "moved towards it: {:?}", r.pose);
    assert_eq!(r.collisions, 1, "one contact, however long");
    for _ in 0..50 {
        r.step(&w, [-1.0, 0.0, 0.0], 0.02);
    }
    for _ in 0..100 {
        r.step(&w, [1.0, 0.0, 0.0], 0.02);
    }
    assert_eq!(r.collisions, 2, "a second contact after backing off");
}

#[test]
fn occlusion_hides_what_is_behind_a_wall_only() {
    let mut w = World::flat(8.0, 8.0, 0.1);
    // A 1 m high wall 1.0 m ahead of the robot, 0.2 m thick.
    w.set_box([5.0, 0.0], [5.2, 8.0], 1.0);
    let pose = Pose {
        x: 4.0,
        y: 4.0,
        yaw: 0.0,
    };
    let spec = MapSpec::LOCAL;
    let mut s = Sensor::new(1);
    let mut local = vec![0f32; spec.cells()];
    s.scan(&w, &pose, &spec, true, &mut local);
    let (mut hidden_behind, mut cells_behind, mut hidden_front) = (0, 0, 0);
    for r in 0..spec.rows {
        for c in 0..spec.cols {
            let [bx, _] = spec.cell_center(r, c);
            let v = local[r * spec.cols + c];
            if bx > 1.25 {
                cells_behind += 1;
                hidden_behind += v.is_nan() as u32;
            } else if bx < 0.95 {
                hidden_front += v.is_nan() as u32;
            } else if (1.05..1.15).contains(&bx) {
                assert!((v - 1.0).abs() < 0.02, "wall top visible: {v}");
            }
        }
    }
    assert_eq!(hidden_front, 0, "nothing in front of the wall is hidden");
    assert_eq!(
        hidden_behind, cells_behind,
        "everything behind the wall is hidden"
    );
    let mut ext = vec![0f32; MapSpec::EXTENDED.cells()];
    s.scan(&w, &pose, &MapSpec::EXTENDED, false, &mut ext);
    assert!(
        ext.iter().all(|v| v.is_finite()),
        "the extended map is unoccluded"
    );
}

#[test]
fn extended_map_is_exact_and_yaw_aligned() {
    let mut w = World::flat(8.0, 8.0, 0.1);
    w.set_box([4.41, 5.41], [4.49, 5.49], 0.7); // one cell, centre (4.45, 5.45)
                                                // Facing +y: the box is 1.45 m ahead, 0.55 m to the left (body +y).
    let pose = Pose {
        x: 5.0,
        y: 4.0,
        yaw: std::f32::consts::FRAC_PI_2,
    };
    let spec = MapSpec::EXTENDED;
    let mut ext = vec![0f32; spec.cells()];
    Sensor::new(1).scan(&w, &pose, &spec, false, &mut ext);
    let (r, c) = (0..spec.rows)
        .flat_map(|r| (0..spec.cols).map(move |c| (r, c)))
        .find(|&(r, c)| ext[r * spec.cols + c] == 0.7)
        .expect("box seen");
    let [bx, by] = spec.cell_center(r, c);
    assert!(
        (bx - 1.45).abs() < 0.01 && (by - 0.55).abs() < 0.01,
        "box at body ({bx}, {by})"
    );
    assert_eq!(ext.iter().filter(|&&v| v == 0.7).count(), 1);
}

#[test]
fn same_seed_same_bits() {
    let run = |seed: u64| {
        let w = boxes_world(&[(6.0, 4.0, 0.5, 2.0, 0.5), (2.0, 3.0, 1.0, 0.5, -0.5)]);
        let mut r = Robot::new(
            Pose {
                x: 4.0,
                y: 4.0,
                yaw: 0.1,
            },
            TrackingModel::default(),
            seed,
        );
        let mut s = Sensor::new(seed + 1);
        let mut local = vec![0f32; MapSpec::LOCAL.cells()];
        let mut trace = Vec::new();
        for k in 0..300 {
            let cmd = [((k / 30) as f32 * 0.7).sin(), 0.2, ((k / 45) as f32).cos()];
            r.step(&w, cmd, 0.02);
            s.scan(&w, &r.pose, &MapSpec::LOCAL, true, &mut local);
            trace.push((r.pose.x.to_bits(), r.pose.y.to_bits(), r.pose.yaw.to_bits()));
            trace.extend(local.iter().map(|v| (v.to_bits(), 0, 0)));
        }
        (trace, r.collisions)
    };
    assert_eq!(run(7), run(7));
    assert_ne!(run(7).0, run(8).0, "the seed matters");
}

#[test]
fn generated_scenarios_are_solvable() {
    use dreamflow_sim::planner::shortest_path;
    use dreamflow_sim::scenario::{hallway, maze_easy, maze_hard, pits, training};
    let model = TrackingModel::default();
    let mut all = vec![hallway(), maze_easy(), maze_hard()];
    for seed in 0..12 {
        all.push(training(seed, 0.05 + 0.04 * seed as f32));
        all.push(pits(seed, 0.2));
    }
    for s in &all {
        let l = shortest_path(&s.world, &model, [s.start.x, s.start.y], s.goal)
            .unwrap_or_else(|| panic!("{} unsolvable", s.name));
        assert!((l - s.shortest).abs() < 1e-4);
        assert!(
            !Robot::collides(&s.world, &model, &s.start),
            "{} starts in collision",
            s.name
        );
    }
    let (easy, hard) = (maze_easy(), maze_hard());
    assert!(
        hard.shortest > 2.0 * easy.shortest,
        "hard goal lies behind dead ends"
    );
    assert!(
        all.iter()
            .any(|s| s.world.heights.iter().any(|&h| h < -0.15)),
        "pits present"
    );
}

#[test]
fn episode_metrics() {
    use dreamflow_sim::episode::{metrics, Episode};
    use dreamflow_sim::scenario::hallway;
    let s = hallway();
    // Drive straight down the hallway: success, SPL close to 1, no collision.
    let mut ep = Episode::new(s.clone(), 1);
    let rec = loop {
        if let Some(r) = ep.step([0.8, 0.0, 0.0], 0.02) {
            break r;
        }
    };
    assert!(rec.success, "{rec:?}");
    assert_eq!(rec.collisions, 0);
    // Standing still: failure at the time limit.
    let mut ep = Episode::new(s.clone(), 1);
    let fail = loop {
        if let Some(r) = ep.step([0.0; 3], 0.02) {
            break r;
        }
    };
    assert!(!fail.success && (fail.time_s - 20.0).abs() < 0.03);
    let (sr, spl, cr) = metrics(&[rec, fail]);
    assert_eq!(sr, 0.5);
    assert!(spl > 0.45 && spl <= 0.5, "{spl}");
    assert_eq!(cr, 0.0);
}
