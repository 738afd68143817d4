//! Actor and critic: two MLPs on the same policy input, each in its own `VarStore` (so
//! each has its own learning rate), with orthogonal initialisation (gain √2 on hidden
//! layers, 0.01 on the actor's output, 1 on the critic's) and a state-independent
//! log-std parameter. Every variable is named explicitly (`actor/fc0`, ...).

use protocol::config::{Activation, LearnConfig};
use tch::nn::{self, Module};
use tch::{Device, Tensor};

/// The actor-critic of one agent.
pub struct ActorCritic {
    pub actor_vs: nn::VarStore,
    pub critic_vs: nn::VarStore,
    actor: nn::Sequential,
    critic: nn::Sequential,
    /// `[action_dim]`, trained with the actor.
    pub log_std: Tensor,
    pub action_dim: usize,
}

fn mlp(
    path: &nn::Path,
    input: usize,
    output: usize,
    out_gain: f64,
    cfg: &LearnConfig,
) -> nn::Sequential {
    let mut seq = nn::seq();
    if cfg.input_layer_norm {
        seq = seq.add(nn::layer_norm(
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
        seq = seq.add(lin);
        seq = match cfg.activation {
            Activation::Tanh => seq.add_fn(|x| x.tanh()),
            Activation::Relu => seq.add_fn(|x| x.relu()),
        };
        width = cfg.hidden;
    }
    seq.add(nn::linear(
        path / "out",
        width as i64,
        output as i64,
        nn::LinearConfig {
            ws_init: nn::Init::Orthogonal { gain: out_gain },
            bs_init: Some(nn::Init::Const(0.0)),
            bias: true,
        },
    ))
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
        let actor = mlp(
            &(actor_vs.root() / "actor"),
            input_dim,
            action_dim,
            0.01,
            cfg,
        );
        let critic = mlp(&(critic_vs.root() / "critic"), input_dim, 1, 1.0, cfg);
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
        }
    }

    /// Action means, `[B, action_dim]`.
    pub fn mean(&self, x: &Tensor) -> Tensor {
        self.actor.forward(x)
    }

    /// State values, `[B]`.
    pub fn value(&self, x: &Tensor) -> Tensor {
        self.critic.forward(x).squeeze_dim(-1)
    }
}
