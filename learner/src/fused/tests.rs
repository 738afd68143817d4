//! The fused engine against libtorch's autograd: one minibatch's loss diagnostics and
//! every gradient, and whole updates of two learners that differ only in their engine.

use protocol::config::{Activation, LearnConfig, UpdateEngine};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::{Kind, Tensor};

use super::*;
use crate::batches::Batches;
use crate::ppo::{to_vec, Learner, Shape};

const SHAPE: Shape = Shape {
    n_envs: 4,
    input_dim: 9,
    control_dim: 3,
    with_priority: true,
};

fn config(engine: UpdateEngine, activation: Activation) -> LearnConfig {
    LearnConfig {
        rollout_steps: 16,
        minibatches: 2,
        epochs: 3,
        hidden: 12,
        activation,
        update_engine: engine,
        ..Default::default()
    }
}

/// Acts and observes until the rollout is full, from the same random stream for every
/// learner handed the same `seed`; returns the input after the rollout.
fn fill_rollout(learner: &mut Learner, rng: &mut ChaCha8Rng) -> Tensor {
    let (e, d) = (SHAPE.n_envs, SHAPE.input_dim);
    let mut inputs = vec![0.0f32; e * d];
    let mut controls = vec![0.0f32; e * SHAPE.control_dim];
    let mut priorities = vec![0.0f32; e];
    loop {
        inputs
            .iter_mut()
            .for_each(|x| *x = rng.random_range(-2.0..2.0));
        if learner.update_due() {
            return Tensor::from_slice(&inputs).view([e as i64, d as i64]);
        }
        let _ = learner.act(&inputs, &mut controls, &mut priorities);
        let rewards: Vec<f32> = (0..e).map(|_| rng.random_range(-1.0..1.0)).collect();
        let ends: Vec<bool> = (0..e).map(|_| rng.random_bool(0.05)).collect();
        learner.observe(&rewards, &ends, &vec![false; e]);
    }
}

fn flat(t: &Tensor) -> Vec<f32> {
    to_vec(&t.detach().to_kind(Kind::Float))
}

/// The largest difference relative to the largest magnitude of the reference.
fn relative_gap(a: &[f32], reference: &[f32]) -> f64 {
    assert_eq!(a.len(), reference.len());
    let scale = reference.iter().fold(0f64, |m, &x| m.max(x.abs() as f64));
    let gap = a
        .iter()
        .zip(reference)
        .fold(0f64, |m, (&x, &y)| m.max((x - y).abs() as f64));
    gap / scale.max(1e-12)
}

/// One minibatch from the same networks and rollout: the fused engine's diagnostics
/// and gradients against libtorch's loss and `backward`, for tanh and relu.
#[test]
fn one_minibatch_matches_libtorch_autograd() {
    for activation in [Activation::Tanh, Activation::Relu] {
        let cfg = config(UpdateEngine::Libtorch, activation);
        let mut learner = Learner::new(&cfg, SHAPE, 1_000, 11, 0).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let next_x = fill_rollout(&mut learner, &mut rng);
        let (advantages, returns, _) = learner.targets(&next_x, &cfg);
        let n = learner.rollout.len * SHAPE.n_envs;
        let units: Vec<i64> = (0..n as i64).filter(|u| u % 3 != 1).collect();

        let batches = Batches::new(
            &learner.rollout,
            &learner.memory,
            &advantages,
            &returns,
            0,
            1,
            learner.device,
        );
        let (reference, torch_actor, torch_critic) =
            libtorch_step(&mut learner, &batches, &units, &cfg);

        let mut fused = Fused::new(&learner.adam_actor, &learner.adam_critic, &cfg, 9, 4).unwrap();
        let (adam_actor, adam_critic) = (&mut learner.adam_actor, &mut learner.adam_critic);
        let (diag, d_log_std) = fused.forward(
            adam_actor,
            adam_critic,
            &learner.rollout,
            &units,
            (&advantages, &returns),
            &cfg,
        );
        let (actor_sq, critic_sq) = fused.backward(adam_actor, adam_critic, &d_log_std);
        let fused_actor = flat(adam_actor.gradient());
        let fused_critic = flat(adam_critic.gradient());

        assert_same_step(
            &format!("{activation:?}"),
            (&diag, &reference),
            (&fused_actor, &fused_critic),
            (&torch_actor, &torch_critic),
            (actor_sq, critic_sq),
        );
    }
}

