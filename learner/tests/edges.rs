//! The learner's edges against hand values: the learning-rate schedule, the reward
//! scaler, the priority path as the agent uses it, the ratio after an update, and
//! checkpoints that do not fit.

use learner::normalize::RewardScaler;
mod common;

use learner::{Learner, Shape};
use protocol::config::LearnConfig;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn config() -> LearnConfig {
    LearnConfig {
        hidden: 16,
        rollout_steps: 8,
        epochs: 2,
        minibatches: 2,
        target_kl: 0.0,
        ..Default::default()
    }
}

const SHAPE: Shape = common::SMALL;

/// Steps `l` through `updates` updates of one-step episodes with reward −|u₀ − x₀|.
fn run(l: &mut Learner, updates: u64) -> Vec<learner::UpdateStats> {
    tch::set_num_threads(1);
    let e = l.shape().n_envs;
    let d = l.shape().input_dim;
    let c = l.shape().control_dim;
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let (mut u, mut p) = (vec![0.0; e * c], vec![0.0; e]);
    let mut stats = Vec::new();
    let target = l.updates() + updates;
    while l.updates() < target {
        let x: Vec<f32> = (0..e * d).map(|_| rng.random_range(-1.0..1.0)).collect();
        if let Some(s) = l.act(&x, &mut u, &mut p) {
            stats.push(s);
        }
        let r: Vec<f32> = (0..e).map(|i| -(u[i * c] - x[i * d]).abs()).collect();
        l.observe(&r, &vec![true; e], &vec![false; e]);
    }
    stats
}

fn temp(name: &str) -> std::path::PathBuf {
    std::env::temp_dir().join(format!("pdc-edges-{}-{name}.ckpt", std::process::id()))
}

#[test]
fn annealing_lowers_the_learning_rate_linearly_to_zero_over_the_run() {
    let mut cfg = config();
    cfg.anneal_lr = true;
    // 10 updates planned: 80 steps of each instance, 8 per rollout.
    let mut l = Learner::new(&cfg, SHAPE, 80, 1, 0).unwrap();
    let stats = run(&mut l, 10);
    for (k, s) in stats.iter().enumerate() {
        let expected = cfg.lr_actor * (1.0 - k as f64 / 10.0);
        assert!(
            (s.lr_actor - expected).abs() < 1e-12,
            "update {k}: lr {} expected {expected}",
            s.lr_actor
        );
    }
    cfg.anneal_lr = false;
    let mut l = Learner::new(&cfg, SHAPE, 80, 1, 0).unwrap();
    assert!(run(&mut l, 4).iter().all(|s| s.lr_actor == cfg.lr_actor));
}

#[test]
fn reward_scaler_divides_by_the_running_std_of_the_discounted_return() {
    // γ = 0.5, two instances. Worked by hand with the parallel-variance update (the
    // prior's count of 1e-4 shifts the figures below 1e-4):
    // step 1: returns (0, 4): mean 2, var 4, std 2 → rewards (0, 4) scale to (0, 2);
    // step 2: returns (2, 4): mean 2.5, var 11/4 → rewards (2, 2) / 1.6583;
    //         instance 0's episode ends there, its return restarts at 0;
    // step 3: returns (1, 3): mean 7/3, var 40/18 → rewards (1, 1) / 1.4907.
    let mut s = RewardScaler::new(2, 0.5);
    let cases: [([f32; 2], [bool; 2], [f64; 2]); 3] = [
        ([0.0, 4.0], [false, false], [0.0, 2.0]),
        ([2.0, 2.0], [true, false], [2.0 / 2.75f64.sqrt(); 2]),
        (
            [1.0, 1.0],
            [false, false],
            [1.0 / (40.0f64 / 18.0).sqrt(); 2],
        ),
    ];
    for (step, (rewards, done, expected)) in cases.iter().enumerate() {
        let mut r = *rewards;
        s.scale(&mut r, done);
        for k in 0..2 {
            assert!(
                (r[k] as f64 - expected[k]).abs() < 1e-3,
                "step {step}, instance {k}: {} expected {}",
                r[k],
                expected[k]
            );
        }
    }
}

#[test]
fn the_mean_priority_is_the_logistic_of_the_priority_mean() {
    let mut l = Learner::new(&config(), SHAPE, 80, 2, 0).unwrap();
    let x: Vec<f32> = (0..SHAPE.n_envs * 3)
        .map(|i| i as f32 * 0.1 - 0.5)
        .collect();
    let means = l.mean_action(&x);
    let (mut u, mut p) = (vec![0.0; SHAPE.n_envs * 2], vec![0.0; SHAPE.n_envs]);
    l.act_mean(&x, &mut u, &mut p);
    for e in 0..SHAPE.n_envs {
        let z = means[e * 3 + 2];
        assert!((p[e] - 1.0 / (1.0 + (-z).exp())).abs() < 1e-6);
        for k in 0..2 {
            assert_eq!(u[e * 2 + k], means[e * 3 + k].clamp(-1.0, 1.0));
        }
    }
}

#[test]
fn after_an_update_the_ratio_leaves_one_and_a_tight_clip_is_hit() {
    for (clip, lr) in [(0.2, 3e-4), (0.01, 3e-3)] {
        let mut cfg = config();
        cfg.clip = clip;
        cfg.lr_actor = lr;
        cfg.epochs = 4;
        let mut l = Learner::new(&cfg, SHAPE, 1000, 4, 0).unwrap();
        let stats = run(&mut l, 2);
        let last = stats.last().unwrap();
        assert!(
            (last.ratio_max - 1.0).abs() > 1e-4,
            "clip {clip}: ratio_max {}",
            last.ratio_max
        );
        if clip < 0.05 {
            assert!(
                last.clip_frac > 0.0,
                "clip {clip}: nothing clipped in the last epoch"
            );
            assert!(last.ratio_max > 1.0 + clip, "{}", last.ratio_max);
        }
    }
}

#[test]
fn a_checkpoint_of_another_network_size_is_a_clear_error() {
    let mut l = Learner::new(&config(), SHAPE, 80, 1, 0).unwrap();
    run(&mut l, 1);
    let path = temp("size");
    l.save(&path, b"").unwrap();
    let mut wider = config();
    wider.hidden = 32;
    let mut other = Learner::new(&wider, SHAPE, 80, 1, 0).unwrap();
    let e = other.load(&path).unwrap_err().to_string();
    assert!(e.contains("shape"), "{e}");
    assert!(e.contains(&path.display().to_string()), "{e}");
    std::fs::remove_file(&path).unwrap();
}

#[test]
fn a_truncated_checkpoint_is_a_clear_error() {
    let mut l = Learner::new(&config(), SHAPE, 80, 1, 0).unwrap();
    run(&mut l, 1);
    let path = temp("truncated");
    l.save(&path, b"extra").unwrap();
    let bytes = std::fs::read(&path).unwrap();
    for cut in [12, 40, bytes.len() / 2, bytes.len() - 1] {
        std::fs::write(&path, &bytes[..cut]).unwrap();
        let e = l.load(&path).unwrap_err().to_string();
        assert!(e.contains(&path.display().to_string()), "cut at {cut}: {e}");
    }
    std::fs::remove_file(&path).unwrap();
}
