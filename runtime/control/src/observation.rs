//! Assembles the raw observation vector in the order, and with the terms,
//! the weight file declares (`ModelConfig::obs_terms`). Values are raw
//! physical units; the core applies each term's scale and clip.
//!
//! `goal_position` is the goal in the yaw-aligned body frame:
//! `R(-yaw) * (goal - position)`; `goal_distance` its norm;
//! `previous_action` the command last sent.

use crate::messages::{Goal, RobotState};
use dreamflow_core::{ModelConfig, ObsTermKind};

/// Goal position in the yaw-aligned body frame.
pub fn goal_in_body(state: &RobotState, goal: &Goal) -> [f32; 2] {
    let dx = goal.position[0] - state.position[0];
    let dy = goal.position[1] - state.position[1];
    let (s, c) = state.yaw.sin_cos();
    [c * dx + s * dy, -s * dx + c * dy]
}

/// Writes the raw observation into `out` (`cfg.obs_dim` values).
pub fn assemble(
    cfg: &ModelConfig,
    state: &RobotState,
    goal: &Goal,
    prev_action: &[f32; 3],
    out: &mut [f32],
) {
    let g = goal_in_body(state, goal);
    let mut at = 0;
    for term in &cfg.obs_terms {
        let src: &[f32] = match term.kind {
            ObsTermKind::BaseLinVel => &state.base_lin_vel,
            ObsTermKind::BaseAngVel => &state.base_ang_vel,
            ObsTermKind::ProjectedGravity => &state.projected_gravity,
            ObsTermKind::GoalPosition => &g,
            ObsTermKind::PreviousAction => prev_action,
            ObsTermKind::JointPos => &state.joint_pos,
            ObsTermKind::JointVel => &state.joint_vel,
            ObsTermKind::GoalDistance => &[0.0],
        };
        let n = term.size;
        if term.kind == ObsTermKind::GoalDistance {
            out[at] = (g[0] * g[0] + g[1] * g[1]).sqrt();
        } else {
            out[at..at + n].copy_from_slice(&src[..n]);
        }
        at += n;
    }
}
