//! The suite's statistics by hand, and the suite on both physics at a small size.

use super::*;
use crate::multiwalker::{Multiwalker, MultiwalkerParams, SETTLED};
use crate::multiwalker_box2d::{test_python, Box2dMultiwalker};

#[test]
fn ks_distance_is_the_largest_gap_of_the_two_distribution_functions() {
    assert_eq!(ks_distance(&[1, 2, 3], &[3, 2, 1]), 0.0);
    assert_eq!(ks_distance(&[1, 2], &[5, 6, 7]), 1.0);
    // F_a: 1/4 at 1, 2/4 at 2, 1 at 3; F_b: 0 until 3, 1/2 at 3, 1 at 4.
    assert_eq!(ks_distance(&[1, 2, 3, 3], &[3, 4]), 0.5);
    assert!(ks_distance(&[], &[1]).is_nan());
}

#[test]
fn trace_gaps_take_the_rms_over_the_steps_both_reached() {
    let a = [[0.0, 1.0, 1.0, 1.0, 1.0], [0.1, 0.0, 0.0, 0.0, 0.0]];
    let b = [[0.3, 1.0, 1.0, 1.0, 3.0], [f64::NAN; 5]];
    let (hull, joints) = trace_gaps(&a, &b);
    assert!((hull - 0.3).abs() < 1e-12, "{hull}");
    // One step: joint differences 0, 0, 0, 2 → mean square 1.
    assert!((joints - 1.0).abs() < 1e-12, "{joints}");
}

/// On the port: a fixed seed replays, the counts add up, and the policies differ as
/// they should (the standing PD law and the rigid spawn pose outlast random actions).
#[test]
fn the_port_replays_and_its_policies_differ() {
    let mut env = Multiwalker::new(MultiwalkerParams::paper(3));
    let hold = run_episodes(&mut env, Scripted::Hold, 6, 3);
    assert_eq!(hold, run_episodes(&mut env, Scripted::Hold, 6, 3));
    assert_eq!(hold.falls + hold.package + hold.full, 6);
    let random = run_episodes(&mut env, Scripted::Random, 6, 3);
    let stiff = run_episodes(&mut env, Scripted::Stiff, 6, 3);
    assert!(
        hold.mean_length() > 2.0 * random.mean_length()
            && stiff.mean_length() > 1.5 * random.mean_length(),
        "hold {:?}, random {:?}, stiff {:?}",
        hold.lengths,
        random.lengths,
        stiff.lengths
    );
    let trace = open_loop_trace(&mut env, OpenLoop::Zero, 20, 2, 1);
    assert_eq!(trace.len(), 20);
    // From the settled spawn: hull level, knees bent as Box2D leaves them (±0.05).
    assert!(
        trace[0][0].abs() < 0.05 && (trace[0][2] - SETTLED.joints[1] as f64).abs() < 0.05,
        "{:?}",
        trace[0]
    );
}

/// The whole suite at a small size on both physics: every policy's episodes end in one
/// of the three ways within the limit, every open-loop trace starts from the spawn pose
/// on both, and the distances are numbers (what they are is `multiwalker fidelity`'s).
#[test]
fn the_suite_runs_on_both_physics() {
    let mut rapier = Multiwalker::new(MultiwalkerParams::paper(3));
    let mut box2d = Box2dMultiwalker::with_python(&test_python(), 3, 5.0).unwrap();
    for policy in [Scripted::Random, Scripted::Hold] {
        let a = run_episodes(&mut rapier, policy, 3, 1);
        let b = run_episodes(&mut box2d, policy, 3, 1);
        for e in [&a, &b] {
            assert_eq!(e.falls + e.package + e.full, 3, "{policy:?} {e:?}");
            assert!(e.lengths.iter().all(|&l| (1..=EPISODE_LIMIT).contains(&l)));
        }
        let ks = ks_distance(&a.lengths, &b.lengths);
        assert!((0.0..=1.0).contains(&ks), "{policy:?}: {ks}");
    }
    let a = open_loop_trace(&mut rapier, OpenLoop::Sine, 15, 2, 1);
    let b = open_loop_trace(&mut box2d, OpenLoop::Sine, 15, 2, 1);
    for t in [&a, &b] {
        assert!(t[0].iter().all(|v| v.is_finite()), "{:?}", t[0]);
    }
    // After one step: Box2D's knees near their limit (its position solver bends them in
    // the next), the port's as Box2D leaves them after two.
    assert!(
        (b[0][2] + 0.1).abs() < 0.1,
        "Box2D's knee after a step: {:?}",
        b[0]
    );
    assert!(
        (a[0][2] - SETTLED.joints[1] as f64).abs() < 0.1,
        "the port's: {:?}",
        a[0]
    );
    let (hull, joints) = trace_gaps(&a, &b);
    assert!(hull.is_finite() && joints.is_finite(), "{hull} {joints}");
}

