//! Observation assembly against a hand-computed case on the paper layout
//! (base_lin_vel, base_ang_vel, projected_gravity, goal_position,
//! previous_action), and the core's scaling and clipping of it.

use dreamflow_control::messages::{Goal, RobotState};
use dreamflow_control::observation::assemble;
use dreamflow_core::{Dtype, Policy, WeightFile};
use dreamflow_testkit::fixture::{paper_spec, FloatModel};
use dreamflow_testkit::AlignedBuf;

#[test]
fn hand_computed_observation() {
    let buf = AlignedBuf::new(&FloatModel::seeded(paper_spec(1), 1).to_dfw(Dtype::F32));
    let file = WeightFile::parse(buf.bytes()).unwrap();
    let policy = Policy::new(&file).unwrap();
    let cfg = policy.config();
    let state = RobotState {
        base_lin_vel: [0.5, -0.25, 0.0],
        base_ang_vel: [0.0, 0.1, 0.8],
        projected_gravity: [0.0, 0.0, -1.0],
        position: [1.0, 1.0],
        yaw: std::f32::consts::FRAC_PI_2, // facing +y
        ..Default::default()
    };
    // Goal 2 m ahead (along +y) and 30 m to the right of the robot.
    let goal = Goal {
        position: [31.0, 3.0],
        ..Default::default()
    };
    let prev = [0.3, 0.0, -0.2];
    let mut raw = vec![0f32; cfg.obs_dim];
    assemble(cfg, &state, &goal, &prev, &mut raw);
    // In the yaw-aligned body frame: x forward = +y world, y left = -x world.
    let want_raw = [
        0.5, -0.25, 0.0, 0.0, 0.1, 0.8, 0.0, 0.0, -1.0, 2.0, -30.0, 0.3, 0.0, -0.2,
    ];
    for (i, (r, w)) in raw.iter().zip(want_raw).enumerate() {
        assert!((r - w).abs() < 1e-5, "raw[{i}] = {r}, want {w}");
    }
    // Scales 2, 0.25, 1, 0.2, 1 and clip 5 (docs/weight-file.md fixture).
    let mut cond = vec![0f32; cfg.obs_dim];
    assert_eq!(policy.condition_obs(&raw, &mut cond).unwrap(), 0);
    let want = [
        1.0, -0.5, 0.0, 0.0, 0.025, 0.2, 0.0, 0.0, -1.0, 0.4, -5.0, 0.3, 0.0, -0.2,
    ];
    for (i, (c, w)) in cond.iter().zip(want).enumerate() {
        assert!((c - w).abs() < 1e-5, "cond[{i}] = {c}, want {w}");
    }
}
