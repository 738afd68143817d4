//! `[learn]`: each agent's PPO learner, its defaults, the paper's settings as
//! overrides, and the checks of its values.

use serde::{Deserialize, Serialize};

use super::{Config, ConfigError};

/// Hidden-layer activation of the actor and critic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Activation {
    Tanh,
    Relu,
}

/// How the clipped surrogate treats the priority dimension (priority method).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PriorityRatio {
    /// One ratio over every action dimension, controls and priority together (the
    /// usual diagonal-Gaussian PPO, and the paper's code): a sample whose priority moved
    /// far is clipped for its controls too.
    #[default]
    Joint,
    /// Two clipped surrogates, one over the controls' ratio and one over the priority's,
    /// each with the same advantage: the factorised policy's parts are held to their
    /// trust regions separately, so the priority head cannot clip away the controls'
    /// learning signal (nor the reverse).
    Separate,
    /// One clipped surrogate per action dimension, each on that dimension's own ratio,
    /// summed over dimensions (the paper's code: its `FixedNormal.log_probs` keeps the
    /// dimensions apart, `r_mappo_pri.py` clips the `[B, a]` ratios and sums them).
    PerDimension,
}

impl PriorityRatio {
    fn is_joint(&self) -> bool {
        *self == PriorityRatio::Joint
    }
}

/// How the priority method maps its raw Gaussian sample `z` to a_p in [0, 1].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PrioritySquash {
    /// `a_p = σ(z)`, in (0, 1), with the density's Jacobian accounted for
    /// (the paper's method needs it): every level costs some penalty, none is free.
    #[default]
    Logistic,
    /// `a_p = clamp(z, 0, 1)`, as the paper's code did: half-lines of `z` map to exactly
    /// 0 and exactly 1, so the lowest level costs no penalty at all. PPO still works on
    /// the Gaussian log-density of `z` (the clamp does not enter the ratio).
    Clip,
}

impl PrioritySquash {
    fn is_logistic(&self) -> bool {
        *self == PrioritySquash::Logistic
    }
}

/// Where the policy's log-std comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LogStdHead {
    /// One state-independent parameter per action dimension, started at
    /// `log_std_init` and projected into its bounds after every Adam step.
    #[default]
    Parameter,
    /// A linear layer of the actor's features, beside the mean's and initialised like
    /// it (orthogonal, gain 0.01, bias 0: log-std ≈ 0 at the start), clamped into its
    /// bounds in the forward pass: the spread depends on the state (the paper's code,
    /// `DiagGaussian`, clamped to [-6, 2]).
    Linear,
}

impl LogStdHead {
    fn is_parameter(&self) -> bool {
        *self == LogStdHead::Parameter
    }
}

/// How the gradient-norm clip (`max_grad_norm`) is taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GradClip {
    /// One norm over actor and critic together (CleanRL's).
    #[default]
    Global,
    /// Actor and critic each clipped to `max_grad_norm` on their own (the paper's code:
    /// one `clip_grad_norm_` per network).
    PerNetwork,
}

impl GradClip {
    fn is_global(&self) -> bool {
        *self == GradClip::Global
    }
}

/// How a recurrent update lays out the sequences it replays.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SequenceLayout {
    /// Each replayed sequence is `seq_len` consecutive steps of one instance, from the
    /// state stored at its first step.
    #[default]
    Chunks,
    /// The paper code's layout: its `recurrent_generator` stacks the minibatch's chunks
    /// chunk-major (`np.stack` without `axis=1`) and its GRU reads them step-major, so
    /// replayed "sequence" j at time i is the sample at position i·N + j of the chunks
    /// laid end to end (N chunks in the minibatch), from chunk j's stored state. The
    /// GRU's memory in the update is then not the memory the policy acted with; the
    /// losses still pair each output with its own sample.
    Interleaved,
}

impl SequenceLayout {
    fn is_chunks(&self) -> bool {
        *self == SequenceLayout::Chunks
    }
}

/// Over which samples advantages are normalised to mean 0 and std 1.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AdvantageNorm {
    /// Each minibatch on its own, sample std + 1e-8 (CleanRL's).
    #[default]
    Minibatch,
    /// The whole rollout once before the epochs, population std + 1e-5 (the paper's
    /// code, `R_MAPPO.train`).
    Rollout,
}

