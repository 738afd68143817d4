//! Learning health over long runs: the KL limit, the log-std bounds and the metrics that
//! show both (issue: learning that stays healthy for 10 M steps).

use learner::losses::{explained_variance, normalize_advantages, surrogate, OldLogProbs};
use learner::metrics::Diagnostics;
use learner::{metrics_header, Learner, Shape, UpdateStats};
use protocol::config::{LearnConfig, PriorityRatio, PrioritySquash};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::Tensor;

fn config() -> LearnConfig {
    LearnConfig {
        hidden: 32,
        rollout_steps: 16,
        epochs: 10,
        minibatches: 4,
        anneal_lr: false,
        entropy_coef: 0.0,
        target_kl: 0.0,
        ..Default::default()
    }
}

const SHAPE: Shape = Shape {
    n_envs: 8,
    input_dim: 2,
    control_dim: 2,
    with_priority: true,
};

/// Runs `updates` updates of one-step episodes whose shared reward is `reward(inputs,
/// controls)`; returns every update's statistics.
fn train(
    cfg: &LearnConfig,
    updates: u64,
    reward: impl Fn(&[f32], &[f32]) -> f32,
) -> (Learner, Vec<UpdateStats>) {
    tch::set_num_threads(1);
    let e = SHAPE.n_envs;
    let mut l = Learner::new(cfg, SHAPE, 1_000_000, 11, 0).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let (mut c, mut p) = (vec![0.0; e * 2], vec![0.0; e]);
    let mut stats = Vec::new();
    while l.updates() < updates {
        let x: Vec<f32> = (0..e * 2).map(|_| rng.random_range(-1.0..1.0)).collect();
        if let Some(s) = l.act(&x, &mut c, &mut p) {
            stats.push(s);
        }
        let r: Vec<f32> = (0..e)
            .map(|i| reward(&x[i * 2..i * 2 + 2], &c[i * 2..i * 2 + 2]))
            .collect();
        l.observe(&r, &[true; 8], &[false; 8]);
    }
    (l, stats)
}

/// Reward for tracking the input exactly: pushes the control log-std down.
fn precise(x: &[f32], u: &[f32]) -> f32 {
    -50.0 * ((u[0] - x[0]).powi(2) + (u[1] - x[1]).powi(2))
}

#[test]
fn the_kl_limit_stops_the_epochs() {
    // A learning rate that moves the policy far in one step: without a limit all ten
    // epochs run; with a tight one the update stops within its first epoch.
    let loose = LearnConfig {
        lr_actor: 0.05,
        ..config()
    };
    let (_, free) = train(&loose, 2, precise);
    assert!(
        free.iter().all(|s| s.epochs_run == 10.0),
        "{:?}",
        free[0].epochs_run
    );
    assert!(
        free[1].approx_kl > 1e-3,
        "the step is large: {}",
        free[1].approx_kl
    );

    let tight = LearnConfig {
        target_kl: 1e-3,
        ..loose
    };
    let (_, limited) = train(&tight, 2, precise);
    for s in &limited {
        assert!(s.epochs_run < 1.0, "epochs run {}", s.epochs_run);
        assert!(s.epochs_run > 0.0, "the first step (KL 0) is always taken");
        assert!(
            s.ratio_max > 1.0,
            "the stopping minibatch saw the moved policy"
        );
    }
}

#[test]
fn the_log_std_floor_holds_under_a_loss_that_pushes_it_down() {
    let unbounded = LearnConfig {
        lr_actor: 0.02,
        log_std_min: -20.0,
        ..config()
    };
    let (l, _) = train(&unbounded, 40, precise);
    let free = l.log_std();
    assert!(
        free[0] < -1.2 && free[1] < -1.2,
        "the loss pushes it down: {free:?}"
    );

    let floored = LearnConfig {
        log_std_min: -1.2,
        ..unbounded
    };
    let (l, stats) = train(&floored, 40, precise);
    for s in &stats {
        for k in 0..2 {
            assert!(
                s.log_std_control[k] >= -1.2 - 1e-6,
                "{:?}",
                s.log_std_control
            );
        }
        assert!(s.log_std_control[2].is_nan() && s.log_std_control[3].is_nan());
    }
    let held = l.log_std();
    assert!(
        (held[0] + 1.2).abs() < 1e-6,
        "pinned at the floor: {held:?}"
    );
}

