//! The controller against the safety requirements: every mode
//! transition in a running loop, every watchdog, the limits, goal reached,
//! rejected inputs, policy faults and the policy rate. Seeded test-fixture
//! weights (not trained); a kinematic stand-in for the robot.

mod common;

use common::*;
use dreamflow_control::config::Config;
use dreamflow_control::safety::{reason, Mode};
use dreamflow_core::WeightFile;

fn cfg() -> Config {
    Config::default()
}

fn assert_within_limits(c: &Config, cmd: [f32; 3]) {
    let l = &c.limits;
    assert!(cmd.iter().all(|v| v.is_finite()), "{cmd:?}");
    assert!(
        cmd[0].abs() <= l.vx_max && cmd[1].abs() <= l.vy_max && cmd[2].abs() <= l.wz_max,
        "{cmd:?}"
    );
}

#[test]
fn idle_ready_active_stopping_idle_with_limits_respected() {
    let buf = greedy_fixture();
    let file = WeightFile::parse(buf.bytes()).unwrap();
    let c = cfg();
    let mut ctl = controller(&file, c.clone());
    let mut w = World::new(24);
    w.operator.enable = false;
    assert_eq!(w.step(&mut ctl).mode, Mode::Idle);
    w.operator.enable = true;
    assert_eq!(w.step(&mut ctl).mode, Mode::Ready);
    let first = w.step(&mut ctl);
    assert_eq!(first.mode, Mode::Active);
    assert!(first.ran_policy);
    let (dv, dw) = (c.limits.lin_acc_max / 50.0, c.limits.ang_acc_max / 50.0);
    let mut prev = first.command;
    for _ in 0..100 {
        let out = w.step(&mut ctl);
        assert_eq!(out.mode, Mode::Active);
        assert_within_limits(&c, out.command);
        assert!((out.command[0] - prev[0]).abs() <= dv + 1e-6);
        assert!((out.command[2] - prev[2]).abs() <= dw + 1e-6);
        prev = out.command;
    }
    assert_eq!(prev, [1.0, -1.0, 1.0], "saturated at the limits");
    w.operator.enable = false;
    let out = w.step(&mut ctl);
    assert_eq!(out.mode, Mode::Stopping);
    assert!(out.reasons & reason::DISABLED != 0);
    let mut steps = 1;
    loop {
        let out = w.step(&mut ctl);
        assert_within_limits(&c, out.command);
        steps += 1;
        if out.mode != Mode::Stopping {
            assert_eq!(out.mode, Mode::Idle);
            break;
        }
        assert!(steps < 100, "never stopped");
    }
    // 1 m/s at 2 m/s^2 and 1 rad/s at 4 rad/s^2: 25 ramp steps, then one
    // more step to see the command at rest.
    assert!(
        steps as f64 * 0.02 <= c.stop_time_bound_s() + 0.02,
        "{steps} steps"
    );
}

/// Runs to Active, then `cut` removes one input, and checks that the
/// watchdog fires on time with reason bit `expect` and the robot stops
/// within the stopping bound.
fn watchdog_case(cut: impl Fn(&mut World), expect: u16) {
    let buf = greedy_fixture();
    let file = WeightFile::parse(buf.bytes()).unwrap();
    let c = cfg();
    let mut ctl = controller(&file, c.clone());
    let mut w = World::new(24);
    for _ in 0..40 {
        w.step(&mut ctl);
    }
    assert_eq!(ctl.mode(), Mode::Active);
    cut(&mut w);
    let t_cut = w.t_ns;
    let mut stopped_at = None;
    let mut stop_started = None;
    for _ in 0..400 {
        let out = w.step(&mut ctl);
        assert_within_limits(&c, out.command);
        if out.mode == Mode::Stopping && stop_started.is_none() {
            stop_started = Some(w.t_ns);
            assert!(out.reasons & expect != 0, "reasons {:#x}", out.reasons);
        }
        if stop_started.is_some() && out.command == [0.0; 3] {
            stopped_at = Some(w.t_ns);
            break;
        }
    }
    let started = stop_started.expect("watchdog fired");
    let stopped = stopped_at.expect("robot stopped");
    let timeout_ns = match expect {
        reason::STATE_STALE => c.timeouts.state_s,
        reason::MAP_STALE => c.timeouts.map_s,
        _ => c.timeouts.goal_s,
    } * 1e9;
    assert!(
        (started - t_cut) as f64 <= timeout_ns + 2.0 * PERIOD_NS as f64,
        "fired late"
    );
    assert!((started - t_cut) as f64 >= timeout_ns, "fired early");
    assert!(
        (stopped - started) as f64 * 1e-9 <= c.stop_time_bound_s(),
        "ramp too long"
    );
}

