//! Actor and critic: two networks on the same policy input, each in its own `VarStore`
//! (so each has its own learning rate), with orthogonal initialisation (gain √2 on hidden
//! layers, 0.01 on the actor's outputs, 1 on the critic's) and a log-std that is either
//! one state-independent parameter per dimension or a clamped linear head of the actor's
//! features (`learn.log_std_head`). Every variable is named explicitly (`actor/fc0`, ...).
//!
//! Each network is an MLP body (optionally a LayerNorm on its input and after each
//! hidden layer), optionally a GRU layer (`learn.recurrent`, the paper's memory), and
//! linear outputs. A recurrent network steps one state per instance while
//! acting, and replays whole sequences from their stored start state in the update.

use protocol::config::{Activation, LearnConfig, LogStdHead};
use tch::nn::{self, Module};
use tch::{Device, Tensor};

/// A GRU cell's parameters (PyTorch's layout: gates r, z, n stacked in 3·H rows).
struct Gru {
    w_ih: Tensor,
    w_hh: Tensor,
    b_ih: Tensor,
    b_hh: Tensor,
}

impl Gru {
    fn new(path: &nn::Path, width: usize) -> Self {
        let w = width as i64;
        let orthogonal = nn::Init::Orthogonal { gain: 1.0 };
        Self {
            w_ih: path.var("w_ih", &[3 * w, w], orthogonal),
            w_hh: path.var("w_hh", &[3 * w, w], orthogonal),
            b_ih: path.var("b_ih", &[3 * w], nn::Init::Const(0.0)),
            b_hh: path.var("b_hh", &[3 * w], nn::Init::Const(0.0)),
        }
    }

    fn cell(&self, x: &Tensor, h: &Tensor) -> Tensor {
        x.gru_cell(
            h,
            &self.w_ih,
            &self.w_hh,
            Some(&self.b_ih),
            Some(&self.b_hh),
        )
    }

    /// The states after each step of sequences `x` `[L, B, H]` from `h0`, reset where
    /// `keep` is 0. The same arithmetic as [`Gru::cell`], in fewer calls: the input side
    /// of every step is one product, and a step without a reset multiplies by nothing
    /// (the update is bound by per-call overhead, and episode starts are rare).
    fn sequences(&self, x: &Tensor, h0: &Tensor, keep: &Tensor) -> Vec<Tensor> {
        let (l, w) = (x.size()[0], self.w_hh.size()[1]);
        let input_side = x.linear(&self.w_ih, Some(&self.b_ih));
        let resets: Vec<f32> =
            Vec::try_from(keep.min_dim(1, false).0.to_device(Device::Cpu)).expect("f32 keep");
        let mut h = h0.shallow_clone();
        let mut states = Vec::with_capacity(l as usize);
        for t in 0..l {
            if t > 0 && resets[t as usize] < 1.0 {
                h = &h * keep.get(t).unsqueeze(-1);
            }
            let hidden_side = h.linear(&self.w_hh, Some(&self.b_hh));
            let input_t = input_side.get(t);
            let rz = (input_t.narrow(-1, 0, 2 * w) + hidden_side.narrow(-1, 0, 2 * w)).sigmoid();
            let (r, z) = (rz.narrow(-1, 0, w), rz.narrow(-1, w, w));
            let n = (input_t.narrow(-1, 2 * w, w) + r * hidden_side.narrow(-1, 2 * w, w)).tanh();
            h = &n + z * (&h - &n);
            states.push(h.shallow_clone());
        }
        states
    }
}

/// One network's trunk: body, optional GRU (and the LayerNorm after it with
/// `hidden_layer_norm`). Its heads are [`ActorCritic`]'s.
struct Net {
    body: nn::Sequential,
    gru: Option<Gru>,
    gru_norm: Option<nn::LayerNorm>,
}

impl Net {
    fn new(path: &nn::Path, input: usize, cfg: &LearnConfig) -> Self {
        let mut body = nn::seq();
        if cfg.input_layer_norm {
            body = body.add(nn::layer_norm(
                path / "input_norm",
                vec![input as i64],
                Default::default(),
            ));
        }
        let mut width = input;
        for k in 0..cfg.layers {
            let lin = nn::linear(
                path / format!("fc{k}"),
                width as i64,
                cfg.hidden as i64,
                nn::LinearConfig {
                    ws_init: nn::Init::Orthogonal { gain: 2f64.sqrt() },
                    bs_init: Some(nn::Init::Const(0.0)),
                    bias: true,
                },
            );
            body = body.add(lin);
            body = match cfg.activation {
                Activation::Tanh => body.add_fn(|x| x.tanh()),
                Activation::Relu => body.add_fn(|x| x.relu()),
            };
            if cfg.hidden_layer_norm {
                body = body.add(nn::layer_norm(
                    path / format!("norm{k}"),
                    vec![cfg.hidden as i64],
                    Default::default(),
                ));
            }
            width = cfg.hidden;
        }
        let gru = cfg.recurrent.then(|| Gru::new(&(path / "gru"), width));
        let gru_norm = (cfg.recurrent && cfg.hidden_layer_norm)
            .then(|| nn::layer_norm(path / "gru_norm", vec![width as i64], Default::default()));
        Self {
            body,
            gru,
            gru_norm,
        }
    }

