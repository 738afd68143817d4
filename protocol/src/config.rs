//! The deployment config: one TOML file that every process of a deployment reads.
//!
//! Raw TOML is parsed into [`Config`] (unknown keys are errors), then [`Config::validate`]
//! checks every value against the others and against [`crate::limits`] before anything
//! starts. `--set key=value` overrides are applied to the TOML document first, so they
//! are validated exactly like the file.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::limits::{MAX_AGENTS, MAX_CONTROL_DIM, MAX_DELAY, MAX_ENVS, MAX_OBS_DIM};

/// The environment the world steps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum EnvKind {
    /// Coverage Control: N agents spread over M landmarks.
    Coverage,
    /// Formation Control: N agents on a circle of radius 0.5 around one landmark.
    Formation,
    /// Multiwalker (rapier2d port of PettingZoo's multiwalker_v9).
    Multiwalker,
}

impl EnvKind {
    pub fn name(self) -> &'static str {
        match self {
            EnvKind::Coverage => "coverage",
            EnvKind::Formation => "formation",
            EnvKind::Multiwalker => "multiwalker",
        }
    }
}

/// How slots are assigned.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    /// Control-priority: each agent sends a 3-bit priority; the top-L get a slot.
    Priority,
    /// Baseline: L1 slots rotate over the agents; no priority exchange.
    RoundRobin,
}

/// Which policy the agents run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PolicyKind {
    /// Uniform random control in [-1, 1] and uniform random priority.
    Random,
    /// The environment's scripted heuristic (see the agent crate).
    Heuristic,
    /// Control-priority IPPO (or the round-robin IPPO baseline), learned in the agent.
    Learned,
}

/// `[policy]`: what each agent runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicyConfig {
    /// Policy kind. Default: `heuristic`.
    #[serde(default = "default_policy")]
    pub kind: PolicyKind,
}

fn default_policy() -> PolicyKind {
    PolicyKind::Heuristic
}

impl Default for PolicyConfig {
    fn default() -> Self {
        Self {
            kind: default_policy(),
        }
    }
}

/// Hidden-layer activation of the actor and critic.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Activation {
    Tanh,
    Relu,
}

/// `[learn]`: each agent's PPO learner (used when `policy.kind = "learned"`). Defaults
/// are this project's; the paper's configuration is [`PAPER_LEARN_OVERRIDES`].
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
    /// Actor learning rate (Adam). Default 3e-4 (paper: 7e-4).
    pub lr_actor: f64,
    /// Critic learning rate (Adam). Default 1e-3 (paper: 7e-4).
    pub lr_critic: f64,
    /// Anneal both learning rates linearly to 0 over the run. Default true (paper:
    /// false): without it the late updates of a 10 M-step Multiwalker run stop being
    /// small steps (README, Learning health).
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
    /// Global gradient-norm clip. Default 0.5.
    pub max_grad_norm: f64,
    /// Initial log standard deviation of every action dimension. Default -0.5.
    pub log_std_init: f64,
    /// Bounds of the control dimensions' log-std, enforced after every Adam step.
    /// Default [-2.5, 0]: the world clips controls to [-1, 1], so a spread above 1 only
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
    /// Running normalisation of the policy input. Default true.
    pub normalize_obs: bool,
    /// Reward scaling by the running std of the discounted return. Default true.
    pub scale_rewards: bool,
    /// Checkpoint every this many updates (and at the end). Default 10.
    pub checkpoint_every: usize,
    /// `cpu`, or `cuda`: GPU 0 where libtorch sees one, the CPU otherwise. Default cpu.
    pub device: String,
}

/// The paper's learning configuration (EXPERIMENTS.md) as `--set` overrides of this
/// project's defaults, except its GRU layer (not implemented): what an experiment file
/// with `learning = "paper"` applies to each of its runs, and what the benchmarks apply
/// to any config. The paper's code has no annealing, KL limit or log-std bounds.
pub const PAPER_LEARN_OVERRIDES: &[&str] = &[
    "learn.hidden=256",
    "learn.activation=\"relu\"",
    "learn.input_layer_norm=true",
    "learn.lr_actor=7e-4",
    "learn.lr_critic=7e-4",
    "learn.rollout_steps=375",
    "learn.epochs=15",
    "learn.minibatches=1",
    "learn.entropy_coef=0.015",
    "learn.huber_value_loss=true",
    "learn.anneal_lr=false",
    "learn.target_kl=0",
    "learn.log_std_min=-20",
    "learn.log_std_max=2",
    "learn.priority_log_std_min=-20",
    "learn.priority_log_std_max=2",
];

impl Default for LearnConfig {
    fn default() -> Self {
        Self {
            hidden: 64,
            layers: 2,
            activation: Activation::Tanh,
            input_layer_norm: false,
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
            max_grad_norm: 0.5,
            log_std_init: -0.5,
            log_std_min: -2.5,
            log_std_max: 0.0,
            priority_log_std_min: -2.5,
            priority_log_std_max: 0.5,
            xi: 0.05,
            normalize_obs: true,
            scale_rewards: true,
            checkpoint_every: 10,
            device: "cpu".to_string(),
        }
    }
}

