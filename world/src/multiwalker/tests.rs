use super::*;
use crate::controllers::hold;
use rand::{Rng, SeedableRng};

fn env(seed: u64, n: usize) -> (Multiwalker, ChaCha8Rng) {
    env_spawned(seed, n, MultiwalkerParams::paper(n).spawn)
}

fn env_spawned(seed: u64, n: usize, spawn: Spawn) -> (Multiwalker, ChaCha8Rng) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut m = Multiwalker::new(MultiwalkerParams {
        spawn,
        ..MultiwalkerParams::paper(n)
    });
    m.reset(&mut rng);
    (m, rng)
}

/// rapier's own reading of joint j of walker w.
fn rapier_angle(m: &Multiwalker, w: usize, j: usize) -> f32 {
    let joint = m.world.impulse_joints.get(m.walkers[w].joints[j]).unwrap();
    let (b1, b2) = (
        &m.world.bodies[joint.body1()],
        &m.world.bodies[joint.body2()],
    );
    joint
        .data
        .as_revolute()
        .unwrap()
        .angle(b1.rotation(), b2.rotation())
}

#[test]
fn joint_angles_stay_inside_their_limits_under_random_actions() {
    let (mut m, mut rng) = env(1, 3);
    let (mut worst, mut beyond, mut total) = (0.0f32, 0, 0);
    for _ in 0..3000 {
        let a: Vec<f32> = (0..12).map(|_| rng.random_range(-1.0..1.0)).collect();
        let r = m.step_detailed(&a);
        for w in 0..3 {
            for j in 0..4 {
                let (angle, _) = m.joint_state(w, j);
                assert!(
                    (angle - rapier_angle(&m, w, j)).abs() < 1e-4,
                    "angle readings disagree"
                );
                let [lo, hi] = if j.is_multiple_of(2) {
                    HIP_LIMITS
                } else {
                    KNEE_LIMITS
                };
                let past = (lo - angle).max(angle - hi);
                worst = worst.max(past);
                beyond += (past > 0.05) as usize;
                total += 1;
            }
        }
        if r.terminated || r.finished {
            m.reset(&mut rng);
        }
    }
    // Hard in practice: under 1 % of joint-steps more than 3° past, never 12°.
    assert!(worst < 0.2, "a joint went {worst:.3} rad past its limit");
    assert!(
        (beyond as f64) < 0.01 * total as f64,
        "{beyond} of {total} joint-steps past a limit by > 0.05 rad"
    );
}

#[test]
fn unloaded_joint_reaches_its_commanded_speed_within_a_few_steps() {
    // Lifted, the walkers fall for a quarter of a second: no load on the legs.
    for (j, target) in [(0usize, SPEED_HIP), (1, -SPEED_KNEE), (3, -SPEED_KNEE)] {
        let (mut m, _) = env_spawned(2, 3, Spawn::Lifted);
        let mut a = vec![0.0f32; 12];
        a[j] = target.signum();
        let mut reached = None;
        for t in 1..=8 {
            m.step_detailed(&a);
            let (_, speed) = m.joint_state(0, j);
            if (speed - target).abs() < 0.1 * target.abs() {
                reached = Some(t);
                break;
            }
        }
        assert!(
            reached.is_some_and(|t| t <= 5),
            "joint {j} did not reach {target} rad/s within 5 steps ({reached:?})"
        );
    }
}

#[test]
fn zero_torque_lets_the_legs_fold_and_a_walker_falls() {
    let (mut m, _) = env(3, 3);
    let mut fell = false;
    for _ in 0..200 {
        let r = m.step_detailed(&[0.0; 12]);
        if r.terminated {
            fell = (0..3).any(|w| m.walker_fallen(w));
            break;
        }
    }
    assert!(fell, "with no torque some walker must fall");
}

/// Steps `steps` times with every walker holding its standing pose.
fn stand(m: &mut Multiwalker, steps: usize) -> Vec<f32> {
    let mut obs = [0.0f32; 17];
    let mut a = vec![0.0f32; 4 * m.n_agents()];
    for _ in 0..steps {
        for w in 0..m.n_agents() {
            m.observe(w, &mut obs);
            a[4 * w..4 * w + 4].copy_from_slice(&hold(&obs));
        }
        assert!(!m.step_detailed(&a).terminated);
    }
    a
}

