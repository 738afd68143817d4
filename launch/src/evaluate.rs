//! Evaluation of a trained run: its agents, loaded from one checkpoint, act with the
//! mean action over the same network model in a deployment of their own (the run
//! folder `RUN/eval-STEP/`, `[evaluate]` in its config). This module prepares that
//! folder and turns what its processes wrote into `eval.csv` (one row per episode) and
//! `trace.csv` (instance 0's first episode, one row per step and agent).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use protocol::config::EvaluateConfig;
use protocol::runtime::{atomic_write, ProcessError, RunDir, CONFIG_FILE};
use protocol::tables::{csv_bytes, read_csv, CsvRecord};
use protocol::ConfigError;

/// Writes the evaluation folder of `run_dir` at `checkpoint` (default: the last step at
/// which every process checkpointed): the trained config with `[evaluate]`, enough
/// steps for `episodes` episodes, and `seed` if given. Returns the folder.
pub fn prepare(
    run_dir: &Path,
    episodes: u64,
    checkpoint: Option<u64>,
    seed: Option<u64>,
    out: Option<&Path>,
) -> Result<PathBuf, ProcessError> {
    let run = RunDir::open(run_dir)?;
    let mut cfg = run.config.clone();
    if cfg.evaluate.is_some() {
        return Err(ConfigError::Invalid(format!(
            "{} is itself an evaluation; give the trained run's folder",
            run_dir.display()
        ))
        .into());
    }
    let step = match checkpoint {
        // Checked here, before any process starts: a missing checkpoint is an argument
        // error, not something each agent finds out on its own.
        Some(s) => {
            let agents = (0..run.config.n_agents).map(|i| format!("agent-{i}"));
            if let Some(missing) = agents
                .into_iter()
                .find(|role| !protocol::runtime::checkpoint_steps(run_dir, role).contains(&s))
            {
                return Err(ConfigError::Invalid(format!(
                    "{}: no checkpoint of step {s} for {missing} (--checkpoint names a step every agent checkpointed; {} lists them)",
                    run_dir.display(),
                    run_dir.join("checkpoints").display()
                ))
                .into());
            }
            s
        }
        None => crate::prepare::resume_step(run_dir).map_err(|_| {
            ConfigError::Invalid(format!(
                "{}: no checkpoint of every process to evaluate",
                run_dir.display()
            ))
        })?,
    };
    let abs = std::fs::canonicalize(run_dir).map_err(|e| ProcessError::read(run_dir, e))?;
    let per_instance = episodes.div_ceil(cfg.n_envs as u64);
    cfg.steps = per_instance * cfg.episode_steps() as u64;
    if let Some(s) = seed {
        cfg.seed = s;
    }
    cfg.evaluate = Some(EvaluateConfig {
        run_dir: abs,
        checkpoint: step,
        episodes,
    });
    cfg.validate()?;
    let out = out
        .map(Path::to_path_buf)
        .unwrap_or_else(|| run_dir.join(format!("eval-{step}")));
    std::fs::create_dir_all(out.join("logs")).map_err(|e| ProcessError::write(&out, e))?;
    atomic_write(&out.join(CONFIG_FILE), cfg.to_toml().as_bytes())?;
    Ok(out)
}

/// A CSV file read: its header and rows, and where it came from (for errors).
struct Table {
    path: PathBuf,
    header: CsvRecord,
    rows: Vec<CsvRecord>,
}

impl Table {
    fn read(path: PathBuf) -> Result<Self, ProcessError> {
        let (header, rows) = read_csv(&path)?;
        Ok(Self { path, header, rows })
    }

    /// The index of column `name`; a file without it is malformed.
    fn col(&self, name: &str) -> Result<usize, ProcessError> {
        self.header.iter().position(|h| h == name).ok_or_else(|| {
            ProcessError::Protocol(format!("{}: no column {name}", self.path.display()))
        })
    }

    /// The indices of `names`, in order.
    fn cols<const K: usize>(&self, names: [&str; K]) -> Result<[usize; K], ProcessError> {
        let mut out = [0; K];
        for (o, name) in out.iter_mut().zip(names) {
            *o = self.col(name)?;
        }
        Ok(out)
    }
}

/// Field `i` of `row`, empty where an interrupted write left the row short.
fn field(row: &CsvRecord, i: usize) -> &str {
    row.get(i).unwrap_or("")
}

fn write_table<S: AsRef<str>, R: serde::Serialize>(
    path: &Path,
    header: &[S],
    rows: impl IntoIterator<Item = R>,
) -> Result<(), ProcessError> {
    let bytes = csv_bytes(header, rows).map_err(|e| ProcessError::write(path, e.into()))?;
    atomic_write(path, &bytes)
}

/// Writes `eval.csv` and `trace.csv` of a finished evaluation folder. Returns the
/// number of episodes reported and the mean of their returns.
pub fn report(dir: &Path) -> Result<(usize, f64), ProcessError> {
    let run = RunDir::open(dir)?;
    let cfg = &run.config;
    let Some(ev) = &cfg.evaluate else {
        return Err(
            ConfigError::Invalid(format!("{}: not an evaluation folder", dir.display())).into(),
        );
    };
    let reported = write_episodes(dir, cfg.n_agents, cfg.n_envs, ev.episodes)?;
    write_trace(dir, cfg.n_agents)?;
    Ok(reported)
}

