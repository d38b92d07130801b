//! The control loop's logic as a deterministic step function of (inputs,
//! time): accept and validate the new inputs, update the watchdogs, decide
//! the mode, run the policy when active (every `policy_every`-th tick),
//! and shape the command. The clock is an argument, so the very same code
//! runs in real time, in the simulator and in replay. No allocation after
//! construction.

use crate::config::Config;
use crate::messages::{Goal, HeightMap, RobotState, StepInputs};
use crate::observation;
use crate::safety::{self, reason, Mode, ModeInputs};
use crate::watchdog::Watchdog;
use dreamflow_core::capacity::MAX_OBS;
use dreamflow_core::{Policy, TickStatus};

/// Counters of everything refused or noteworthy, since start.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Counters {
    /// Robot states rejected (non-finite or out of range).
    pub rejected_states: u64,
    /// Goals rejected (non-finite).
    pub rejected_goals: u64,
    /// Height maps rejected (wrong size or a non-NaN infinite cell).
    pub rejected_maps: u64,
    /// Policy ticks run.
    pub policy_ticks: u64,
    /// Policy faults (non-finite observation or output).
    pub policy_faults: u64,
    /// Messages (any input) stamped later than the loop's clock at
    /// receipt by more than `timeouts.future_tolerance_s`: rejected.
    pub future_stamps: u64,
    /// Messages (any input) whose stamp is already older than the input's
    /// timeout at receipt: rejected.
    pub old_stamps: u64,
    /// Height maps with fewer known cells than `limits.map_min_known` of
    /// the grid (an all-unknown map among them): not stored, and the map
    /// counts as stale until a map with enough known cells arrives.
    pub sparse_maps: u64,
}

/// What one step decided.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepOutput {
    /// Step index from 0.
    pub tick: u64,
    /// Mode after this step.
    pub mode: Mode,
    /// The command to send `(vx, vy, wz)`: finite and within the limits.
    pub command: [f32; 3],
    /// The policy's action this step (zero when it did not run).
    pub policy_action: [f32; 3],
    /// Whether the policy ran this step.
    pub ran_policy: bool,
    /// The core's status of this step's policy tick.
    pub status: TickStatus,
    /// Why the loop is not active (`safety::reason` bits).
    pub reasons: u16,
}

/// The deterministic controller.
pub struct Controller<'w> {
    cfg: Config,
    policy: Policy<'w>,
    mode: Mode,
    state: RobotState,
    goal: Goal,
    map: HeightMap,
    wd_state: Watchdog,
    wd_goal: Watchdog,
    wd_map: Watchdog,
    future_tol_ns: u64,
    map_sparse: bool,
    have_goal: bool,
    reached_goal: Option<u32>,
    command: [f32; 3],
    policy_cmd: [f32; 3],
    active_ticks: u64,
    tick: u64,
    counters: Counters,
    obs: [f32; MAX_OBS],
}

fn ns(s: f64) -> u64 {
    (s * 1e9).round() as u64
}

impl<'w> Controller<'w> {
    /// A controller in Idle. `cfg` must be validated.
    pub fn new(cfg: Config, policy: Policy<'w>) -> Self {
        let t = &cfg.timeouts;
        Self {
            wd_state: Watchdog::new(ns(t.state_s)),
            wd_goal: Watchdog::new(ns(t.goal_s)),
            wd_map: Watchdog::new(ns(t.map_s)),
            future_tol_ns: ns(t.future_tolerance_s),
            map_sparse: false,
            cfg,
            policy,
            mode: Mode::Idle,
            state: RobotState::default(),
            goal: Goal::default(),
            map: HeightMap::default(),
            have_goal: false,
            reached_goal: None,
            command: [0.0; 3],
            policy_cmd: [0.0; 3],
            active_ticks: 0,
            tick: 0,
            counters: Counters::default(),
            obs: [0.0; MAX_OBS],
        }
    }