    fn width(cfg: &LearnConfig, input: usize) -> usize {
        if cfg.layers > 0 {
            cfg.hidden
        } else {
            input
        }
    }

    fn after_gru(&self, h: &Tensor) -> Tensor {
        match &self.gru_norm {
            Some(norm) => norm.forward(h),
            None => h.shallow_clone(),
        }
    }

    /// One step for a batch: `x` `[B, d]`, state `h` `[B, H]` (ignored without a GRU).
    /// Returns the features `[B, H]` and the next state (`h` itself without a GRU).
    fn step(&self, x: &Tensor, h: &Tensor) -> (Tensor, Tensor) {
        let features = self.body.forward(x);
        match &self.gru {
            None => (features, h.shallow_clone()),
            Some(gru) => {
                let next = gru.cell(&features, h);
                (self.after_gru(&next), next)
            }
        }
    }

    /// Sequences: `x` `[L, B, d]`, each sequence's stored start state `h0` `[B, H]`,
    /// `keep` `[L, B]` (0 where an episode starts at that step, so the state is reset
    /// there; the first step's is not read: `h0` is already the state it ran with).
    /// Returns the features `[L·B, H]`, step-major. Without a GRU, the MLP on each row.
    fn sequences(&self, x: &Tensor, h0: &Tensor, keep: &Tensor) -> Tensor {
        let (l, b) = (x.size()[0], x.size()[1]);
        let features = self.body.forward(&x.reshape([l * b, -1]));
        let Some(gru) = &self.gru else {
            return features;
        };
        let states = gru.sequences(&features.view([l, b, -1]), h0, keep);
        self.after_gru(&Tensor::stack(&states, 0).reshape([l * b, -1]))
    }
}

/// Where the actor's log-std comes from (`learn.log_std_head`).
enum LogStd {
    /// `[action_dim]`, trained with the actor, projected into its bounds after each step.
    Parameter(Tensor),
    /// A linear layer of the actor's features, clamped into `[min, max]` (per dimension,
    /// `[action_dim]` each) in the forward pass.
    Linear {
        layer: nn::Linear,
        min: Tensor,
        max: Tensor,
    },
}

/// A policy's Gaussian for a batch: means `[B, a]` and log-stds, `[B, a]` from the
/// linear head or `[a]` (one for every row) from the parameter.
pub struct Gaussian {
    pub mean: Tensor,
    pub log_std: Tensor,
}

impl Gaussian {
    /// Entropy per sample summed over dimensions, averaged over the batch.
    pub fn entropy(&self) -> Tensor {
        crate::distribution::gaussian_entropy(&self.log_std)
    }

    /// Log-std of every row, `[B, a]`.
    pub fn log_std_rows(&self) -> Tensor {
        self.log_std.expand_as(&self.mean)
    }
}

/// The actor-critic of one agent.
pub struct ActorCritic {
    pub actor_vs: nn::VarStore,
    pub critic_vs: nn::VarStore,
    actor: Net,
    mean_out: nn::Linear,
    log_std: LogStd,
    critic: Net,
    value_out: nn::Linear,
    pub action_dim: usize,
    /// Width of each GRU state (0 without one).
    pub state_dim: usize,
}

fn output(path: nn::Path, input: usize, output: usize, gain: f64) -> nn::Linear {
    nn::linear(
        path,
        input as i64,
        output as i64,
        nn::LinearConfig {
            ws_init: nn::Init::Orthogonal { gain },
            bs_init: Some(nn::Init::Const(0.0)),
            bias: true,
        },
    )
}