/// Gilbert–Elliott bursty loss: a two-state Markov chain per (instance, sender) link,
/// stepped once per round. In the good state frames are lost with the configured
/// `p_loss_*`; in the bad state with `loss_bad`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BurstConfig {
    /// Probability per round of going good → bad.
    pub p_enter: f64,
    /// Probability per round of going bad → good (mean burst length 1/p_exit rounds).
    pub p_exit: f64,
    /// Loss probability of every frame while in the bad state.
    pub loss_bad: f64,
}

/// `[network]`: the radio's base settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NetworkConfig {
    /// Loss probability of each frame, i.i.d. Default 0.2.
    #[serde(default = "default_p_loss")]
    pub p_loss: f64,
    /// Loss probability of priority frames; default: `p_loss`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p_loss_priority: Option<f64>,
    /// Loss probability of observation frames; default: `p_loss`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p_loss_obs: Option<f64>,
    /// Steps between transmission and delivery, `1..=MAX_DELAY`. Default 1.
    #[serde(default = "default_delay")]
    pub delay: usize,
    /// Bursty loss on top of the i.i.d. rates; none by default.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub burst: Option<BurstConfig>,
    /// Agents whose every frame is dropped (a dead radio); they still receive.
    #[serde(default)]
    pub silenced: Vec<usize>,
    /// Agents cut off from the others: their frames reach nobody, they receive nothing.
    #[serde(default)]
    pub partitioned: Vec<usize>,
}

fn default_p_loss() -> f64 {
    0.2
}
fn default_delay() -> usize {
    1
}

impl Default for NetworkConfig {
    fn default() -> Self {
        Self {
            p_loss: default_p_loss(),
            p_loss_priority: None,
            p_loss_obs: None,
            delay: default_delay(),
            burst: None,
            silenced: Vec::new(),
            partitioned: Vec::new(),
        }
    }
}

/// `[[faults]]`: from `from_step` on, the network runs with `[network]` overridden by the
/// fields given here, until the next entry. An entry that overrides nothing restores
/// the base settings (recovery).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FaultWindow {
    pub from_step: u64,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p_loss: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p_loss_priority: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub p_loss_obs: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub delay: Option<usize>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub burst: Option<BurstConfig>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub silenced: Option<Vec<usize>>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub partitioned: Option<Vec<usize>>,
}

/// `[timeouts]`: every wait of every process is bounded by one of these.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Timeouts {
    /// Seconds a process waits for all peers to appear at start. Default 30.
    #[serde(default = "default_startup_s")]
    pub startup_s: f64,
    /// Seconds a process waits for the next message of a live peer before it gives up
    /// and names the silent peer. Default 60 (a learning agent's update happens between
    /// two steps, and the others wait for it).
    #[serde(default = "default_silence_s")]
    pub peer_silence_s: f64,
    /// Milliseconds between liveness checks (`Node::list`) while a wait has no news.
    /// Default 200: a crashed peer is named within about this long.
    #[serde(default = "default_poll_ms")]
    pub liveness_poll_ms: u64,
}

fn default_startup_s() -> f64 {
    30.0
}
fn default_silence_s() -> f64 {
    60.0
}
fn default_poll_ms() -> u64 {
    200
}

impl Default for Timeouts {
    fn default() -> Self {
        Self {
            startup_s: default_startup_s(),
            peer_silence_s: default_silence_s(),
            liveness_poll_ms: default_poll_ms(),
        }
    }
}

/// `[output]`: what the run writes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct OutputConfig {
    /// Steps per row of the arbiter's statistics CSV. Default 50.
    #[serde(default = "default_stats_every")]
    pub stats_every: u64,
}

fn default_stats_every() -> u64 {
    50
}

impl Default for OutputConfig {
    fn default() -> Self {
        Self {
            stats_every: default_stats_every(),
        }
    }
}

/// `[supervise]`: what `deploy.sh` does when a process fails.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SuperviseConfig {
    /// Restarts after a failure, each from the last step at which every process
    /// checkpointed (from step 0 if there is none), before `deploy.sh` gives up.
    /// Default 0: a failure ends the deployment.
    #[serde(default)]
    pub restarts: u32,
}

/// Most restarts a config may ask for (a run failing more often is broken, not unlucky).
pub const MAX_RESTARTS: u32 = 100;