/// The closed-loop stepper walks the package forward on both physics, which no other
/// scripted policy does (over 1 000 episodes: 3.4 m on the port, 9.2 m on Box2D), and
/// a fixed seed replays on the port.
#[test]
fn the_stepper_walks_the_package_forward_on_both_physics() {
    let mut rapier = Multiwalker::new(MultiwalkerParams::paper(3));
    let walk = run_episodes(&mut rapier, Scripted::Walk, 8, 2);
    assert_eq!(walk, run_episodes(&mut rapier, Scripted::Walk, 8, 2));
    let hold = run_episodes(&mut rapier, Scripted::Hold, 8, 2);
    assert!(
        walk.displacement > 1.5 && walk.displacement > hold.displacement + 1.5,
        "the port: walk {:.2} m, hold {:.2} m",
        walk.displacement,
        hold.displacement
    );
    let mut box2d = Box2dMultiwalker::with_python(&test_python(), 3, 5.0).unwrap();
    let walk = run_episodes(&mut box2d, Scripted::Walk, 8, 2);
    assert!(walk.displacement > 3.0, "Box2D: walk {:?}", walk);
}

/// The calibration, held (issue 26): at a CI size — 40 episodes per scripted policy, 4
/// resets per open-loop sequence, seed 1, Box2D measured live — the port's defaults stay
/// as close to PettingZoo's Box2D as the calibration brought them
/// (`results/fidelity/REPORT.md`: there 0.10–0.16 rad and a mean KS of 0.39 over the
/// five policies at this size), with room for the small sample. The port as it was
/// before the calibration (lifted spawn, 4 × 4 solver passes: 0.23–0.45 rad, mean KS
/// 0.64) fails both bounds,
/// so the bounds hold something.
#[test]
fn the_calibrated_port_stays_near_box2d() {
    let measure = |env: &mut dyn Environment| Measurements::measure(env, 40, 4, 1);
    let mut box2d = Box2dMultiwalker::with_python(&test_python(), 3, 5.0).unwrap();
    let box2d = measure(&mut box2d);
    let mean_ks = |g: &Gaps| g.policies.iter().map(|p| p[0]).sum::<f64>() / g.policies.len() as f64;
    let worst_joints = |g: &Gaps| g.traces.iter().map(|t| t.1).fold(0.0, f64::max);

    let calibrated = Gaps::between(
        &measure(&mut Multiwalker::new(MultiwalkerParams::paper(3))),
        &box2d,
    );
    assert!(
        worst_joints(&calibrated) < 0.2 && mean_ks(&calibrated) < 0.48,
        "the port moved away from Box2D: joints {:.3} rad RMS, mean KS {:.3}\n{calibrated:?}",
        worst_joints(&calibrated),
        mean_ks(&calibrated)
    );

    let mut before = Multiwalker::new(MultiwalkerParams::uncalibrated(3));
    let before = Gaps::between(&measure(&mut before), &box2d);
    assert!(
        worst_joints(&before) > 0.2 && mean_ks(&before) > 0.48,
        "the uncalibrated port passes too: joints {:.3}, mean KS {:.3}",
        worst_joints(&before),
        mean_ks(&before)
    );
}

/// The report: a row per policy and physics, a row per open-loop sequence, and the worst
/// gaps; a physics against itself is 0 apart everywhere.
#[test]
fn the_report_tables_every_policy_and_sequence() {
    let mut env = Multiwalker::new(MultiwalkerParams::paper(3));
    let m = Measurements::measure(&mut env, 2, 1, 1);
    let text = report(&m, &m);
    let rows = |first: &str| text.lines().filter(|l| l.starts_with(first)).count();
    for p in Scripted::ALL {
        assert_eq!(rows(&format!("| {} ", p.name())), 2, "{text}");
    }
    for s in OpenLoop::ALL {
        assert_eq!(rows(&format!("| {} ", s.name())), 1, "{text}");
    }
    assert!(
        text.contains("worst: KS 0.000") && text.contains("joint angles 0.000 rad"),
        "{text}"
    );
}
