//! Per-run finals (the last tenth of agent 0's updates, the latest evaluation, the
//! radio's bits) and the same-seed differences between two methods with their interval:
//! `pdc-plots finals`' `finals.csv` and `paired.csv`.

use std::collections::BTreeMap;
use std::path::Path;

use protocol::config::ConfigError;
use protocol::runtime::ProcessError;

use super::{open_metrics, parse_run_name, read_bandwidth, read_evaluation, PAPER_EPISODE_LENGTH};

/// One run's finals: agent 0's last `fraction` of updates, summarised
/// (`pdc-plots finals`).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RunFinals {
    pub setting: String,
    pub method: String,
    pub seed: u64,
    /// Environment steps the run reached, and the updates summarised.
    pub env_steps: u64,
    pub updates: usize,
    /// The paper's quantity (375 × mean reward per step), mean over those updates.
    pub paper: f64,
    /// Mean return of the episodes that finished in them (updates without one skipped).
    pub episode_return: f64,
    /// Median approximate KL and mean clip fraction.
    pub approx_kl_median: f64,
    pub clip_frac: f64,
    /// Range of every control dimension's log-std, and the priority's mean (NaN for the
    /// baseline).
    pub log_std_min: f64,
    pub log_std_max: f64,
    pub log_std_priority: f64,
    /// Share of each 3-bit level among the priorities chosen (NaN for the baseline).
    pub levels: [f64; 8],
    /// The run's latest evaluation (`eval-STEP/eval.csv`): mean return and mean package
    /// displacement (NaN where there is none, or not Multiwalker).
    pub eval_return: f64,
    pub eval_displacement: f64,
    /// Bits on air per network round over the whole run (its arbiter's summary; NaN
    /// until the run finished).
    pub bits_per_round: f64,
}

impl RunFinals {
    /// Whether the run finished: only a finished run's arbiter wrote the summary that
    /// gives its bits per round (so a kept finals row says it too).
    pub fn finished(&self) -> bool {
        self.bits_per_round.is_finite()
    }
}

/// Column names of a finals row ([`RunFinals`], serialised). Finals files written before
/// the last three columns existed hold the first 20 and still read ([`read_finals`]).
pub const FINALS_HEADER: [&str; 23] = [
    "setting",
    "method",
    "seed",
    "env_steps",
    "updates",
    "paper",
    "episode_return",
    "approx_kl_median",
    "clip_frac",
    "log_std_min",
    "log_std_max",
    "log_std_priority",
    "level0",
    "level1",
    "level2",
    "level3",
    "level4",
    "level5",
    "level6",
    "level7",
    "eval_return",
    "eval_displacement",
    "bits_per_round",
];

/// The columns of the finals files written before the evaluation and the bandwidth
/// joined them.
const FINALS_HEADER_BEFORE_EVALUATIONS: usize = 20;

/// A finals row flat (the levels one column each, four decimals), as [`FINALS_HEADER`]
/// names them: what `finals.csv` holds and [`read_finals`] reads back.
pub fn finals_record(f: &RunFinals) -> Vec<String> {
    let mut row = vec![
        f.setting.clone(),
        f.method.clone(),
        f.seed.to_string(),
        f.env_steps.to_string(),
        f.updates.to_string(),
    ];
    row.extend(
        [
            f.paper,
            f.episode_return,
            f.approx_kl_median,
            f.clip_frac,
            f.log_std_min,
            f.log_std_max,
            f.log_std_priority,
        ]
        .iter()
        .chain(&f.levels)
        .chain(&[f.eval_return, f.eval_displacement, f.bits_per_round])
        .map(|v| format!("{v:.4}")),
    );
    row
}