#[test]
fn package_on_the_ground_ends_the_episode_with_minus_100_for_everyone() {
    let (mut m, _) = env(4, 3);
    let a = stand(&mut m, 60);
    // Drop the package straight down to the ground (through the legs).
    let (_, py, _) = m.package_position();
    m.shift_package(0.0, TERRAIN_HEIGHT + 0.17 - py);
    let r = m.step_detailed(&a);
    assert!(r.terminated);
    assert!(
        (0..3).all(|w| !m.walker_fallen(w)),
        "ended by the package, not a fall"
    );
    for (w, reward) in r.rewards.iter().enumerate() {
        assert!((*reward + 100.0).abs() < 5.0, "walker {w}: {reward}");
    }
}

/// The settled spawn is Box2D's pose after its first two steps ([`SETTLED`]): every
/// walker's joints read its angles, the hull is at rest at its height and angle, the
/// legs hang together (each joint's anchors coincide) and the feet stand on the terrain,
/// none below it.
#[test]
fn settled_spawn_is_box2ds_pose_with_the_feet_on_the_ground() {
    for n in [3, 6] {
        let (m, _) = env_spawned(1, n, Spawn::Settled);
        let mut obs = [f32::NAN; 17];
        for w in 0..n {
            m.observe(w, &mut obs);
            let angles = [obs[4], obs[6] - 1.0, obs[9], obs[11] - 1.0];
            for (j, (&a, &expected)) in angles.iter().zip(&SETTLED.joints).enumerate() {
                assert!(
                    (a - expected).abs() < 1e-4,
                    "walker {w} joint {j}: {a} vs {expected}"
                );
            }
            assert!(
                (obs[0] - SETTLED.hull_angle).abs() < 1e-5,
                "hull angle {}",
                obs[0]
            );
            for i in [1, 2, 3, 5, 7, 10, 12] {
                assert_eq!(obs[i], 0.0, "walker {w}: value {i} is a speed, at rest");
            }
            let (x, y, _) = m.hull_position(w);
            assert!((y - TERRAIN_HEIGHT - SETTLED.hull_dy).abs() < 1e-5);
            assert!((x - Multiwalker::spawn_hull_x(w) - SETTLED.hull_dx).abs() < 1e-5);
            let walker = &m.walkers[w];
            for (j, &handle) in walker.joints.iter().enumerate() {
                let joint = m.world.impulse_joints.get(handle).unwrap();
                let (b1, b2) = (
                    &m.world.bodies[joint.body1()],
                    &m.world.bodies[joint.body2()],
                );
                let a1 = b1.position() * joint.data.local_frame1.translation;
                let a2 = b2.position() * joint.data.local_frame2.translation;
                assert!(
                    (a1 - a2).length() < 1e-5,
                    "walker {w} joint {j}: anchors {a1:?} {a2:?}"
                );
            }
            let lowest = [1usize, 3]
                .iter()
                .map(|&leg| {
                    let c = &m.world.colliders[walker.leg_colliders[leg]];
                    c.compute_aabb().mins.y
                })
                .fold(f32::MAX, f32::min);
            let above = lowest - TERRAIN_HEIGHT;
            assert!(
                (0.0..0.08).contains(&above),
                "walker {w}: lowest foot {above} m above the terrain"
            );
        }
    }
}

/// The 17 values at spawn, as PettingZoo's `multiwalker_v9` gives them with its sensor
/// noise off (`world/tests/pettingzoo_spawn.py`, pettingzoo 1.24.3 on box2d-py 2.3.5,
/// its 31 values less lidar and neighbours): at rest, hips at their reference angle,
/// knees at 0 (so + 1), no ground contact, the package's centre over the middle
/// walker at a height of 0.0826 (N = 3) / 0.0413 (N = 6) package lengths.
#[test]
fn lifted_spawn_observation_is_pettingzoos() {
    let pettingzoo: [(usize, &[f32]); 2] = [
        (3, &[0.340278, 0.0, -0.340278]),
        (
            6,
            &[
                0.425347, 0.255208, 0.085069, -0.085069, -0.255208, -0.425347,
            ],
        ),
    ];
    let package_y = [0.082639f32, 0.041319];
    for (k, (n, package_x)) in pettingzoo.into_iter().enumerate() {
        for seed in [1, 2] {
            let (m, _) = env_spawned(seed, n, Spawn::Lifted);
            let mut obs = [f32::NAN; 17];
            for (w, px) in package_x.iter().enumerate() {
                m.observe(w, &mut obs);
                let mut expected = [0.0f32; 17];
                expected[6] = 1.0;
                expected[11] = 1.0;
                expected[14] = *px;
                expected[15] = package_y[k];
                for i in 0..17 {
                    assert!(
                        (obs[i] - expected[i]).abs() < 1e-5,
                        "N = {n}, seed {seed}, walker {w}, value {i}: {} vs PettingZoo's {}",
                        obs[i],
                        expected[i]
                    );
                }
            }
        }
    }
}

