//! Experiments: a grid of runs (configs × seeds, with overrides) that the runner executes
//! a few deployments at a time, skipping finished runs and resuming interrupted ones.
//!
//! An experiment file (TOML), paths relative to it:
//!
//! ```toml
//! name = "figure4"                      # runs go to runs/figure4/CONFIG-sSEED/
//! configs = ["../configs/coverage-3-priority.toml", "../configs/coverage-3-roundrobin.toml"]
//! seeds = [1, 2, 3]
//! learning = "defaults"                 # or "paper": PAPER_LEARN_OVERRIDES on every run
//!                                       # ("paper-256": PAPER_256_LEARN_OVERRIDES)
//! set = ["steps=100000"]                # overrides for every run (after `learning`)
//! ```
//!
//! A run's state is read from its folder alone, so the runner can be killed at any time
//! and started again: a folder with every process's summary is finished; one with a
//! step at which every process checkpointed resumes from it; anything else starts anew.

use std::path::{Path, PathBuf};

use protocol::config::{PAPER_256_LEARN_OVERRIDES, PAPER_LEARN_OVERRIDES};
use protocol::peers::Role;
use protocol::runtime::{ProcessError, CONFIG_FILE};
use protocol::{Config, ConfigError};
use serde::Deserialize;

/// Which learning configuration an experiment's runs use.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Learning {
    /// This project's defaults (whatever each config says).
    #[default]
    Defaults,
    /// The paper code's learner, as [`PAPER_LEARN_OVERRIDES`] on top of each config.
    Paper,
    /// The first, incomplete reading of it (hidden 256, lr 7e-4, state-independent
    /// log-std, no GRU), as [`PAPER_256_LEARN_OVERRIDES`]: what the studies made
    /// before the paper's code was checked ran.
    #[serde(rename = "paper-256")]
    Paper256,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct ExperimentFile {
    name: String,
    configs: Vec<PathBuf>,
    seeds: Vec<u64>,
    #[serde(default)]
    learning: Learning,
    #[serde(default)]
    set: Vec<String>,
}

/// One run of an experiment: which config, which overrides, where.
#[derive(Debug, Clone, PartialEq)]
pub struct RunSpec {
    /// `CONFIG-sSEED`, the folder's name.
    pub name: String,
    pub config_path: PathBuf,
    pub seed: u64,
    /// Every override, in order: learning preset, the file's `set`, the command line's,
    /// then the seed.
    pub overrides: Vec<String>,
    /// The config this run deploys (validated).
    pub config: Config,
    pub dir: PathBuf,
}

impl RunSpec {
    /// Environment steps the run takes in all: steps × instances.
    pub fn env_steps(&self) -> u64 {
        self.config.steps * self.config.n_envs as u64
    }
}

/// A parsed, validated experiment.
#[derive(Debug, Clone)]
pub struct Experiment {
    pub name: String,
    pub runs: Vec<RunSpec>,
    /// `runs/NAME`: where the run folders go.
    pub dir: PathBuf,
}

/// Reads an experiment file; `extra` overrides apply to every run after the file's own.
/// Every run's config is validated here, before anything starts.
pub fn load(path: &Path, runs_root: &Path, extra: &[String]) -> Result<Experiment, ProcessError> {
    let shown = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
        path: shown.clone(),
        source,
    })?;
    let file: ExperimentFile = toml::from_str(&text).map_err(|e| ConfigError::Schema {
        path: shown.clone(),
        message: e.message().to_string(),
    })?;
    let invalid = |m: String| ProcessError::Config(ConfigError::Invalid(format!("{shown}: {m}")));
    if file.name.is_empty()
        || !file
            .name
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_')
    {
        return Err(invalid(format!(
            "name = {:?}: use letters, digits, '-' and '_' (it names a folder)",
            file.name
        )));
    }
    if file.configs.is_empty() || file.seeds.is_empty() {
        return Err(invalid("needs at least one config and one seed".into()));
    }
    let base = path.parent().unwrap_or(Path::new("."));
    let dir = runs_root.join(&file.name);
    let mut runs = Vec::new();
    for config in &file.configs {
        let config_path = base.join(config);
        let stem = config_path
            .file_stem()
            .map(|s| s.to_string_lossy().to_string())
            .unwrap_or_default();
        for &seed in &file.seeds {
            let mut overrides: Vec<String> = match file.learning {
                Learning::Defaults => Vec::new(),
                Learning::Paper => PAPER_LEARN_OVERRIDES
                    .iter()
                    .map(|s| s.to_string())
                    .collect(),
                Learning::Paper256 => PAPER_256_LEARN_OVERRIDES
                    .iter()
                    .map(|s| s.to_string())
                    .collect(),
            };
            overrides.extend(file.set.iter().cloned());
            overrides.extend(extra.iter().cloned());
            overrides.push(format!("seed={seed}"));
            let config = Config::load(&config_path, &overrides)?;
            let name = format!("{stem}-s{seed}");
            if runs.iter().any(|r: &RunSpec| r.name == name) {
                return Err(invalid(format!("run {name} appears twice")));
            }
            runs.push(RunSpec {
                dir: dir.join(&name),
                name,
                config_path: config_path.clone(),
                seed,
                overrides,
                config,
            });
        }
    }
    Ok(Experiment {
        name: file.name,
        runs,
        dir,
    })
}

