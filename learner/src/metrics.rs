//! What an update reports: one row of an agent's metrics CSV, the diagnostics of a
//! minibatch step, and the health check of an update.

use std::sync::LazyLock;

use protocol::config::LearnConfig;
use protocol::limits::MAX_CONTROL_DIM;
use tch::{Device, Kind, Tensor};

/// One update's figures: a row of the agent's `metrics-agent-I.csv`, its fields in the
/// order of [`metrics_header`] (arrays give one column per element).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct UpdateStats {
    pub update: u64,
    /// Steps of each instance so far (the deployment's step).
    pub steps: u64,
    /// Environment steps so far, over all instances.
    pub env_steps: u64,
    /// Episodes finished since the previous update.
    pub episodes: u64,
    /// Mean episode return of those, penalty included (NaN when none finished).
    pub mean_return: f64,
    /// The same without the priority penalty (the shared control reward alone).
    pub mean_return_control: f64,
    pub policy_loss: f64,
    pub value_loss: f64,
    pub entropy: f64,
    pub approx_kl: f64,
    pub clip_frac: f64,
    /// Mean continuous priority a_p over the rollout (NaN for the baseline).
    pub mean_priority: f64,
    /// How often each 3-bit level was chosen in the rollout.
    pub levels: [u64; 8],
    /// Mean reward per step over the whole rollout (all instances and steps, resets
    /// included), penalty included: the paper's plotted quantity divided by its rollout
    /// length (it plots 375 × this).
    pub step_reward: f64,
    /// The same for the shared control reward alone.
    pub step_reward_control: f64,
    /// Log-std of each control dimension after the update (NaN past the action's).
    pub log_std_control: [f64; MAX_CONTROL_DIM],
    /// Log-std of the priority dimension (z-space; NaN for the baseline).
    pub log_std_priority: f64,
    /// Mean and max of the probability ratio over the reported minibatches.
    pub ratio_mean: f64,
    pub ratio_max: f64,
    /// Epochs run: minibatch steps taken / minibatches (below `epochs` when the KL
    /// limit stopped the update).
    pub epochs_run: f64,
    /// 1 − Var(returns − values) / Var(returns) over the rollout (values as collected).
    pub explained_variance: f64,
    /// The actor's learning rate this update (annealed or not).
    pub lr_actor: f64,
    /// Seconds of the rollout and of the update: last, as they alone differ between a
    /// run and its exact replay.
    pub rollout_s: f64,
    pub update_s: f64,
}

/// Column names of a metrics row: [`UpdateStats`]' fields in order, read from its
/// serde shape, an array field giving one column per element (`levelK` per 3-bit
/// level, `log_std_cK` per control dimension up to `MAX_CONTROL_DIM`).
pub fn metrics_header() -> &'static [String] {
    static HEADER: LazyLock<Vec<String>> = LazyLock::new(|| {
        header_of(&UpdateStats::default(), &ARRAY_COLUMNS).expect("UpdateStats traces")
    });
    &HEADER
}

/// The column stem of each array field: `levels[k]` is the column `level{k}`.
const ARRAY_COLUMNS: [(&str, &str); 2] = [("levels", "level"), ("log_std_control", "log_std_c")];

/// The flat column names of a struct's serialised row: its fields in order, an array
/// field `name` as `{stem}{k}` per element (the stem from `stems`, the field's name
/// where none is given).
fn header_of<T: serde::Serialize>(
    value: &T,
    stems: &[(&str, &str)],
) -> Result<Vec<String>, String> {
    use serde_reflection::{ContainerFormat, Format, Samples, Tracer, TracerConfig};
    let mut tracer = Tracer::new(TracerConfig::default());
    let (format, _) = tracer
        .trace_value(&mut Samples::new(), value)
        .map_err(|e| e.to_string())?;
    let Format::TypeName(name) = format else {
        return Err("not a named struct".into());
    };
    let registry = tracer.registry().map_err(|e| e.to_string())?;
    let Some(ContainerFormat::Struct(fields)) = registry.get(&name) else {
        return Err(format!("{name} is not a struct with named fields"));
    };
    let mut header = Vec::new();
    for field in fields {
        match &field.value {
            Format::TupleArray { size, .. } => {
                let stem = stems
                    .iter()
                    .find(|(f, _)| *f == field.name)
                    .map_or(field.name.as_str(), |(_, s)| s);
                header.extend((0..*size).map(|k| format!("{stem}{k}")));
            }
            _ => header.push(field.name.clone()),
        }
    }
    Ok(header)
}