    /// The current mode.
    pub fn mode(&self) -> Mode {
        self.mode
    }

    /// The last accepted robot state.
    pub fn last_state(&self) -> &RobotState {
        &self.state
    }

    /// Age (ns) at `now_ns` of the last accepted state, map and goal.
    pub fn input_ages(&self, now_ns: u64) -> [Option<u64>; 3] {
        [
            self.wd_state.age_ns(now_ns),
            self.wd_map.age_ns(now_ns),
            self.wd_goal.age_ns(now_ns),
        ]
    }

    /// Counters since start.
    pub fn counters(&self) -> Counters {
        self.counters
    }

    /// The configuration.
    pub fn config(&self) -> &Config {
        &self.cfg
    }

    /// The policy.
    pub fn policy(&self) -> &Policy<'w> {
        &self.policy
    }

    fn accept_state(&mut self, s: &RobotState) -> bool {
        let fields = s
            .base_lin_vel
            .iter()
            .chain(&s.base_ang_vel)
            .chain(&s.projected_gravity)
            .chain(&s.joint_pos)
            .chain(&s.joint_vel)
            .chain(&s.position)
            .chain(core::iter::once(&s.yaw));
        let finite = fields.into_iter().all(|v| v.is_finite());
        let speed = s.base_lin_vel.iter().map(|v| v * v).sum::<f32>().sqrt();
        let g = s
            .projected_gravity
            .iter()
            .map(|v| v * v)
            .sum::<f32>()
            .sqrt();
        finite && speed <= self.cfg.limits.state_speed_max && (0.5..=1.5).contains(&g)
    }

    /// The time a message received at `now_ns` with stamp `stamp_ns`
    /// counts from, or `None` (counted) when the stamp is implausible:
    /// later than `now_ns` by more than the future tolerance, or already
    /// older than the input's timeout. The time is `min(stamp, now)`: a
    /// stamp can make a message older, never fresher, than its receipt on
    /// the loop's own clock.
    fn stamp_time(&mut self, now_ns: u64, stamp_ns: u64, timeout_ns: u64) -> Option<u64> {
        if stamp_ns > now_ns.saturating_add(self.future_tol_ns) {
            self.counters.future_stamps += 1;
            return None;
        }
        if now_ns.saturating_sub(stamp_ns) > timeout_ns {
            self.counters.old_stamps += 1;
            return None;
        }
        Some(stamp_ns.min(now_ns))
    }

    /// One step at time `now_ns` (the loop's clock) with what arrived.
    pub fn step(&mut self, now_ns: u64, inputs: &StepInputs) -> StepOutput {
        if let Some(s) = &inputs.state {
            if !self.accept_state(s) {
                self.counters.rejected_states += 1;
            } else if let Some(t) = self.stamp_time(now_ns, s.stamp_ns, self.wd_state.timeout_ns())
            {
                self.state = *s;
                self.wd_state.feed(t);
            }
        }
        if let Some(g) = &inputs.goal {
            if !g.position.iter().all(|v| v.is_finite()) {
                self.counters.rejected_goals += 1;
            } else if let Some(t) = self.stamp_time(now_ns, g.stamp_ns, self.wd_goal.timeout_ns()) {
                self.goal = *g;
                self.have_goal = true;
                self.wd_goal.feed(t);
            }
        }
        if let Some(m) = &inputs.map {
            let cells = self.policy.config().map.cells();
            let ok = m.len as usize == cells
                && m.cells[..cells].iter().all(|v| v.is_nan() || v.is_finite());
            if !ok {
                self.counters.rejected_maps += 1;
            } else if let Some(t) = self.stamp_time(now_ns, m.stamp_ns, self.wd_map.timeout_ns()) {
                let known = m.cells[..cells].iter().filter(|v| !v.is_nan()).count();
                // At least one known cell, and at least the configured
                // share: an all-unknown map is stale whatever the share.
                let min = (self.cfg.limits.map_min_known as f64 * cells as f64).ceil() as usize;
                if known == 0 || known < min {
                    self.counters.sparse_maps += 1;
                    self.map_sparse = true;
                } else {
                    self.map_sparse = false;
                    self.map.stamp_ns = m.stamp_ns;
                    self.map.len = m.len;
                    self.map.cells[..cells].copy_from_slice(&m.cells[..cells]);
                    self.wd_map.feed(t);
                }
            }
        }
        let op = inputs.operator;
        let mut reasons = 0u16;
        if self.map_sparse || self.wd_map.is_stale(now_ns) {
            reasons |= reason::MAP_STALE;
        }
        if self.wd_state.is_stale(now_ns) {
            reasons |= reason::STATE_STALE;
        }
        if !self.have_goal || self.wd_goal.is_stale(now_ns) {
            reasons |= reason::GOAL_STALE;
        }
        let g = observation::goal_in_body(&self.state, &self.goal);
        let dist = (g[0] * g[0] + g[1] * g[1]).sqrt();
        if self.have_goal && dist <= self.cfg.limits.goal_tolerance {
            self.reached_goal = Some(self.goal.id);
        }
        if self.reached_goal == Some(self.goal.id) {
            reasons |= reason::GOAL_REACHED;
        }
        if !op.enable {
            reasons |= reason::DISABLED;
        }
        if op.estop {
            reasons |= reason::ESTOP;
        }
        let mut mi = ModeInputs {
            enable: op.enable,
            estop: op.estop,
            reset: op.reset,
            inputs_fresh: reasons & (reason::MAP_STALE | reason::STATE_STALE | reason::GOAL_STALE)
                == 0,
            goal_pending: self.have_goal && reasons & reason::GOAL_REACHED == 0,
            policy_fault: false,
            at_rest: self.command == [0.0; 3],
        };
        let prev = self.mode;
        let mut mode = safety::next_mode(prev, &mi);
        let mut out_action = [0f32; 3];
        let mut status = TickStatus::default();
        let mut ran = false;
        if mode == Mode::Active {
            let cfg = self.policy.config();
            let d = cfg.obs_dim;
            observation::assemble(
                cfg,
                &self.state,
                &self.goal,
                &self.command,
                &mut self.obs[..d],
            );
            if prev != Mode::Active {
                self.active_ticks = 0;
                // Entering Active: the history starts from the current
                // observation (a reset is a gap in the stream).
                let _ = self.policy.reset_history(&self.obs[..d]);
            }
            if self
                .active_ticks
                .is_multiple_of(self.cfg.rates.policy_every as u64)
            {
                let cells = self.policy.config().map.cells();
                match self.policy.tick(&self.map.cells[..cells], &self.obs[..d]) {
                    Ok(out) => {
                        ran = true;
                        status = out.status;
                        out_action = out.action;
                        self.counters.policy_ticks += 1;
                        if out.status.is_ok() {
                            self.policy_cmd = out.action;
                        } else {
                            mi.policy_fault = true;
                        }
                    }
                    Err(_) => mi.policy_fault = true,
                }
                if mi.policy_fault {
                    self.counters.policy_faults += 1;
                    reasons |= reason::POLICY_FAULT;
                    mode = safety::next_mode(mode, &mi);
                }
            }
            self.active_ticks += 1;
        }
        let target = if mode == Mode::Active {
            self.policy_cmd
        } else {
            [0.0; 3]
        };
        if mode != Mode::Active {
            self.policy_cmd = [0.0; 3];
        }
        let dt = 1.0 / self.cfg.rates.loop_hz as f32;
        self.command = safety::shape(self.command, target, &self.cfg.limits, dt);
        self.mode = mode;
        let out = StepOutput {
            tick: self.tick,
            mode,
            command: self.command,
            policy_action: out_action,
            ran_policy: ran,
            status,
            reasons,
        };
        self.tick += 1;
        out
    }
}