impl AdvantageNorm {
    fn is_minibatch(&self) -> bool {
        *self == AdvantageNorm::Minibatch
    }
}

/// `[learn]`: each agent's PPO learner (used when `policy.kind = "learned"`). Defaults
/// are this project's; the paper's configuration is [`PAPER_LEARN_OVERRIDES`](super::PAPER_LEARN_OVERRIDES).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LearnConfig {
    /// Width of each hidden layer. Default 64 (paper: 256).
    pub hidden: usize,
    /// Hidden layers of actor and critic each. Default 2.
    pub layers: usize,
    /// Hidden activation. Default tanh (paper: relu).
    pub activation: Activation,
    /// LayerNorm on the network input. Default false (paper: true).
    pub input_layer_norm: bool,
    /// A GRU layer (width `hidden`) between the hidden layers and the output of actor
    /// and critic, its state carried across the steps of an episode and reset at its
    /// end, so the policy can remember what the radio delivered earlier. Default false
    /// (paper: true).
    pub recurrent: bool,
    /// With `recurrent`: length of the sequences the update replays (backpropagation
    /// through time over `seq_len` steps from the state stored at collection).
    /// `rollout_steps` must be a multiple of it. Default 10 (the paper's code: 10).
    pub seq_len: usize,
    /// With `recurrent`: `chunks` or `interleaved` ([`SequenceLayout`]). Default chunks
    /// (paper's code: interleaved). Not written into a run's config when it is the
    /// default.
    #[serde(skip_serializing_if = "SequenceLayout::is_chunks")]
    pub sequence_layout: SequenceLayout,
    /// Actor learning rate (Adam). Default 3e-4 (paper: 7e-4).
    pub lr_actor: f64,
    /// Critic learning rate (Adam). Default 1e-3 (paper: 7e-4).
    pub lr_critic: f64,
    /// Anneal both learning rates linearly to 0 over the run. Default true (paper:
    /// false): without it the late updates of a 10 M-step Multiwalker run stop being
    /// small steps (results/LEARNING-HEALTH.md).
    pub anneal_lr: bool,
    /// Discount γ. Default 0.99.
    pub gamma: f64,
    /// GAE λ. Default 0.95.
    pub gae_lambda: f64,
    /// T, steps per rollout (each of the E instances). Default 100 (paper: 375).
    pub rollout_steps: usize,
    /// K, epochs per update. Default 10 (paper: 15).
    pub epochs: usize,
    /// M, minibatches per epoch. Default 4 (paper: 1).
    pub minibatches: usize,
    /// PPO ratio clip ε. Default 0.2.
    pub clip: f64,
    /// Value clip ε; 0 disables value clipping. Default 0.2.
    pub value_clip: f64,
    /// Entropy bonus coefficient. Default 0.005 (paper: 0.015).
    pub entropy_coef: f64,
    /// Stop the update's epochs at the first minibatch whose approximate KL (measured
    /// before its step) exceeds this; 0 disables the limit. Default 0.03 (paper: none).
    pub target_kl: f64,
    /// Value-loss coefficient. Default 0.5.
    pub value_coef: f64,
    /// Huber instead of squared value loss. Default false (paper: true).
    pub huber_value_loss: bool,
    /// δ of the Huber value loss (quadratic within ±δ, linear beyond). Default 1
    /// (paper's code: 10, `huber_delta`).
    pub huber_delta: f64,
    /// Value normalisation: the critic predicts returns normalised by a running mean
    /// and variance of the returns (debiased exponential averages, β = 0.99999, updated
    /// with every minibatch's returns), and GAE denormalises its outputs. Default false
    /// (paper's code: true, `use_valuenorm`, `utils/valuenorm.py`).
    pub value_norm: bool,
    /// Gradient-norm clip. Default 0.5 (paper's code: 0.1).
    pub max_grad_norm: f64,
    /// `global` or `per_network` ([`GradClip`]). Default global (paper's code:
    /// per_network). Not written into a run's config when it is the default.
    #[serde(skip_serializing_if = "GradClip::is_global")]
    pub grad_clip: GradClip,
    /// `minibatch` or `rollout` ([`AdvantageNorm`]). Default minibatch (paper's code:
    /// rollout). Not written into a run's config when it is the default.
    #[serde(skip_serializing_if = "AdvantageNorm::is_minibatch")]
    pub advantage_norm: AdvantageNorm,
    /// Adam's ε. Default 1e-5 (paper's code: 1e-5, `opti_eps`).
    pub adam_eps: f64,
    /// A LayerNorm after every hidden layer's activation and after the GRU (the
    /// paper's code: `MLPLayer`, `RNNLayer`). Default false (paper: true).
    pub hidden_layer_norm: bool,
    /// `parameter` or `linear` ([`LogStdHead`]). Default parameter (paper's code:
    /// linear). Not written into a run's config when it is the default.
    #[serde(skip_serializing_if = "LogStdHead::is_parameter")]
    pub log_std_head: LogStdHead,
    /// Initial log standard deviation of every action dimension (the parameter head;
    /// the linear head starts near 0). Default -0.5.
    pub log_std_init: f64,
    /// Initial log-std of the priority dimension alone (z-space), when it should start
    /// elsewhere than the controls. Default: unset, `log_std_init`.
    pub priority_log_std_init: Option<f64>,
    /// Bounds of the control dimensions' log-std: enforced after every Adam step (the
    /// parameter head), or by a clamp in the forward pass (the linear head). Default
    /// [-2.5, 0] (paper's code: a clamp to [-6, 2]): the world clips controls to [-1, 1], so a spread above 1 only
    /// saturates them, and below e^-2.5 the ratio of a tiny step explodes.
    pub log_std_min: f64,
    pub log_std_max: f64,
    /// Bounds of the priority dimension's log-std (in z-space, before the logistic
    /// squash). Default [-2.5, 0.5]: with a wider z the 3-bit levels pile up at 0 and 7
    /// while the z-space entropy bonus keeps rewarding the spread.
    pub priority_log_std_min: f64,
    pub priority_log_std_max: f64,
    /// ξ, the penalty per unit of continuous priority a_p. Default 0.05.
    pub xi: f64,
    /// `joint` or `separate`: one PPO ratio over controls and priority, or one each
    /// ([`PriorityRatio`]). Default joint (the paper's code); not written into a run's
    /// config when it is the default, so earlier runs' configs read the same.
    #[serde(skip_serializing_if = "PriorityRatio::is_joint")]
    pub priority_ratio: PriorityRatio,
    /// `logistic` or `clip`: how the raw priority sample becomes a_p ([`PrioritySquash`]).
    /// Default logistic; the paper's code clipped. Not written into a run's config when
    /// it is the default.
    #[serde(skip_serializing_if = "PrioritySquash::is_logistic")]
    pub priority_squash: PrioritySquash,
    /// Running normalisation of the policy input. Default true.
    pub normalize_obs: bool,
    /// Reward scaling by the running std of the discounted return. Default true.
    pub scale_rewards: bool,
    /// Checkpoint every this many updates (and at the end). Default 10.
    pub checkpoint_every: usize,
    /// Where the networks run. Default cpu.
    pub device: ComputeDevice,
    /// `libtorch` or `fused`: what computes the update's minibatch steps
    /// ([`UpdateEngine`]). Default libtorch. Not written into a run's config when it is
    /// the default.
    #[serde(skip_serializing_if = "UpdateEngine::is_libtorch")]
    pub update_engine: UpdateEngine,
}