/// The package thrown forward off the hulls (a velocity, no teleport): physics brings
/// its front down past the front walker; it falls, touches the terrain, and that contact (not a fallen walker) ends the
/// episode with −100 for everyone, as PettingZoo's contact listener does.
#[test]
fn package_thrown_off_the_hulls_falls_onto_the_terrain_and_ends_the_episode() {
    let (mut m, _) = env(4, 3);
    stand(&mut m, 60);
    m.push_package(8.0, 4.0, 0.0);
    let mut obs = [0.0f32; 17];
    let mut a = vec![0.0f32; 12];
    for step in 0..200 {
        for w in 0..3 {
            m.observe(w, &mut obs);
            a[4 * w..4 * w + 4].copy_from_slice(&hold(&obs));
        }
        let r = m.step_detailed(&a);
        if r.terminated {
            assert!(
                step > 5,
                "it must fall, not start on the ground: step {step}"
            );
            assert!(m.game_over, "ended by the package's contact");
            assert!((0..3).all(|w| !m.walker_fallen(w)), "no walker fell");
            for (w, reward) in r.rewards.iter().enumerate() {
                assert!((*reward + 100.0).abs() < 5.0, "walker {w}: {reward}");
            }
            // The package's end is down at the terrain, well below where the hulls
            // carried it.
            let (_, _, angle) = m.package_position();
            assert!(angle.abs() > 0.05, "tipped: angle {angle}");
            return;
        }
    }
    panic!("the thrown package never reached the ground");
}

/// Box2D's mass of a polygon of density ρ: ρ·area; its rotational inertia about the
/// centroid: ρ·∫(x² + y²) over the polygon minus the parallel-axis term m·|c|²
/// (b2PolygonShape::ComputeMass, then b2Body::ResetMassData). Computed here from
/// PettingZoo's pixel constants, independently of how the bodies are built.
fn box2d_mass_and_inertia(poly: &[(f32, f32)], density: f64) -> (f64, f64) {
    let (mut area, mut cx, mut cy, mut i_origin) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
    for k in 0..poly.len() {
        let (x0, y0) = (poly[k].0 as f64, poly[k].1 as f64);
        let (x1, y1) = (
            poly[(k + 1) % poly.len()].0 as f64,
            poly[(k + 1) % poly.len()].1 as f64,
        );
        let cross = x0 * y1 - x1 * y0;
        area += cross / 2.0;
        cx += (x0 + x1) * cross / 6.0;
        cy += (y0 + y1) * cross / 6.0;
        i_origin += cross * (x0 * x0 + x0 * x1 + x1 * x1 + y0 * y0 + y0 * y1 + y1 * y1) / 12.0;
    }
    let (cx, cy) = (cx / area, cy / area);
    let mass = density * area.abs();
    let inertia = density * i_origin.abs() - mass * (cx * cx + cy * cy);
    (mass, inertia)
}

fn rect(half_w: f32, half_h: f32) -> Vec<(f32, f32)> {
    vec![
        (-half_w, -half_h),
        (half_w, -half_h),
        (half_w, half_h),
        (-half_w, half_h),
    ]
}