/// libtorch's loss of the minibatch `units` and `backward`: its diagnostics and the
/// actor's and the critic's flat gradients.
fn libtorch_step(
    learner: &mut Learner,
    batches: &Batches,
    units: &[i64],
    cfg: &LearnConfig,
) -> (Diagnostics, Vec<f32>, Vec<f32>) {
    let idx = Tensor::from_slice(units);
    let (loss, reference, _) = learner.minibatch_loss(batches, &idx, None, cfg);
    learner.adam_actor.zero_grad();
    learner.adam_critic.zero_grad();
    loss.backward();
    let actor = flat(learner.adam_actor.gradient());
    (reference, actor, flat(learner.adam_critic.gradient()))
}

/// One minibatch's diagnostics, gradients and gradient norms by the fused engine
/// (`fused`, `norms`) against libtorch's (`reference`, `torch`), and not a vacuous
/// match: nearly every parameter of both networks has a gradient.
fn assert_same_step(
    case: &str,
    (diag, reference): (&Diagnostics, &Diagnostics),
    (fused_actor, fused_critic): (&[f32], &[f32]),
    (torch_actor, torch_critic): (&[f32], &[f32]),
    (actor_sq, critic_sq): (f64, f64),
) {
    for (name, got, want) in [
        ("policy loss", diag.policy_loss, reference.policy_loss),
        ("value loss", diag.value_loss, reference.value_loss),
        ("entropy", diag.entropy, reference.entropy),
        ("approx kl", diag.approx_kl, reference.approx_kl),
        ("ratio mean", diag.ratio_mean, reference.ratio_mean),
        ("ratio max", diag.ratio_max, reference.ratio_max),
        ("clip fraction", diag.clip_frac, reference.clip_frac),
    ] {
        assert!(
            (got - want).abs() <= 1e-5 * want.abs().max(1.0),
            "{case} {name}: fused {got}, libtorch {want}"
        );
    }
    let (ga, gc) = (
        relative_gap(fused_actor, torch_actor),
        relative_gap(fused_critic, torch_critic),
    );
    assert!(
        ga < 1e-5 && gc < 1e-5,
        "{case}: gradients off by {ga:e} (actor), {gc:e} (critic)"
    );
    let norm = |g: &[f32]| g.iter().map(|&x| (x as f64).powi(2)).sum::<f64>();
    assert!((actor_sq - norm(torch_actor)).abs() <= 1e-5 * norm(torch_actor));
    assert!((critic_sq - norm(torch_critic)).abs() <= 1e-5 * norm(torch_critic));
    for (net, g) in [("actor", torch_actor), ("critic", torch_critic)] {
        let live = g.iter().filter(|g| **g != 0.0).count();
        assert!(
            live > g.len() * 8 / 10,
            "{case}: {live} of {} in the {net}",
            g.len()
        );
    }
}

/// Two learners that differ only in their engine, fed the same inputs, rewards and
/// episode ends: after three updates their metrics and parameters agree to float
/// rounding (their actions draw the same noise, so the rollouts differ only as far as
/// the two forward passes do).
#[test]
fn three_updates_of_either_engine_agree() {
    three_updates_agree(|engine| config(engine, Activation::Tanh));
}