/// One deployment: world, arbiter and N agents.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// Environment: `coverage`, `formation` or `multiwalker`.
    pub env: EnvKind,
    /// N, the number of agents (one process each), `2..=MAX_AGENTS`.
    pub n_agents: usize,
    /// E, environment instances stepped in parallel, `1..=MAX_ENVS`. Default 4.
    #[serde(default = "default_n_envs")]
    pub n_envs: usize,
    /// Time steps the deployment runs (each steps all E instances once).
    pub steps: u64,
    /// Master seed; every process derives its own stream from it.
    #[serde(default)]
    pub seed: u64,
    /// Slot assignment: `priority` (top-L) or `round_robin` (L1 rotating slots).
    pub method: Method,
    /// L (priority) or L1 (round robin): slots per round, `1..N`.
    pub slots: usize,
    /// Episode length in steps; default per environment (particles 25).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub episode_steps: Option<u32>,
    /// Coverage only: number of landmarks M; default N.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub landmarks: Option<usize>,
    /// Multiwalker only: weight of the package's forward progress. Default 5 (the
    /// paper's; PettingZoo's default is 1).
    #[serde(default = "default_forward_reward")]
    pub forward_reward: f64,
    /// Threads the world steps its E instances on; 0 (default) picks: Multiwalker uses
    /// the machine's cores (its physics is the critical path while agents wait), the
    /// particle environments 1 (a step is too short to share). Results do not depend on
    /// it.
    #[serde(default)]
    pub world_threads: usize,
    #[serde(default)]
    pub policy: PolicyConfig,
    #[serde(default)]
    pub learn: LearnConfig,
    #[serde(default)]
    pub network: NetworkConfig,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub faults: Vec<FaultWindow>,
    #[serde(default)]
    pub timeouts: Timeouts,
    #[serde(default)]
    pub output: OutputConfig,
    #[serde(default)]
    pub supervise: SuperviseConfig,
    /// Present in an evaluation run (`launch/evaluate.sh` writes it): every agent loads
    /// its checkpoint from the trained run and acts with the mean action; nothing
    /// learns or checkpoints; the processes write traces of instance 0's first episode.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub evaluate: Option<EvaluateConfig>,
}

/// `[evaluate]`: which trained run and checkpoint an evaluation acts with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvaluateConfig {
    /// The trained run's folder (its `checkpoints/` are loaded).
    pub run_dir: std::path::PathBuf,
    /// The checkpoint step.
    pub checkpoint: u64,
    /// Episodes reported in `eval.csv`.
    pub episodes: u64,
}

fn default_n_envs() -> usize {
    4
}

fn default_forward_reward() -> f64 {
    5.0
}

/// A config that cannot run, with what is wrong and where.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config file {path}: {source}")]
    Read {
        path: String,
        source: std::io::Error,
    },
    #[error("config file {path} is not valid TOML: {message}")]
    Syntax { path: String, message: String },
    #[error("config {path}: {message}")]
    Schema { path: String, message: String },
    #[error("bad --set {arg:?}: {message} (expected key=value, e.g. network.p_loss=0.5)")]
    Override { arg: String, message: String },
    #[error("invalid config: {0}")]
    Invalid(String),
}

/// The network settings in force during some steps, fully resolved.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NetworkSettings {
    pub p_loss_priority: f64,
    pub p_loss_obs: f64,
    pub delay: usize,
    pub burst: Option<BurstConfig>,
    /// Bit i: agent i's frames are all dropped.
    pub silenced: u32,
    /// Bit i: agent i is partitioned from the others.
    pub partitioned: u32,
}

