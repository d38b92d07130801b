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

/// The deepest penetration an independent check finds: points on a 5 mm
/// grid over the footprint shrunk by 2 mm, each looked up in the world
/// (outside the world counts as an obstacle). Any overlap deeper than about
/// 6 mm puts one of them in an obstacle cell.
fn penetrates(w: &World, model: &TrackingModel, p: &Pose) -> bool {
    let (s, c) = p.yaw.sin_cos();
    let (a, b) = (
        model.footprint[0] / 2.0 - 0.002,
        model.footprint[1] / 2.0 - 0.002,
    );
    let (nx, ny) = (
        (2.0 * a / 0.005).ceil() as i32,
        (2.0 * b / 0.005).ceil() as i32,
    );
    (0..=nx).any(|i| {
        (0..=ny).any(|j| {
            let bx = -a + 2.0 * a * i as f32 / nx as f32;
            let by = -b + 2.0 * b * j as f32 / ny as f32;
            let (x, y) = (p.x + c * bx - s * by, p.y + s * bx + c * by);
            w.cell(x, y)
                .is_none_or(|(r, col)| w.heights[r * w.cols + col].abs() > model.obstacle_height)
        })
    })
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(48))]
    /// Random worlds and commands, steps of 0.02 s and of up to 1 s (a
    /// step moves at most half a cell at a time), checked independently of
    /// the simulator's own collision test.
    #[test]
    fn no_penetration_ever(
        boxes in proptest::collection::vec((0.3f32..7.7, 0.3f32..7.7, 0.1f32..1.5, 0.1f32..1.5, prop_oneof![0.2f32..1.0, -1.0f32..-0.2]), 0..30),
        cmds in proptest::collection::vec((-3.0f32..3.0, -2.0f32..2.0, -4.0f32..4.0), 1..40),
        dt in prop_oneof![Just(0.02f32), 0.001f32..1.0],
        seed in 0u64..1000,
    ) {
        let w = boxes_world(&boxes);
        let model = TrackingModel::default();
        let mut r = Robot::new(Pose { x: 4.0, y: 4.0, yaw: 0.0 }, model, seed);
        prop_assert!(!Robot::collides(&w, &model, &r.pose));
        for (vx, vy, wz) in cmds {
            for _ in 0..10 {
                r.step(&w, [vx, vy, wz], dt);
                prop_assert!(!penetrates(&w, &model, &r.pose), "penetrated at {:?}", r.pose);
                prop_assert!(r.pose.yaw > -std::f32::consts::PI && r.pose.yaw <= std::f32::consts::PI);
            }
        }
    }

    /// The exact overlap test agrees with dense sampling: a pose the
    /// sampling finds inside an obstacle collides, and a pose whose
    /// footprint grown by 1 cm samples clear does not.
    #[test]
    fn exact_overlap_test_agrees_with_dense_sampling(
        boxes in proptest::collection::vec((0.3f32..7.7, 0.3f32..7.7, 0.1f32..1.5, 0.1f32..1.5, 0.2f32..1.0), 1..30),
        x in 0.5f32..7.5,
        y in 0.5f32..7.5,
        yaw in -3.2f32..3.2,
    ) {
        let w = boxes_world(&boxes);
        let model = TrackingModel::default();
        let p = Pose { x, y, yaw };
        if penetrates(&w, &model, &p) {
            prop_assert!(Robot::collides(&w, &model, &p));
        }
        let grown = TrackingModel { footprint: [model.footprint[0] + 0.02, model.footprint[1] + 0.02], ..model };
        if !penetrates(&w, &grown, &p) {
            prop_assert!(!Robot::collides(&w, &model, &p));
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
    // Up to the highest density the generators accept.
    for seed in 0..4 {
        all.push(training(seed, dreamflow_sim::scenario::MAX_DENSITY));
        all.push(pits(seed, dreamflow_sim::scenario::MAX_DENSITY));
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
    use dreamflow_sim::episode::{metrics, Episode, EpisodeConfig};
    use dreamflow_sim::scenario::hallway;
    let s = hallway();
    // Drive straight down the hallway: success, SPL close to 1, no collision.
    let mut ep = Episode::new(s.clone(), 1, &EpisodeConfig::default());
    let rec = loop {
        if let Some(r) = ep.step([0.8, 0.0, 0.0], 0.02) {
            break r;
        }
    };
    assert!(rec.success, "{rec:?}");
    assert_eq!(rec.collisions, 0);
    // Standing still: failure at the time limit.
    let mut ep = Episode::new(s.clone(), 1, &EpisodeConfig::default());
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

fn scenarios_dir() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios")
}

#[test]
fn shipped_scenario_files_are_the_generated_scenarios() {
    use dreamflow_sim::scenario::{self, from_file};
    for (file, generated) in [
        ("hallway.yaml", scenario::hallway()),
        ("maze-easy.yaml", scenario::maze_easy()),
        ("maze-hard.yaml", scenario::maze_hard()),
        ("pits-0.3-seed3.yaml", scenario::pits(3, 0.3)),
    ] {
        let loaded = from_file(&scenarios_dir().join(file), 0).unwrap();
        assert_eq!(loaded.name, generated.name);
        assert_eq!(
            (loaded.start, loaded.goal),
            (generated.start, generated.goal)
        );
        let (a, b) = (&loaded.world, &generated.world);
        assert_eq!(
            (a.cols, a.rows, a.origin, a.resolution),
            (b.cols, b.rows, b.origin, b.resolution)
        );
        let range = 2.0; // heights span at most -1..1 m here
        for (x, y) in a.heights.iter().zip(&b.heights) {
            assert!(
                (x - y).abs() <= range / 131070.0 + 1e-6,
                "{file}: {x} vs {y}"
            );
        }
        assert_eq!(loaded.shortest, generated.shortest, "{file}");
    }
}

#[test]
fn a_ros_occupancy_image_loads_with_sampled_start_and_goal() {
    use dreamflow_sim::scenario::from_file;
    let path = scenarios_dir().join("rooms.yaml");
    let a = from_file(&path, 1).unwrap();
    assert_eq!((a.world.cols, a.world.rows), (80, 60));
    // Black walls became 1 m high; white floor is 1/255 m.
    assert_eq!(a.world.height(0.1, 3.0), 1.0);
    assert!((a.world.height(1.5, 1.5) - 1.0 / 255.0).abs() < 1e-6);
    assert!((a.goal[0] - a.start.x).hypot(a.goal[1] - a.start.y) >= 3.0);
    // The seed picks the start and goal; the same seed the same ones.
    assert_eq!(from_file(&path, 1).unwrap(), a);
    assert_ne!(from_file(&path, 2).unwrap().start, a.start);
}

#[test]
fn a_map_server_yaml_in_trinary_mode_loads_with_walls_and_unknown_as_obstacle() {
    use dreamflow_sim::scenario::from_file;
    let dir = std::env::temp_dir().join(format!("dfsim-trinary-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    // rooms.pgm with a block of map_server's unknown grey (205) in a room.
    let mut pgm = std::fs::read(scenarios_dir().join("rooms.pgm")).unwrap();
    let pixels = pgm.len() - 80 * 60;
    for row in 10..20 {
        for col in 50..60 {
            pgm[pixels + row * 80 + col] = 205;
        }
    }
    std::fs::write(dir.join("rooms.pgm"), &pgm).unwrap();
    // map_server's own YAML: no height_scale (1 m walls), black occupied.
    let yaml = "image: rooms.pgm\nresolution: 0.1\norigin: [0.0, 0.0, 0.0]\nnegate: 0\noccupied_thresh: 0.65\nfree_thresh: 0.196\nmode: trinary\n";
    let path = dir.join("rooms.yaml");
    std::fs::write(&path, yaml).unwrap();
    let heights = from_file(&scenarios_dir().join("rooms.yaml"), 1).unwrap();
    for seed in 1..6 {
        let a = from_file(&path, seed).unwrap();
        let w = &a.world;
        // Walls are 1 m, the floor exactly 0 (not 1/255 m as when the
        // image is read as heights), the grey block a 1 m obstacle.
        assert_eq!(w.height(0.1, 3.0), 1.0);
        assert_eq!(w.height(1.5, 1.5), 0.0);
        assert_eq!(w.height(5.45, 4.55), 1.0, "image row 14, column 54");
        for (k, (x, y)) in w.heights.iter().zip(&heights.world.heights).enumerate() {
            let (r, c) = (k / 80, k % 80);
            let grey = (60 - 20..60 - 10).contains(&r) && (50..60).contains(&c);
            assert_eq!(*x > 0.15, grey || *y > 0.15, "cell ({r}, {c})");
        }
        // The sampled start and goal are never in the unknown block.
        for p in [[a.start.x, a.start.y], a.goal] {
            assert_eq!(w.height(p[0], p[1]), 0.0, "{p:?}");
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_scenario_files_are_typed_errors() {
    use dreamflow_sim::map_file::MapFileError;
    use dreamflow_sim::scenario::from_file;
    let dir = std::env::temp_dir().join(format!("dfsim-bad-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::copy(scenarios_dir().join("rooms.pgm"), dir.join("rooms.pgm")).unwrap();
    let base = std::fs::read_to_string(scenarios_dir().join("rooms.yaml")).unwrap();
    let case = |name: &str, text: String| {
        let p = dir.join(name);
        std::fs::write(&p, text).unwrap();
        from_file(&p, 1).unwrap_err()
    };
    assert!(matches!(
        case("missing.yaml", base.replace("rooms.pgm", "nope.pgm")),
        MapFileError::Io { .. }
    ));
    assert!(matches!(
        case(
            "blocked.yaml",
            format!("{base}start: [0.1, 3.0, 0.0]\ngoal: [4.0, 3.0]\n")
        ),
        MapFileError::Placement(_)
    ));
    let e = case(
        "outside.yaml",
        format!("{base}start: [1.5, 1.5, 0.0]\ngoal: [40.0, 3.0]\n"),
    );
    assert!(e.to_string().contains("outside the world"), "{e}");
    // A closed room: the door is walled up, start and goal on either side.
    std::fs::write(
        dir.join("tiny.pgm"),
        b"P5 4 4 255\n\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00",
    )
    .unwrap();
    let e = case(
        "tiny.yaml",
        "image: tiny.pgm\nresolution: 0.1\norigin: [0, 0, 0]\nheight_scale: 1\n".into(),
    );
    assert!(matches!(e, MapFileError::Placement(_)), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn scenario_file_settings_are_defaults_that_explicit_values_override() {
    use dreamflow_sim::episode::{limits, EpisodeConfig, EpisodeSettings};
    use dreamflow_sim::map_file::MapFileError;
    use dreamflow_sim::scenario::{from_file, from_file_with};
    let dir = std::env::temp_dir().join(format!("dfsim-settings-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::copy(scenarios_dir().join("rooms.pgm"), dir.join("rooms.pgm")).unwrap();
    let base = std::fs::read_to_string(scenarios_dir().join("rooms.yaml")).unwrap();
    let path = dir.join("small-robot.yaml");
    std::fs::write(
        &path,
        format!("{base}time_limit: 10\nsuccess_radius: 0.6\nrobot: {{footprint: [0.5, 0.25], tau_lin: 0.2}}\n"),
    )
    .unwrap();
    let (s, c) = from_file_with(&path, 1, &EpisodeSettings::default()).unwrap();
    assert_eq!((c.time_limit, c.success_radius), (10.0, 0.6));
    assert_eq!((c.model.footprint, c.model.tau_lin), ([0.5, 0.25], 0.2));
    assert_eq!(c.model.tau_ang, EpisodeConfig::default().model.tau_ang);
    assert_eq!(from_file(&path, 1).unwrap(), s);
    // The start, goal and shortest path are for the file's robot.
    let l =
        dreamflow_sim::planner::shortest_path(&s.world, &c.model, [s.start.x, s.start.y], s.goal);
    assert_eq!(l, Some(s.shortest));
    // Explicit values win, key by key.
    let explicit = EpisodeSettings {
        time_limit: Some(15.0),
        ..Default::default()
    };
    let (_, c2) = from_file_with(&path, 1, &explicit).unwrap();
    assert_eq!((c2.time_limit, c2.success_radius), (15.0, 0.6));
    assert_eq!(c2.model, c.model);
    // An explicit value out of range is a typed error naming it.
    let bad = EpisodeSettings {
        success_radius: Some(0.01),
        ..Default::default()
    };
    match from_file_with(&path, 1, &bad) {
        Err(MapFileError::Setting(e)) => assert_eq!(e.limit, limits::SUCCESS_RADIUS),
        other => panic!("{other:?}"),
    }
    // Unknown robot keys are refused; so is a file's value out of range.
    std::fs::write(&path, format!("{base}robot: {{legs: 4}}\n")).unwrap();
    let e = from_file(&path, 1).unwrap_err();
    assert!(e.to_string().contains("unknown field `legs`"), "{e}");
    std::fs::write(&path, format!("{base}time_limit: 1000\n")).unwrap();
    let e = from_file(&path, 1).unwrap_err();
    assert!(
        matches!(
            e,
            MapFileError::Field {
                key: "time_limit",
                ..
            }
        ),
        "{e}"
    );
    // The shipped hallway has no room for a 0.6 m wide robot.
    let hall = std::fs::read_to_string(scenarios_dir().join("hallway.yaml")).unwrap();
    std::fs::copy(scenarios_dir().join("hallway.png"), dir.join("hallway.png")).unwrap();
    std::fs::write(&path, format!("{hall}robot: {{footprint: [0.9, 0.6]}}\n")).unwrap();
    assert!(matches!(
        from_file(&path, 1),
        Err(MapFileError::Placement(_))
    ));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn grid_map_output_holds_the_seen_terrain_in_grid_map_layout() {
    use dreamflow_sim::grid_map::ElevationMapper;
    let mut w = World::flat(8.0, 8.0, 0.1);
    w.set_box([5.0, 3.0], [5.3, 5.0], 0.8);
    let mut robot = Robot::new(
        Pose {
            x: 2.0,
            y: 4.0,
            yaw: 0.05,
        },
        TrackingModel::default(),
        3,
    );
    let mut sensor = Sensor::new(4);
    let mut mapper = ElevationMapper::new(&w, [40, 40], 0.1, &robot.pose, 5);
    let mut local = vec![0f32; MapSpec::LOCAL.cells()];
    let mut starts = std::collections::HashSet::new();
    for _ in 0..150 {
        robot.step(&w, [0.8, 0.0, 0.0], 0.02);
        sensor.scan(&w, &robot.pose, &MapSpec::LOCAL, true, &mut local);
        mapper.update(&w, &robot.pose, &MapSpec::LOCAL, &local);
        starts.insert(mapper.map.start_index);
    }
    let m = &mapper.map;
    assert!(starts.len() > 10, "the circular buffer moved");
    assert!(
        (m.position[0] - robot.pose.x).abs() <= 0.051,
        "the map follows the robot"
    );
    // Read it back with grid_map's formulas, written out independently:
    // buffer (i, j) is element i + j * nx; unwrapped u = (i - si) mod nx;
    // centre = position + length / 2 - (u + 0.5) * res.
    let (nx, ny) = (m.size[0], m.size[1]);
    let (mut known, mut behind_box) = (0, 0);
    for j in 0..ny {
        for i in 0..nx {
            let v = m.data[i + j * nx];
            let u = (i + nx - m.start_index[0]) % nx;
            let q = (j + ny - m.start_index[1]) % ny;
            let x = m.position[0] + nx as f32 * 0.05 - (u as f32 + 0.5) * 0.1;
            let y = m.position[1] + ny as f32 * 0.05 - (q as f32 + 0.5) * 0.1;
            if v.is_finite() {
                known += 1;
                assert!((v - w.height(x, y)).abs() <= 0.0101, "({x}, {y}): {v}");
            } else if x > 5.4 && x < 5.6 && (3.2..4.8).contains(&y) {
                behind_box += 1;
            }
        }
    }
    assert!(known > 500, "{known} cells seen");
    assert!(behind_box > 5, "the shadow of the box stays unknown");
}