/// Learners of `config(engine)` for either engine, fed the same inputs, rewards and
/// episode ends for three updates: their metrics and parameters agree to float rounding.
fn three_updates_agree(config: impl Fn(UpdateEngine) -> LearnConfig) {
    let mut rows = Vec::new();
    let mut params = Vec::new();
    for engine in [UpdateEngine::Libtorch, UpdateEngine::Fused] {
        let cfg = config(engine);
        let mut learner = Learner::new(&cfg, SHAPE, 10_000, 3, 1).unwrap();
        let fused = learner.fused.is_some() || learner.fused_recurrent.is_some();
        assert_eq!(fused, engine == UpdateEngine::Fused);
        let mut rng = ChaCha8Rng::seed_from_u64(9);
        let mut stats = Vec::new();
        let (e, d) = (SHAPE.n_envs, SHAPE.input_dim);
        let mut controls = vec![0.0f32; e * SHAPE.control_dim];
        let mut priorities = vec![0.0f32; e];
        while stats.len() < 3 {
            let inputs: Vec<f32> = (0..e * d).map(|_| rng.random_range(-2.0..2.0)).collect();
            if let Some(s) = learner.act(&inputs, &mut controls, &mut priorities) {
                stats.push(s);
            }
            let rewards: Vec<f32> = (0..e).map(|_| rng.random_range(-1.0..1.0)).collect();
            let ends: Vec<bool> = (0..e).map(|_| rng.random_bool(0.05)).collect();
            learner.observe(&rewards, &ends, &vec![false; e]);
        }
        rows.push(stats);
        params.push((
            flat(learner.adam_actor.flat_params()),
            flat(learner.adam_critic.flat_params()),
        ));
    }
    for (torch, fused) in rows[0].iter().zip(&rows[1]) {
        assert_eq!(
            torch.epochs_run, fused.epochs_run,
            "update {}",
            torch.update
        );
        for (name, a, b) in [
            ("policy loss", torch.policy_loss, fused.policy_loss),
            ("value loss", torch.value_loss, fused.value_loss),
            ("approx kl", torch.approx_kl, fused.approx_kl),
            ("entropy", torch.entropy, fused.entropy),
            (
                "log-std priority",
                torch.log_std_priority,
                fused.log_std_priority,
            ),
        ] {
            assert!(
                (a - b).abs() <= 1e-3 * a.abs().max(1e-2),
                "update {} {name}: libtorch {a}, fused {b}",
                torch.update
            );
        }
    }
    let actor_gap = relative_gap(&params[1].0, &params[0].0);
    let critic_gap = relative_gap(&params[1].1, &params[0].1);
    assert!(
        actor_gap < 1e-4 && critic_gap < 1e-4,
        "parameters off by {actor_gap:e} / {critic_gap:e}"
    );
}

#[test]
fn fast_tanh_is_within_a_few_ulp() {
    let xs: Vec<f32> = (-20_000..=20_000).map(|i| i as f32 * 5e-4).collect();
    let mut ys = xs.clone();
    tanh_in_place(&mut ys);
    let worst = xs
        .iter()
        .zip(&ys)
        .map(|(&x, &y)| (y as f64 - (x as f64).tanh()).abs())
        .fold(0f64, f64::max);
    assert!(worst < 4e-7, "worst absolute error {worst:e}");
    let mut edges = [0.0f32, -0.0, 1e-8, 50.0, -50.0, f32::MAX];
    tanh_in_place(&mut edges);
    assert_eq!(edges[..3], [0.0, -0.0, 1e-8]);
    assert_eq!(edges[3..], [1.0, -1.0, 1.0]);
}

/// A learner the fused engine does not compute is refused by name.
#[test]
fn the_fused_engine_refuses_a_linear_log_std_head() {
    let cfg = LearnConfig {
        log_std_head: protocol::config::LogStdHead::Linear,
        ..config(UpdateEngine::Fused, Activation::Tanh)
    };
    let err = Learner::new(&cfg, SHAPE, 1_000, 1, 0)
        .err()
        .expect("refused");
    assert!(err.to_string().contains("log-std"), "{err}");
}

/// A recurrent learner's configuration for the checks below: the paper code's pieces
/// each switchable (LayerNorms, the log-std head, ratios, Huber, value normalisation).
fn recurrent_config(
    engine: UpdateEngine,
    activation: Activation,
    paper_pieces: bool,
    layout: protocol::config::SequenceLayout,
) -> LearnConfig {
    use protocol::config::{LogStdHead, PriorityRatio};
    LearnConfig {
        recurrent: true,
        seq_len: 4,
        sequence_layout: layout,
        input_layer_norm: paper_pieces,
        hidden_layer_norm: paper_pieces,
        log_std_head: match paper_pieces {
            true => LogStdHead::Linear,
            false => LogStdHead::Parameter,
        },
        // Tight bounds, so that some rows of the linear head are clamped.
        log_std_min: -0.02,
        log_std_max: 0.02,
        priority_ratio: match paper_pieces {
            true => PriorityRatio::PerDimension,
            false => PriorityRatio::Joint,
        },
        huber_value_loss: paper_pieces,
        huber_delta: 0.3,
        value_norm: paper_pieces,
        ..config(engine, activation)
    }
}