/// `learn.device`: where an agent's networks run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ComputeDevice {
    #[default]
    Cpu,
    /// GPU 0 where libtorch sees one, the CPU otherwise (the agent logs why).
    Cuda,
}

/// `learn.update_engine`: what computes the update's minibatch steps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum UpdateEngine {
    /// libtorch's operators and autograd: every learner option.
    #[default]
    Libtorch,
    /// The feed-forward learner's acting and its update's forward pass, losses and
    /// backward pass written out over flat buffers (`learner::fused`): the same
    /// arithmetic in a few loops and products instead of a hundred dispatched calls,
    /// for the defaults' shape of learner (an
    /// MLP without LayerNorms or GRU, the parameter log-std, the joint ratio, no value
    /// normalisation or Huber loss, the CPU). Not bit-for-bit libtorch's: a run
    /// differs from the libtorch engine's in the last bits of the first step.
    Fused,
}

impl UpdateEngine {
    fn is_libtorch(&self) -> bool {
        *self == UpdateEngine::Libtorch
    }
}

impl LearnConfig {
    /// The priority dimension's initial log-std: `priority_log_std_init`, or else
    /// `log_std_init`.
    pub fn initial_priority_log_std(&self) -> f64 {
        self.priority_log_std_init.unwrap_or(self.log_std_init)
    }
}