#[test]
fn masses_and_inertias_are_box2ds_density_times_shape() {
    let (m, _) = env(1, 3);
    let hull: Vec<(f32, f32)> = HULL_POLY
        .iter()
        .map(|&(x, y)| (x / SCALE, y / SCALE))
        .collect();
    let expect = [
        (
            m.walkers[0].hull,
            box2d_mass_and_inertia(&hull, 5.0),
            "hull",
        ),
        (
            m.walkers[0].legs[0],
            box2d_mass_and_inertia(&rect(LEG_W / 2.0, LEG_H / 2.0), 1.0),
            "upper leg",
        ),
        (
            m.walkers[0].legs[1],
            box2d_mass_and_inertia(&rect(0.8 * LEG_W / 2.0, LEG_H / 2.0), 1.0),
            "lower leg",
        ),
        (
            m.package,
            box2d_mass_and_inertia(&rect(120.0 / SCALE * 3.0 / 1.75, 5.0 / SCALE), 1.0),
            "package",
        ),
    ];
    for (body, (mass, inertia), what) in expect {
        let props = m.world.bodies[body].mass_properties();
        let got_mass = props.local_mprops.mass() as f64;
        let got_inertia = props.local_mprops.principal_inertia() as f64;
        assert!(
            (got_mass - mass).abs() / mass < 1e-4,
            "{what}: mass {got_mass} vs {mass}"
        );
        assert!(
            (got_inertia - inertia).abs() / inertia < 1e-3,
            "{what}: inertia {got_inertia} vs {inertia}"
        );
    }
    // Hand check of the hull: 64 × 17 px less the 28 × 8 px corner triangle, 976 px²,
    // at density 5.
    let (hull_mass, _) = box2d_mass_and_inertia(&hull, 5.0);
    assert!(
        (hull_mass - 5.0 * 976.0 / 900.0).abs() < 1e-4,
        "{hull_mass}"
    );
}

#[test]
fn a_fallen_walker_gets_minus_10_and_everyone_minus_100() {
    let (mut m, _) = env(5, 3);
    let a = stand(&mut m, 30);
    let hull = m.walkers[1].hull;
    let x = m.world.bodies[hull].translation().x;
    m.world.bodies[hull].set_translation(Vector::new(x, TERRAIN_HEIGHT + 0.1), true);
    // The same step with both penalties set to 0: the shaping part of each reward.
    let mut twin = Multiwalker::new(MultiwalkerParams::paper(3));
    twin.restore(&m.snapshot()).unwrap();
    twin.params.fall_reward = 0.0;
    twin.params.terminate_reward = 0.0;
    let r = m.step_detailed(&a);
    assert!(r.terminated && !r.finished);
    let t = twin.step_detailed(&a);
    assert!(t.terminated, "the twin falls too, only unpenalised");
    for (w, (with, without)) in r.rewards.iter().zip(&t.rewards).enumerate() {
        let penalty = with - without;
        let expected = if w == 1 { -110.0 } else { -100.0 };
        assert!((penalty - expected).abs() < 1e-3, "walker {w}: {penalty}");
    }
}

#[test]
fn package_behind_the_start_ends_the_episode_and_the_far_end_finishes_it() {
    let (mut m, _) = env(7, 3);
    let a = stand(&mut m, 20);
    let mut behind = Multiwalker::new(MultiwalkerParams::paper(3));
    behind.restore(&m.snapshot()).unwrap();
    let px = behind.package_position().0;
    behind.shift_package(-px - 0.5, 0.0);
    let r = behind.step_detailed(&a);
    assert!(r.terminated, "package x < 0 ends the episode");
    assert!(r.rewards.iter().all(|&x| x < -90.0), "{:?}", r.rewards);

    let far_end = (TERRAIN_LENGTH - TERRAIN_GRASS) as f32 * TERRAIN_STEP;
    // Just short of the far end, nothing ends; beyond it the episode is finished, no
    // bonus and no penalty (only the forward shaping of the move).
    let mut short = Multiwalker::new(MultiwalkerParams::paper(3));
    short.restore(&m.snapshot()).unwrap();
    let px = short.package_position().0;
    short.shift_package(far_end - px - 0.5, 0.0);
    let r = short.step_detailed(&a);
    assert!(!r.finished);
    m.shift_package(far_end - px + 0.5, 0.0);
    let r = m.step_detailed(&a);
    assert!(r.finished && !r.terminated, "{r:?}");
    assert!(r.rewards.iter().all(|&x| x > 0.0), "{:?}", r.rewards);
}