#[test]
fn the_ceilings_hold_under_an_entropy_bonus_that_pushes_them_up() {
    // A large entropy bonus and a reward that ignores the action: every log-std grows.
    let unbounded = LearnConfig {
        lr_actor: 0.02,
        entropy_coef: 1.0,
        log_std_max: 2.0,
        priority_log_std_max: 2.0,
        ..config()
    };
    let (l, _) = train(&unbounded, 20, |_, _| 0.0);
    let free = l.log_std();
    assert!(
        free.iter().all(|&s| s > 0.6),
        "the bonus pushes them up: {free:?}"
    );

    let capped = LearnConfig {
        log_std_max: 0.0,
        priority_log_std_max: 0.5,
        ..unbounded
    };
    let (l, stats) = train(&capped, 20, |_, _| 0.0);
    let held = l.log_std();
    assert!(held[0] <= 1e-6 && held[1] <= 1e-6, "{held:?}");
    assert!(held[2] <= 0.5 + 1e-6 && held[2] > 0.4, "{held:?}");
    assert_eq!(stats.last().unwrap().log_std_priority, held[2] as f64);
}

#[test]
fn the_priority_head_can_start_at_its_own_log_std() {
    tch::set_num_threads(1);
    let shared = Learner::new(&config(), SHAPE, 1_000, 11, 0).unwrap();
    assert_eq!(shared.log_std(), vec![-0.5, -0.5, -0.5]);
    let own = LearnConfig {
        priority_log_std_init: Some(-2.0),
        ..config()
    };
    let l = Learner::new(&own, SHAPE, 1_000, 11, 0).unwrap();
    assert_eq!(l.log_std(), vec![-0.5, -0.5, -2.0]);
    // The baseline has no priority head: the key changes nothing there.
    let baseline = Shape {
        with_priority: false,
        ..SHAPE
    };
    let l = Learner::new(&own, baseline, 1_000, 11, 0).unwrap();
    assert_eq!(l.log_std(), vec![-0.5, -0.5]);
}

#[test]
fn metrics_rows_carry_every_column() {
    let (_, stats) = train(&config(), 2, precise);
    let header = metrics_header();
    for name in [
        "step_reward",
        "step_reward_control",
        "log_std_c0",
        "log_std_c3",
        "log_std_priority",
        "ratio_mean",
        "ratio_max",
        "epochs_run",
        "explained_variance",
        "lr_actor",
    ] {
        assert!(header.iter().any(|h| h == name), "{name}");
    }
    // The csv writer refuses a row whose field count differs from the header's.
    let bytes = protocol::tables::csv_bytes(header, &stats).unwrap();
    let lines = String::from_utf8(bytes).unwrap().lines().count();
    assert_eq!(lines, 1 + stats.len());
}

/// The paper's quantity and the ξ·a_p penalty, through the learner: the rollout's mean
/// learned reward is the shared reward minus ξ times the mean continuous priority.
#[test]
fn step_reward_is_the_shared_reward_minus_the_priority_penalty() {
    tch::set_num_threads(1);
    let cfg = LearnConfig {
        xi: 0.25,
        ..config()
    };
    let e = SHAPE.n_envs;
    let mut l = Learner::new(&cfg, SHAPE, 1000, 2, 0).unwrap();
    let (mut c, mut p) = (vec![0.0; e * 2], vec![0.0; e]);
    let mut priority_sum = 0.0f64;
    let mut stats = None;
    for t in 0..=cfg.rollout_steps {
        let x: Vec<f32> = (0..e * 2).map(|i| ((i + t) as f32 * 0.3).sin()).collect();
        stats = l.act(&x, &mut c, &mut p);
        if t < cfg.rollout_steps {
            priority_sum += p.iter().map(|&v| v as f64).sum::<f64>();
            l.observe(&[0.4; 8], &[false; 8], &[false; 8]);
        }
    }
    let s = stats.expect("the rollout is full: an update ran");
    let n = (cfg.rollout_steps * e) as f64;
    assert!((s.step_reward_control - 0.4).abs() < 1e-6);
    let expected = 0.4 - 0.25 * priority_sum / n;
    assert!(
        (s.step_reward - expected).abs() < 1e-5,
        "{} vs {expected}",
        s.step_reward
    );
    assert!((s.mean_priority - priority_sum / n).abs() < 1e-5);
}