impl Config {
    /// Reads, overrides, parses and validates a config file.
    pub fn load(path: &Path, overrides: &[String]) -> Result<Self, ConfigError> {
        let shown = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: shown.clone(),
            source,
        })?;
        Self::from_toml(&text, &shown, overrides)
    }

    /// Parses TOML text (named `origin` in errors), applies `key=value` overrides, validates.
    pub fn from_toml(text: &str, origin: &str, overrides: &[String]) -> Result<Self, ConfigError> {
        let mut doc: toml_edit::DocumentMut =
            text.parse()
                .map_err(|e: toml_edit::TomlError| ConfigError::Syntax {
                    path: origin.to_string(),
                    message: e.to_string(),
                })?;
        for arg in overrides {
            apply_override(&mut doc, arg)?;
        }
        let merged = doc.to_string();
        let config: Config = toml::from_str(&merged).map_err(|e| ConfigError::Schema {
            path: origin.to_string(),
            message: match offending_line(&merged, e.span()) {
                // A type error's message names the type, not the key: show the line.
                Some(line) => format!("{} (in `{line}`)", e.message()),
                None => e.message().to_string(),
            },
        })?;
        config.validate()?;
        Ok(config)
    }

    /// The config as TOML, every default written out: what a run records it ran with.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).expect("a Config always serialises")
    }

    /// Checks every value; the message names the offending key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError::Invalid(m));
        let n = self.n_agents;
        if let Some(ev) = &self.evaluate {
            if self.policy.kind != PolicyKind::Learned {
                return bad(
                    "[evaluate] needs policy.kind = \"learned\": it loads trained agents".into(),
                );
            }
            if ev.episodes == 0 {
                return bad("evaluate.episodes = 0: must be at least 1".into());
            }
        }
        if !(2..=MAX_AGENTS).contains(&n) {
            return bad(format!(
                "n_agents = {n}: must be in 2..={MAX_AGENTS} (the supported maximum)"
            ));
        }
        if self.world_threads > 64 {
            return bad(format!(
                "world_threads = {}: at most 64 (0 picks one per core for Multiwalker)",
                self.world_threads
            ));
        }
        if !(1..=MAX_ENVS).contains(&self.n_envs) {
            return bad(format!(
                "n_envs = {}: must be in 1..={MAX_ENVS}",
                self.n_envs
            ));
        }
        if self.slots == 0 || self.slots >= n {
            return bad(format!(
                "slots = {}: must be at least 1 and less than n_agents = {n} (with L >= N every agent always broadcasts and there is nothing to schedule)",
                self.slots
            ));
        }
        if self.steps == 0 || self.steps > u32::MAX as u64 {
            return bad(format!(
                "steps = {}: must be in 1..={}",
                self.steps,
                u32::MAX
            ));
        }
        if self.env == EnvKind::Multiwalker && self.policy.kind == PolicyKind::Heuristic {
            return bad("policy.kind = \"heuristic\" with env = \"multiwalker\": there is no scripted multiwalker heuristic; use \"random\" or \"learned\"".into());
        }
        if !(self.forward_reward.is_finite() && self.forward_reward >= 0.0) {
            return bad(format!(
                "forward_reward = {}: must be a non-negative number",
                self.forward_reward
            ));
        }
        if let Some(0) = self.episode_steps {
            return bad("episode_steps = 0: an episode needs at least one step".into());
        }
        if let Some(m) = self.landmarks {
            if self.env != EnvKind::Coverage {
                return bad(format!(
                    "landmarks = {m}: only the coverage environment has a landmark count"
                ));
            }
            if m == 0 || self.obs_dim() > MAX_OBS_DIM {
                return bad(format!(
                    "landmarks = {m}: must be at least 1 and at most {} (the observation holds {MAX_OBS_DIM} values)",
                    (MAX_OBS_DIM - 4) / 2
                ));
            }
        }
        if self.obs_dim() > MAX_OBS_DIM {
            return bad(format!(
                "{} with {} landmarks has {}-value observations, more than the {MAX_OBS_DIM} supported",
                self.env.name(),
                self.n_landmarks(),
                self.obs_dim()
            ));
        }
        debug_assert!(self.control_dim() <= MAX_CONTROL_DIM);
        self.check_network("network", &self.network.resolved_fields())?;
        let mut previous = None;
        for (i, fault) in self.faults.iter().enumerate() {
            if let Some(p) = previous {
                if fault.from_step <= p {
                    return bad(format!(
                        "faults[{i}].from_step = {}: fault windows must be listed in increasing from_step (previous: {p})",
                        fault.from_step
                    ));
                }
            }
            previous = Some(fault.from_step);
            self.check_network(&format!("faults[{i}]"), &self.fault_fields(fault))?;
        }
        let t = &self.timeouts;
        for (name, v) in [
            ("timeouts.startup_s", t.startup_s),
            ("timeouts.peer_silence_s", t.peer_silence_s),
        ] {
            if !(v.is_finite() && v > 0.0 && v <= 86_400.0) {
                return bad(format!(
                    "{name} = {v}: must be a positive number of seconds, at most a day"
                ));
            }
        }
        if !(1..=10_000).contains(&t.liveness_poll_ms) {
            return bad(format!(
                "timeouts.liveness_poll_ms = {}: must be in 1..=10000",
                t.liveness_poll_ms
            ));
        }
        self.check_learn()?;
        if self.output.stats_every == 0 {
            return bad("output.stats_every = 0: must be at least 1".into());
        }
        if self.supervise.restarts > MAX_RESTARTS {
            return bad(format!(
                "supervise.restarts = {}: must be at most {MAX_RESTARTS}",
                self.supervise.restarts
            ));
        }
        Ok(())
    }

    fn check_learn(&self) -> Result<(), ConfigError> {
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
        // Advantages are normalised per minibatch: one sample has no spread (NaN).
        if 2 * l.minibatches > l.rollout_steps * self.n_envs {
            return bad(format!(
                "learn.minibatches = {}: each minibatch needs at least 2 of the {} samples of a rollout",
                l.minibatches,
                l.rollout_steps * self.n_envs
            ));
        }
        for (name, v) in [
            ("lr_actor", l.lr_actor),
            ("lr_critic", l.lr_critic),
            ("max_grad_norm", l.max_grad_norm),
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
        if !(l.log_std_init.is_finite() && (-5.0..=2.0).contains(&l.log_std_init)) {
            return bad(format!(
                "learn.log_std_init = {}: must be in [-5, 2]",
                l.log_std_init
            ));
        }
        for (name, lo, hi) in [
            ("", l.log_std_min, l.log_std_max),
            ("priority_", l.priority_log_std_min, l.priority_log_std_max),
        ] {
            let range = -20.0..=2.0;
            if !(range.contains(&lo) && range.contains(&hi) && lo < hi) {
                return bad(format!(
                    "learn.{name}log_std_min = {lo} / learn.{name}log_std_max = {hi}: need -20 <= min < max <= 2"
                ));
            }
            if !(lo..=hi).contains(&l.log_std_init) {
                return bad(format!(
                    "learn.log_std_init = {}: outside learn.{name}log_std_min..max = [{lo}, {hi}]",
                    l.log_std_init
                ));
            }
        }
        if l.device != "cpu" && l.device != "cuda" {
            return bad(format!(
                "learn.device = {:?}: must be \"cpu\" or \"cuda\"",
                l.device
            ));
        }
        Ok(())
    }

    fn check_network(&self, at: &str, f: &NetworkFields) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError::Invalid(m));
        for (name, p) in [
            ("p_loss", f.p_loss),
            ("p_loss_priority", f.p_loss_priority),
            ("p_loss_obs", f.p_loss_obs),
        ] {
            if let Some(p) = p {
                if !(0.0..=1.0).contains(&p) {
                    return bad(format!(
                        "{at}.{name} = {p}: a probability must be in [0, 1]"
                    ));
                }
            }
        }
        if let Some(d) = f.delay {
            if !(1..=MAX_DELAY).contains(&d) {
                return bad(format!(
                    "{at}.delay = {d}: must be in 1..={MAX_DELAY} steps"
                ));
            }
        }
        if let Some(b) = f.burst {
            for (name, p) in [
                ("p_enter", b.p_enter),
                ("p_exit", b.p_exit),
                ("loss_bad", b.loss_bad),
            ] {
                if !(0.0..=1.0).contains(&p) {
                    return bad(format!(
                        "{at}.burst.{name} = {p}: a probability must be in [0, 1]"
                    ));
                }
            }
        }
        for (name, ids) in [("silenced", f.silenced), ("partitioned", f.partitioned)] {
            for &id in ids.unwrap_or(&[]) {
                if id >= self.n_agents {
                    return bad(format!(
                        "{at}.{name} names agent {id}, but agents are 0..{}",
                        self.n_agents
                    ));
                }
            }
        }
        Ok(())
    }

    fn fault_fields<'a>(&self, f: &'a FaultWindow) -> NetworkFields<'a> {
        NetworkFields {
            p_loss: f.p_loss,
            p_loss_priority: f.p_loss_priority,
            p_loss_obs: f.p_loss_obs,
            delay: f.delay,
            burst: f.burst,
            silenced: f.silenced.as_deref(),
            partitioned: f.partitioned.as_deref(),
        }
    }

    /// Length of an agent's local observation in this environment.
    pub fn obs_dim(&self) -> usize {
        match self.env {
            EnvKind::Coverage => 4 + 2 * self.n_landmarks(),
            EnvKind::Formation => 4 + 2,
            EnvKind::Multiwalker => 17,
        }
    }

    /// Length of an agent's control action.
    pub fn control_dim(&self) -> usize {
        match self.env {
            EnvKind::Coverage | EnvKind::Formation => 2,
            EnvKind::Multiwalker => 4,
        }
    }

    /// Coverage's M (N by default); 1 for Formation.
    pub fn n_landmarks(&self) -> usize {
        match self.env {
            EnvKind::Coverage => self.landmarks.unwrap_or(self.n_agents),
            _ => 1,
        }
    }

    /// Episode length in steps.
    pub fn episode_steps(&self) -> u32 {
        self.episode_steps.unwrap_or(match self.env {
            EnvKind::Coverage | EnvKind::Formation => 25,
            EnvKind::Multiwalker => 500,
        })
    }

    /// Threads for the world's instances: `world_threads`, or the default it describes.
    pub fn world_threads(&self) -> usize {
        match (self.world_threads, self.env) {
            (0, EnvKind::Multiwalker) => {
                std::thread::available_parallelism().map_or(1, |n| n.get())
            }
            (0, _) => 1,
            (n, _) => n,
        }
    }

    /// Steps between checkpoints (learned policies only): every `learn.checkpoint_every`
    /// updates of `learn.rollout_steps` steps. All processes checkpoint at these steps.
    pub fn checkpoint_period(&self) -> Option<u64> {
        (self.policy.kind == PolicyKind::Learned && self.evaluate.is_none())
            .then(|| (self.learn.rollout_steps * self.learn.checkpoint_every) as u64)
    }

    /// Whether the processes checkpoint at step `t` (a period boundary, or the end).
    pub fn checkpoint_at(&self, t: u64) -> bool {
        match self.checkpoint_period() {
            Some(period) => t > 0 && (t.is_multiple_of(period) || t == self.steps),
            None => false,
        }
    }

    /// Length of the policy input: local obs, 4 values per agent id, then an N-slot mask.
    pub fn policy_input_dim(&self) -> usize {
        self.obs_dim() + 5 * self.n_agents
    }

    /// The base network settings, resolved.
    pub fn base_network(&self) -> NetworkSettings {
        let n = &self.network;
        NetworkSettings {
            p_loss_priority: n.p_loss_priority.unwrap_or(n.p_loss),
            p_loss_obs: n.p_loss_obs.unwrap_or(n.p_loss),
            delay: n.delay,
            burst: n.burst,
            silenced: mask(&n.silenced),
            partitioned: mask(&n.partitioned),
        }
    }

    /// The schedule of network settings: `(from_step, settings)`, first entry at step 0.
    pub fn network_schedule(&self) -> Vec<(u64, NetworkSettings)> {
        let base = self.base_network();
        let mut schedule = vec![(0, base)];
        for f in &self.faults {
            let mut s = base;
            if let Some(p) = f.p_loss {
                s.p_loss_priority = p;
                s.p_loss_obs = p;
            }
            if let Some(p) = f.p_loss_priority {
                s.p_loss_priority = p;
            }
            if let Some(p) = f.p_loss_obs {
                s.p_loss_obs = p;
            }
            if let Some(d) = f.delay {
                s.delay = d;
            }
            if f.burst.is_some() {
                s.burst = f.burst;
            }
            if let Some(ids) = &f.silenced {
                s.silenced = mask(ids);
            }
            if let Some(ids) = &f.partitioned {
                s.partitioned = mask(ids);
            }
            if f.from_step == 0 {
                schedule[0].1 = s;
            } else {
                schedule.push((f.from_step, s));
            }
        }
        schedule
    }
}

