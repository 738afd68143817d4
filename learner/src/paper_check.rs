//! `learning = "paper"` against the paper's own code, number for number.
//!
//! `learner/tests/fixtures/paper_learner.npz` holds what the paper's modules
//! (GQYXYH/etc_ippop) computed on inputs and weights chosen by
//! `learner/tests/fixtures/paper_learner.py` (run by hand, outside CI): the actor's means
//! and log-stds, the critic's values and both GRU states at every acting step; the
//! per-dimension log-probabilities, entropy and values of the rollout's chunks; the
//! returns; and the parameters and value normaliser after one whole update (15 epochs ×
//! 1 minibatch). These tests load the same weights into this project's learner at
//! [`PAPER_LEARN_OVERRIDES`] and match every number, and show that each of the paper
//! code's learner choices is needed for the match: switched back to this project's
//! default, the same comparison fails.

use std::collections::HashMap;
use std::path::Path;

use protocol::config::{LearnConfig, PAPER_LEARN_OVERRIDES};
use protocol::Config;
use tch::{Kind, Tensor};

use crate::buffer::gae;
use crate::ppo::{Learner, Shape};

/// The fixture's sizes (`paper_learner.py`).
const D: usize = 10;
const A: usize = 5;
const H: usize = 16;
const E: usize = 3;
const T: usize = 20;
const L: usize = 10;

/// Largest absolute differences found, per stage.
#[derive(Debug, Default)]
struct Deviation {
    /// Means, log-stds, values and GRU states of the acting steps.
    acting: f64,
    /// Log-probabilities, entropy and values over the rollout's chunks.
    chunks: f64,
    /// GAE returns.
    returns: f64,
    /// Every parameter after the update, and the value normaliser's state.
    update: f64,
}

/// The tolerances of each stage: float32 on both sides, the same operations in another
/// order (GRU cell against whole-sequence kernels, summation orders). Measured: acting
/// 2.4e-7, chunks 4.8e-7, returns 0, update 1.2e-7 (15 Adam steps of lr 5e-4 move a
/// parameter by up to 7.5e-3; the smallest change a switched-back choice makes, the
/// advantages' std over one minibatch taken with n − 1, moves them by 1.1e-5).
const ACTING_TOL: f64 = 1e-6;
/// The fused engine's acting: its tanh and sigmoid are rational approximations within a
/// few ulp, and its products another kernel's (measured 8.3e-7 here; the kernel
/// matrixmultiply picks depends on the CPU).
const FUSED_ACTING_TOL: f64 = 4e-6;
const CHUNKS_TOL: f64 = 1e-5;
const RETURNS_TOL: f64 = 1e-5;
const UPDATE_TOL: f64 = 1e-6;

fn fixture() -> HashMap<String, Tensor> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/paper_learner.npz");
    Tensor::read_npz(&path)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()))
        .into_iter()
        .collect()
}

fn paper_config(switched_back: &[&str]) -> LearnConfig {
    let base =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../launch/configs/multiwalker-3-priority.toml");
    let mut sets: Vec<String> = PAPER_LEARN_OVERRIDES
        .iter()
        .map(|s| s.to_string())
        .collect();
    sets.extend(switched_back.iter().map(|s| s.to_string()));
    let mut cfg = Config::load(&base, &sets).expect("paper config").learn;
    cfg.hidden = H;
    cfg.rollout_steps = T;
    cfg.seq_len = L;
    cfg
}

/// The fixture's agent: E instances, inputs of D, A − 1 controls and the priority.
fn paper_shape() -> Shape {
    Shape {
        n_envs: E,
        input_dim: D,
        control_dim: A - 1,
        with_priority: true,
    }
}

fn max_abs(a: &Tensor, b: &Tensor) -> f64 {
    assert_eq!(a.numel(), b.numel(), "{:?} vs {:?}", a.size(), b.size());
    (a.reshape([-1]) - b.reshape([-1]).to_kind(Kind::Float))
        .abs()
        .max()
        .double_value(&[])
}

fn floats(t: &Tensor) -> Vec<f32> {
    Vec::try_from(t.to_kind(Kind::Float).reshape([-1])).expect("f32")
}

/// A learner at the paper's configuration (with `switched_back` on top) holding the
/// fixture's weights under `stage` ("before" or "after"), and its deviations.
fn compare(switched_back: &[&str]) -> Deviation {
    tch::set_num_threads(1);
    let f = fixture();
    let cfg = paper_config(switched_back);
    let shape = paper_shape();
    let mut learner = Learner::new(&cfg, shape, 1_000, 1, 0).expect("learner");
    load_weights(&learner, &f);
    if let Some(vn) = &mut learner.value_norm {
        tch::no_grad(|| vn.stats.copy_(get(&f, "before/value_norm")));
    }
    let acting = acting_deviation(&learner, &f);
    let chunks = chunks_deviation(&learner, &f);
    let returns = load_rollout(&mut learner, &f);
    Deviation {
        acting,
        chunks,
        returns,
        update: update_deviation(&mut learner, &f),
    }
}