impl Default for LearnConfig {
    fn default() -> Self {
        Self {
            hidden: 64,
            layers: 2,
            activation: Activation::Tanh,
            input_layer_norm: false,
            recurrent: false,
            seq_len: 10,
            sequence_layout: SequenceLayout::Chunks,
            lr_actor: 3e-4,
            lr_critic: 1e-3,
            anneal_lr: true,
            gamma: 0.99,
            gae_lambda: 0.95,
            rollout_steps: 100,
            epochs: 10,
            minibatches: 4,
            clip: 0.2,
            value_clip: 0.2,
            entropy_coef: 0.005,
            target_kl: 0.03,
            value_coef: 0.5,
            huber_value_loss: false,
            huber_delta: 1.0,
            value_norm: false,
            max_grad_norm: 0.5,
            grad_clip: GradClip::Global,
            advantage_norm: AdvantageNorm::Minibatch,
            adam_eps: 1e-5,
            hidden_layer_norm: false,
            log_std_head: LogStdHead::Parameter,
            log_std_init: -0.5,
            priority_log_std_init: None,
            log_std_min: -2.5,
            log_std_max: 0.0,
            priority_log_std_min: -2.5,
            priority_log_std_max: 0.5,
            xi: 0.05,
            priority_ratio: PriorityRatio::Joint,
            priority_squash: PrioritySquash::Logistic,
            normalize_obs: true,
            scale_rewards: true,
            checkpoint_every: 10,
            device: ComputeDevice::Cpu,
            update_engine: UpdateEngine::Libtorch,
        }
    }
}

impl Config {
    pub(super) fn check_learn(&self) -> Result<(), ConfigError> {
        let l = &self.learn;
        let bad = |m: String| Err(ConfigError::Invalid(m));
        for (name, v) in [
            ("hidden", l.hidden),
            ("layers", l.layers),
            ("rollout_steps", l.rollout_steps),
            ("epochs", l.epochs),
            ("minibatches", l.minibatches),
            ("checkpoint_every", l.checkpoint_every),
        ] {
            if v == 0 {
                return bad(format!("learn.{name} = 0: must be at least 1"));
            }
        }
        if l.hidden > 4096 || l.layers > 8 {
            return bad(format!(
                "learn.hidden = {} / learn.layers = {}: at most 4096 wide and 8 deep",
                l.hidden, l.layers
            ));
        }
        if l.recurrent {
            if l.seq_len == 0 || !l.rollout_steps.is_multiple_of(l.seq_len) {
                return bad(format!(
                    "learn.seq_len = {}: with learn.recurrent it must divide learn.rollout_steps = {}",
                    l.seq_len, l.rollout_steps
                ));
            }
            // A recurrent minibatch is whole sequences.
            let sequences = l.rollout_steps / l.seq_len * self.n_envs;
            if l.minibatches > sequences {
                return bad(format!(
                    "learn.minibatches = {}: a rollout has only {sequences} sequences of learn.seq_len = {} steps to share out",
                    l.minibatches, l.seq_len
                ));
            }
        }
        // Advantages are normalised per minibatch: one sample has no spread (NaN).
        if 2 * l.minibatches > l.rollout_steps * self.n_envs {
            return bad(format!(
                "learn.minibatches = {}: each minibatch needs at least 2 of the {} samples of a rollout",
                l.minibatches,
                l.rollout_steps * self.n_envs
            ));
        }
        check_coefficients(l)?;
        check_fused(l)?;
        check_log_std_bounds(l)
    }
}

