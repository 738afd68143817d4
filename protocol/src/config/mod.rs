//! The deployment config: one TOML file that every process of a deployment reads.
//!
//! Raw TOML is parsed into [`Config`] (unknown keys are errors), then [`Config::validate`]
//! checks every value against the others and against [`crate::limits`] before anything
//! starts. `--set key=value` overrides are applied to the TOML document first, so they
//! are validated exactly like the file.
//!
//! - this file: the schema of the top level and of the small sections, their defaults,
//!   loading, and what the processes derive from a config;
//! - [`learn`]: `[learn]`, the learner's settings, the paper's as overrides, their checks;
//! - [`hosts`]: `[hosts.NAME]` and `[gateway]`, a deployment across machines;
//! - [`network`]: `[network]` and `[[faults]]`, the radio's settings over a run (the
//!   arbiter's concern), their checks;
//! - `validate`: the checks of the whole config;
//! - `overrides`: `--set key=value`.

use std::path::Path;

pub mod hosts;
pub mod learn;
pub mod network;
mod overrides;
pub mod paper;
#[cfg(test)]
mod tests;
mod validate;

pub use hosts::{GatewayConfig, HostConfig};
pub use learn::{
    Activation, AdvantageNorm, ComputeDevice, GradClip, LearnConfig, LogStdHead, PriorityRatio,
    PrioritySquash, SequenceLayout, UpdateEngine,
};
pub use network::{BurstConfig, FaultWindow, NetworkConfig, NetworkSettings};
use overrides::{apply_override, offending_line};
pub use paper::{PAPER_256_LEARN_OVERRIDES, PAPER_LEARN_OVERRIDES};

use serde::{Deserialize, Serialize};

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

/// The physics engine Multiwalker runs on.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Physics {
    /// This project's port on rapier2d, in the world process, calibrated against
    /// PettingZoo's Box2D (the settled spawn, 3 × 8 solver passes).
    #[default]
    Rapier,
    /// The port as it was before its calibration (straight legs lifted to the hip
    /// anchors, 4 × 4 solver passes): the physics of the studies made before it.
    RapierUncalibrated,
    /// PettingZoo's multiwalker_v9 on Box2D 2.3.10, a Python process per instance.
    Box2d,
}

impl Physics {
    fn is_rapier(&self) -> bool {
        *self == Physics::Rapier
    }

    /// The config's spelling.
    pub fn name(&self) -> &'static str {
        match self {
            Physics::Rapier => "rapier",
            Physics::RapierUncalibrated => "rapier_uncalibrated",
            Physics::Box2d => "box2d",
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

fn is_default_gateway(g: &GatewayConfig) -> bool {
    *g == GatewayConfig::default()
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
    /// Multiwalker only: the physics engine. `rapier` (default): this project's port on
    /// rapier2d, calibrated against Box2D; `rapier_uncalibrated`: the port before that.
    /// `box2d`: PettingZoo's own multiwalker_v9 on pybox2d, one Python process per
    /// instance (`launch/setup-box2d.sh` installs it), to tell the two physics apart.
    #[serde(default, skip_serializing_if = "Physics::is_rapier")]
    pub physics: Physics,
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
    /// Which host runs which processes (a deployment across machines); empty: one host.
    #[serde(default, skip_serializing_if = "std::collections::BTreeMap::is_empty")]
    pub hosts: std::collections::BTreeMap<String, HostConfig>,
    /// The gateways' shared settings (read only with `[hosts]`).
    #[serde(default, skip_serializing_if = "is_default_gateway")]
    pub gateway: GatewayConfig,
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

    /// The configured environment's observation and control lengths
    /// ([`crate::messages::Dims`]: stated there, once, for every process).
    pub fn dims(&self) -> crate::messages::Dims {
        use crate::messages::Dims;
        match self.env {
            EnvKind::Coverage => Dims::coverage(self.n_landmarks()),
            EnvKind::Formation => Dims::FORMATION,
            EnvKind::Multiwalker => Dims::MULTIWALKER,
        }
    }

    /// The processes host `host` of `[hosts]` runs, in role order (None: no such host).
    pub fn roles_on(&self, host: &str) -> Option<Vec<crate::role::Role>> {
        hosts::roles_of(&self.hosts, host, self.n_agents)
    }

    /// The host of `[hosts]` that runs `role` (None without `[hosts]`).
    pub fn host_of(&self, role: crate::role::Role) -> Option<&str> {
        self.hosts
            .keys()
            .find(|h| self.roles_on(h).is_some_and(|r| r.contains(&role)))
            .map(String::as_str)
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
}