impl ActorCritic {
    /// Networks for inputs of `input_dim` and `action_dim` Gaussian action dimensions,
    /// of which the first `control_dim` are controls (the rest, the priority, takes the
    /// priority's log-std bounds and start). Initialisation draws from libtorch's
    /// generator, seeded here with `seed`.
    pub fn new(
        input_dim: usize,
        action_dim: usize,
        control_dim: usize,
        cfg: &LearnConfig,
        device: Device,
        seed: u64,
    ) -> Self {
        // libtorch's generator is one per process: two learners built at once on two
        // threads (tests do) would interleave their draws, so building holds a lock.
        static INIT: std::sync::Mutex<()> = std::sync::Mutex::new(());
        let _init = INIT.lock().unwrap_or_else(|poisoned| poisoned.into_inner());
        tch::manual_seed(seed as i64);
        let actor_vs = nn::VarStore::new(device);
        let critic_vs = nn::VarStore::new(device);
        let width = Net::width(cfg, input_dim);
        let actor_path = actor_vs.root() / "actor";
        let actor = Net::new(&actor_path, input_dim, cfg);
        let mean_out = output(&actor_path / "out", width, action_dim, 0.01);
        // Per dimension: (initial log-std, lower and upper bound).
        let dims: Vec<(f64, f64, f64)> = (0..action_dim)
            .map(|k| match k < control_dim {
                true => (cfg.log_std_init, cfg.log_std_min, cfg.log_std_max),
                false => (
                    cfg.initial_priority_log_std(),
                    cfg.priority_log_std_min,
                    cfg.priority_log_std_max,
                ),
            })
            .collect();
        let per_dim = |f: fn(&(f64, f64, f64)) -> f64| {
            let v: Vec<f32> = dims.iter().map(|d| f(d) as f32).collect();
            Tensor::from_slice(&v).to_device(device)
        };
        let log_std_head = match cfg.log_std_head {
            LogStdHead::Parameter => None,
            LogStdHead::Linear => {
                // Like the mean's layer; its bias is the initial log-std.
                let layer = output(&actor_path / "log_std_out", width, action_dim, 0.01);
                let mut bias = layer.bs.as_ref().expect("bias").shallow_clone();
                tch::no_grad(|| bias.copy_(&per_dim(|d| d.0)));
                Some(layer)
            }
        };
        let critic_path = critic_vs.root() / "critic";
        let critic = Net::new(&critic_path, input_dim, cfg);
        let value_out = output(&critic_path / "out", width, 1, 1.0);
        let log_std = match log_std_head {
            Some(layer) => LogStd::Linear {
                layer,
                min: per_dim(|d| d.1),
                max: per_dim(|d| d.2),
            },
            None => {
                let mut p = actor_vs.root().var(
                    "actor_log_std",
                    &[action_dim as i64],
                    nn::Init::Const(cfg.log_std_init),
                );
                tch::no_grad(|| p.copy_(&per_dim(|d| d.0)));
                LogStd::Parameter(p)
            }
        };
        Self {
            actor_vs,
            critic_vs,
            actor,
            mean_out,
            log_std,
            critic,
            value_out,
            action_dim,
            state_dim: if cfg.recurrent { cfg.hidden } else { 0 },
        }
    }

    pub fn recurrent(&self) -> bool {
        self.state_dim > 0
    }

    /// The state-independent log-std parameter (None with the linear head).
    pub fn log_std_parameter(&self) -> Option<&Tensor> {
        match &self.log_std {
            LogStd::Parameter(p) => Some(p),
            LogStd::Linear { .. } => None,
        }
    }

    fn gaussian(&self, features: &Tensor) -> Gaussian {
        let log_std = match &self.log_std {
            LogStd::Parameter(p) => p.shallow_clone(),
            LogStd::Linear { layer, min, max } => {
                layer.forward(features).clamp_tensor(Some(min), Some(max))
            }
        };
        Gaussian {
            mean: self.mean_out.forward(features),
            log_std,
        }
    }

    /// The policy `[B, action_dim]` and the actor's next state, from its state `h`.
    pub fn policy_step(&self, x: &Tensor, h: &Tensor) -> (Gaussian, Tensor) {
        let (features, next) = self.actor.step(x, h);
        (self.gaussian(&features), next)
    }

    /// State values `[B]` and the critic's next state, from its state `h`.
    pub fn value_step(&self, x: &Tensor, h: &Tensor) -> (Tensor, Tensor) {
        let (features, next) = self.critic.step(x, h);
        (self.value_out.forward(&features).squeeze_dim(-1), next)
    }

    /// The policy `[L·B, action_dim]` of sequences (see [`Net::sequences`]).
    pub fn policy_sequences(&self, x: &Tensor, h0: &Tensor, keep: &Tensor) -> Gaussian {
        self.gaussian(&self.actor.sequences(x, h0, keep))
    }

    /// State values `[L·B]` of sequences.
    pub fn value_sequences(&self, x: &Tensor, h0: &Tensor, keep: &Tensor) -> Tensor {
        self.value_out
            .forward(&self.critic.sequences(x, h0, keep))
            .squeeze_dim(-1)
    }
}
