//! The paper's qualitative claims, checked on a run of its experiments, and
//! the report and figures written from it.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use controller::{ControlLaw, G_MPS2};
use felbrake_lab::experiment::{self, Mode, PaperOptions, report};

#[test]
fn the_papers_claims_hold_and_the_report_is_written() {
    let r = experiment::paper(&PaperOptions::default(), |_| {}).unwrap();
    let claims = report::claims(&r);
    let holds = |start: &str| {
        let c = claims
            .iter()
            .find(|c| c.paper.starts_with(start))
            .unwrap_or_else(|| panic!("no claim {start}"));
        assert!(c.holds, "{}: {}", c.paper, c.ours);
    };
    holds("Step 1: the velocity error converges");
    holds("Step 1: the feedback share");
    holds("Step 2 (full stop, eta 0.005): the first trial completes correctly");
    holds("3 % downgrade, learning off: the car never stops and creeps");
    holds("3 % downgrade, learning on: the car stops");

    // The numbers behind them, checked directly too.
    let step1: Vec<_> = r.find(Mode::Paper, "step1", "FEL").collect();
    assert_eq!(step1.len(), 20);
    assert!(step1[19].metrics.rms_v_error_mps < 0.3 * step1[0].metrics.rms_v_error_mps);
    let creep = r
        .find(Mode::Paper, "adaptation", "FEL")
        .find(|t| t.scenario == "downgrade3" && !t.learning)
        .unwrap();
    assert!(!creep.metrics.stopped);
    assert!((2.0..4.0).contains(&(creep.metrics.final_speed_mps * 3.6)));
    // felbrake's own cut-off handling stops on the downgrade even without learning.
    let ours = r
        .find(Mode::Felbrake, "adaptation", "FEL")
        .find(|t| t.scenario == "downgrade3" && !t.learning)
        .unwrap();
    assert!(ours.metrics.stopped && ours.metrics.min_gap_m > 0.0);
    // The baselines ran on every scenario.
    for law in ["feedback only", "PID"] {
        assert_eq!(
            r.trials.iter().filter(|t| t.law.name() == law).count(),
            6,
            "{law}"
        );
    }

    // Issue 13 on the paper's scenarios: each has learning on against off
    // and the PID, learning does not make the stop rougher, FEL tracks
    // better than the PID.
    let targets = report::learning_targets(&r);
    assert_eq!(targets.len(), 5);
    for t in &targets {
        assert!(t.peak_jerk_off_mps3 > 0.0, "{t:?}");
        assert!(t.jerk_holds && t.rms_holds, "{t:?}");
    }

    let dir = tempfile::tempdir().unwrap();
    report::write_paper(&r, dir.path(), "test").unwrap();
    let md = std::fs::read_to_string(dir.path().join("REPORT.md")).unwrap();
    assert!(md.contains("## The paper's claims and ours"));
    assert!(md.contains("## Targets on the paper's scenarios"));
    for fig in [
        "fig8_step1",
        "fig9_step2",
        "fig10_generalisation",
        "fig11_adaptation",
        "fig_learning_curve",
    ] {
        for ext in ["svg", "png"] {
            let p = dir.path().join(format!("{fig}.{ext}"));
            assert!(
                std::fs::metadata(&p).unwrap().len() > 2000,
                "{}",
                p.display()
            );
        }
        assert!(md.contains(&format!("({fig}.png)")));
    }
    let png = std::fs::read(dir.path().join("fig8_step1.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
    let summary: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.path().join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["trials"].as_array().unwrap().len(), r.trials.len());
}

#[test]
fn a_small_sweep_runs_every_law_on_every_point() {
    let pts = experiment::sweep_points(6, 3);
    assert_eq!(pts, experiment::sweep_points(6, 3), "seeded");
    for p in &pts {
        assert!((-6.0..=6.0).contains(&p.grade_pct) && (0.15..=0.3).contains(&p.a_max_g));
    }
    let r = experiment::paper(
        &PaperOptions {
            step1_trials: 3,
            seed: 1,
        },
        |_| {},
    )
    .unwrap();
    let laws = [ControlLaw::Fel, ControlLaw::FeedbackOnly, r.pid.law()];
    let n = std::sync::atomic::AtomicUsize::new(0);
    let base = vplant::Scenario::builtin("step2").unwrap();
    let res = experiment::sweep(&base, &pts, &laws, r.weights_step2.unwrap(), || {
        n.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    });
    // Every law on every point, hold on and off.
    assert_eq!(res.len(), 36);
    assert_eq!(n.into_inner(), 36);
    let dir = tempfile::tempdir().unwrap();
    report::write_sweep(&res, &laws, dir.path(), "test").unwrap();
    assert!(dir.path().join("fig_sweep_stop_error.png").exists());
}

/// Part 1's safety targets on a reduced sweep (the first 60 points of the
/// committed 1000-point sweep, seed 1): FEL from its step-2 weights,
/// learning on, never hits the lead and never rolls away after a stop with
/// Holding on.
#[test]
fn a_reduced_sweep_has_no_collision_and_no_roll_away() {
    let pts = experiment::sweep_points(60, 1);
    assert!(
        pts.iter().any(|p| p.lead_decel_mps2.is_some()),
        "braking leads"
    );
    assert!(pts.iter().any(|p| p.torque_held) && pts.iter().any(|p| !p.torque_held));
    let r = experiment::paper(&PaperOptions::default(), |_| {}).unwrap();
    let base = vplant::Scenario::builtin("step2").unwrap();
    let res = experiment::sweep(
        &base,
        &pts,
        &[ControlLaw::Fel],
        r.weights_step2.unwrap(),
        || {},
    );
    for x in &res {
        assert!(
            x.metrics.min_gap_m >= 0.0,
            "collision: {:?} hold {}: closest gap {:.2} m",
            x.point,
            x.hold,
            x.metrics.min_gap_m
        );
        if x.hold {
            assert!(
                x.metrics.rolled_after_stop_m <= 0.05,
                "rolled {:.3} m after stopping: {:?}",
                x.metrics.rolled_after_stop_m,
                x.point
            );
        }
    }
    let stats = report::sweep_stats(&res, &[ControlLaw::Fel]);
    let on = stats.iter().find(|s| s.hold).unwrap();
    assert!(on.feasible > 30, "{} feasible points", on.feasible);
    // The least jerk's bound: one entry per reaction, a later reaction
    // needing more, the max over all runs that of the braking runs (the
    // standing ones count 0).
    let b = &on.least_jerk_braking;
    let reactions: Vec<f64> = b.iter().map(|x| x.reaction_s).collect();
    assert_eq!(reactions, experiment::LEAST_JERK_REACTIONS_S.to_vec());
    for w in b.windows(2) {
        assert!(
            w[0].beyond_pattern_mps3.1 <= w[1].beyond_pattern_mps3.1,
            "{b:?}"
        );
        assert!(w[0].over_p95_target <= w[1].over_p95_target, "{b:?}");
    }
    for x in b {
        assert!(x.over_max_target <= x.over_p95_target, "{x:?}");
        assert_eq!(
            x.all_runs_beyond_pattern_mps3.2,
            x.beyond_pattern_mps3.2.max(0.0),
            "{x:?}"
        );
    }
    // The jerk target with the least jerk as a floor under its reference:
    // its max as computed here from the runs, never above the issue's
    // figure, and a later reaction (a larger least jerk) leaves less.
    for (k, x) in b.iter().enumerate() {
        let max = res
            .iter()
            .filter(|r| r.hold && r.point.feasible)
            .map(|r| {
                let m = &r.metrics;
                let least = match (r.point.lead_decel_mps2, m.least_jerk_mps3) {
                    (Some(_), Some(l)) => l[k],
                    _ => 0.0,
                };
                m.jerk_1s_peak_mps3 - least.max(m.pattern_jerk_mps3)
            })
            .fold(f64::NEG_INFINITY, f64::max);
        assert!((x.jerk_beyond_mps3.2 - max).abs() < 1e-12, "{x:?}: {max}");
        assert!(
            x.jerk_beyond_mps3.2 <= on.jerk_beyond_pattern_mps3.2,
            "{x:?}"
        );
        assert!(
            x.jerk_beyond_over_targets.1 <= x.jerk_beyond_over_targets.0,
            "{x:?}"
        );
    }
    for w in b.windows(2) {
        assert!(w[1].jerk_beyond_mps3.1 <= w[0].jerk_beyond_mps3.1, "{b:?}");
        assert!(
            w[1].jerk_beyond_over_targets.0 <= w[0].jerk_beyond_over_targets.0,
            "{b:?}"
        );
    }
    assert!(
        on.p95_target_allows < on.feasible / 10,
        "{}",
        on.p95_target_allows
    );
    // The plan's own 1 s jerk, measured on every run (each one brakes).
    // Behind a standing lead on the flat with the speed held, the plan is
    // the paper's pattern from constant speed, re-anchored to the radar:
    // its 1 s jerk is near the pattern's own peak (1.5 A_max^2 / V_in).
    let mut flat = 0;
    for x in res.iter().filter(|x| x.point.feasible) {
        let m = &x.metrics;
        assert!(m.plan_jerk_1s_mps3 > 0.0, "{:?}: {m:?}", x.point);
        assert!(m.first_plan_jerk_mps3 > 0.0, "{:?}: {m:?}", x.point);
        if x.point.lead_decel_mps2.is_none() && x.point.torque_held && x.point.grade_pct.abs() < 2.0
        {
            flat += 1;
            let ratio = m.plan_jerk_1s_mps3 / m.pattern_jerk_mps3;
            assert!((0.75..1.3).contains(&ratio), "{ratio}: {:?}", x.point);
            // There the first plan is the paper's pattern, whose own peak
            // jerk is the formula's.
            let own = m.first_plan_jerk_mps3 / m.pattern_jerk_mps3;
            assert!((own - 1.0).abs() < 0.01, "{own}: {:?}", x.point);
        }
    }
    assert!(flat > 0, "no standing lead on the flat with the speed held");
    // Its parts add up to the jerk beyond the pattern, and the runs the
    // target's p95 counts are those more than its figure beyond it.
    let parts = &on.jerk_parts;
    let (stop, plan, car, all) = parts.over_p95_target_means_mps3;
    assert!((stop + plan + car - all).abs() < 1e-9, "{parts:?}");
    let over = res
        .iter()
        .filter(|x| x.hold && x.point.feasible)
        .filter(|x| x.metrics.jerk_1s_peak_mps3 - x.metrics.pattern_jerk_mps3 > 0.3)
        .count();
    assert_eq!(parts.over_p95_target, over, "{parts:?}");
    assert!(parts.stop_mps3.0 >= 0.0, "{parts:?}");
}

/// What a stop behind a braking lead needs: the minimum-jerk stop from the
/// earliest reaction to the target, from the car as it has coasted until
/// then; none behind a standing lead. With the speed held on the flat it is
/// the stop from constant speed, its 1 s jerk no more than its own peak
/// (12 v0 / T^2 at its start, where the deceleration rises from 0) and not
/// far below it; downhill with the clutch out the car gathers speed until
/// the reaction and the stop begins from its acceleration, which adds to
/// the 1 s jerk.
#[test]
fn the_jerk_a_stop_behind_a_braking_lead_needs() {
    let base = vplant::Scenario::builtin("step2").unwrap();
    let mut p = experiment::sweep_points(1, 3)[0];
    p.lead_decel_mps2 = None;
    assert_eq!(
        experiment::needed_jerk_mps3(&experiment::sweep_scenario(&base, &p)),
        None
    );
    for decel in [1.0, 3.0, 5.0] {
        p.lead_decel_mps2 = Some(decel);
        (p.grade_pct, p.torque_held) = (0.0, true);
        let sc = experiment::sweep_scenario(&base, &p);
        let needed = experiment::needed_jerk_mps3(&sc).expect("a braking lead");
        let v0 = sc.vehicle.v0_kph / 3.6;
        let t_react = sc.lead.brake_at_s + experiment::LEAD_REACTION_S;
        let lead_rest = sc.lead.distance_m + v0 * sc.lead.brake_at_s + v0 * v0 / (2.0 * decel);
        let l = lead_rest - sc.controller.stop_gap_m - v0 * t_react;
        let t = 2.5 * l / v0;
        let peak = 12.0 * v0 / (t * t);
        assert!(
            needed <= peak + 0.01 && needed > 0.5 * peak,
            "{decel}: {needed} against {peak}"
        );
        (p.grade_pct, p.torque_held) = (-6.0, false);
        let downhill = experiment::sweep_scenario(&base, &p);
        let more = experiment::needed_jerk_mps3(&downhill).expect("a braking lead");
        assert!(more > needed + 0.15, "{decel}: {more} against {needed}");
    }
}

/// The least jerk a stop behind a braking lead needs: on the flat with the
/// speed held it is the least-jerk stop's own ramp (its jerk where the ramp
/// lasts a second or more, the ramp's height where it is shorter), below
/// what the minimum-jerk stop begun at the same moment needs, and more the
/// later the stop begins.
#[test]
fn the_least_jerk_behind_a_braking_lead_bounds_the_minimum_jerk_stop() {
    let base = vplant::Scenario::builtin("step2").unwrap();
    let mut p = experiment::sweep_points(1, 3)[0];
    p.lead_decel_mps2 = None;
    let standing = experiment::sweep_scenario(&base, &p);
    assert_eq!(experiment::least_jerk_mps3(&standing, 0.0), None);
    for decel in [1.0, 3.0, 5.0] {
        p.lead_decel_mps2 = Some(decel);
        (p.grade_pct, p.torque_held) = (0.0, true);
        let sc = experiment::sweep_scenario(&base, &p);
        let least = |t: f64| experiment::least_jerk_mps3(&sc, t).expect("a braking lead");
        let v0 = sc.vehicle.v0_kph / 3.6;
        let t_react = sc.lead.brake_at_s + experiment::LEAD_REACTION_S;
        let lead_rest = sc.lead.distance_m + v0 * sc.lead.brake_at_s + v0 * v0 / (2.0 * decel);
        let l = lead_rest - sc.controller.stop_gap_m - v0 * t_react;
        let limit = sc
            .controller
            .a_emergency_mps2
            .min(sc.vehicle.tyre_mu * G_MPS2);
        let stop = controller::trapezoid::Trapezoid::new(v0, 0.0, l, limit).unwrap();
        let ramp = stop.jerk_mps3().min(stop.peak_decel_mps2());
        let at_reaction = least(experiment::LEAD_REACTION_S);
        assert!(
            (at_reaction - ramp).abs() < 0.02 * ramp,
            "{decel}: {at_reaction} against {ramp}"
        );
        let needed = experiment::needed_jerk_mps3(&sc).unwrap();
        assert!(
            at_reaction < needed,
            "{decel}: {at_reaction} against {needed}"
        );
        assert!(
            least(0.0) < least(0.2) && least(0.2) < at_reaction,
            "{decel}: {} {} {at_reaction}",
            least(0.0),
            least(0.2)
        );
    }
}

/// Where the brake at full current cannot give the emergency limit (worn
/// pads, a heavy load), the least jerk is that of the stop within the
/// brake's own deceleration, more than within the limit alone: no
/// controller brakes harder than its brake.
#[test]
fn a_weak_brake_s_least_jerk_is_within_its_own_deceleration() {
    let base = vplant::Scenario::builtin("step2").unwrap();
    let mut p = experiment::sweep_points(1, 3)[0];
    let decel = 4.0;
    (p.lead_decel_mps2, p.grade_pct, p.torque_held) = (Some(decel), 0.0, true);
    (p.pad_mu_scale, p.added_mass_kg, p.v0_kph, p.tyre_mu) = (0.7, 400.0, 40.0, 1.0);
    let sc = experiment::sweep_scenario(&base, &p);
    let car = vplant::vehicle::Vehicle::new(sc.vehicle, sc.road, sc.drive);
    let p_full = sc.actuator.rising_pressure_pa(sc.controller.i_max_a);
    // With the speed held on the flat the drive balances the resistances.
    let brake = car.brake_force_n(p_full) / car.mass_kg();
    let limit = sc.controller.a_emergency_mps2;
    assert!(brake < 0.7 * limit, "{brake} against {limit}");
    let v0 = sc.vehicle.v0_kph / 3.6;
    let t_react = sc.lead.brake_at_s + experiment::LEAD_REACTION_S;
    let lead_rest = sc.lead.distance_m + v0 * sc.lead.brake_at_s + v0 * v0 / (2.0 * decel);
    let l = lead_rest - sc.controller.stop_gap_m - v0 * t_react;
    let ramp = |a: f64| {
        let t = controller::trapezoid::Trapezoid::new(v0, 0.0, l, a).unwrap();
        t.jerk_mps3().min(t.peak_decel_mps2())
    };
    let least = experiment::least_jerk_mps3(&sc, experiment::LEAD_REACTION_S).unwrap();
    assert!(
        (least - ramp(brake)).abs() < 0.03 * ramp(brake),
        "{least} against {} within the brake's {brake} m/s^2",
        ramp(brake)
    );
    assert!(least > 1.2 * ramp(limit), "{least} against {}", ramp(limit));
}

/// Behind a lead braking hard, seen close, the paper's pattern cannot stop
/// within the limits and the first plan is the least-jerk stop within them
/// instead: the sweep's `first_plan_jerk_mps3` is that plan's own ramp
/// jerk, as planned at the first braking cycle (not a later re-plan's),
/// and more than the paper's formula for its peak and speed.
#[test]
fn the_first_plan_s_own_jerk_is_that_of_the_plan_first_followed() {
    struct First(Option<controller::plan::Shape>);
    impl vplant::Observer for First {
        fn on_step(&mut self, _: &vplant::Truth) {}
        fn on_cycle(&mut self, r: &vplant::CycleRecord<'_>) {
            if self.0.is_none() && r.out.outputs.state == controller::CtrlState::Braking {
                self.0 = r.pattern;
            }
        }
    }
    let p = point(-0.1047, 277.76, 0.9389, 0.5773, 35.28, 0.2807, Some(3.7501));
    let base = vplant::Scenario::builtin("step2").unwrap();
    let w = experiment::shipped_weights().unwrap();
    let res = experiment::sweep(&base, &[p], &[ControlLaw::Fel], w, || {});
    let m = &res.iter().find(|x| x.hold).unwrap().metrics;
    let sc = experiment::with_law(
        &experiment::sweep_scenario(&base, &p),
        ControlLaw::Fel,
        true,
    );
    let mut sim =
        vplant::Lockstep::new(&sc, controller::Controller::with_network(sc.controller, w));
    let mut first = First(None);
    sim.run(&mut first);
    let Some(controller::plan::Shape::Bounded(t)) = first.0 else {
        panic!("{:?}", first.0)
    };
    assert_eq!(m.first_plan_jerk_mps3, t.jerk_mps3(), "{m:?}");
    let formula = 1.5 * t.peak_decel_mps2() * t.peak_decel_mps2() / t.v0_mps();
    assert!(
        (m.pattern_jerk_mps3 - formula).abs() < 0.01 * formula,
        "{m:?}"
    );
    assert!(m.first_plan_jerk_mps3 > m.pattern_jerk_mps3 + 0.2, "{m:?}");
}

/// Behind a standing lead the stop adds little jerk to the pattern's own
/// where the brake cannot help at the start (the clutch out: the car
/// coasts off speed through T0) and where the brake turns out weaker than
/// the plan assumed (downhill, heavy, worn pads: the brake model learns it
/// while T0 still lasts). Before the pattern was scaled to the coasting car
/// without a slack, the first added 0.37 m/s^3; before a plan beyond the
/// brake's capacity share was made again in T0, the second 0.77 (the
/// safety floor took over on the way), and it must not take over now.
///
/// The second is allowed more (0.45): on its -5.6 % grade the car coasts
/// faster at 0.37 m/s^2, and the brake model, which finds the grade's pull
/// within a few cycles (`BrakeModelConfig::decel_noise_mps2`), holds it
/// from the onset, so the 1 s window there spans -0.37 m/s^2 to the
/// pattern's ramp: 0.38 beyond the pattern's own (under 0.2 while the
/// model took seconds to find the grade and the car ran on ahead of `V_d`,
/// the feedback braking it gradually).
#[test]
fn coasting_and_a_weak_brake_in_t0_add_little_jerk() {
    let base = vplant::Scenario::builtin("step2").unwrap();
    let point = |g, m, pad, mu, v0, a| point(g, m, pad, mu, v0, a, None);
    let pts = [
        (point(0.0, 0.0, 1.0, 0.8, 30.0, 0.2), 0.2),
        (point(-5.6, 345.0, 0.78, 0.97, 41.0, 0.271), 0.45),
    ];
    let w = experiment::shipped_weights().unwrap();
    let (points, bounds): (Vec<_>, Vec<f64>) = pts.into_iter().unzip();
    let res = experiment::sweep(&base, &points, &[ControlLaw::Fel], w, || {});
    for x in res.iter().filter(|x| x.hold) {
        let m = &x.metrics;
        let k = points.iter().position(|p| *p == x.point).expect("a point");
        let beyond = m.jerk_1s_peak_mps3 - m.pattern_jerk_mps3;
        assert!(
            beyond < bounds[k],
            "{:?}: {beyond:.2} m/s^3 beyond the pattern's",
            x.point
        );
        assert_eq!(m.floor_cycles, 0, "{:?}: {m:?}", x.point);
        assert!(m.stop_error_m.abs() < 0.05, "{:?}: {m:?}", x.point);
    }
}

/// Behind a lead braking at about 3 m/s^2, a plan raised above the comfort
/// limit (but stopping short within it) is followed as the minimum-jerk
/// stop it is, not taken over by the safety floor: the 1 s jerk stays
/// within what the stop itself needs. When such a plan counted as an
/// emergency, the floor held the car for 39 and 47 cycles and added 0.94
/// and 1.08 m/s^3.
#[test]
fn a_raised_plan_behind_a_braking_lead_is_followed_not_floored() {
    let pts = [
        experiment::SweepPoint {
            grade_pct: -1.41,
            added_mass_kg: 181.0,
            pad_mu_scale: 1.298,
            tyre_mu: 0.78,
            v0_kph: 45.31,
            a_max_g: 0.1618,
            torque_held: false,
            lead_decel_mps2: Some(3.023),
            feasible: true,
        },
        experiment::SweepPoint {
            grade_pct: -5.9,
            added_mass_kg: 247.6,
            pad_mu_scale: 0.99,
            tyre_mu: 0.614,
            v0_kph: 52.86,
            a_max_g: 0.1835,
            torque_held: true,
            lead_decel_mps2: Some(2.929),
            feasible: true,
        },
    ];
    behind_braking_leads(&pts, min_jerk_stop, 0.3, 5);
}

/// What a stop behind a braking lead needs: the minimum-jerk stop's jerk.
fn min_jerk_stop(m: &experiment::SweepMetrics) -> f64 {
    m.needed_jerk_mps3.expect("a braking lead")
}

/// What a stop behind a braking lead needs: the least jerk, reacting 0.2 s
/// after the lead begins to brake.
fn least_jerk_stop(m: &experiment::SweepMetrics) -> f64 {
    let k = experiment::LEAST_JERK_REACTIONS_S
        .iter()
        .position(|&t| t == 0.2)
        .expect("a reaction at 0.2 s");
    m.least_jerk_mps3.expect("a braking lead")[k]
}

/// FEL on `pts` (braking leads), hold on: within `beyond_max` m/s^3 of 1 s
/// jerk beyond what each stop needs (`need`, or the pattern's own if more),
/// the floor engaged fewer than `floor_max` cycles, at the target.
fn behind_braking_leads(
    pts: &[experiment::SweepPoint],
    need: fn(&experiment::SweepMetrics) -> f64,
    beyond_max: f64,
    floor_max: u32,
) {
    let base = vplant::Scenario::builtin("step2").unwrap();
    let w = experiment::shipped_weights().unwrap();
    let res = experiment::sweep(&base, pts, &[ControlLaw::Fel], w, || {});
    for x in res.iter().filter(|x| x.hold) {
        let m = &x.metrics;
        let needed = need(m).max(m.pattern_jerk_mps3);
        let beyond = m.jerk_1s_peak_mps3 - needed;
        assert!(
            beyond < beyond_max,
            "{:?}: {beyond:.2} m/s^3 beyond what the stop needs",
            x.point
        );
        assert!(m.floor_cycles < floor_max, "{:?}: {m:?}", x.point);
        assert!(
            m.min_gap_m > 2.9 && m.stop_error_m.abs() < 0.1,
            "{:?}: {m:?}",
            x.point
        );
    }
}

/// Behind a lead braking hard, where the minimum-jerk stop needs more than
/// the deceleration limit: the stop of least jerk within it is followed
/// (`controller::trapezoid`), not the safety floor's constant deceleration,
/// whose onset was up to 1.2 m/s^3 of 1 s jerk beyond what these stops
/// need (0.7 on the first point here; the need from constant speed, as it
/// was measured then); and (the fourth point) a floored stop whose plan
/// has become one within the limits is handed back to it.
///
/// The last four: a stop point that jumps (its estimate's noise behind a
/// lead braking gently, where a reading 7 m further than any smooth stop
/// from the car's state reached let the brake off in one cycle; the
/// estimate coming closer at a hard lead's onset) moves the position term
/// at a bounded rate, not in one step: three of these stops were 0.55-0.78
/// m/s^3 of 1 s jerk beyond what they need (0.71 on the first of them as
/// given here).
#[test]
fn stops_behind_hard_or_noisy_braking_leads_take_little_more_jerk_than_needed() {
    let pt = |g, m, pad, mu, v0, a, lead| point(g, m, pad, mu, v0, a, Some(lead));
    let pts = [
        pt(-4.048, 153.5, 1.218, 0.931, 48.59, 0.2908, 3.461),
        pt(-4.767, 109.6, 0.848, 0.954, 50.49, 0.2696, 3.239),
        pt(-5.359, 134.4, 0.761, 0.998, 54.31, 0.2069, 2.978),
        pt(-4.512, 159.0, 0.935, 0.920, 50.68, 0.2040, 4.804),
        pt(-3.934, 47.3, 0.905, 0.976, 58.22, 0.1520, 1.172),
        pt(-4.200, 309.4, 1.103, 0.872, 54.36, 0.2916, 1.080),
        pt(-1.892, 3.8, 0.921, 0.801, 55.59, 0.2067, 1.143),
        pt(-3.942, 159.0, 1.262, 0.690, 51.14, 0.2736, 4.253),
    ];
    behind_braking_leads(&pts, min_jerk_stop, 0.4, 5);
}

/// Behind leads braking at 3.6-4.3 m/s^2, where the minimum-jerk stop from
/// the moving state begins with more than 0.8 m/s^3: each re-plan is the
/// stop of least jerk at the same peak deceleration
/// (`plan::LEAST_ONSET_ABOVE_MPS3`). With the minimum-jerk stop these two
/// are 0.47 and 0.44 m/s^3 beyond the least jerk they need (reacting 0.2 s
/// after the lead), with this 0.19 and 0.14.
///
/// A third point (50.6 km/h, -2.1 %, a lead braking at 4.9 m/s^2) was 0.39
/// here and is now 0.51 (0.58 without the least-jerk onset): what it adds
/// is not the re-plans' shape but the first cycle of braking, commanded on
/// the brake model's prior (the weakest brake expected, 0.6 m/s^2 per MPa,
/// on a brake of about 1.0) before any pressure was measured. The network
/// that step 1 had left from random output weights cancelled some of that
/// by chance at this point (`Network::residual`), and until the model
/// weighed its data by their noise (`BrakeModelConfig::decel_noise_mps2`)
/// the prior lasted several cycles (0.72).
#[test]
fn re_plans_behind_hard_braking_leads_begin_with_the_least_jerk() {
    let held = |g, m, pad, mu, v0, a, lead| experiment::SweepPoint {
        torque_held: true,
        ..point(g, m, pad, mu, v0, a, Some(lead))
    };
    let pts = [
        held(2.812, 56.05, 1.1006, 0.9473, 48.094, 0.15183, 4.2684),
        held(1.321, 311.39, 1.0303, 0.5117, 54.884, 0.15514, 3.6197),
    ];
    behind_braking_leads(&pts, least_jerk_stop, 0.25, 5);
}

/// A sweep point with the clutch out, taken as feasible.
fn point(
    grade_pct: f64,
    added_mass_kg: f64,
    pad_mu_scale: f64,
    tyre_mu: f64,
    v0_kph: f64,
    a_max_g: f64,
    lead_decel_mps2: Option<f64>,
) -> experiment::SweepPoint {
    experiment::SweepPoint {
        grade_pct,
        added_mass_kg,
        pad_mu_scale,
        tyre_mu,
        v0_kph,
        a_max_g,
        torque_held: false,
        lead_decel_mps2,
        feasible: true,
    }
}

/// Behind gently braking leads the lead's stop point moves every cycle
/// while its estimate settles, mostly by centimetres to decimetres.
/// Re-planned only past 0.3 m, the moves in between reached the command
/// through the re-anchored clock (a step in `V_d` the feedback answers at
/// once) and the position term, and the stop ended steeper than planned.
/// Re-planned past the radar's noise (`replan_braking_tol_m`), they change
/// only the plan's jerk from then on. The three sweep points where this
/// mattered most (rounded here): 1.27, 0.72 and 0.73 m/s^3 of 1 s jerk,
/// each below its own pattern's, against 1.85, 1.16 and 1.06 with the
/// 0.3 m tolerance.
#[test]
fn a_lead_s_stop_point_creeping_closer_is_re_planned_not_chased() {
    let pts = [
        point(5.38, 20.7, 1.02, 0.75, 18.58, 0.254, Some(1.141)),
        point(-5.85, 112.5, 1.01, 0.86, 26.75, 0.212, Some(1.073)),
        point(-4.23, 205.0, 1.20, 0.65, 35.60, 0.257, Some(1.215)),
    ]
    .map(|p| experiment::SweepPoint {
        torque_held: true,
        ..p
    });
    let w = experiment::shipped_weights().unwrap();
    let step2 = vplant::Scenario::builtin("step2").unwrap();
    let jerks = |tol_m: f64| {
        let mut base = step2.clone();
        base.controller.replan_braking_tol_m = tol_m;
        let res = experiment::sweep(&base, &pts, &[ControlLaw::Fel], w, || {});
        res.iter()
            .filter(|x| x.hold)
            .map(|x| {
                let m = &x.metrics;
                assert!(m.stop_error_m.abs() < 0.1, "{:?}: {m:?}", x.point);
                (m.jerk_1s_peak_mps3, m.pattern_jerk_mps3)
            })
            .collect::<Vec<_>>()
    };
    let tol = step2.controller.replan_braking_tol_m;
    let (replanned, chased) = (jerks(tol), jerks(0.3));
    for ((j, pattern), (j_chased, _)) in replanned.iter().zip(&chased) {
        assert!(
            j - pattern < 0.3,
            "{j:.2} against the pattern's {pattern:.2}"
        );
        assert!(*j < 0.8 * j_chased, "{j:.2} against {j_chased:.2} chased");
    }
}

/// The lead-selection study's targets on the first 40 of the committed
/// 240 scenes (seed 1): nothing in the path hit, no stop moved by a car
/// outside it, no cycle whose lead was a distractor, a cut-in the lead
/// within 300 ms (p95).
#[test]
fn the_lead_among_the_radar_s_tracks_is_the_one_in_the_path() {
    use felbrake_lab::experiment::radar;
    let profile = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../profiles/toyota-rav4-2018/profile.toml");
    let vehicle = std::sync::Arc::new(can_defs::profile::Vehicle::load(&profile).unwrap());
    let pts = radar::scenes(40, 1);
    let base = vplant::Scenario::builtin("step2").unwrap();
    let w = experiment::shipped_weights().unwrap();
    let res = radar::study(&base, &pts, w, &vehicle, || {});
    let st = radar::stats(&res);
    assert!(st.cut_ins >= 15, "{st:?}");
    assert_eq!(
        (
            st.collisions,
            st.false_stops,
            st.distractor_cycles,
            st.not_stopped
        ),
        (0, 0, 0, 0),
        "{st:?}"
    );
    assert!(
        st.cut_in_selected_ms.1 <= radar::CUT_IN_P95_LIMIT_MS,
        "{st:?}"
    );
    assert!(st.stop_error_abs_m.1 < 0.1, "{st:?}");
}
