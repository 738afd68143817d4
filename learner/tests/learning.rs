//! The learner on its own: PPO's invariants, a small task it must solve, and exact
//! checkpoint round trips.

mod common;

use learner::losses::{policy_loss, value_loss};
use learner::{Learner, Shape};
use protocol::config::{LearnConfig, UpdateEngine};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::Tensor;

fn small_config() -> LearnConfig {
    LearnConfig {
        hidden: 32,
        rollout_steps: 16,
        epochs: 4,
        minibatches: 2,
        ..Default::default()
    }
}

/// The 1-D target task: input x ~ U(-0.8, 0.8), action u, reward −|u − x| plus noise,
/// one step per episode.
struct Target {
    rng: ChaCha8Rng,
    x: Vec<f32>,
}

impl Target {
    fn new(n: usize, seed: u64) -> Self {
        let mut t = Self {
            rng: ChaCha8Rng::seed_from_u64(seed),
            x: vec![0.0; n],
        };
        t.draw();
        t
    }
    fn draw(&mut self) {
        for x in self.x.iter_mut() {
            *x = self.rng.random_range(-0.8..0.8);
        }
    }
    fn reward(&mut self, u: &[f32]) -> Vec<f32> {
        let r = u
            .iter()
            .zip(&self.x)
            .map(|(u, x)| -(u - x).abs() + self.rng.random_range(-0.1..0.1))
            .collect();
        self.draw();
        r
    }
}

#[test]
fn first_epoch_probability_ratio_is_one() {
    tch::set_num_threads(1);
    let shape = common::SMALL;
    let mut l = Learner::new(&small_config(), shape, 1000, 1, 0).unwrap();
    let (mut c, mut p) = (vec![0.0; 8], vec![0.0; 4]);
    for t in 0..16 {
        let x: Vec<f32> = (0..12).map(|i| ((i + t) as f32 * 0.37).sin()).collect();
        assert!(l.act(&x, &mut c, &mut p).is_none());
        l.observe(&[0.1; 4], &[false; 4], &[false; 4]);
    }
    assert!(l.update_due());
    for r in l.rollout_ratios() {
        assert!((r - 1.0).abs() < 1e-5, "{r}");
    }
    assert!(p.iter().all(|&p| p > 0.0 && p < 1.0));
    assert!(c.iter().all(|&c| (-1.0..=1.0).contains(&c)));
}

#[test]
fn clipped_losses_match_hand_computation() {
    let ratio = Tensor::from_slice(&[0.5f32, 1.5, 1.1, 0.9]);
    let adv = Tensor::from_slice(&[1.0f32, 1.0, -2.0, -2.0]);
    // max(−A·r, −A·clip(r, 0.8, 1.2)) per sample:
    // A=1,r=.5: max(−.5, −.8) = −.5;  A=1,r=1.5: max(−1.5, −1.2) = −1.2
    // A=−2,r=1.1: max(2.2, 2.2) = 2.2; A=−2,r=.9: max(1.8, 1.8) = 1.8
    let expected = (-0.5 - 1.2 + 2.2 + 1.8) / 4.0;
    assert!((policy_loss(&ratio, &adv, 0.2).double_value(&[]) - expected).abs() < 1e-6);

    let v = Tensor::from_slice(&[1.0f32, 3.0]);
    let old = Tensor::from_slice(&[0.0f32, 0.0]);
    let ret = Tensor::from_slice(&[2.0f32, 0.0]);
    // sample 1: (1−2)² = 1, clipped v = 0.2 → (0.2−2)² = 3.24 → 3.24
    // sample 2: (3−0)² = 9, clipped v = 0.2 → 0.04 → 9
    let expected = 0.5 * (3.24 + 9.0) / 2.0;
    assert!((value_loss(&v, &old, &ret, 0.2, None).double_value(&[]) - expected).abs() < 1e-5);
    // Huber (δ = 1, scaled ×2 to match the squared loss near 0): ℓ(e) = e² for |e| ≤ 1,
    // 2|e| − 1 beyond. Sample 1: max(ℓ(−1), ℓ(−1.8)) = max(1, 2.6); sample 2: max(ℓ(3), ℓ(0.2)) = 5.
    let expected = 0.5 * (2.6 + 5.0) / 2.0;
    assert!((value_loss(&v, &old, &ret, 0.2, Some(1.0)).double_value(&[]) - expected).abs() < 1e-5);
}

/// Either update engine learns the task.
#[test]
fn learner_solves_a_noisy_one_dimensional_target() {
    for engine in [UpdateEngine::Libtorch, UpdateEngine::Fused] {
        solves_the_target(engine);
    }
}