#[test]
fn state_watchdog_ramps_to_zero() {
    watchdog_case(|w| w.send_state = false, reason::STATE_STALE);
}

#[test]
fn map_watchdog_ramps_to_zero() {
    watchdog_case(|w| w.send_map = false, reason::MAP_STALE);
}

#[test]
fn goal_watchdog_ramps_to_zero() {
    watchdog_case(|w| w.send_goal = false, reason::GOAL_STALE);
}

#[test]
fn goal_reached_stops_and_a_new_goal_rearms() {
    let buf = fixture(1, |_| {});
    let file = WeightFile::parse(buf.bytes()).unwrap();
    let mut ctl = controller(&file, cfg());
    let mut w = World::new(24);
    for _ in 0..5 {
        w.step(&mut ctl);
    }
    assert_eq!(ctl.mode(), Mode::Active);
    w.goal = [w.pos[0] + 0.1, w.pos[1]];
    let out = w.step(&mut ctl);
    assert_eq!(out.mode, Mode::Stopping);
    assert!(out.reasons & reason::GOAL_REACHED != 0);
    for _ in 0..60 {
        w.step(&mut ctl);
    }
    assert_eq!(ctl.mode(), Mode::Ready, "stays put at a reached goal");
    w.goal = [w.pos[0] + 3.0, w.pos[1]];
    w.goal_id = 2;
    w.step(&mut ctl);
    assert_eq!(ctl.mode(), Mode::Active, "a new goal re-arms");
}

#[test]
fn estop_latches_fault_until_reset() {
    let buf = greedy_fixture();
    let file = WeightFile::parse(buf.bytes()).unwrap();
    let c = cfg();
    let mut ctl = controller(&file, c.clone());
    let mut w = World::new(24);
    for _ in 0..30 {
        w.step(&mut ctl);
    }
    w.operator.estop = true;
    let out = w.step(&mut ctl);
    assert_eq!(out.mode, Mode::Fault);
    w.operator.estop = false;
    w.operator.reset = true;
    // Reset is honoured only once the command is at rest.
    let mut n = 0;
    while ctl.mode() == Mode::Fault {
        let out = w.step(&mut ctl);
        assert_within_limits(&c, out.command);
        n += 1;
        assert!(n < 100);
    }
    assert_eq!(ctl.mode(), Mode::Idle);
    assert!(n > 1, "ramped down first");
}

#[test]
fn bad_inputs_are_rejected_counted_and_never_forwarded() {
    let buf = greedy_fixture();
    let file = WeightFile::parse(buf.bytes()).unwrap();
    let c = cfg();
    let mut ctl = controller(&file, c.clone());
    let mut w = World::new(24);
    for _ in 0..10 {
        w.step(&mut ctl);
    }
    let mut inputs = w.inputs();
    inputs.state.as_mut().unwrap().base_lin_vel[0] = f32::NAN;
    inputs.goal.as_mut().unwrap().position[1] = f32::INFINITY;
    inputs.map.as_mut().unwrap().cells[3] = f32::INFINITY;
    let out = ctl.step(w.t_ns, &inputs);
    assert_within_limits(&c, out.command);
    let mut inputs = w.inputs();
    inputs.state.as_mut().unwrap().base_lin_vel = [30.0, 0.0, 0.0]; // out of range
    inputs.map.as_mut().unwrap().len = 3; // wrong size
    let out = ctl.step(w.t_ns, &inputs);
    assert_within_limits(&c, out.command);
    assert!(out.status.is_ok(), "nothing bad reached the policy");
    let k = ctl.counters();
    assert_eq!(
        (k.rejected_states, k.rejected_goals, k.rejected_maps),
        (2, 1, 2)
    );
}

