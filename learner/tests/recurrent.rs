//! The recurrent learner (`learn.recurrent`, the paper's GRU layer): its update replays
//! exactly what it collected, it remembers what a feed-forward learner cannot, its
//! memory is reset at episode ends, and its checkpoints resume bit for bit.

mod common;

use learner::{Learner, Shape};
use protocol::config::LearnConfig;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn recurrent_config() -> LearnConfig {
    LearnConfig {
        hidden: 32,
        rollout_steps: 16,
        epochs: 4,
        minibatches: 2,
        recurrent: true,
        seq_len: 4,
        ..Default::default()
    }
}

const SHAPE: Shape = common::SMALL;

fn inputs(t: usize) -> Vec<f32> {
    (0..12).map(|i| ((i * 7 + t) as f32 * 0.37).sin()).collect()
}

/// Episode ends that fall inside sequences, at their ends, and not at all (instance 3).
fn ends(t: usize) -> [bool; 4] {
    [t % 5 == 4, t % 4 == 3, t % 7 == 2, false]
}

fn step(l: &mut Learner, t: usize) -> Option<learner::UpdateStats> {
    let (mut c, mut p) = (vec![0.0; 8], vec![0.0; 4]);
    let stats = l.act(&inputs(t), &mut c, &mut p);
    l.observe(&[0.3, -0.1, 0.0, 0.2], &ends(t), &[false; 4]);
    stats
}

#[test]
fn the_update_replays_each_sequence_as_it_was_collected() {
    tch::set_num_threads(1);
    let mut l = Learner::new(&recurrent_config(), SHAPE, 1000, 1, 0).unwrap();
    let mut t = 0;
    // The first rollout starts from empty states; the second from the states the first
    // left (none of them empty: instance 3 never ends an episode), after an update.
    for rollout in 0..2 {
        while !l.update_due() {
            step(&mut l, t);
            t += 1;
        }
        let ratios = l.rollout_ratios();
        assert_eq!(ratios.len(), 16 * 4);
        for (i, r) in ratios.iter().enumerate() {
            assert!(
                (r - 1.0).abs() < 1e-4,
                "rollout {rollout}, sample {i}: ratio {r}"
            );
        }
        assert!(step(&mut l, t).is_some(), "the update runs in the next act");
        t += 1;
    }
    assert_eq!(l.updates(), 2);
}

#[test]
fn the_policy_depends_on_its_memory_and_forgets_at_an_episode_end() {
    tch::set_num_threads(1);
    let mut l = Learner::new(&recurrent_config(), SHAPE, 1000, 2, 0).unwrap();
    for t in 0..40 {
        step(&mut l, t);
    }
    let x = inputs(3);
    let fresh = l.mean_action(&x);
    let (mut c, mut p) = (vec![0.0; 8], vec![0.0; 4]);
    let (mut c_fresh, mut p_fresh) = (vec![0.0; 8], vec![0.0; 4]);
    l.act_mean(&x, &mut c_fresh, &mut p_fresh);
    l.act_mean(&x, &mut c, &mut p);
    assert_ne!(
        p, p_fresh,
        "the second step's priority should depend on the first"
    );
    // Instances 0 and 2 end their episodes: their next action is a first step's again,
    // the others carry on.
    l.end_eval_episodes(&[true, false, false, false], &[false, false, true, false]);
    l.act_mean(&x, &mut c, &mut p);
    for e in [0, 2] {
        assert_eq!(p[e], p_fresh[e], "instance {e} forgot its episode");
        assert_eq!(c[2 * e..2 * e + 2], c_fresh[2 * e..2 * e + 2]);
    }
    for e in [1, 3] {
        assert_ne!(p[e], p_fresh[e], "instance {e} should still remember");
    }
    let squash = |z: f32| 1.0 / (1.0 + (-z).exp());
    assert!((p_fresh[0] - squash(fresh[2])).abs() < 1e-6);
}