#[test]
fn the_shared_reward_is_the_mean_over_walkers() {
    let (mut a, mut rng) = env(8, 3);
    let mut b = Multiwalker::new(MultiwalkerParams::paper(3));
    b.restore(&a.snapshot()).unwrap();
    let actions: Vec<f32> = (0..12).map(|k| ((k * 7) % 5) as f32 / 4.0 - 0.5).collect();
    for _ in 0..20 {
        let detailed = a.step_detailed(&actions);
        let (shared, terminated) = Environment::step(&mut b, &actions, &mut rng);
        let mean = detailed.rewards.iter().sum::<f32>() / 3.0;
        assert!((shared - mean).abs() < 1e-5, "{shared} vs {mean}");
        assert_eq!(terminated, detailed.terminated || detailed.finished);
        if terminated {
            break;
        }
    }
}

#[test]
fn hull_on_the_ground_marks_that_walker_fallen() {
    let (mut m, _) = env(5, 3);
    let hull = m.walkers[1].hull;
    let x = m.world.bodies[hull].translation().x;
    m.world.bodies[hull].set_translation(Vector::new(x, TERRAIN_HEIGHT + 0.1), true);
    m.step_detailed(&[0.0; 12]);
    assert!(m.walker_fallen(1));
    assert!(!m.walker_fallen(0) && !m.walker_fallen(2));
}

#[test]
fn moving_the_package_forward_pays_the_forward_reward() {
    let (mut m, _) = env(6, 3);
    let a = stand(&mut m, 60);
    let before = m.package_position().0;
    let (h0, h1) = (m.walkers[0].prev_shaping, m.hull_position(0).2);
    assert!((h0 + 5.0 * h1.abs()).abs() < 1e-6);
    m.shift_package(1.0, 0.0);
    let r = m.step_detailed(&a);
    assert!(!r.terminated);
    let dx = m.package_position().0 - before;
    let dshape = -5.0 * m.hull_position(0).2.abs() - h0;
    let expected = dshape + 5.0 * 130.0 * dx / SCALE; // forward_reward = 5
    assert!((dx - 1.0).abs() < 0.05, "package moved {dx}");
    assert!(
        (r.rewards[0] - expected).abs() < 1e-3,
        "{} vs {expected}",
        r.rewards[0]
    );
    assert!((r.rewards[0] - 5.0 * 130.0 / SCALE).abs() < 1.5);
}

#[test]
fn same_seed_same_actions_same_trajectory() {
    let run = || {
        let (mut m, mut rng) = env(7, 3);
        let mut obs = vec![0.0f32; 17 * 3];
        let mut act = ChaCha8Rng::seed_from_u64(99);
        for _ in 0..300 {
            let a: Vec<f32> = (0..12).map(|_| act.random_range(-1.0..1.0)).collect();
            if m.step(&a, &mut rng).1 {
                m.reset(&mut rng);
            }
        }
        for w in 0..3 {
            m.observe(w, &mut obs[17 * w..17 * (w + 1)]);
        }
        obs
    };
    assert_eq!(run(), run());
}

/// The standing PD law keeps the walkers up with the package for 150 steps, as on
/// PettingZoo's Box2D, where 95 % of its episodes last longer (the median 330 steps;
/// `results/fidelity/REPORT.md`).
#[test]
fn pd_hold_keeps_three_walkers_standing_with_the_package_for_150_steps() {
    for seed in 1..=5 {
        let (mut m, _) = env(seed, 3);
        let mut obs = [0.0f32; 17];
        let mut a = [0.0f32; 12];
        for t in 0..150 {
            for w in 0..3 {
                m.observe(w, &mut obs);
                a[4 * w..4 * w + 4].copy_from_slice(&hold(&obs));
            }
            let r = m.step_detailed(&a);
            assert!(!r.terminated, "seed {seed}: ended at step {t}");
        }
        // The package still rests on the hulls.
        let (_, py, _) = m.package_position();
        assert!(
            (0..3).all(|w| py > m.hull_position(w).1),
            "seed {seed}: package below a hull"
        );
    }
}

#[test]
fn two_to_eight_walkers_build_and_step() {
    for n in [2, 4, 8] {
        let (mut m, mut rng) = env(8, n);
        assert_eq!(m.n_agents(), n);
        for _ in 0..20 {
            m.step(&vec![0.3; 4 * n], &mut rng);
        }
        let mut o = [0.0f32; 17];
        m.observe(n - 1, &mut o);
        assert!(o.iter().all(|v| v.is_finite()));
    }
}

