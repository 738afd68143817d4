//! Results of an experiment as the paper shows them: learning curves aggregated over
//! seeds (mean ± std on a common grid of environment steps), the bandwidth table, and
//! each run's finals with the same-seed differences between methods ([`finals`]).
//!
//! Two quantities per update (agent 0's metrics): the paper's, `375 ×` the mean reward
//! per step of the update's rollout, penalty included (what its code logs and plots as
//! "average episode rewards"), and the mean return
//! of the episodes that finished in the rollout.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use protocol::runtime::ProcessError;

pub use protocol::PAPER_EPISODE_LENGTH;

/// Which curve.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum Quantity {
    /// 375 × mean reward per step of the rollout, penalty included.
    Paper,
    /// The same for the control reward alone (the priority method's dashed line).
    PaperControl,
    /// Mean return of the episodes that finished in the rollout, penalty included.
    EpisodeReturn,
    /// The same for the control reward alone.
    EpisodeReturnControl,
}

impl Quantity {
    pub const ALL: [Quantity; 4] = [
        Quantity::Paper,
        Quantity::PaperControl,
        Quantity::EpisodeReturn,
        Quantity::EpisodeReturnControl,
    ];

    /// The quantity a CSV names ([`Quantity::name`]).
    pub fn from_name(name: &str) -> Option<Quantity> {
        Quantity::ALL.into_iter().find(|q| q.name() == name)
    }

    pub fn name(self) -> &'static str {
        match self {
            Quantity::Paper => "paper",
            Quantity::PaperControl => "paper_control",
            Quantity::EpisodeReturn => "episode_return",
            Quantity::EpisodeReturnControl => "episode_return_control",
        }
    }
}

/// One run's per-update values of one quantity: (env steps, value), NaNs dropped.
pub type Series = Vec<(f64, f64)>;

/// Agent 0's metrics of a run (final, or `.partial` while it runs): the file, a reader
/// past the header, and the header.
fn open_metrics(
    dir: &Path,
) -> Result<(PathBuf, csv::Reader<std::fs::File>, csv::StringRecord), ProcessError> {
    let file = dir.join("metrics-agent-0.csv");
    let file = if file.exists() {
        file
    } else {
        dir.join("metrics-agent-0.csv.partial")
    };
    let mut reader =
        csv::Reader::from_path(&file).map_err(|e| ProcessError::undecodable(&file, e))?;
    let headers = reader
        .headers()
        .map_err(|e| ProcessError::undecodable(&file, e))?
        .clone();
    Ok((file, reader, headers))
}

/// Reads agent 0's metrics of a run (final or `.partial`) into each quantity's series.
pub fn read_run(dir: &Path) -> Result<BTreeMap<Quantity, Series>, ProcessError> {
    let (file, mut reader, headers) = open_metrics(dir)?;
    let col = |name: &str| {
        headers
            .iter()
            .position(|h| h == name)
            .ok_or_else(|| ProcessError::undecodable(&file, format!("no column {name}")))
    };
    let steps = col("env_steps")?;
    let columns = [
        (Quantity::Paper, col("step_reward")?, PAPER_EPISODE_LENGTH),
        (
            Quantity::PaperControl,
            col("step_reward_control")?,
            PAPER_EPISODE_LENGTH,
        ),
        (Quantity::EpisodeReturn, col("mean_return")?, 1.0),
        (
            Quantity::EpisodeReturnControl,
            col("mean_return_control")?,
            1.0,
        ),
    ];
    let mut out: BTreeMap<Quantity, Series> = BTreeMap::new();
    for record in reader.records() {
        // A row being written when the file was read is incomplete: stop there.
        let Ok(record) = record else { break };
        let Some(x) = record.get(steps).and_then(|s| s.parse::<f64>().ok()) else {
            break;
        };
        for (q, c, scale) in columns {
            if let Some(v) = record.get(c).and_then(|s| s.parse::<f64>().ok()) {
                if v.is_finite() {
                    out.entry(q).or_default().push((x, v * scale));
                }
            }
        }
    }
    Ok(out)
}

/// A curve over seeds: grid points with the seeds' mean and (sample) std.
#[derive(Debug, Clone, PartialEq)]
pub struct Band {
    pub x: Vec<f64>,
    pub mean: Vec<f64>,
    pub std: Vec<f64>,
    /// Seeds that have a value at each point.
    pub n: Vec<usize>,
}