/// The cue task: an episode of 3 steps shows a cue c = ±0.8 at its first step only
/// (input `[c, 1]`, then `[0, 0]`); every step rewards −|u − c|. Acting right after the
/// first step needs memory: a feed-forward policy's best is u = 0 there, 0.8 off.
fn cue_error(recurrent: bool, seed: u64, max_updates: u64) -> f32 {
    const E: usize = 16;
    let cfg = LearnConfig {
        lr_actor: 3e-3,
        anneal_lr: false,
        rollout_steps: 24,
        seq_len: 6,
        recurrent,
        ..recurrent_config()
    };
    let shape = Shape {
        n_envs: E,
        input_dim: 2,
        control_dim: 1,
        with_priority: false,
    };
    let mut l = Learner::new(&cfg, shape, 1_000_000, seed, 0).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed + 100);
    let mut cue: Vec<f32> = (0..E)
        .map(|_| if rng.random() { 0.8 } else { -0.8 })
        .collect();
    let (mut u, mut p) = (vec![0.0; E], vec![0.0; E]);
    let x_of = |t: usize, cue: &[f32]| -> Vec<f32> {
        cue.iter()
            .flat_map(|&c| {
                if t.is_multiple_of(3) {
                    [c, 1.0]
                } else {
                    [0.0, 0.0]
                }
            })
            .collect()
    };
    // The mean action's error at steps 2 and 3 of 64 fresh episodes per instance.
    let evaluate = |l: &mut Learner, rng: &mut ChaCha8Rng| -> f32 {
        let mut total = 0.0;
        for _ in 0..64 {
            let cue: Vec<f32> = (0..E)
                .map(|_| if rng.random() { 0.8 } else { -0.8 })
                .collect();
            let (mut mean, mut priority) = (vec![0.0; E], vec![0.0; E]);
            for t in 0..3 {
                l.act_mean(&x_of(t, &cue), &mut mean, &mut priority);
                if t > 0 {
                    total += mean
                        .iter()
                        .zip(&cue)
                        .map(|(u, c)| (u - c).abs())
                        .sum::<f32>();
                }
            }
            l.end_eval_episodes(&[true; E], &[false; E]);
        }
        total / (64 * 2 * E) as f32
    };
    let mut error = f32::INFINITY;
    let mut t = 0;
    while l.updates() < max_updates {
        if l.act(&x_of(t, &cue), &mut u, &mut p).is_some() && l.updates().is_multiple_of(25) {
            error = evaluate(&mut l, &mut rng);
            if error < 0.15 {
                break;
            }
        }
        let reward: Vec<f32> = u.iter().zip(&cue).map(|(u, c)| -(u - c).abs()).collect();
        let end = t % 3 == 2;
        l.observe(&reward, &[end; E], &[false; E]);
        if end {
            cue = (0..E)
                .map(|_| if rng.random() { 0.8 } else { -0.8 })
                .collect();
        }
        t += 1;
    }
    error
}

#[test]
fn a_recurrent_actor_remembers_a_cue_a_feed_forward_one_cannot() {
    tch::set_num_threads(1);
    let recurrent = cue_error(true, 3, 600);
    let feed_forward = cue_error(false, 3, 300);
    eprintln!("cue errors: recurrent {recurrent:.3}, feed-forward {feed_forward:.3}");
    assert!(
        recurrent < 0.15,
        "the recurrent actor is {recurrent:.3} off the cue it was shown"
    );
    assert!(
        feed_forward > 0.6,
        "a feed-forward actor cannot know the cue, yet it is only {feed_forward:.3} off"
    );
}

#[test]
fn a_checkpoint_inside_a_rollout_resumes_bit_for_bit() {
    tch::set_num_threads(1);
    let cfg = recurrent_config();
    let mut a = Learner::new(&cfg, SHAPE, 1000, 5, 0).unwrap();
    let mut t = 0;
    // Past an update, then 6 steps into the next rollout (inside its second sequence).
    while a.updates() < 1 || t % 16 != 7 {
        step(&mut a, t);
        t += 1;
    }
    let dir = std::env::temp_dir().join(format!("pdc-rnn-ckpt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("agent.ckpt");
    a.save(&path, b"x").unwrap();
    let mut b = Learner::new(&cfg, SHAPE, 1000, 99, 0).unwrap();
    assert_eq!(b.load(&path).unwrap(), b"x");
    let mut updates = 0;
    for k in 0..40 {
        let (mut ca, mut pa, mut cb, mut pb) =
            (vec![0.0; 8], vec![0.0; 4], vec![0.0; 8], vec![0.0; 4]);
        let sa = a.act(&inputs(t + k), &mut ca, &mut pa);
        let sb = b.act(&inputs(t + k), &mut cb, &mut pb);
        assert_eq!((ca, pa), (cb, pb), "actions differ at step {k}");
        updates += sa.is_some() as u32;
        assert_eq!(sa.map(|s| s.policy_loss), sb.map(|s| s.policy_loss));
        a.observe(&[0.1; 4], &ends(t + k), &[false; 4]);
        b.observe(&[0.1; 4], &ends(t + k), &[false; 4]);
    }
    assert!(updates >= 2);

    // The other architecture refuses it, naming why.
    let feed_forward = LearnConfig {
        recurrent: false,
        ..cfg.clone()
    };
    let mut c = Learner::new(&feed_forward, SHAPE, 1000, 5, 0).unwrap();
    let message = c.load(&path).unwrap_err().to_string();
    assert!(
        message.contains("gru") && message.contains("learn.recurrent"),
        "{message}"
    );
    c.save(&path, b"").unwrap();
    let message = b.load(&path).unwrap_err().to_string();
    assert!(
        message.contains("lacks") && message.contains("gru"),
        "{message}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}
