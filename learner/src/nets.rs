//! Actor and critic: two networks on the same policy input, each in its own `VarStore`
//! (so each has its own learning rate), with orthogonal initialisation (gain √2 on hidden
//! layers, 0.01 on the actor's output, 1 on the critic's) and a state-independent
//! log-std parameter. Every variable is named explicitly (`actor/fc0`, ...).
//!
//! Each network is an MLP body, optionally a GRU layer (`learn.recurrent`, the paper's
//! memory), and a linear output. A recurrent network steps one state per instance while
//! acting, and replays whole sequences from their stored start state in the update.

use protocol::config::{Activation, LearnConfig};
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

/// One network: body, optional GRU, output.
struct Net {
    body: nn::Sequential,
    gru: Option<Gru>,
    out: nn::Linear,
}

impl Net {
    fn new(path: &nn::Path, input: usize, output: usize, out_gain: f64, cfg: &LearnConfig) -> Self {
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
            width = cfg.hidden;
        }
        let gru = cfg.recurrent.then(|| Gru::new(&(path / "gru"), width));
        let out = nn::linear(
            path / "out",
            width as i64,
            output as i64,
            nn::LinearConfig {
                ws_init: nn::Init::Orthogonal { gain: out_gain },
                bs_init: Some(nn::Init::Const(0.0)),
                bias: true,
            },
        );
        Self { body, gru, out }
    }

    /// One step for a batch: `x` `[B, d]`, state `h` `[B, H]` (ignored without a GRU).
    /// Returns the output `[B, out]` and the next state (`h` itself without a GRU).
    fn step(&self, x: &Tensor, h: &Tensor) -> (Tensor, Tensor) {
        let features = self.body.forward(x);
        match &self.gru {
            None => (self.out.forward(&features), h.shallow_clone()),
            Some(gru) => {
                let next = gru.cell(&features, h);
                (self.out.forward(&next), next)
            }
        }
    }

    /// Sequences: `x` `[L, B, d]`, each sequence's stored start state `h0` `[B, H]`,
    /// `keep` `[L, B]` (0 where an episode starts at that step, so the state is reset
    /// there; the first step's is not read: `h0` is already the state it ran with).
    /// Returns the outputs `[L·B, out]`, step-major. Without a GRU, the MLP on each row.
    fn sequences(&self, x: &Tensor, h0: &Tensor, keep: &Tensor) -> Tensor {
        let (l, b) = (x.size()[0], x.size()[1]);
        let features = self.body.forward(&x.reshape([l * b, -1]));
        let Some(gru) = &self.gru else {
            return self.out.forward(&features);
        };
        let states = gru.sequences(&features.view([l, b, -1]), h0, keep);
        self.out
            .forward(&Tensor::stack(&states, 0).reshape([l * b, -1]))
    }
}

/// The actor-critic of one agent.
pub struct ActorCritic {
    pub actor_vs: nn::VarStore,
    pub critic_vs: nn::VarStore,
    actor: Net,
    critic: Net,
    /// `[action_dim]`, trained with the actor.
    pub log_std: Tensor,
    pub action_dim: usize,
    /// Width of each GRU state (0 without one).
    pub state_dim: usize,
}

impl ActorCritic {
    /// Networks for inputs of `input_dim` and `action_dim` Gaussian action dimensions.
    /// Initialisation draws from libtorch's generator, seeded here with `seed`.
    pub fn new(
        input_dim: usize,
        action_dim: usize,
        cfg: &LearnConfig,
        device: Device,
        seed: u64,
    ) -> Self {
        tch::manual_seed(seed as i64);
        let actor_vs = nn::VarStore::new(device);
        let critic_vs = nn::VarStore::new(device);
        let actor = Net::new(
            &(actor_vs.root() / "actor"),
            input_dim,
            action_dim,
            0.01,
            cfg,
        );
        let critic = Net::new(&(critic_vs.root() / "critic"), input_dim, 1, 1.0, cfg);
        let log_std = actor_vs.root().var(
            "actor_log_std",
            &[action_dim as i64],
            nn::Init::Const(cfg.log_std_init),
        );
        Self {
            actor_vs,
            critic_vs,
            actor,
            critic,
            log_std,
            action_dim,
            state_dim: if cfg.recurrent { cfg.hidden } else { 0 },
        }
    }

    pub fn recurrent(&self) -> bool {
        self.state_dim > 0
    }

    /// Action means `[B, action_dim]` and the actor's next state, from its state `h`.
    pub fn mean_step(&self, x: &Tensor, h: &Tensor) -> (Tensor, Tensor) {
        self.actor.step(x, h)
    }

    /// State values `[B]` and the critic's next state, from its state `h`.
    pub fn value_step(&self, x: &Tensor, h: &Tensor) -> (Tensor, Tensor) {
        let (v, next) = self.critic.step(x, h);
        (v.squeeze_dim(-1), next)
    }

    /// Action means `[L·B, action_dim]` of sequences (see [`Net::sequences`]).
    pub fn mean_sequences(&self, x: &Tensor, h0: &Tensor, keep: &Tensor) -> Tensor {
        self.actor.sequences(x, h0, keep)
    }

    /// State values `[L·B]` of sequences.
    pub fn value_sequences(&self, x: &Tensor, h0: &Tensor, keep: &Tensor) -> Tensor {
        self.critic.sequences(x, h0, keep).squeeze_dim(-1)
    }
}