/// The runs of an earlier `finals.csv` (written by [`finals_record`]): how the finals of
/// runs whose folders are gone (another machine, an earlier stretch of work) stay in a
/// study's table and its paired differences.
pub fn read_finals(path: &Path) -> Result<Vec<RunFinals>, ProcessError> {
    let (header, rows) = protocol::tables::read_csv(path)?;
    let header: Vec<&str> = header.iter().collect();
    let columns = header.len();
    if ![FINALS_HEADER_BEFORE_EVALUATIONS, FINALS_HEADER.len()].contains(&columns)
        || header != FINALS_HEADER[..columns]
    {
        return Err(ProcessError::undecodable(
            path,
            "not a finals.csv (its header is not FINALS_HEADER)",
        ));
    }
    let bad = |what: &str| ProcessError::undecodable(path, format!("a row with a bad {what}"));
    rows.iter()
        .map(|r| {
            let number = |i: usize| -> Result<f64, ProcessError> {
                r.get(i)
                    .and_then(|v| v.parse().ok())
                    .ok_or_else(|| bad(FINALS_HEADER[i]))
            };
            let mut levels = [0.0; 8];
            for (k, level) in levels.iter_mut().enumerate() {
                *level = number(12 + k)?;
            }
            let later = |i: usize| match columns > i {
                true => number(i),
                false => Ok(f64::NAN),
            };
            Ok(RunFinals {
                setting: r.get(0).ok_or_else(|| bad("setting"))?.to_string(),
                method: r.get(1).ok_or_else(|| bad("method"))?.to_string(),
                seed: r
                    .get(2)
                    .and_then(|v| v.parse().ok())
                    .ok_or_else(|| bad("seed"))?,
                env_steps: r
                    .get(3)
                    .and_then(|v| v.parse().ok())
                    .ok_or_else(|| bad("env_steps"))?,
                updates: r
                    .get(4)
                    .and_then(|v| v.parse().ok())
                    .ok_or_else(|| bad("updates"))?,
                paper: number(5)?,
                episode_return: number(6)?,
                approx_kl_median: number(7)?,
                clip_frac: number(8)?,
                log_std_min: number(9)?,
                log_std_max: number(10)?,
                log_std_priority: number(11)?,
                levels,
                eval_return: later(20)?,
                eval_displacement: later(21)?,
                bits_per_round: later(22)?,
            })
        })
        .collect()
}

/// Reads a run folder's finals (its metrics, final or `.partial`).
pub fn run_finals(dir: &Path, fraction: f64) -> Result<RunFinals, ProcessError> {
    let name = dir
        .file_name()
        .unwrap_or_default()
        .to_string_lossy()
        .to_string();
    let (setting, method, seed) = parse_run_name(&name)
        .ok_or_else(|| ConfigError::Invalid(format!("{}: not a run folder name", dir.display())))?;
    let (file, mut reader, headers) = open_metrics(dir)?;
    let mut rows: Vec<BTreeMap<String, f64>> = Vec::new();
    for record in reader.records() {
        let Ok(record) = record else { break };
        if record.len() != headers.len() {
            break; // a row being written when the file was read
        }
        let row = headers
            .iter()
            .zip(record.iter())
            .map(|(h, v)| (h.to_string(), v.parse::<f64>().unwrap_or(f64::NAN)))
            .collect();
        rows.push(row);
    }
    if rows.is_empty() {
        return Err(ProcessError::undecodable(&file, "no updates yet"));
    }
    let k = ((rows.len() as f64 * fraction).ceil() as usize).clamp(1, rows.len());
    let last = &rows[rows.len() - k..];
    let values = |col: &str| -> Vec<f64> {
        last.iter()
            .filter_map(|r| r.get(col).copied())
            .filter(|v| v.is_finite())
            .collect()
    };
    let mean = |v: Vec<f64>| match v.len() {
        0 => f64::NAN,
        n => v.iter().sum::<f64>() / n as f64,
    };
    let mut kl = values("approx_kl");
    kl.sort_by(f64::total_cmp);
    let control: Vec<f64> = (0..4)
        .flat_map(|c| values(&format!("log_std_c{c}")))
        .collect();
    let counts: Vec<f64> = (0..8)
        .map(|l| values(&format!("level{l}")).iter().sum())
        .collect();
    let total: f64 = counts.iter().sum();
    let with_priority = !values("log_std_priority").is_empty();
    let evaluation = read_evaluation(dir).unwrap_or((f64::NAN, f64::NAN));
    let mut levels = [f64::NAN; 8];
    if with_priority && total > 0.0 {
        for (share, count) in levels.iter_mut().zip(&counts) {
            *share = count / total;
        }
    }
    Ok(RunFinals {
        setting,
        method,
        seed,
        env_steps: rows
            .last()
            .and_then(|r| r.get("env_steps"))
            .copied()
            .unwrap_or(0.0) as u64,
        updates: k,
        paper: mean(values("step_reward")) * PAPER_EPISODE_LENGTH,
        episode_return: mean(values("mean_return")),
        approx_kl_median: if kl.is_empty() {
            f64::NAN
        } else {
            kl[kl.len() / 2]
        },
        clip_frac: mean(values("clip_frac")),
        log_std_min: control.iter().copied().fold(f64::INFINITY, f64::min),
        log_std_max: control.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        log_std_priority: mean(values("log_std_priority")),
        levels,
        eval_return: evaluation.0,
        eval_displacement: evaluation.1,
        bits_per_round: read_bandwidth(dir).map_or(f64::NAN, |b| 8.0 * b.bytes_per_round),
    })
}