#[test]
fn policy_fault_latches_fault() {
    // A CFM bias of 3e38 feeding a layer of ones overflows inside the
    // network.
    let buf = fixture(1, |m| {
        m.layers[2][0].1.iter_mut().for_each(|b| *b = 3e38);
        m.layers[2][1].0.iter_mut().for_each(|w| *w = 1.0);
    });
    let file = WeightFile::parse(buf.bytes()).unwrap();
    let c = cfg();
    let mut ctl = controller(&file, c.clone());
    let mut w = World::new(24);
    w.step(&mut ctl);
    let out = w.step(&mut ctl);
    assert_eq!(out.mode, Mode::Fault);
    assert!(out.ran_policy && !out.status.is_ok());
    assert!(out.reasons & reason::POLICY_FAULT != 0);
    assert_eq!(out.command, [0.0; 3]);
    assert_eq!(ctl.counters().policy_faults, 1);
}

#[test]
fn policy_runs_every_nth_tick() {
    let buf = fixture(1, |_| {});
    let file = WeightFile::parse(buf.bytes()).unwrap();
    let mut c = cfg();
    c.rates.policy_every = 3;
    let mut ctl = controller(&file, c);
    let mut w = World::new(24);
    w.step(&mut ctl);
    let ran: Vec<bool> = (0..9).map(|_| w.step(&mut ctl).ran_policy).collect();
    assert_eq!(
        ran,
        [true, false, false, true, false, false, true, false, false]
    );
}

/// Steps until the command is zero after `from`; returns the ticks taken.
fn ticks_to_zero(ctl: &mut dreamflow_control::controller::Controller<'_>, w: &mut World) -> u64 {
    for n in 1..=1000u64 {
        let out = w.step(ctl);
        if out.mode != Mode::Active && out.command == [0.0; 3] {
            return n;
        }
    }
    panic!("never stopped");
}

#[test]
fn a_future_stamp_is_rejected_and_never_extends_freshness() {
    // The finding of issue 12: one robot state stamped an hour ahead kept
    // the loop Active for that hour after the states stopped.
    let buf = greedy_fixture();
    let file = WeightFile::parse(buf.bytes()).unwrap();
    let c = cfg();
    let mut ctl = controller(&file, c.clone());
    let mut w = World::new(24);
    for _ in 0..40 {
        w.step(&mut ctl);
    }
    assert_eq!(ctl.mode(), Mode::Active);
    let mut inputs = w.inputs();
    inputs.state.as_mut().unwrap().stamp_ns = w.t_ns + 3_600_000_000_000;
    let out = ctl.step(w.t_ns, &inputs);
    w.advance(out.command);
    assert_eq!(ctl.counters().future_stamps, 1);
    w.send_state = false;
    let n = ticks_to_zero(&mut ctl, &mut w);
    // Stale after state_s (5 ticks), then the ramp; the bound in ticks.
    let bound = ((c.timeouts.state_s + c.stop_time_bound_s()) * 50.0).ceil() as u64 + 2;
    assert!(n <= bound, "{n} ticks > {bound}");
    println!("future stamp: zero command {n} ticks after the last state (bound {bound})");
    assert!(w.step(&mut ctl).reasons & reason::STATE_STALE != 0);
}