/// Averages each series over `bins` equal bins of [0, x_max], x_max the shortest run's
/// last step (so every point has every seed), then takes mean and std over seeds. Runs
/// whose updates fall at different steps align through the bins; a bin where a seed has
/// no update takes nothing from that seed.
pub fn aggregate(series: &[Series], bins: usize) -> Band {
    let x_max = series
        .iter()
        .filter_map(|s| s.last().map(|p| p.0))
        .fold(f64::INFINITY, f64::min);
    let mut band = Band {
        x: Vec::new(),
        mean: Vec::new(),
        std: Vec::new(),
        n: Vec::new(),
    };
    if !x_max.is_finite() || x_max <= 0.0 || bins == 0 {
        return band;
    }
    let width = x_max / bins as f64;
    for b in 0..bins {
        let (lo, hi) = (b as f64 * width, (b + 1) as f64 * width);
        let per_seed: Vec<f64> = series
            .iter()
            .filter_map(|s| {
                let v: Vec<f64> = s
                    .iter()
                    .filter(|p| p.0 > lo && (p.0 <= hi || (b + 1 == bins && p.0 <= x_max)))
                    .map(|p| p.1)
                    .collect();
                (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
            })
            .collect();
        if per_seed.is_empty() {
            continue;
        }
        let n = per_seed.len();
        let mean = per_seed.iter().sum::<f64>() / n as f64;
        let std = if n > 1 {
            (per_seed.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
        } else {
            0.0
        };
        band.x.push((lo + hi) / 2.0);
        band.mean.push(mean);
        band.std.push(std);
        band.n.push(n);
    }
    band
}

/// Mean and sample std (0 for one value) of the finite values, and how many there were;
/// NaNs and 0 for none.
pub fn mean_std(values: &[f64]) -> (f64, f64, usize) {
    let finite: Vec<f64> = values.iter().copied().filter(|v| v.is_finite()).collect();
    let n = finite.len();
    if n == 0 {
        return (f64::NAN, f64::NAN, 0);
    }
    let mean = finite.iter().sum::<f64>() / n as f64;
    let std = if n > 1 {
        (finite.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt()
    } else {
        0.0
    };
    (mean, std, n)
}

/// A run folder's name split into (setting, method, seed): `multiwalker-3-priority-s2`
/// → (`multiwalker-3`, `priority`, 2).
pub fn parse_run_name(name: &str) -> Option<(String, String, u64)> {
    let (rest, seed) = name.rsplit_once("-s")?;
    let seed = seed.parse().ok()?;
    let (setting, method) = rest.rsplit_once('-')?;
    Some((setting.to_string(), method.to_string(), seed))
}

/// The runs of an experiment folder, grouped by (setting, method): their folders.
pub fn group_runs(
    exp_dir: &Path,
) -> Result<BTreeMap<(String, String), Vec<PathBuf>>, ProcessError> {
    let mut groups: BTreeMap<(String, String), Vec<PathBuf>> = BTreeMap::new();
    let entries = std::fs::read_dir(exp_dir).map_err(|e| ProcessError::read(exp_dir, e))?;
    let mut dirs: Vec<PathBuf> = entries
        .filter_map(|e| e.ok())
        .map(|e| e.path())
        .filter(|p| p.is_dir())
        .collect();
    dirs.sort();
    for dir in dirs {
        let name = dir
            .file_name()
            .unwrap_or_default()
            .to_string_lossy()
            .to_string();
        if let Some((setting, method, _)) = parse_run_name(&name) {
            groups.entry((setting, method)).or_default().push(dir);
        }
    }
    Ok(groups)
}

/// One row of the bandwidth table: what a run's radio carried (its arbiter summary).
#[derive(Debug, Clone, PartialEq)]
pub struct Bandwidth {
    pub bytes_per_round: f64,
    pub full_bytes_per_round: f64,
    pub saving: f64,
}

/// Reads `arbiter_summary.toml` of a finished run.
pub fn read_bandwidth(dir: &Path) -> Result<Bandwidth, ProcessError> {
    let path = dir.join("arbiter_summary.toml");
    let text = std::fs::read_to_string(&path).map_err(|e| ProcessError::read(&path, e))?;
    let table: toml::Table = text
        .parse()
        .map_err(|e| ProcessError::undecodable(&path, e))?;
    let get = |k: &str| {
        table
            .get(k)
            .and_then(|v| v.as_float().or_else(|| v.as_integer().map(|i| i as f64)))
            .ok_or_else(|| ProcessError::undecodable(&path, format!("no {k}")))
    };
    Ok(Bandwidth {
        bytes_per_round: get("bytes_per_round")?,
        full_bytes_per_round: get("full_bytes_per_round")?,
        saving: get("saving_vs_full")?,
    })
}

/// A run's latest evaluation (`RUN/eval-STEP/eval.csv`, the highest STEP): the mean
/// return (penalty included) and mean package displacement (NaN where not Multiwalker)
/// over its episodes.
pub fn read_evaluation(dir: &Path) -> Option<(f64, f64)> {
    let latest = std::fs::read_dir(dir)
        .ok()?
        .filter_map(|e| e.ok())
        .filter_map(|e| {
            let name = e.file_name().to_string_lossy().to_string();
            let step: u64 = name.strip_prefix("eval-")?.parse().ok()?;
            e.path()
                .join("eval.csv")
                .exists()
                .then_some((step, e.path()))
        })
        .max_by_key(|(step, _)| *step)?
        .1;
    let mut reader = csv::Reader::from_path(latest.join("eval.csv")).ok()?;
    let headers = reader.headers().ok()?.clone();
    let ret = headers.iter().position(|h| h == "return")?;
    let disp = headers.iter().position(|h| h == "displacement")?;
    let (mut r, mut d, mut n) = (0.0, 0.0, 0.0);
    for rec in reader.records().flatten() {
        r += rec.get(ret)?.parse::<f64>().ok()?;
        d += rec.get(disp)?.parse::<f64>().unwrap_or(f64::NAN);
        n += 1.0;
    }
    (n > 0.0).then(|| (r / n, d / n))
}

pub mod finals;
pub use finals::{
    finals_record, paired, paired_by, paired_header, read_finals, run_finals, Paired, RunFinals,
    FINALS_HEADER, PAIRED_HEADER,
};

#[cfg(test)]
mod tests;