/// Where a run stands, read from its folder.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RunState {
    /// No usable folder: start it.
    Fresh,
    /// Interrupted after this common checkpoint step: resume.
    Resumable(u64),
    /// Every process wrote its summary.
    Finished,
}

/// The summaries a finished deployment leaves (written atomically, at its very end).
fn summary_files(n_agents: usize) -> Vec<String> {
    Role::all(n_agents)
        .iter()
        .map(|r| format!("{}_summary.toml", r.node_name()))
        .collect()
}

fn summaries_written(dir: &Path, n_agents: usize) -> bool {
    summary_files(n_agents).iter().all(|f| dir.join(f).exists())
}

/// Whether the run folder `dir` holds a finished deployment (every process wrote its
/// summary), read from the folder alone.
pub fn is_finished(dir: &Path) -> bool {
    Config::load(&dir.join(CONFIG_FILE), &[]).is_ok_and(|c| summaries_written(dir, c.n_agents))
}

/// The folder of every finished run in the experiment's folder, sorted: its own runs
/// (refusing, as [`state`] does, a folder that holds another config) and any other run
/// folder there that holds a finished deployment, a run of another experiment file of
/// the same name (seeds added to a setting, such as `figure4-mw6-seeds45.toml`).
pub fn finished_runs(exp: &Experiment) -> Result<Vec<PathBuf>, ProcessError> {
    let mut dirs = Vec::new();
    for run in &exp.runs {
        if state(run)? == RunState::Finished {
            dirs.push(run.dir.clone());
        }
    }
    if let Ok(entries) = std::fs::read_dir(&exp.dir) {
        for dir in entries.flatten().map(|e| e.path()) {
            if !dirs.contains(&dir) && is_finished(&dir) {
                dirs.push(dir);
            }
        }
    }
    dirs.sort();
    Ok(dirs)
}

/// Reads a run's state; refuses a folder that holds another config (the experiment
/// file changed under it), naming the first key that differs.
pub fn state(run: &RunSpec) -> Result<RunState, ProcessError> {
    let recorded = run.dir.join(CONFIG_FILE);
    if !recorded.exists() {
        return Ok(RunState::Fresh);
    }
    let have = Config::load(&recorded, &[])?;
    if have != run.config {
        return Err(ProcessError::Config(ConfigError::Invalid(format!(
            "{} holds a run of another config than the experiment's ({}); move it away or rename the experiment",
            run.dir.display(),
            first_difference(&have.to_toml(), &run.config.to_toml())
        ))));
    }
    if summaries_written(&run.dir, have.n_agents) {
        return Ok(RunState::Finished);
    }
    Ok(match crate::prepare::resume_step(&run.dir) {
        Ok(step) => RunState::Resumable(step),
        Err(_) => RunState::Fresh,
    })
}

fn first_difference(a: &str, b: &str) -> String {
    a.lines()
        .zip(b.lines())
        .find(|(x, y)| x != y)
        .map(|(x, y)| format!("{x:?} there, {y:?} here"))
        .unwrap_or_else(|| "different sections".into())
}

/// Environment steps a run has done, from agent 0's metrics (the last row's
/// `env_steps`); the whole run once it is finished.
pub fn env_steps_done(run: &RunSpec, state: &RunState) -> u64 {
    if *state == RunState::Finished {
        return run.env_steps();
    }
    let file = run.dir.join("metrics-agent-0.csv");
    let partial = run.dir.join("metrics-agent-0.csv.partial");
    let Some(Ok((header, rows))) = [file, partial]
        .iter()
        .find(|p| p.exists())
        .map(|p| protocol::tables::read_csv(p))
    else {
        return 0;
    };
    let Some(col) = header.iter().position(|c| c == "env_steps") else {
        return 0;
    };
    rows.iter()
        .rev()
        .find_map(|r| r.get(col)?.parse::<u64>().ok())
        .unwrap_or(0)
        .min(run.env_steps())
}

/// The `deploy.sh` arguments that start or resume a run.
pub fn deploy_args(run: &RunSpec, state: &RunState) -> Vec<String> {
    match state {
        RunState::Resumable(_) => vec!["--resume".into(), run.dir.display().to_string()],
        _ => {
            let mut args = vec![
                run.config_path.display().to_string(),
                "--out".into(),
                run.dir.display().to_string(),
            ];
            for o in &run.overrides {
                args.push("--set".into());
                args.push(o.clone());
            }
            args
        }
    }
}