/// `eval.csv`: the world's episodes (control return, length, how it ended,
/// displacement, fallen) with the agents' penalty-included returns, averaged over the
/// `n` agents; the first `episodes` in the order the instances finished them. Returns
/// their number and mean return.
fn write_episodes(
    dir: &Path,
    n: usize,
    n_envs: usize,
    episodes: u64,
) -> Result<(usize, f64), ProcessError> {
    let per_instance = episodes.div_ceil(n_envs as u64);
    let world = Table::read(dir.join("episodes.csv"))?;
    let [w_env, w_ep, w_len, w_ret, w_term, w_disp, w_fallen] = world.cols([
        "env",
        "episode",
        "length",
        "return",
        "terminated",
        "displacement",
        "fallen",
    ])?;
    let mut learned: BTreeMap<(String, String), (f64, usize)> = BTreeMap::new();
    for i in 0..n {
        let t = Table::read(dir.join(format!("episodes-agent-{i}.csv")))?;
        let [e, k, r] = t.cols(["env", "episode", "return"])?;
        for row in &t.rows {
            let v: f64 = field(row, r).parse().unwrap_or(f64::NAN);
            let entry = learned
                .entry((field(row, e).to_string(), field(row, k).to_string()))
                .or_insert((0.0, 0));
            entry.0 += v;
            entry.1 += 1;
        }
    }
    let mut rows: Vec<(u64, usize, &CsvRecord)> = world
        .rows
        .iter()
        .filter_map(|r| {
            Some((
                field(r, w_ep).parse::<u64>().ok()?,
                field(r, w_env).parse::<usize>().ok()?,
                r,
            ))
        })
        .filter(|(ep, _, _)| *ep < per_instance)
        .collect();
    rows.sort_by_key(|(ep, env, _)| (*ep, *env));
    rows.truncate(episodes as usize);
    let mut sum = 0.0;
    let mut eval = Vec::with_capacity(rows.len());
    for (i, (ep, env, r)) in rows.iter().enumerate() {
        let ret = learned
            .get(&(env.to_string(), ep.to_string()))
            .filter(|(_, k)| *k == n)
            .map(|(s, k)| s / *k as f64)
            .unwrap_or(f64::NAN);
        sum += ret;
        let length: u32 = field(r, w_len).parse().unwrap_or(0);
        let ended = match field(r, w_term) {
            "1" => "terminated",
            _ => "time_limit",
        };
        eval.push((
            i,
            env,
            ep,
            length,
            ret,
            field(r, w_ret),
            ended,
            field(r, w_disp),
            field(r, w_fallen),
        ));
    }
    write_table(
        &dir.join("eval.csv"),
        &[
            "episode",
            "env",
            "env_episode",
            "length",
            "return",
            "control_return",
            "ended",
            "displacement",
            "fallen",
        ],
        eval,
    )?;

    let mean = if rows.is_empty() {
        f64::NAN
    } else {
        sum / rows.len() as f64
    };
    Ok((rows.len(), mean))
}

/// `trace.csv`: instance 0's traced episode, one row per step and agent, joined on the
/// step (and agent) from the world's, the arbiter's and each agent's trace.
fn write_trace(dir: &Path, n: usize) -> Result<(), ProcessError> {
    let world_trace = Table::read(dir.join("trace-world.csv"))?;
    let w_step = world_trace.col("step")?;
    let by_step: BTreeMap<&str, &CsvRecord> = world_trace
        .rows
        .iter()
        .map(|r| (field(r, w_step), r))
        .collect();
    let package = world_trace.col("package_x").ok();
    let arbiter = Table::read(dir.join("trace-arbiter.csv"))?;
    let [a_step, a_agent, a_slot] = arbiter.cols(["step", "agent", "slot"])?;
    let slots: BTreeMap<(&str, &str), &str> = arbiter
        .rows
        .iter()
        .map(|r| ((field(r, a_step), field(r, a_agent)), field(r, a_slot)))
        .collect();
    let agent_traces = (0..n)
        .map(|i| Table::read(dir.join(format!("trace-agent-{i}.csv"))))
        .collect::<Result<Vec<_>, _>>()?;
    let mut agent_rows: Vec<(u64, usize, [&str; 5])> = Vec::new();
    for (i, t) in agent_traces.iter().enumerate() {
        let [step, a_p, level, heard, x, y] =
            t.cols(["step", "a_p", "level", "heard", "x", "y"])?;
        for r in &t.rows {
            let values = [a_p, level, heard, x, y].map(|c| field(r, c));
            agent_rows.push((field(r, step).parse().unwrap_or(0), i, values));
        }
    }
    agent_rows.sort_by_key(|(s, i, _)| (*s, *i));
    let mut trace = Vec::with_capacity(agent_rows.len());
    for (step, i, [a_p, level, heard, x, y]) in &agent_rows {
        let s = step.to_string();
        let slot = slots
            .get(&(s.as_str(), i.to_string().as_str()))
            .copied()
            .unwrap_or("");
        let w = by_step.get(s.as_str());
        let pick = |c: Option<usize>| w.and_then(|w| c.map(|c| field(w, c))).unwrap_or("");
        let hull = world_trace
            .header
            .iter()
            .position(|h| h == format!("hull_x{i}"));
        trace.push((
            step,
            i,
            *a_p,
            *level,
            slot,
            *heard,
            *x,
            *y,
            pick(package),
            pick(hull),
        ));
    }
    write_table(
        &dir.join("trace.csv"),
        &[
            "step",
            "agent",
            "a_p",
            "level",
            "slot",
            "heard",
            "x",
            "y",
            "package_x",
            "hull_x",
        ],
        trace,
    )?;
    Ok(())
}
