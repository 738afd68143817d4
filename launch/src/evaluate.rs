//! Evaluation of a trained run: its agents, loaded from one checkpoint, act with the
//! mean action over the same network model in a deployment of their own (the run
//! folder `RUN/eval-STEP/`, `[evaluate]` in its config). This module prepares that
//! folder and turns what its processes wrote into `eval.csv` (one row per episode) and
//! `trace.csv` (instance 0's first episode, one row per step and agent).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use protocol::config::EvaluateConfig;
use protocol::runtime::{atomic_write, ProcessError, RunDir, CONFIG_FILE};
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

type Table = (Vec<String>, Vec<Vec<String>>);

fn read(path: &Path) -> Result<Table, ProcessError> {
    let mut r = csv::Reader::from_path(path)
        .map_err(|e| ProcessError::read(path, std::io::Error::other(e.to_string())))?;
    let header = r
        .headers()
        .map_err(|e| ProcessError::read(path, std::io::Error::other(e.to_string())))?
        .iter()
        .map(str::to_string)
        .collect();
    let rows = r
        .records()
        .map(|rec| rec.map(|r| r.iter().map(str::to_string).collect()))
        .collect::<Result<_, _>>()
        .map_err(|e| ProcessError::read(path, std::io::Error::other(e.to_string())))?;
    Ok((header, rows))
}

fn col(t: &Table, name: &str, path: &Path) -> Result<usize, ProcessError> {
    t.0.iter()
        .position(|h| h == name)
        .ok_or_else(|| ProcessError::Protocol(format!("{}: no column {name}", path.display())))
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
    let n = cfg.n_agents;
    let per_instance = ev.episodes.div_ceil(cfg.n_envs as u64);

    // Episodes: the world's (control return, length, how it ended, displacement,
    // fallen) with the agents' penalty-included returns, averaged over agents.
    let world_path = dir.join("episodes.csv");
    let world = read(&world_path)?;
    let [w_env, w_ep, w_len, w_ret, w_term, w_disp, w_fallen] = [
        "env",
        "episode",
        "length",
        "return",
        "terminated",
        "displacement",
        "fallen",
    ]
    .map(|c| col(&world, c, &world_path));
    let (w_env, w_ep, w_len, w_ret, w_term, w_disp, w_fallen) =
        (w_env?, w_ep?, w_len?, w_ret?, w_term?, w_disp?, w_fallen?);
    let mut learned: BTreeMap<(String, String), (f64, usize)> = BTreeMap::new();
    for i in 0..n {
        let path = dir.join(format!("episodes-agent-{i}.csv"));
        let t = read(&path)?;
        let (e, k, r) = (
            col(&t, "env", &path)?,
            col(&t, "episode", &path)?,
            col(&t, "return", &path)?,
        );
        for row in &t.1 {
            let v: f64 = row[r].parse().unwrap_or(f64::NAN);
            let entry = learned
                .entry((row[e].clone(), row[k].clone()))
                .or_insert((0.0, 0));
            entry.0 += v;
            entry.1 += 1;
        }
    }
    let mut rows: Vec<(u64, usize, &Vec<String>)> = world
        .1
        .iter()
        .filter_map(|r| {
            Some((
                r[w_ep].parse::<u64>().ok()?,
                r[w_env].parse::<usize>().ok()?,
                r,
            ))
        })
        .filter(|(ep, _, _)| *ep < per_instance)
        .collect();
    rows.sort_by_key(|(ep, env, _)| (*ep, *env));
    rows.truncate(ev.episodes as usize);
    let mut eval = String::from(
        "episode,env,env_episode,length,return,control_return,ended,displacement,fallen\n",
    );
    let mut sum = 0.0;
    for (i, (ep, env, r)) in rows.iter().enumerate() {
        let ret = learned
            .get(&(env.to_string(), ep.to_string()))
            .filter(|(_, k)| *k == n)
            .map(|(s, k)| s / *k as f64)
            .unwrap_or(f64::NAN);
        sum += ret;
        let length: u32 = r[w_len].parse().unwrap_or(0);
        let ended = if r[w_term] == "1" {
            "terminated"
        } else {
            "time_limit"
        };
        eval.push_str(&format!(
            "{i},{env},{ep},{length},{ret:.6},{},{ended},{},{}\n",
            r[w_ret], r[w_disp], r[w_fallen]
        ));
    }
    atomic_write(&dir.join("eval.csv"), eval.as_bytes())?;

    // Trace: one row per step and agent, joined on the step (and agent).
    let wt_path = dir.join("trace-world.csv");
    let world_trace = read(&wt_path)?;
    let by_step: BTreeMap<&str, &Vec<String>> =
        world_trace.1.iter().map(|r| (r[0].as_str(), r)).collect();
    let package = col(&world_trace, "package_x", &wt_path).ok();
    let at_path = dir.join("trace-arbiter.csv");
    let arbiter = read(&at_path)?;
    let (a_step, a_agent, a_slot) = (
        col(&arbiter, "step", &at_path)?,
        col(&arbiter, "agent", &at_path)?,
        col(&arbiter, "slot", &at_path)?,
    );
    let slots: BTreeMap<(&str, &str), &str> = arbiter
        .1
        .iter()
        .map(|r| {
            (
                (r[a_step].as_str(), r[a_agent].as_str()),
                r[a_slot].as_str(),
            )
        })
        .collect();
    let mut trace = String::from("step,agent,a_p,level,slot,heard,x,y,package_x,hull_x\n");
    let mut agent_rows: Vec<(u64, usize, Vec<String>)> = Vec::new();
    for i in 0..n {
        let path = dir.join(format!("trace-agent-{i}.csv"));
        let t = read(&path)?;
        for r in t.1 {
            agent_rows.push((r[0].parse().unwrap_or(0), i, r));
        }
    }
    agent_rows.sort_by_key(|(s, i, _)| (*s, *i));
    for (step, i, r) in &agent_rows {
        let s = step.to_string();
        let slot = slots
            .get(&(s.as_str(), i.to_string().as_str()))
            .copied()
            .unwrap_or("");
        let w = by_step.get(s.as_str());
        let pick = |c: Option<usize>| w.and_then(|w| c.map(|c| w[c].clone())).unwrap_or_default();
        let hull = world_trace
            .0
            .iter()
            .position(|h| *h == format!("hull_x{i}"));
        // step,a_p,level,heard,x,y from the agent.
        trace.push_str(&format!(
            "{step},{i},{},{},{slot},{},{},{},{},{}\n",
            r[1],
            r[2],
            r[3],
            r[4],
            r[5],
            pick(package),
            pick(hull)
        ));
    }
    atomic_write(&dir.join("trace.csv"), trace.as_bytes())?;
    let mean = if rows.is_empty() {
        f64::NAN
    } else {
        sum / rows.len() as f64
    };
    Ok((rows.len(), mean))
}