/// `update_engine = "fused"` computes only the learners it was written for: every option
/// it does not compute is named, rather than silently run by libtorch. The recurrent
/// learner (the paper code's among others) has its own fused engine, for the update.
fn check_fused(l: &LearnConfig) -> Result<(), ConfigError> {
    if l.update_engine != UpdateEngine::Fused {
        return Ok(());
    }
    let cuda = ("learn.device = \"cuda\"", l.device != ComputeDevice::Cpu);
    let separate = (
        "learn.priority_ratio = \"separate\"",
        l.priority_ratio == PriorityRatio::Separate,
    );
    let (learner, unsupported) = match l.recurrent {
        true => ("the recurrent learner", vec![separate, cuda]),
        false => (
            "the feed-forward MLP learner",
            vec![
                ("learn.input_layer_norm = true", l.input_layer_norm),
                ("learn.hidden_layer_norm = true", l.hidden_layer_norm),
                (
                    "learn.log_std_head = \"linear\"",
                    l.log_std_head != LogStdHead::Parameter,
                ),
                (
                    "learn.priority_ratio other than \"joint\"",
                    l.priority_ratio != PriorityRatio::Joint,
                ),
                ("learn.value_norm = true", l.value_norm),
                ("learn.huber_value_loss = true", l.huber_value_loss),
                cuda,
            ],
        ),
    };
    match unsupported.iter().find(|(_, set)| *set) {
        Some((what, _)) => Err(ConfigError::Invalid(format!(
            "learn.update_engine = \"fused\" computes {learner} on the CPU only: {what} needs learn.update_engine = \"libtorch\""
        ))),
        None => Ok(()),
    }
}

/// The optimiser's and the loss's numbers: rates, norms and coefficients in range.
fn check_coefficients(l: &LearnConfig) -> Result<(), ConfigError> {
    let bad = |m: String| Err(ConfigError::Invalid(m));
    for (name, v) in [
        ("lr_actor", l.lr_actor),
        ("lr_critic", l.lr_critic),
        ("max_grad_norm", l.max_grad_norm),
        ("huber_delta", l.huber_delta),
        ("adam_eps", l.adam_eps),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return bad(format!("learn.{name} = {v}: must be positive"));
        }
    }
    for (name, v) in [
        ("gamma", l.gamma),
        ("gae_lambda", l.gae_lambda),
        ("clip", l.clip),
    ] {
        if !(v > 0.0 && v <= 1.0) {
            return bad(format!("learn.{name} = {v}: must be in (0, 1]"));
        }
    }
    for (name, v) in [
        ("value_clip", l.value_clip),
        ("entropy_coef", l.entropy_coef),
        ("value_coef", l.value_coef),
        ("target_kl", l.target_kl),
        ("xi", l.xi),
    ] {
        if !(v.is_finite() && v >= 0.0) {
            return bad(format!("learn.{name} = {v}: must be a non-negative number"));
        }
    }
    Ok(())
}

/// Every initial log-std in range and within its dimension's bounds, and the bounds
/// themselves ordered.
fn check_log_std_bounds(l: &LearnConfig) -> Result<(), ConfigError> {
    let bad = |m: String| Err(ConfigError::Invalid(m));
    for (name, init) in [
        ("log_std_init", Some(l.log_std_init)),
        ("priority_log_std_init", l.priority_log_std_init),
    ] {
        if let Some(v) = init.filter(|v| !(v.is_finite() && (-5.0..=2.0).contains(v))) {
            return bad(format!("learn.{name} = {v}: must be in [-5, 2]"));
        }
    }
    for (name, lo, hi, init_name, init) in [
        (
            "",
            l.log_std_min,
            l.log_std_max,
            "log_std_init",
            l.log_std_init,
        ),
        (
            "priority_",
            l.priority_log_std_min,
            l.priority_log_std_max,
            match l.priority_log_std_init {
                Some(_) => "priority_log_std_init",
                None => "log_std_init",
            },
            l.initial_priority_log_std(),
        ),
    ] {
        let range = -20.0..=2.0;
        if !(range.contains(&lo) && range.contains(&hi) && lo < hi) {
            return bad(format!(
                    "learn.{name}log_std_min = {lo} / learn.{name}log_std_max = {hi}: need -20 <= min < max <= 2"
                ));
        }
        if !(lo..=hi).contains(&init) {
            return bad(format!(
                "learn.{init_name} = {init}: outside learn.{name}log_std_min..max = [{lo}, {hi}]"
            ));
        }
    }
    Ok(())
}