impl UpdateStats {
    /// Why this update looks unhealthy, if it does: an approximate KL or clip fraction
    /// outside the range of a small PPO step, or a critic worse than a constant.
    pub fn health_warning(&self, cfg: &LearnConfig) -> Option<String> {
        let kl_limit = if cfg.target_kl > 0.0 {
            1.5 * cfg.target_kl
        } else {
            0.05
        };
        let mut why = Vec::new();
        if self.approx_kl > kl_limit {
            why.push(format!("approx KL {:.3} > {kl_limit:.3}", self.approx_kl));
        }
        if self.clip_frac > 0.3 {
            why.push(format!("clip fraction {:.2} > 0.30", self.clip_frac));
        }
        if self.explained_variance < -1.0 {
            why.push(format!(
                "explained variance {:.2}: the critic predicts worse than a constant",
                self.explained_variance
            ));
        }
        (!why.is_empty()).then(|| why.join(", "))
    }
}

/// What one minibatch's update looked like, measured before its step.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Diagnostics {
    pub policy_loss: f64,
    pub value_loss: f64,
    pub entropy: f64,
    /// CleanRL's estimator: mean of (r − 1) − log r, ≥ 0 and unbiased for KL(old‖new).
    pub approx_kl: f64,
    /// Fraction of samples whose ratio left [1 − ε, 1 + ε].
    pub clip_frac: f64,
    pub ratio_mean: f64,
    pub ratio_max: f64,
}

impl Diagnostics {
    /// One conversion to the host for all seven (the update is bound by per-call cost).
    pub fn measure(
        pg_loss: &Tensor,
        v_loss: &Tensor,
        entropy: &Tensor,
        log_ratio: &Tensor,
        clip: f64,
    ) -> Self {
        let v: Vec<f64> = tch::no_grad(|| {
            let ratio = &log_ratio.exp();
            let kl = ((ratio - 1.0) - log_ratio).mean(Kind::Float);
            let clipped = (ratio - 1.0)
                .abs()
                .gt(clip)
                .to_kind(Kind::Float)
                .mean(Kind::Float);
            let all = Tensor::stack(
                &[
                    pg_loss.detach(),
                    v_loss.detach(),
                    entropy.detach(),
                    kl,
                    clipped,
                    ratio.mean(Kind::Float),
                    ratio.max(),
                ],
                0,
            );
            Vec::try_from(all.to_kind(Kind::Double).to_device(Device::Cpu)).expect("f64")
        });
        Self {
            policy_loss: v[0],
            value_loss: v[1],
            entropy: v[2],
            approx_kl: v[3],
            clip_frac: v[4],
            ratio_mean: v[5],
            ratio_max: v[6],
        }
    }

    /// Means over minibatches (the max of the maxima); NaN for none.
    pub fn mean(all: &[Diagnostics]) -> Self {
        if all.is_empty() {
            return Self {
                policy_loss: f64::NAN,
                value_loss: f64::NAN,
                entropy: f64::NAN,
                approx_kl: f64::NAN,
                clip_frac: f64::NAN,
                ratio_mean: f64::NAN,
                ratio_max: f64::NAN,
            };
        }
        let n = all.len() as f64;
        let mean = |f: fn(&Diagnostics) -> f64| all.iter().map(f).sum::<f64>() / n;
        Self {
            policy_loss: mean(|d| d.policy_loss),
            value_loss: mean(|d| d.value_loss),
            entropy: mean(|d| d.entropy),
            approx_kl: mean(|d| d.approx_kl),
            clip_frac: mean(|d| d.clip_frac),
            ratio_mean: mean(|d| d.ratio_mean),
            ratio_max: all.iter().map(|d| d.ratio_max).fold(f64::MIN, f64::max),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The metrics CSV's columns, as every committed run and `pdc-plots` read them: a
    /// field added to `UpdateStats` adds its column where it stands, a renamed one
    /// fails here first.
    #[test]
    fn the_header_is_the_structs_fields_with_arrays_spread() {
        let expected = "update steps env_steps episodes mean_return mean_return_control \
            policy_loss value_loss entropy approx_kl clip_frac mean_priority level0 level1 \
            level2 level3 level4 level5 level6 level7 step_reward step_reward_control \
            log_std_c0 log_std_c1 log_std_c2 log_std_c3 log_std_priority ratio_mean \
            ratio_max epochs_run explained_variance lr_actor rollout_s update_s";
        let expected: Vec<&str> = expected.split_whitespace().collect();
        assert_eq!(metrics_header(), expected.as_slice());
    }

    /// A stem the struct has no array for names nothing; a plain struct's fields come
    /// through as they are, an array without a stem under its field's name.
    #[test]
    fn header_of_spreads_only_arrays() {
        #[derive(serde::Serialize)]
        struct Row {
            a: u32,
            xs: [f32; 2],
            b: f64,
        }
        let row = Row {
            a: 1,
            xs: [0.0; 2],
            b: 0.5,
        };
        assert_eq!(
            header_of(&row, &[("none", "n")]).unwrap(),
            ["a", "xs0", "xs1", "b"]
        );
        assert!(header_of(&3u32, &[]).is_err());
    }
}