#[test]
fn old_stamps_are_rejected_and_a_stamp_never_makes_a_message_fresher() {
    let buf = greedy_fixture();
    let file = WeightFile::parse(buf.bytes()).unwrap();
    let c = cfg();
    let mut ctl = controller(&file, c.clone());
    let mut w = World::new(24);
    for _ in 0..40 {
        w.step(&mut ctl);
    }
    // A state stamped older than its timeout: rejected; within the
    // tolerance ahead: accepted but it counts from the receipt.
    let mut inputs = w.inputs();
    inputs.state.as_mut().unwrap().stamp_ns = w.t_ns - 200_000_000;
    inputs.map.as_mut().unwrap().stamp_ns = w.t_ns + 4_000_000;
    let out = ctl.step(w.t_ns, &inputs);
    w.advance(out.command);
    let k = ctl.counters();
    assert_eq!((k.old_stamps, k.future_stamps), (1, 0));
    assert_eq!(ctl.input_ages(w.t_ns)[1], Some(PERIOD_NS));
    // A map re-delivered with its old stamp ages from that stamp.
    let t0 = w.t_ns;
    let mut n = 0;
    while ctl.mode() == Mode::Active {
        let mut inputs = w.inputs();
        inputs.map.as_mut().unwrap().stamp_ns = t0;
        let out = ctl.step(w.t_ns, &inputs);
        w.advance(out.command);
        n += 1;
        assert!(n < 100);
    }
    assert!(
        (w.t_ns - t0) as f64 <= c.timeouts.map_s * 1e9 + 2.0 * PERIOD_NS as f64,
        "a re-delivered map kept the loop active for {} ns",
        w.t_ns - t0
    );
    assert!(ctl.counters().old_stamps >= 2);
}

#[test]
fn all_unknown_and_sparse_maps_count_as_stale() {
    // The finding of issue 12: an all-NaN height map kept the loop Active
    // at full speed.
    let buf = greedy_fixture();
    let file = WeightFile::parse(buf.bytes()).unwrap();
    let c = cfg();
    assert_eq!(c.limits.map_min_known, 0.1);
    let mut ctl = controller(&file, c.clone());
    let mut w = World::new(24);
    for _ in 0..40 {
        w.step(&mut ctl);
    }
    assert_eq!(ctl.mode(), Mode::Active);
    // 24 cells, 10 %: fewer than 3 known cells is too sparse.
    for (known, stale) in [(0usize, true), (2, true), (3, false)] {
        let bound = (c.stop_time_bound_s() * 50.0).ceil() as u64 + 2;
        let mut n = 0u64;
        loop {
            let mut inputs = w.inputs();
            let m = inputs.map.as_mut().unwrap();
            for (i, v) in m.cells[..24].iter_mut().enumerate() {
                if i >= known {
                    *v = f32::NAN;
                } else {
                    *v = 0.0;
                }
            }
            let out = ctl.step(w.t_ns, &inputs);
            w.advance(out.command);
            n += 1;
            if !stale {
                assert!(out.reasons & reason::MAP_STALE == 0);
                if n > 5 {
                    break;
                }
                continue;
            }
            assert!(out.reasons & reason::MAP_STALE != 0, "{known} known");
            assert_ne!(out.mode, Mode::Active);
            if out.command == [0.0; 3] {
                println!("{known} known cells: zero command after {n} ticks (bound {bound})");
                assert!(n <= bound, "{n} > {bound}");
                break;
            }
            assert!(n <= bound, "{n} > {bound}");
        }
        // A good map again: the loop recovers.
        for _ in 0..5 {
            w.step(&mut ctl);
        }
        assert_eq!(ctl.mode(), Mode::Active, "recovers after {known}");
    }
    // Counted once per sparse map delivered.
    assert!(ctl.counters().sparse_maps >= 2);
}

#[test]
fn map_min_known_range_is_checked() {
    for bad in ["0.0", "1.5", "nan"] {
        let e = Config::from_toml(&format!("[limits]\nmap_min_known = {bad}\n")).unwrap_err();
        assert_eq!(e.key, "limits.map_min_known");
        assert!(e.message.contains("[0.01, 1]"), "{e}");
    }
    Config::from_toml("[limits]\nmap_min_known = 1.0\n").unwrap();
}
