//! `[network]` and `[[faults]]`: the radio's settings and their schedule over a run,
//! the arbiter's concern, with the checks of their values.

use serde::{Deserialize, Serialize};

use super::{Config, ConfigError};
use crate::limits::MAX_DELAY;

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

    /// Checks `[network]` and every `[[faults]]` window (in increasing `from_step`).
    pub(super) fn check_networks(&self) -> Result<(), ConfigError> {
        let bad = |m: String| Err(ConfigError::Invalid(m));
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