/// One progress line for the whole experiment.
pub fn progress_line(
    name: &str,
    done: usize,
    running: usize,
    total_runs: usize,
    steps_done: u64,
    steps_total: u64,
    rate: f64,
) -> String {
    let left = if rate > 0.0 {
        format!(
            "about {} left",
            human_duration((steps_total - steps_done.min(steps_total)) as f64 / rate)
        )
    } else {
        "time left unknown".into()
    };
    format!(
        "experiment {name}: {done}/{total_runs} runs done, {running} running, {:.2}M/{:.2}M env steps, {:.0} env steps/s, {left}",
        steps_done as f64 / 1e6,
        steps_total as f64 / 1e6,
        rate
    )
}

pub fn human_duration(seconds: f64) -> String {
    let s = seconds.max(0.0).round() as u64;
    match s {
        0..=99 => format!("{s} s"),
        100..=5999 => format!("{} min", s.div_ceil(60)),
        _ => format!("{:.1} h", s as f64 / 3600.0),
    }
}

/// `submit.sh`: submits every job array of `scripts`, then, where `then` is given, that
/// shell command as one more job that starts once every array task finished.
pub fn submit_script(exp: &Experiment, scripts: &[PathBuf], then: Option<&str>) -> String {
    let mut out = format!(
        "#!/usr/bin/env bash\n\
         # Submits every job array of experiment {name}{after}.\n\
         set -euo pipefail\n\
         ids=()\n",
        name = exp.name,
        after = if then.is_some() {
            ", then one job once all finished"
        } else {
            ""
        }
    );
    for script in scripts {
        out += &format!("ids+=($(sbatch --parsable '{}'))\n", script.display());
    }
    if let Some(then) = then {
        out += &format!(
            "deps=$(IFS=:; echo \"${{ids[*]}}\")\n\
             sbatch --dependency=afterok:$deps --job-name=pdc-{name}-after --output='{dir}/slurm-after-%j.out' --wrap \"{then}\"\n",
            name = exp.name,
            dir = exp.dir.display(),
        );
    } else {
        out += "echo \"submitted: ${ids[*]}\"\n";
    }
    out
}

/// Slurm: one job-array script per distinct (CPUs, time limit); each array task runs
/// one run through this same runner (`--task I`), which resumes it where a preempted or
/// requeued task left it.
pub fn slurm_scripts(
    exp: &Experiment,
    experiment_file: &Path,
    root: &Path,
    runs_root: &Path,
    extra: &[String],
) -> Vec<(String, String)> {
    use std::collections::BTreeMap;
    let mut groups: BTreeMap<(usize, u64), Vec<usize>> = BTreeMap::new();
    for (i, run) in exp.runs.iter().enumerate() {
        let cpus = run.config.n_agents + 2;
        groups
            .entry((cpus, time_limit_minutes(run)))
            .or_default()
            .push(i);
    }
    let sets: String = extra
        .iter()
        .map(|s| format!(" --set '{s}'"))
        .collect::<String>();
    groups
        .into_iter()
        .map(|((cpus, minutes), tasks)| {
            let name = format!("slurm-{cpus}cpu.sh");
            let array = tasks
                .iter()
                .map(|t| t.to_string())
                .collect::<Vec<_>>()
                .join(",");
            let body = format!(
                "#!/usr/bin/env bash\n\
                 # Experiment {exp_name}: runs {array} of {file}, one array task each.\n\
                 # Submit with: sbatch {script}\n\
                 #SBATCH --job-name=pdc-{exp_name}\n\
                 #SBATCH --array={array}\n\
                 #SBATCH --cpus-per-task={cpus}\n\
                 #SBATCH --ntasks=1\n\
                 #SBATCH --time={hh:02}:{mm:02}:00\n\
                 #SBATCH --requeue\n\
                 #SBATCH --signal=B:TERM@120\n\
                 #SBATCH --output={dir}/slurm-%A_%a.out\n\
                 set -euo pipefail\n\
                 cd {root}\n\
                 export PDC_RUNS_ROOT={runs_root}\n\
                 # The runner resumes the task's run from its checkpoints when it was\n\
                 # preempted or requeued; a finished run is skipped.\n\
                 exec launch/experiment.sh {file} --task \"$SLURM_ARRAY_TASK_ID\"{sets}\n",
                exp_name = exp.name,
                file = experiment_file.display(),
                script = exp.dir.join(&name).display(),
                hh = minutes / 60,
                mm = minutes % 60,
                dir = exp.dir.display(),
                root = root.display(),
                runs_root = runs_root.display(),
            );
            (name, body)
        })
        .collect()
}

/// A task's time limit: its environment steps at a conservative rate for its
/// environment on N + 2 cores (a third of what this project measures on 2 cores), plus
/// a quarter of an hour; at least an hour.
pub fn time_limit_minutes(run: &RunSpec) -> u64 {
    use protocol::EnvKind;
    let n = run.config.n_agents as f64;
    let per_agent_rate = match run.config.env {
        EnvKind::Multiwalker => 5_000.0 * 3.0,
        _ => 8_000.0 * 3.0,
    } / 3.0;
    let rate = per_agent_rate * 3.0 / n; // the agents' updates dominate: N of them
    let minutes = run.env_steps() as f64 / rate / 60.0 + 15.0;
    (minutes.ceil() as u64).max(60)
}

#[cfg(test)]
mod tests;