fn solves_the_target(engine: UpdateEngine) {
    tch::set_num_threads(1);
    let e = 16;
    let cfg = LearnConfig {
        lr_actor: 3e-3,
        update_engine: engine,
        ..small_config()
    };
    let shape = Shape {
        n_envs: e,
        input_dim: 1,
        control_dim: 1,
        with_priority: false,
    };
    let mut l = Learner::new(&cfg, shape, 100_000, 3, 0).unwrap();
    let mut task = Target::new(e, 9);
    let (mut c, mut p) = (vec![0.0; e], vec![0.0; e]);
    let grid: Vec<f32> = (0..e)
        .map(|i| -0.75 + 1.5 * i as f32 / (e - 1) as f32)
        .collect();
    let error = |l: &Learner| {
        l.mean_action(&grid)
            .iter()
            .zip(&grid)
            .map(|(u, x)| (u - x).abs())
            .sum::<f32>()
            / e as f32
    };
    let before = error(&l);
    // At most 150 updates of 16 × 16 samples; stop once the mean action is on target.
    let mut after = before;
    for _ in 0..(16 * 150) {
        let x = task.x.clone();
        if l.act(&x, &mut c, &mut p).is_some() {
            after = error(&l);
            if after < 0.05 {
                break;
            }
        }
        let r = task.reward(&c);
        l.observe(&r, &[true; 16], &[false; 16]);
    }
    assert!(
        after < 0.05,
        "{engine:?}: after {} updates the mean action is {after:.3} off target (before: {before:.3})",
        l.updates()
    );
}

/// With either update engine.
#[test]
fn checkpoint_round_trip_gives_bit_identical_actions() {
    for engine in [UpdateEngine::Libtorch, UpdateEngine::Fused] {
        round_trip(engine);
    }
}

fn round_trip(engine: UpdateEngine) {
    tch::set_num_threads(1);
    let shape = common::SMALL;
    let cfg = LearnConfig {
        update_engine: engine,
        ..small_config()
    };
    let mut a = Learner::new(&cfg, shape, 1000, 5, 0).unwrap();
    let (mut c, mut p) = (vec![0.0; 8], vec![0.0; 4]);
    let inputs =
        |t: usize| -> Vec<f32> { (0..12).map(|i| ((i * 7 + t) as f32 * 0.11).cos()).collect() };
    // Run past two updates so that networks, Adam and normalisers all moved.
    let mut t = 0;
    while a.updates() < 2 || a.update_due() {
        a.act(&inputs(t), &mut c, &mut p);
        a.observe(
            &[0.3, -0.1, 0.0, 0.2],
            &[false, t % 5 == 0, false, false],
            &[false; 4],
        );
        t += 1;
    }
    // Save at an update boundary: right after an update, before the next act.
    while !a.update_due() {
        a.act(&inputs(t), &mut c, &mut p);
        a.observe(&[0.3, -0.1, 0.0, 0.2], &[false; 4], &[false; 4]);
        t += 1;
    }
    let dir = std::env::temp_dir().join(format!("pdc-ckpt-{}-{engine:?}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("agent.ckpt");
    // The update runs inside act: do it, then checkpoint before acting again.
    let x = inputs(t);
    let (mut c1, mut p1) = (vec![0.0; 8], vec![0.0; 4]);
    a.act(&x, &mut c1, &mut p1);
    a.observe(&[0.0; 4], &[false; 4], &[false; 4]);
    t += 1;
    a.save(&path, b"extra").unwrap();
    let mut b = Learner::new(&cfg, shape, 1000, 99, 0).unwrap();
    assert_eq!(b.load(&path).unwrap(), b"extra");
    // From here both continue identically, bit for bit, through further updates.
    for k in 0..40 {
        let x = inputs(t + k);
        let (mut ca, mut pa, mut cb, mut pb) =
            (vec![0.0; 8], vec![0.0; 4], vec![0.0; 8], vec![0.0; 4]);
        let sa = a.act(&x, &mut ca, &mut pa);
        let sb = b.act(&x, &mut cb, &mut pb);
        assert_eq!(ca, cb, "controls differ at step {k}");
        assert_eq!(pa, pb, "priorities differ at step {k}");
        assert_eq!(sa.map(|s| s.policy_loss), sb.map(|s| s.policy_loss));
        a.observe(&[0.1; 4], &[false; 4], &[false; 4]);
        b.observe(&[0.1; 4], &[false; 4], &[false; 4]);
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_corrupt_checkpoint_is_a_clear_error() {
    let shape = Shape {
        n_envs: 2,
        input_dim: 3,
        control_dim: 2,
        with_priority: false,
    };
    let mut l = Learner::new(&small_config(), shape, 100, 1, 0).unwrap();
    let path = std::env::temp_dir().join(format!("pdc-bad-{}.ckpt", std::process::id()));
    std::fs::write(&path, b"not a checkpoint").unwrap();
    let e = l.load(&path).unwrap_err().to_string();
    assert!(e.contains("bad magic"), "{e}");
    std::fs::remove_file(&path).unwrap();
}