struct NetworkFields<'a> {
    p_loss: Option<f64>,
    p_loss_priority: Option<f64>,
    p_loss_obs: Option<f64>,
    delay: Option<usize>,
    burst: Option<BurstConfig>,
    silenced: Option<&'a [usize]>,
    partitioned: Option<&'a [usize]>,
}

impl NetworkConfig {
    fn resolved_fields(&self) -> NetworkFields<'_> {
        NetworkFields {
            p_loss: Some(self.p_loss),
            p_loss_priority: self.p_loss_priority,
            p_loss_obs: self.p_loss_obs,
            delay: Some(self.delay),
            burst: self.burst,
            silenced: Some(&self.silenced),
            partitioned: Some(&self.partitioned),
        }
    }
}

fn mask(ids: &[usize]) -> u32 {
    ids.iter().fold(0, |m, &i| m | (1u32 << i))
}

/// Applies one `dotted.key=value` to the document; the value is read as TOML
/// (`0.5`, `true`, `[1, 2]`, `"text"`) or, failing that, as a bare string.
fn apply_override(doc: &mut toml_edit::DocumentMut, arg: &str) -> Result<(), ConfigError> {
    let err = |message: &str| ConfigError::Override {
        arg: arg.to_string(),
        message: message.to_string(),
    };
    let (key, raw) = arg.split_once('=').ok_or_else(|| err("no '='"))?;
    let path: Vec<&str> = key.trim().split('.').collect();
    if path.iter().any(|p| p.is_empty()) {
        return Err(err("empty key segment"));
    }
    let raw = raw.trim();
    let value: toml_edit::Value = raw.parse().unwrap_or_else(|_| toml_edit::Value::from(raw));
    let (last, parents) = path
        .split_last()
        .expect("split yields one segment at least");
    let mut table = doc.as_table_mut();
    for part in parents {
        let entry = table
            .entry(part)
            .or_insert_with(|| toml_edit::Item::Table(toml_edit::Table::new()));
        table = entry
            .as_table_mut()
            .ok_or_else(|| err(&format!("'{part}' is not a table")))?;
    }
    table.insert(last, toml_edit::Item::Value(value));
    Ok(())
}