/// The same-seed differences priority − round-robin of the paper's quantity in one
/// setting: per seed, then their mean and 95 % t-interval (NaN bounds below 2 seeds).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Paired {
    pub setting: String,
    /// The seed, or "mean" for the summary row.
    pub seed: String,
    pub priority: f64,
    pub round_robin: f64,
    pub difference: f64,
    pub ci_low: f64,
    pub ci_high: f64,
}

pub const PAIRED_HEADER: [&str; 7] = [
    "setting",
    "seed",
    "priority",
    "round_robin",
    "difference",
    "ci_low",
    "ci_high",
];

/// Two-sided 95 % quantiles of Student's t for 1..=10 degrees of freedom.
const T95: [f64; 10] = [
    12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228,
];

/// Pairs the runs of each setting by seed (the methods `priority` and `roundrobin`).
pub fn paired(finals: &[RunFinals]) -> Vec<Paired> {
    paired_by(finals, "priority", "roundrobin")
}

/// The header of [`paired_by`]'s rows for the methods `first` and `second` (the
/// columns [`PAIRED_HEADER`] names `priority` and `round_robin`).
pub fn paired_header(first: &str, second: &str) -> Vec<String> {
    let mut header: Vec<String> = PAIRED_HEADER.iter().map(|h| h.to_string()).collect();
    if (first, second) != ("priority", "roundrobin") {
        header[2] = first.to_string();
        header[3] = second.to_string();
    }
    header
}

/// Pairs the runs of each setting by seed: `first` − `second` in the paper's quantity
/// (in [`Paired`]'s `priority` and `round_robin` fields), per seed and as the mean with
/// its 95 % interval.
pub fn paired_by(finals: &[RunFinals], first: &str, second: &str) -> Vec<Paired> {
    let mut out = Vec::new();
    let mut settings: Vec<&str> = finals.iter().map(|f| f.setting.as_str()).collect();
    settings.dedup();
    for setting in settings {
        let find = |method: &str, seed: u64| {
            finals
                .iter()
                .find(|f| f.setting == setting && f.method == method && f.seed == seed)
        };
        let mut diffs = Vec::new();
        let (mut sum_p, mut sum_r) = (0.0, 0.0);
        for f in finals
            .iter()
            .filter(|f| f.setting == setting && f.method == first)
        {
            let Some(r) = find(second, f.seed) else {
                continue;
            };
            diffs.push(f.paper - r.paper);
            sum_p += f.paper;
            sum_r += r.paper;
            out.push(Paired {
                setting: setting.to_string(),
                seed: f.seed.to_string(),
                priority: f.paper,
                round_robin: r.paper,
                difference: f.paper - r.paper,
                ci_low: f64::NAN,
                ci_high: f64::NAN,
            });
        }
        let n = diffs.len();
        if n == 0 {
            continue;
        }
        let mean = diffs.iter().sum::<f64>() / n as f64;
        let half = if (2..=T95.len() + 1).contains(&n) {
            let sd =
                (diffs.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt();
            T95[n - 2] * sd / (n as f64).sqrt()
        } else {
            f64::NAN
        };
        out.push(Paired {
            setting: setting.to_string(),
            seed: "mean".into(),
            priority: sum_p / n as f64,
            round_robin: sum_r / n as f64,
            difference: mean,
            ci_low: mean - half,
            ci_high: mean + half,
        });
    }
    out
}
