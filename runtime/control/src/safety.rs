//! Safety: the mode state machine, command clipping, acceleration limits
//! and the stopping ramp. Every command that leaves here is finite and
//! inside the limits, in every mode.
//!
//! Modes and transitions (checked in this order each step):
//!
//! | from | condition | to |
//! |---|---|---|
//! | any | e-stop pressed | Fault (latched) |
//! | any but Fault | policy fault (non-finite observation or output) | Fault |
//! | Fault | reset, e-stop released, command at zero | Idle |
//! | Idle | enable | Ready |
//! | Ready | enable off | Idle |
//! | Ready | inputs fresh and an unreached goal | Active |
//! | Active | enable off, an input stale, or goal reached | Stopping |
//! | Stopping | command at zero | Ready if enabled, else Idle |
//!
//! Outside Active the target command is zero and the output ramps to it at
//! the acceleration limits, so the robot stops within
//! `max(v_max / a_lin, w_max / a_ang)` plus one period.

use crate::config::Limits;

/// The loop's mode.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum Mode {
    /// Not enabled; commands zero.
    Idle = 0,
    /// Enabled, waiting for fresh inputs and a goal; commands zero.
    Ready = 1,
    /// Following the policy.
    Active = 2,
    /// Ramping the command to zero.
    Stopping = 3,
    /// Latched fault (e-stop or policy fault); ramping to zero, then
    /// holding zero until reset.
    Fault = 4,
}

impl Mode {
    /// Decodes a recorded mode byte.
    pub fn from_u8(v: u8) -> Option<Self> {
        Some(match v {
            0 => Self::Idle,
            1 => Self::Ready,
            2 => Self::Active,
            3 => Self::Stopping,
            4 => Self::Fault,
            _ => return None,
        })
    }
}

/// Why the loop is not (or no longer) active, as bit flags.
pub mod reason {
    /// Height map stale.
    pub const MAP_STALE: u16 = 1;
    /// Robot state stale.
    pub const STATE_STALE: u16 = 2;
    /// Goal stale or absent.
    pub const GOAL_STALE: u16 = 4;
    /// Goal reached.
    pub const GOAL_REACHED: u16 = 8;
    /// Operator disabled.
    pub const DISABLED: u16 = 16;
    /// E-stop.
    pub const ESTOP: u16 = 32;
    /// Policy fault (non-finite observation or output).
    pub const POLICY_FAULT: u16 = 64;
}

/// Clips `v` to `[-max, max]`; a non-finite `v` becomes 0.
pub fn clip(v: f32, max: f32) -> f32 {
    if v.is_finite() {
        v.clamp(-max, max)
    } else {
        0.0
    }
}

/// Moves `current` towards `target` by at most `step` (both finite).
pub fn slew(current: f32, target: f32, step: f32) -> f32 {
    current + (target - current).clamp(-step, step)
}

/// Shapes a target command into the command to send: clip to the limits,
/// then limit the change from the previous command by the accelerations.
/// The result is finite and inside the limits whatever `target` is.
pub fn shape(prev: [f32; 3], target: [f32; 3], limits: &Limits, dt_s: f32) -> [f32; 3] {
    let max = [limits.vx_max, limits.vy_max, limits.wz_max];
    let acc = [limits.lin_acc_max, limits.lin_acc_max, limits.ang_acc_max];
    let mut out = [0f32; 3];
    for i in 0..3 {
        let p = clip(prev[i], max[i]);
        let t = clip(target[i], max[i]);
        out[i] = clip(slew(p, t, acc[i] * dt_s), max[i]);
    }
    out
}

/// Inputs of one mode transition.
#[derive(Clone, Copy, Debug, Default)]
pub struct ModeInputs {
    /// Operator enable level.
    pub enable: bool,
    /// E-stop level.
    pub estop: bool,
    /// Fault reset.
    pub reset: bool,
    /// Every input fresh.
    pub inputs_fresh: bool,
    /// A goal exists that is not reached.
    pub goal_pending: bool,
    /// The policy reported a fault this step.
    pub policy_fault: bool,
    /// The last command sent was exactly zero.
    pub at_rest: bool,
}