/// The line of `text` a parse error's span starts in, trimmed (None if empty).
fn offending_line(text: &str, span: Option<std::ops::Range<usize>>) -> Option<String> {
    let start = span?.start.min(text.len());
    let begin = text[..start].rfind('\n').map_or(0, |i| i + 1);
    let line = text[begin..].lines().next().unwrap_or("").trim();
    (!line.is_empty()).then(|| line.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;

    const SMALL: &str = r#"
        env = "coverage"
        n_agents = 3
        steps = 100
        method = "priority"
        slots = 1
    "#;

    fn load(extra: &[&str]) -> Result<Config, ConfigError> {
        let o: Vec<String> = extra.iter().map(|s| s.to_string()).collect();
        Config::from_toml(SMALL, "test", &o)
    }

    fn message(extra: &[&str]) -> String {
        load(extra).unwrap_err().to_string()
    }

    #[test]
    fn defaults_fill_in_and_round_trip() {
        let c = load(&[]).unwrap();
        assert_eq!(c.n_envs, 4);
        assert_eq!(c.network.p_loss, 0.2);
        assert_eq!(c.network.delay, 1);
        assert_eq!(c.obs_dim(), 10);
        assert_eq!(c.policy_input_dim(), 10 + 15);
        let again = Config::from_toml(&c.to_toml(), "again", &[]).unwrap();
        assert_eq!(again, c);
    }

    #[test]
    fn overrides_reach_nested_keys_and_are_validated() {
        let c = load(&["network.p_loss=0.5", "n_envs=14", "network.partitioned=[2]"]).unwrap();
        assert_eq!(c.network.p_loss, 0.5);
        assert_eq!(c.n_envs, 14);
        assert_eq!(c.base_network().partitioned, 0b100);
        assert!(message(&["network.p_loss=1.5"]).contains("network.p_loss = 1.5"));
        assert!(message(&["nonsense"]).contains("no '='"));
    }

    #[test]
    fn invalid_values_are_named() {
        assert!(message(&["slots=3"]).contains("slots = 3"));
        assert!(message(&["slots=0"]).contains("slots = 0"));
        assert!(message(&["n_agents=17", "slots=1"]).contains("supported maximum"));
        assert!(message(&["env=\"hockey\""]).contains("unknown variant"));
        assert!(message(&["network.delay=0"]).contains("network.delay = 0"));
        assert!(message(&["network.silenced=[3]"]).contains("names agent 3"));
        assert!(message(&["typo_key=1"]).contains("unknown field"));
        assert!(message(&["n_envs=65"]).contains("n_envs = 65"));
    }

    /// Every key the README's config reference lists, given a bad value, is refused with
    /// a message naming it (or, for a value of the wrong type, naming the field and what
    /// was expected).
    #[test]
    fn every_documented_key_refuses_a_bad_value_naming_it() {
        let cases: &[(&[&str], &str)] = &[
            (&["env=\"hockey\""], "unknown variant `hockey`"),
            (&["n_agents=1"], "n_agents = 1"),
            (&["n_envs=0"], "n_envs = 0"),
            (&["world_threads=65"], "world_threads = 65"),
            (&["steps=0"], "steps = 0"),
            (&["seed=-1"], "seed"),
            (&["method=\"tdma\""], "unknown variant `tdma`"),
            (&["slots=3"], "slots = 3"),
            (&["episode_steps=0"], "episode_steps = 0"),
            (&["forward_reward=-1.0"], "forward_reward = -1"),
            (&["landmarks=0"], "landmarks"),
            (&["policy.kind=\"oracle\""], "unknown variant `oracle`"),
            (&["learn.hidden=0"], "learn.hidden = 0"),
            (&["learn.hidden=5000"], "learn.hidden = 5000"),
            (&["learn.layers=9"], "learn.layers = 9"),
            (&["learn.activation=\"gelu\""], "unknown variant `gelu`"),
            (&["learn.input_layer_norm=1"], "input_layer_norm"),
            (&["learn.lr_actor=0.0"], "learn.lr_actor = 0"),
            (&["learn.lr_critic=-1e-3"], "learn.lr_critic = -0.001"),
            (&["learn.anneal_lr=\"yes\""], "anneal_lr"),
            (&["learn.gamma=1.5"], "learn.gamma = 1.5"),
            (&["learn.gae_lambda=0.0"], "learn.gae_lambda = 0"),
            (&["learn.rollout_steps=0"], "learn.rollout_steps = 0"),
            (&["learn.epochs=0"], "learn.epochs = 0"),
            (&["learn.minibatches=0"], "learn.minibatches = 0"),
            (
                &["learn.rollout_steps=4", "learn.minibatches=9"],
                "learn.minibatches = 9",
            ),
            (&["learn.clip=0.0"], "learn.clip = 0"),
            (&["learn.value_clip=-0.2"], "learn.value_clip = -0.2"),
            (&["learn.entropy_coef=-0.01"], "learn.entropy_coef = -0.01"),
            (&["learn.value_coef=nan"], "learn.value_coef = NaN"),
            (&["learn.target_kl=-1.0"], "learn.target_kl = -1"),
            (&["learn.huber_value_loss=2"], "huber_value_loss"),
            (&["learn.max_grad_norm=0.0"], "learn.max_grad_norm = 0"),
            (&["learn.log_std_init=3.0"], "learn.log_std_init = 3"),
            (
                &["learn.log_std_min=0.5", "learn.log_std_max=0.0"],
                "learn.log_std_min = 0.5",
            ),
            (
                &["learn.priority_log_std_max=5.0"],
                "learn.priority_log_std_max = 5",
            ),
            (
                &["learn.log_std_init=-3.0"],
                "outside learn.log_std_min..max",
            ),
            (&["learn.xi=-0.1"], "learn.xi = -0.1"),
            (&["learn.normalize_obs=\"no\""], "normalize_obs"),
            (&["learn.scale_rewards=0"], "scale_rewards"),
            (&["learn.checkpoint_every=0"], "learn.checkpoint_every = 0"),
            (&["learn.device=\"tpu\""], "learn.device = \"tpu\""),
            (&["learn.nonsense=1"], "unknown field `nonsense`"),
            (&["network.p_loss=-0.1"], "network.p_loss = -0.1"),
            (
                &["network.p_loss_priority=2.0"],
                "network.p_loss_priority = 2",
            ),
            (&["network.p_loss_obs=1.01"], "network.p_loss_obs = 1.01"),
            (&["network.delay=17"], "network.delay = 17"),
            (
                &["network.burst={ p_enter = 0.1, p_exit = 1.5, loss_bad = 1.0 }"],
                "network.burst.p_exit = 1.5",
            ),
            (
                &["network.burst={ p_enter = 0.1 }"],
                "missing field `p_exit`",
            ),
            (&["network.silenced=[5]"], "network.silenced names agent 5"),
            (
                &["network.partitioned=[3]"],
                "network.partitioned names agent 3",
            ),
            (
                &["faults=[{ from_step = 10, p_loss = 1.5 }]"],
                "faults[0].p_loss = 1.5",
            ),
            (
                &["faults=[{ from_step = 10, delay = 0 }]"],
                "faults[0].delay = 0",
            ),
            (
                &["faults=[{ from_step = 10 }, { from_step = 5 }]"],
                "faults[1].from_step = 5",
            ),
            (
                &["faults=[{ from_step = 10, silenced = [7] }]"],
                "faults[0].silenced names agent 7",
            ),
            (&["faults=[{ p_loss = 0.5 }]"], "missing field `from_step`"),
            (&["timeouts.startup_s=0.0"], "timeouts.startup_s = 0"),
            (
                &["timeouts.peer_silence_s=100000.0"],
                "timeouts.peer_silence_s = 100000",
            ),
            (
                &["timeouts.liveness_poll_ms=0"],
                "timeouts.liveness_poll_ms = 0",
            ),
            (&["output.stats_every=0"], "output.stats_every = 0"),
            (&["supervise.restarts=101"], "supervise.restarts = 101"),
        ];
        for (sets, expected) in cases {
            let m = message(sets);
            assert!(
                m.contains(expected),
                "{sets:?}: expected {expected:?} in: {m}"
            );
        }
    }

    #[test]
    fn a_toml_syntax_error_names_the_file_and_the_line() {
        let e = Config::from_toml("env = \"coverage\"\nn_agents = = 3\n", "bad.toml", &[])
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("bad.toml") && e.contains("not valid TOML"),
            "{e}"
        );
        assert!(e.contains("line 2"), "{e}");
    }

    #[test]
    fn missing_file_is_named() {
        let e = Config::load(Path::new("/no/such/config.toml"), &[]).unwrap_err();
        assert!(e.to_string().contains("/no/such/config.toml"), "{e}");
    }

    #[test]
    fn fault_schedule_overrides_base_then_recovers() {
        let text = format!(
            "{SMALL}\n[[faults]]\nfrom_step = 10\np_loss_obs = 0.9\ndelay = 3\n[[faults]]\nfrom_step = 20\n"
        );
        let c = Config::from_toml(&text, "t", &[]).unwrap();
        let s = c.network_schedule();
        assert_eq!(s.len(), 3);
        assert_eq!(
            (
                s[1].0,
                s[1].1.p_loss_obs,
                s[1].1.p_loss_priority,
                s[1].1.delay
            ),
            (10, 0.9, 0.2, 3)
        );
        assert_eq!(s[2].1, c.base_network());
        let unordered = format!("{SMALL}\n[[faults]]\nfrom_step = 10\n[[faults]]\nfrom_step = 5\n");
        let e = Config::from_toml(&unordered, "t", &[])
            .unwrap_err()
            .to_string();
        assert!(e.contains("faults[1].from_step"), "{e}");
    }

    /// The paper-setting configs carry the setting only: their learning is this
    /// project's defaults (ξ aside), and the paper's learning configuration applies to
    /// each of them as a valid set of overrides.
    #[test]
    fn paper_setting_configs_use_the_default_learning_and_take_the_paper_overrides() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../launch/configs");
        let sets: Vec<String> = PAPER_LEARN_OVERRIDES
            .iter()
            .map(|s| s.to_string())
            .collect();
        for name in [
            "coverage-3-priority",
            "coverage-3-roundrobin",
            "formation-8-priority",
            "formation-8-roundrobin",
            "multiwalker-3-priority",
            "multiwalker-3-roundrobin",
            "multiwalker-6-priority",
            "multiwalker-6-roundrobin",
        ] {
            let path = dir.join(format!("{name}.toml"));
            let file = Config::load(&path, &[]).unwrap();
            let defaults = LearnConfig {
                xi: file.learn.xi,
                ..LearnConfig::default()
            };
            assert_eq!(file.learn, defaults, "{name}");
            let paper = Config::load(&path, &sets).unwrap();
            assert_eq!(
                (paper.learn.hidden, paper.learn.epochs),
                (256, 15),
                "{name}"
            );
            assert_eq!(paper.learn.target_kl, 0.0, "{name}");
        }
    }
}