#[test]
fn explained_variance_and_advantage_normalisation_match_hand_values() {
    let returns = [1.0f32, 2.0, 3.0, 4.0];
    assert!((explained_variance(&returns, &returns) - 1.0).abs() < 1e-12);
    assert!(explained_variance(&[2.5; 4], &returns).abs() < 1e-12);
    // Residuals (1, -1, 1, -1): variance 1 against the returns' 1.25.
    let values = [0.0f32, 3.0, 2.0, 5.0];
    assert!((explained_variance(&values, &returns) - (1.0 - 1.0 / 1.25)).abs() < 1e-9);
    assert!(explained_variance(&values, &[7.0; 4]).is_nan());

    // Large returns (Multiwalker's −100 terminal among rewards near 0.3) normalise to
    // mean 0, std 1 all the same.
    let adv = Tensor::from_slice(&[-100.0f32, 0.3, 0.2, 0.4]);
    let z: Vec<f32> = Vec::try_from(normalize_advantages(&adv)).unwrap();
    let mean = z.iter().sum::<f32>() / 4.0;
    let std = (z.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / 3.0).sqrt();
    assert!(mean.abs() < 1e-6 && (std - 1.0).abs() < 1e-5, "{z:?}");
    assert!((z[0] + 1.5).abs() < 1e-3, "{}", z[0]); // (−100 − m)/s with m ≈ −24.8
}

#[test]
fn approximate_kl_and_clip_fraction_match_hand_values() {
    let log_ratio = Tensor::from_slice(&[0.0f32, 0.1, -0.3, 0.5]);
    let zero = Tensor::from_slice(&[0.0f32]).squeeze();
    let d = Diagnostics::measure(&zero, &zero, &zero, &log_ratio, 0.2);
    let lr = [0.0f64, 0.1, -0.3, 0.5];
    let kl = lr.iter().map(|l| (l.exp() - 1.0) - l).sum::<f64>() / 4.0;
    assert!((d.approx_kl - kl).abs() < 1e-6, "{} vs {kl}", d.approx_kl);
    // |r − 1| > 0.2 for r = e^-0.3 = 0.741 and e^0.5 = 1.649: two of four.
    assert!((d.clip_frac - 0.5).abs() < 1e-9);
    assert!((d.ratio_max - 0.5f64.exp()).abs() < 1e-6);
    let mean = lr.iter().map(|l| l.exp()).sum::<f64>() / 4.0;
    assert!((d.ratio_mean - mean).abs() < 1e-6);
}

#[test]
fn separate_ratios_keep_the_controls_signal_when_the_priority_is_clipped() {
    // One sample, two control dimensions and the priority, advantage +1. The controls'
    // ratio is 1.1 (inside the clip of 0.2), the priority's 2 (outside): jointly 2.2,
    // clipped, so the sample teaches nothing, not even to its controls.
    let mut new = Tensor::from_slice(&[-1.0f32, -2.0, -0.5])
        .view([1, 3])
        .set_requires_grad(true);
    let adv = Tensor::from_slice(&[1.0f32]);
    let (control, priority) = (-3.0 - 1.1f32.ln(), -0.5 - 2.0f32.ln());
    let cases = [
        (
            OldLogProbs::Joint(Tensor::from_slice(&[control + priority])),
            -1.2,
            [0.0, 0.0, 0.0],
        ),
        // Separate: the controls' surrogate is unclipped (−A·r = −1.1, gradient −1.1 on
        // each control log-probability); the priority's is clipped at −1.2 with none.
        (
            OldLogProbs::Separate {
                control: Tensor::from_slice(&[control]),
                priority: Tensor::from_slice(&[priority]),
            },
            -2.3,
            [-1.1, -1.1, 0.0],
        ),
    ];
    for (old, loss_want, grad_want) in cases {
        new.zero_grad();
        let (log_ratio, loss) = surrogate(&new, &old, &adv, 0.2);
        assert!(
            (log_ratio.double_value(&[0]) - 2.2f64.ln()).abs() < 1e-5,
            "joint log-ratio either way"
        );
        assert!(
            (loss.double_value(&[]) - loss_want).abs() < 1e-5,
            "{}",
            loss.double_value(&[])
        );
        loss.backward();
        let grad: Vec<f32> = Vec::try_from(new.grad().view([-1])).unwrap();
        for (g, w) in grad.iter().zip(grad_want) {
            assert!((*g as f64 - w).abs() < 1e-5, "{grad:?} vs {grad_want:?}");
        }
    }
}