#[test]
fn terrain_starts_flat_and_stays_near_its_height() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let (xs, ys) = Multiwalker::generate_terrain(&mut rng);
    assert_eq!(xs.len(), TERRAIN_LENGTH);
    assert!(ys[..=TERRAIN_STARTPAD].iter().all(|&y| y == TERRAIN_HEIGHT));
    assert!(ys.iter().all(|&y| (y - TERRAIN_HEIGHT).abs() < 2.0));
    assert!(ys.iter().any(|&y| y != TERRAIN_HEIGHT));
}

#[test]
fn snapshot_restore_continues_identically() {
    let (mut a, mut rng) = env(10, 3);
    for _ in 0..30 {
        a.step(&[0.2; 12], &mut rng);
    }
    let mut b = Multiwalker::new(MultiwalkerParams::paper(3));
    b.restore(&a.snapshot()).unwrap();
    let (mut oa, mut ob) = ([0.0f32; 17], [0.0f32; 17]);
    for _ in 0..30 {
        a.step(&[-0.3; 12], &mut rng);
        b.step(&[-0.3; 12], &mut rng);
    }
    a.observe(1, &mut oa);
    b.observe(1, &mut ob);
    assert_eq!(oa, ob);
}

#[test]
fn solver_settings_parse_and_name_what_is_wrong() {
    let mut t = SolverTuning::default();
    t.set("static_contact", "120/1").unwrap();
    t.set("warmstart_joints", "true").unwrap();
    t.set("late_limits", "0.035").unwrap();
    assert_eq!(t.static_contact, Some((120.0, 1.0)));
    assert_eq!(t.warmstart_joints, Some(true));
    assert_eq!(t.late_limits, Some(0.035));
    let err = |k: &str, v: &str| SolverTuning::default().set(k, v).unwrap_err().to_string();
    assert!(err("contact", "30").contains("HZ/DAMPING"));
    assert!(err("warmstart_joints", "yes").contains("true or false"));
    assert!(err("gravity", "1").contains("unknown solver setting \"gravity\""));
}

/// Box2D's limit rule lets a joint driven fast into its limit overshoot within a step
/// and holds it back from the next; rapier's own limits never let it past.
#[test]
fn late_limits_let_a_fast_knee_overshoot_as_box2d_does() {
    let overshoot = |late: Option<f32>| {
        let mut m = Multiwalker::new(MultiwalkerParams {
            spawn: Spawn::Lifted,
            tuning: SolverTuning {
                late_limits: late,
                ..SolverTuning::default()
            },
            ..MultiwalkerParams::paper(3)
        });
        m.reset(&mut ChaCha8Rng::seed_from_u64(1));
        let mut a = [0.0f32; 12];
        let mut worst = f32::MIN;
        for t in 0..12 {
            // In the air: bend the left knee for 4 steps, then straighten it at full torque.
            a[1] = if t < 4 { -1.0 } else { 1.0 };
            m.step_detailed(&a);
            worst = worst.max(m.joint_state(0, 1).0 - KNEE_LIMITS[1]);
        }
        worst
    };
    let (hard, late) = (overshoot(None), overshoot(Some(0.0)));
    assert!(hard < 0.02, "rapier's limit let the knee {hard} rad past");
    assert!(late > 0.04, "late limits held the knee within {late} rad");
}

/// A snapshot restores only into an instance of the same settings and format: one of
/// the uncalibrated port (or another `physics`) is refused with a message, as is a
/// snapshot in the layout before the format number (it began with the walker count).
#[test]
fn a_snapshot_of_other_settings_or_format_is_refused() {
    let (calibrated, _) = env(1, 3);
    let snap = calibrated.snapshot();
    let mut other = Multiwalker::new(MultiwalkerParams::uncalibrated(3));
    let err = other.restore(&snap).unwrap_err().to_string();
    assert!(err.contains("other settings"), "{err}");
    let mut same = Multiwalker::new(MultiwalkerParams::paper(3));
    same.restore(&snap).unwrap();
    let old_layout = postcard::to_allocvec(&calibrated).unwrap();
    let err = same.restore(&old_layout).unwrap_err().to_string();
    assert!(err.contains("another version of the port"), "{err}");
}