/// The fixture's tensor `key`.
fn get<'a>(f: &'a HashMap<String, Tensor>, key: &str) -> &'a Tensor {
    f.get(key).unwrap_or_else(|| panic!("fixture lacks {key}"))
}

/// Acting, step by step from the stored recurrent states: means, log-stds, values and
/// the next states of actor and critic.
fn acting_deviation(learner: &Learner, f: &HashMap<String, Tensor>) -> f64 {
    let net = &learner.net;
    let obs = get(f, "rollout/obs");
    let (h_actor, h_critic) = (get(f, "rollout/h_actor"), get(f, "rollout/h_critic"));
    let mut worst = 0.0f64;
    tch::no_grad(|| {
        for t in 0..T as i64 {
            let x = obs.get(t);
            let (policy, next_actor) = net.policy_step(&x, &h_actor.get(t));
            let (value, next_critic) = net.value_step(&x, &h_critic.get(t));
            for (mine, theirs) in [
                (&policy.mean, get(f, "step/mean").get(t)),
                (&policy.log_std_rows(), get(f, "step/log_std").get(t)),
                (&value, get(f, "step/value").get(t)),
                (&next_actor, get(f, "step/h_actor").get(t)),
                (&next_critic, get(f, "step/h_critic").get(t)),
            ] {
                worst = worst.max(max_abs(mine, &theirs));
            }
        }
    });
    worst
}

/// The rollout cut into chunks of L steps (unit s·E + e holds steps s·L.. of instance
/// e, step-major): log-probabilities of the taken actions, entropy and values over the
/// chunks, from each chunk's stored first state.
fn chunks_deviation(learner: &Learner, f: &HashMap<String, Tensor>) -> f64 {
    let net = &learner.net;
    let units: Vec<(i64, i64)> = (0..(T / L) as i64)
        .flat_map(|s| (0..E as i64).map(move |e| (s, e)))
        .collect();
    let chunked = |x: &Tensor| -> Tensor {
        let parts: Vec<Tensor> = units
            .iter()
            .map(|&(s, e)| x.narrow(0, s * L as i64, L as i64).select(1, e))
            .collect();
        Tensor::stack(&parts, 1)
    };
    let starts = |x: &Tensor| -> Tensor {
        let parts: Vec<Tensor> = units
            .iter()
            .map(|&(s, e)| x.get(s * L as i64).get(e))
            .collect();
        Tensor::stack(&parts, 0)
    };
    tch::no_grad(|| {
        let x = chunked(&get(f, "rollout/obs").narrow(0, 0, T as i64));
        let keep = chunked(&get(f, "rollout/masks").narrow(0, 0, T as i64));
        let policy = net.policy_sequences(&x, &starts(get(f, "rollout/h_actor")), &keep);
        let values = net.value_sequences(&x, &starts(get(f, "rollout/h_critic")), &keep);
        let taken = chunked(get(f, "rollout/actions")).reshape([-1, A as i64]);
        let lp = crate::distribution::gaussian_log_prob(&taken, &policy.mean, &policy.log_std);
        max_abs(&lp, get(f, "chunks/log_probs"))
            .max(max_abs(&policy.entropy(), get(f, "chunks/entropy")))
            .max(max_abs(&values, get(f, "chunks/values")))
    })
}