#[test]
fn separate_ratios_train_the_priority_method_and_leave_the_baseline_as_it_was() {
    let separate = LearnConfig {
        priority_ratio: PriorityRatio::Separate,
        ..config()
    };
    // The parts recomputed before any step are the collecting policy's, sample by
    // sample: the first minibatch's approximate KL is that of an unmoved policy, below
    // a limit of 1e-6, so its step is taken (and the next is not: lr is large).
    let limited = LearnConfig {
        lr_actor: 0.05,
        target_kl: 1e-6,
        ..separate.clone()
    };
    let (_, stats) = train(&limited, 3, precise);
    for s in &stats {
        assert!(
            s.epochs_run > 0.0 && s.epochs_run < 1.0,
            "epochs run {}",
            s.epochs_run
        );
    }
    // The priority method: the update runs and it learns the task.
    let (_, joint_stats) = train(&config(), 30, precise);
    let (_, sep_stats) = train(&separate, 30, precise);
    assert!(sep_stats
        .iter()
        .all(|s| s.approx_kl.is_finite() && s.approx_kl < 0.5));
    assert_ne!(
        joint_stats.last().unwrap().mean_return,
        sep_stats.last().unwrap().mean_return,
        "the setting changes the priority method's update"
    );
    let early = sep_stats[..5].iter().map(|s| s.mean_return).sum::<f64>() / 5.0;
    let late = sep_stats[25..].iter().map(|s| s.mean_return).sum::<f64>() / 5.0;
    assert!(late > early, "it learns: {early} -> {late}");

    // The baseline has no priority dimension: both settings are the same learner, bit
    // for bit.
    let baseline = |cfg: &LearnConfig| {
        tch::set_num_threads(1);
        let shape = Shape {
            with_priority: false,
            ..SHAPE
        };
        let mut l = Learner::new(cfg, shape, 1_000_000, 11, 0).unwrap();
        let (mut c, mut p) = (vec![0.0; 16], vec![0.0; 8]);
        let mut out = Vec::new();
        for t in 0..64 {
            let x: Vec<f32> = (0..16).map(|i| ((i * 7 + t) as f32 * 0.31).sin()).collect();
            if let Some(s) = l.act(&x, &mut c, &mut p) {
                out.push(s.mean_return);
            }
            out.extend(c.iter().map(|&v| v as f64));
            let r: Vec<f32> = (0..8).map(|i| -(c[2 * i] - x[2 * i]).abs()).collect();
            l.observe(&r, &[true; 8], &[false; 8]);
        }
        out
    };
    assert_eq!(baseline(&config()), baseline(&separate));
}

/// The paper's clamped priority (`learn.priority_squash = "clip"`): a_p is the raw
/// sample clamped to [0, 1], the mean action is the clamped mean, and because the
/// lowest level is then exactly free, a head that only pays the penalty learns to ask
/// for a_p = 0 outright, where the logistic one can only approach it.
#[test]
fn the_clamped_priority_is_the_raw_sample_clamped_and_its_lowest_level_is_free() {
    tch::set_num_threads(1);
    let e = SHAPE.n_envs;
    let run = |squash: PrioritySquash| {
        let cfg = LearnConfig {
            priority_squash: squash,
            xi: 1.0,
            lr_actor: 3e-3,
            ..config()
        };
        let mut l = Learner::new(&cfg, SHAPE, 1_000_000, 5, 0).unwrap();
        let (mut c, mut p) = (vec![0.0; e * 2], vec![0.0; e]);
        let mut last = Vec::new();
        while l.updates() < 40 {
            let x: Vec<f32> = (0..e * 2).map(|i| (i as f32 * 0.37).sin()).collect();
            l.act(&x, &mut c, &mut p);
            assert!(p.iter().all(|&v| (0.0..=1.0).contains(&v)), "{p:?}");
            last.extend_from_slice(&p);
            last.drain(..last.len().saturating_sub(8 * e));
            // Only the penalty: the shared reward is constant.
            l.observe(&[0.0; 8], &[true; 8], &[false; 8]);
        }
        let x: Vec<f32> = (0..e * 2).map(|i| (i as f32 * 0.37).sin()).collect();
        let raw = l.mean_action(&x);
        let (mut cm, mut pm) = (vec![0.0; e * 2], vec![0.0; e]);
        l.act_mean(&x, &mut cm, &mut pm);
        (last, raw, pm)
    };
    let (clip, raw, mean) = run(PrioritySquash::Clip);
    for env in 0..e {
        assert_eq!(
            mean[env],
            raw[env * 3 + 2].clamp(0.0, 1.0),
            "instance {env}"
        );
    }
    let zeros = clip.iter().filter(|&&v| v == 0.0).count() as f64 / clip.len() as f64;
    assert!(
        zeros > 0.9,
        "clamped: {zeros} of the last samples at exactly 0"
    );
    let (logistic, raw, mean) = run(PrioritySquash::Logistic);
    for env in 0..e {
        let sigma = 1.0 / (1.0 + (-raw[env * 3 + 2]).exp());
        assert!((mean[env] - sigma).abs() < 1e-6);
    }
    assert!(logistic.iter().all(|&v| v > 0.0), "σ(z) is never exactly 0");
    let mean_of = |v: &[f32]| v.iter().sum::<f32>() / v.len() as f32;
    assert!(mean_of(&clip) < mean_of(&logistic));
}