/// One minibatch of whole sequences (episode ends inside them, both layouts) from the
/// same networks and rollout: the recurrent fused engine's diagnostics and gradients
/// against libtorch's loss and `backward`.
#[test]
fn one_recurrent_minibatch_matches_libtorch_autograd() {
    use protocol::config::SequenceLayout;
    for (activation, paper_pieces, layout) in [
        (Activation::Tanh, false, SequenceLayout::Chunks),
        (Activation::Relu, true, SequenceLayout::Chunks),
        (Activation::Relu, true, SequenceLayout::Interleaved),
        (Activation::Tanh, true, SequenceLayout::Interleaved),
    ] {
        let case = format!("{activation:?}, paper pieces {paper_pieces}, {layout:?}");
        let cfg = recurrent_config(UpdateEngine::Libtorch, activation, paper_pieces, layout);
        let mut learner = Learner::new(&cfg, SHAPE, 1_000, 11, 0).unwrap();
        // Away from the initialisation's log-std of 0 at the middle of the clamp.
        if let Some(p) = learner.net.log_std_parameter() {
            tch::no_grad(|| {
                let _ = p.shallow_clone().fill_(0.3);
            });
        }
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let next_x = fill_rollout(&mut learner, &mut rng);
        assert!(
            learner.rollout.dones.iter().any(|d| *d),
            "{case}: no episode ends"
        );
        let (advantages, returns, _) = learner.targets(&next_x, &cfg);
        let batches = Batches::new(
            &learner.rollout,
            &learner.memory,
            &advantages,
            &returns,
            learner.net.state_dim,
            cfg.seq_len,
            learner.device,
        )
        .laid_out(cfg.sequence_layout);
        let units: Vec<i64> = (0..batches.units() as i64).filter(|u| u % 3 != 1).collect();
        let norm_before = learner.value_norm.as_ref().map(|vn| vn.stats.copy());
        let (reference, torch_actor, torch_critic) =
            libtorch_step(&mut learner, &batches, &units, &cfg);
        let norm_after = learner.value_norm.as_ref().map(|vn| flat(&vn.stats));
        if let (Some(vn), Some(before)) = (&mut learner.value_norm, &norm_before) {
            tch::no_grad(|| vn.stats.copy_(before));
        }

        let mut engine =
            Recurrent::new(&learner.adam_actor, &learner.adam_critic, &cfg, 9, 4, 3).unwrap();
        assert_eq!(engine.units(&learner.rollout), batches.units(), "{case}");
        let diag = engine.forward(
            &learner.adam_actor,
            &learner.adam_critic,
            &learner.rollout,
            &learner.memory,
            &units,
            (&advantages, &returns),
            learner.value_norm.as_mut(),
            &cfg,
        );
        let (actor_sq, critic_sq) =
            engine.backward(&mut learner.adam_actor, &mut learner.adam_critic);
        let fused_actor = flat(learner.adam_actor.gradient());
        let fused_critic = flat(learner.adam_critic.gradient());
        if let (Some(vn), Some(after)) = (&learner.value_norm, &norm_after) {
            assert!(
                relative_gap(&flat(&vn.stats), after) < 1e-6,
                "{case}: normaliser"
            );
        }
        assert_same_step(
            &case,
            (&diag, &reference),
            (&fused_actor, &fused_critic),
            (&torch_actor, &torch_critic),
            (actor_sq, critic_sq),
        );
    }
}

/// Two recurrent learners at the paper code's pieces that differ only in their engine:
/// after three updates their metrics and parameters agree to float rounding.
#[test]
fn three_recurrent_updates_of_either_engine_agree() {
    three_updates_agree(|engine| LearnConfig {
        log_std_min: -6.0,
        log_std_max: 2.0,
        ..recurrent_config(
            engine,
            Activation::Relu,
            true,
            protocol::config::SequenceLayout::Interleaved,
        )
    });
}