/// Puts the rollout into the learner as the paper's buffer held it (inputs, actions,
/// log-probabilities, values, rewards, dones, recurrent states) with the paper code's
/// chunk order of each epoch; returns how far this learner's returns are from the
/// fixture's (0 for a learner without recurrence, which the fixture does not check).
fn load_rollout(learner: &mut Learner, f: &HashMap<String, Tensor>) -> f64 {
    let obs = get(f, "rollout/obs");
    let (h_actor, h_critic) = (get(f, "rollout/h_actor"), get(f, "rollout/h_critic"));
    let r = &mut learner.rollout;
    r.inputs = floats(&obs.narrow(0, 0, T as i64));
    r.actions = floats(get(f, "rollout/actions"));
    r.log_probs = floats(&get(f, "rollout/log_probs").sum_dim_intlist(-1, false, Kind::Float));
    if !r.log_probs_dims.is_empty() {
        r.log_probs_dims = floats(get(f, "rollout/log_probs"));
    }
    r.values = floats(get(f, "rollout/values"));
    r.rewards = floats(get(f, "rollout/rewards"));
    r.dones = floats(&get(f, "rollout/masks").narrow(0, 1, T as i64))
        .iter()
        .map(|&m| m == 0.0)
        .collect();
    r.len = T;
    learner.memory.rollout_actor = floats(&h_actor.narrow(0, 0, T as i64));
    learner.memory.rollout_critic = floats(&h_critic.narrow(0, 0, T as i64));
    learner.memory.critic = floats(&h_critic.get(T as i64));
    let mut returns_deviation = 0.0;
    if learner.net.recurrent() {
        let mut values = learner.rollout.values.clone();
        let mut last = floats(get(f, "rollout/next_value"));
        if let Some(vn) = &learner.value_norm {
            vn.denormalize(&mut values);
            vn.denormalize(&mut last);
        }
        let r = &learner.rollout;
        let (_, returns) = gae(&r.rewards, &values, &r.dones, &last, 0.99, 0.95);
        returns_deviation = max_abs(&Tensor::from_slice(&returns), get(f, "rollout/returns"));
    }
    // The paper code's chunk order of each epoch: its chunk c (instances end to end) is
    // step c mod S of instance c / S, this learner's unit (c mod S)·E + c / S.
    let s = (T / L) as i64;
    let orders = get(f, "update/chunk_orders");
    learner.replay_orders = (0..orders.size()[0])
        .map(|epoch| {
            Vec::<i64>::try_from(orders.get(epoch))
                .expect("i64")
                .into_iter()
                .map(|c| (c % s) * E as i64 + c / s)
                .collect()
        })
        .collect();
    returns_deviation
}

/// One update on the loaded rollout: how far every parameter and the value
/// normaliser's state end from the fixture's `after/` (infinite for a learner without
/// a normaliser, the fixture's having moved).
fn update_deviation(learner: &mut Learner, f: &HashMap<String, Tensor>) -> f64 {
    let next_x = get(f, "rollout/obs").get(T as i64).to_kind(Kind::Float);
    learner.update(&next_x);
    let mut worst = 0.0f64;
    for vs in [&learner.net.actor_vs, &learner.net.critic_vs] {
        for (name, t) in vs.variables() {
            if let Some(theirs) = f.get(&format!("after/{}", name.replace('.', "/"))) {
                let d = max_abs(&t.detach(), theirs);
                if std::env::var("PAPER_CHECK_DEBUG").is_ok() {
                    let key = format!("before/{}", name.replace('.', "/"));
                    eprintln!(
                        "{name}: off {d:.2e}, theirs moved {:.2e}, ours {:.2e}",
                        max_abs(theirs, &f[&key]),
                        max_abs(&t.detach(), &f[&key])
                    );
                }
                worst = worst.max(d);
            }
        }
    }
    match &learner.value_norm {
        Some(vn) => worst.max(max_abs(&vn.stats, get(f, "after/value_norm"))),
        None => f64::INFINITY,
    }
}

/// Copies the fixture's `before/` weights into the learner's variables of the same
/// name; where the learner has a parameter log-std instead of the linear head, it
/// takes the head's bias (clamped), its value at features of zero.
fn load_weights(learner: &Learner, f: &HashMap<String, Tensor>) {
    tch::no_grad(|| {
        for (prefix, vs) in [
            ("actor", &learner.net.actor_vs),
            ("critic", &learner.net.critic_vs),
        ] {
            for (name, mut t) in vs.variables() {
                let key = format!("before/{}", name.replace('.', "/"));
                match f.get(&key) {
                    Some(saved) => {
                        assert_eq!(saved.size(), t.size(), "{key}");
                        t.copy_(saved);
                    }
                    None if name == "actor_log_std" => {
                        t.copy_(&f["before/actor/log_std_out/bias"].clamp(-6.0, 2.0));
                    }
                    None => panic!("{prefix}: the fixture has no {key}"),
                }
            }
        }
    });
}

#[test]
fn the_paper_learner_matches_the_paper_code_number_for_number() {
    let dev = compare(&[]);
    eprintln!("learning = \"paper\": {dev:?}");
    assert!(dev.acting < ACTING_TOL, "{dev:?}");
    assert!(dev.chunks < CHUNKS_TOL, "{dev:?}");
    assert!(dev.returns < RETURNS_TOL, "{dev:?}");
    assert!(dev.update < UPDATE_TOL, "{dev:?}");
}