/// The next mode.
pub fn next_mode(mode: Mode, i: &ModeInputs) -> Mode {
    use Mode::*;
    if i.estop {
        return Fault;
    }
    if i.policy_fault && mode != Fault {
        return Fault;
    }
    match mode {
        Fault if i.reset && i.at_rest => Idle,
        Fault => Fault,
        Idle if i.enable => Ready,
        Idle => Idle,
        Ready if !i.enable => Idle,
        Ready if i.inputs_fresh && i.goal_pending => Active,
        Ready => Ready,
        Active if !i.enable || !i.inputs_fresh || !i.goal_pending => Stopping,
        Active => Active,
        Stopping if i.at_rest => {
            if i.enable {
                Ready
            } else {
                Idle
            }
        }
        Stopping => Stopping,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use Mode::*;

    fn inputs() -> ModeInputs {
        ModeInputs {
            enable: true,
            inputs_fresh: true,
            goal_pending: true,
            at_rest: true,
            ..Default::default()
        }
    }

    #[test]
    fn every_transition() {
        let ok = inputs();
        assert_eq!(
            next_mode(
                Idle,
                &ModeInputs {
                    enable: false,
                    ..ok
                }
            ),
            Idle
        );
        assert_eq!(next_mode(Idle, &ok), Ready);
        assert_eq!(
            next_mode(
                Ready,
                &ModeInputs {
                    enable: false,
                    ..ok
                }
            ),
            Idle
        );
        assert_eq!(
            next_mode(
                Ready,
                &ModeInputs {
                    inputs_fresh: false,
                    ..ok
                }
            ),
            Ready
        );
        assert_eq!(
            next_mode(
                Ready,
                &ModeInputs {
                    goal_pending: false,
                    ..ok
                }
            ),
            Ready
        );
        assert_eq!(next_mode(Ready, &ok), Active);
        assert_eq!(next_mode(Active, &ok), Active);
        assert_eq!(
            next_mode(
                Active,
                &ModeInputs {
                    enable: false,
                    ..ok
                }
            ),
            Stopping
        );
        assert_eq!(
            next_mode(
                Active,
                &ModeInputs {
                    inputs_fresh: false,
                    ..ok
                }
            ),
            Stopping
        );
        assert_eq!(
            next_mode(
                Active,
                &ModeInputs {
                    goal_pending: false,
                    ..ok
                }
            ),
            Stopping
        );
        assert_eq!(
            next_mode(
                Stopping,
                &ModeInputs {
                    at_rest: false,
                    ..ok
                }
            ),
            Stopping
        );
        assert_eq!(next_mode(Stopping, &ok), Ready);
        assert_eq!(
            next_mode(
                Stopping,
                &ModeInputs {
                    enable: false,
                    ..ok
                }
            ),
            Idle
        );
        for m in [Idle, Ready, Active, Stopping, Fault] {
            assert_eq!(
                next_mode(m, &ModeInputs { estop: true, ..ok }),
                Fault,
                "{m:?}"
            );
        }
        for m in [Idle, Ready, Active, Stopping] {
            assert_eq!(
                next_mode(
                    m,
                    &ModeInputs {
                        policy_fault: true,
                        ..ok
                    }
                ),
                Fault,
                "{m:?}"
            );
        }
        assert_eq!(next_mode(Fault, &ok), Fault, "no reset: stays latched");
        assert_eq!(
            next_mode(
                Fault,
                &ModeInputs {
                    reset: true,
                    at_rest: false,
                    ..ok
                }
            ),
            Fault
        );
        assert_eq!(next_mode(Fault, &ModeInputs { reset: true, ..ok }), Idle);
        assert_eq!(
            next_mode(
                Fault,
                &ModeInputs {
                    reset: true,
                    estop: true,
                    ..ok
                }
            ),
            Fault
        );
    }

    #[test]
    fn shape_clips_and_limits_acceleration() {
        let l = Limits::default();
        // 50 Hz: 2 m/s^2 -> 0.04 m/s per tick; 4 rad/s^2 -> 0.08.
        let out = shape([0.0; 3], [5.0, -5.0, 5.0], &l, 0.02);
        assert_eq!(out, [0.04, -0.04, 0.08]);
        let out = shape([0.99, 0.0, 0.0], [5.0, 0.0, 0.0], &l, 0.02);
        assert_eq!(out[0], 1.0);
        let out = shape(
            [0.5, 0.5, 0.5],
            [f32::NAN, f32::INFINITY, f32::NEG_INFINITY],
            &l,
            0.02,
        );
        assert!(out.iter().all(|v| v.is_finite()));
        // Non-finite targets are treated as stop: each axis slews to 0.
        for (o, want) in out.iter().zip([0.46f32, 0.46, 0.42]) {
            assert!((o - want).abs() < 1e-6, "{out:?}");
        }
        // A non-finite previous command is treated as 0.
        let out = shape([f32::NAN, 0.0, 0.0], [0.0; 3], &l, 0.02);
        assert_eq!(out, [0.0; 3]);
    }
}