/// The same check with the update computed by the recurrent fused engine
/// (`learn.update_engine = "fused"`): its update matches the paper's code as closely.
#[test]
fn the_fused_paper_learner_matches_the_paper_code_number_for_number() {
    let dev = compare(&[FUSED]);
    eprintln!("learning = \"paper\", fused: {dev:?}");
    assert!(dev.update < UPDATE_TOL, "{dev:?}");
    // Its acting, step by step from the fixture's states.
    let f = fixture();
    let cfg = paper_config(&[FUSED]);
    let shape = paper_shape();
    let mut learner = Learner::new(&cfg, shape, 1_000, 1, 0).expect("learner");
    load_weights(&learner, &f);
    let engine = learner.fused_recurrent.as_mut().expect("the fused engine");
    let (obs, h_actor, h_critic) = (
        get(&f, "rollout/obs"),
        get(&f, "rollout/h_actor"),
        get(&f, "rollout/h_critic"),
    );
    let mut worst = 0.0f64;
    for t in 0..T as i64 {
        let (mut ha, mut hc) = (floats(&h_actor.get(t)), floats(&h_critic.get(t)));
        let x = floats(&obs.get(t));
        let (mean, log_std, value) = engine.act(
            &learner.adam_actor,
            &learner.adam_critic,
            &x,
            E,
            (&mut ha, &mut hc),
        );
        for (mine, key) in [
            (mean, "step/mean"),
            (log_std, "step/log_std"),
            (value, "step/value"),
            (&ha[..], "step/h_actor"),
            (&hc[..], "step/h_critic"),
        ] {
            worst = worst.max(max_abs(&Tensor::from_slice(mine), &get(&f, key).get(t)));
        }
    }
    eprintln!("fused acting: {worst:e}");
    assert!(worst < FUSED_ACTING_TOL, "fused acting off by {worst:e}");
}

const FUSED: &str = "learn.update_engine=\"fused\"";

/// Each of the paper code's learner choices, switched back to this project's default,
/// breaks the match (so the test above could fail on each), with either engine.
#[test]
fn each_switched_back_choice_breaks_the_match() {
    for (switch, engine) in SWITCHED_BACK
        .iter()
        .flat_map(|s| [(*s, None), (*s, Some(FUSED))])
    {
        let sets: Vec<&str> = [switch].into_iter().chain(engine).collect();
        let dev = compare(&sets);
        let matched = dev.acting < ACTING_TOL
            && dev.chunks < CHUNKS_TOL
            && dev.returns < RETURNS_TOL
            && dev.update < UPDATE_TOL;
        assert!(!matched, "{sets:?} still matches the paper's code: {dev:?}");
        eprintln!("{sets:?}: {dev:?}");
    }
}

/// The paper code's choices that `each_switched_back_choice_breaks_the_match` switches
/// back one at a time.
const SWITCHED_BACK: [&str; 9] = [
    "learn.log_std_head=\"parameter\"",
    "learn.hidden_layer_norm=false",
    "learn.value_norm=false",
    "learn.huber_delta=1",
    "learn.grad_clip=\"global\"",
    "learn.max_grad_norm=0.5",
    "learn.priority_ratio=\"joint\"",
    "learn.advantage_norm=\"minibatch\"",
    "learn.sequence_layout=\"chunks\"",
];

/// A fresh learner at `learning = "paper"` starts as the paper code's does (the fixture
/// loads its weights, so it cannot see this): the log-std head's bias at 0 (log-std ≈ 0,
/// std ≈ 1), both actor heads orthogonal with gain 0.01 (each row of norm 0.01), the
/// critic's with gain 1, every LayerNorm the identity.
#[test]
fn a_fresh_paper_learner_starts_as_the_paper_code_does() {
    let cfg = paper_config(&[]);
    let shape = paper_shape();
    let learner = Learner::new(&cfg, shape, 1_000, 7, 0).expect("learner");
    let vars: HashMap<String, Tensor> = learner
        .net
        .actor_vs
        .variables()
        .into_iter()
        .chain(learner.net.critic_vs.variables())
        .collect();
    let get = |k: &str| vars.get(k).unwrap_or_else(|| panic!("no variable {k}"));
    let row_norms = |t: &Tensor| floats(&t.square().sum_dim_intlist(-1, false, Kind::Float).sqrt());
    for (head, gain) in [
        ("actor.out.weight", 0.01),
        ("actor.log_std_out.weight", 0.01),
        ("critic.out.weight", 1.0),
    ] {
        for norm in row_norms(get(head)) {
            assert!(
                (norm as f64 - gain).abs() < 1e-4 * gain.max(1.0),
                "{head}: row norm {norm}"
            );
        }
    }
    for bias in [
        "actor.out.bias",
        "actor.log_std_out.bias",
        "critic.out.bias",
    ] {
        assert!(floats(get(bias)).iter().all(|&b| b == 0.0), "{bias}");
    }
    for name in ["input_norm", "norm0", "norm1", "gru_norm"] {
        for net in ["actor", "critic"] {
            assert!(floats(get(&format!("{net}.{name}.weight")))
                .iter()
                .all(|&w| w == 1.0));
            assert!(floats(get(&format!("{net}.{name}.bias")))
                .iter()
                .all(|&b| b == 0.0));
        }
    }
}
