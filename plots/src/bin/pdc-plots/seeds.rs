//! Each run's curves as `pdc-plots figure4` draws them, written beside the figure
//! (`NAME-seeds.csv`: every update's value of every quantity; `NAME-runs.csv`: what each
//! run was and how far it got) and read back with `--keep`, so that a run whose folder
//! is lost (another machine, a runs root that did not survive) still draws from the
//! committed files, and a lost folder costs compute, never a result.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use launch::results::{self, Quantity, Series};
use protocol::Config;

use crate::figure4::{learner_label, RunFacts};
use crate::write_csv;

/// One run's curves: which run, whether it finished, what it was, and its series.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct RunCurves {
    pub setting: String,
    pub method: String,
    pub seed: u64,
    pub finished: bool,
    pub facts: Option<RunFacts>,
    pub series: BTreeMap<Quantity, Series>,
}

impl RunCurves {
    fn key(&self) -> (&str, &str, u64) {
        (&self.setting, &self.method, self.seed)
    }
}

const SEEDS_HEADER: [&str; 6] = [
    "setting",
    "method",
    "seed",
    "quantity",
    "env_steps",
    "value",
];
const RUNS_HEADER: [&str; 8] = [
    "setting",
    "method",
    "seed",
    "finished",
    "env_steps",
    "slots",
    "budget",
    "learner",
];

fn seeds_file(dir: &Path, name: &str) -> PathBuf {
    dir.join(format!("{name}-seeds.csv"))
}

fn runs_file(dir: &Path, name: &str) -> PathBuf {
    dir.join(format!("{name}-runs.csv"))
}

/// Every run folder of an experiment with metrics, in folder order.
pub(crate) fn from_run_folders(exp_dir: &Path) -> Result<Vec<RunCurves>, String> {
    let mut runs = Vec::new();
    for dirs in results::group_runs(exp_dir)
        .map_err(|e| e.to_string())?
        .into_values()
    {
        for dir in dirs {
            let name = dir.file_name().and_then(|n| n.to_str()).unwrap_or_default();
            let Some((setting, method, seed)) = results::parse_run_name(name) else {
                continue;
            };
            match results::read_run(&dir) {
                Ok(series) => runs.push(RunCurves {
                    setting,
                    method,
                    seed,
                    finished: launch::experiment::is_finished(&dir),
                    facts: run_facts(&dir),
                    series,
                }),
                Err(e) => eprintln!("pdc-plots: skipping {}: {e}", dir.display()),
            }
        }
    }
    Ok(runs)
}

fn run_facts(dir: &Path) -> Option<RunFacts> {
    let config = Config::load(&dir.join(protocol::runtime::CONFIG_FILE), &[]).ok()?;
    Some(RunFacts {
        slots: config.slots,
        budget: config.steps * config.n_envs as u64,
        learner: learner_label(&config.learn),
    })
}

/// Adds the runs of an earlier output (`KEEP/NAME-seeds.csv` and `KEEP/NAME-runs.csv`)
/// that `runs` lacks: a folder that is here wins over its kept copy, being at least as far
/// along.
pub(crate) fn keep_earlier(
    runs: &mut Vec<RunCurves>,
    keep: &Path,
    name: &str,
) -> Result<usize, String> {
    let earlier = read(keep, name)?;
    let before = runs.len();
    for run in earlier {
        if !runs.iter().any(|r| r.key() == run.key()) {
            runs.push(run);
        }
    }
    Ok(runs.len() - before)
}

/// Writes `NAME-seeds.csv` and `NAME-runs.csv` into `out`.
pub(crate) fn write(runs: &[RunCurves], out: &Path, name: &str) -> Result<(), String> {
    let mut sorted: Vec<&RunCurves> = runs.iter().collect();
    sorted.sort_by(|a, b| a.key().cmp(&b.key()));
    let rows = sorted.iter().flat_map(|r| {
        r.series.iter().flat_map(move |(q, s)| {
            s.iter().map(move |(x, y)| {
                (
                    &r.setting,
                    &r.method,
                    r.seed,
                    q.name(),
                    format!("{x:.0}"),
                    format!("{y:.4}"),
                )
            })
        })
    });
    write_csv(&seeds_file(out, name), &SEEDS_HEADER, rows)?;
    let rows = sorted.iter().map(|r| {
        let steps = r
            .series
            .get(&Quantity::Paper)
            .and_then(|s| s.last())
            .map_or(0.0, |p| p.0);
        let facts = r.facts.as_ref();
        (
            &r.setting,
            &r.method,
            r.seed,
            r.finished,
            format!("{steps:.0}"),
            facts.map(|f| f.slots.to_string()).unwrap_or_default(),
            facts.map(|f| f.budget.to_string()).unwrap_or_default(),
            facts.map(|f| f.learner.clone()).unwrap_or_default(),
        )
    });
    write_csv(&runs_file(out, name), &RUNS_HEADER, rows)
}

/// Reads what [`write`] wrote.
pub(crate) fn read(dir: &Path, name: &str) -> Result<Vec<RunCurves>, String> {
    let runs_path = runs_file(dir, name);
    let (header, rows) = protocol::tables::read_csv(&runs_path).map_err(|e| e.to_string())?;
    if header.iter().ne(RUNS_HEADER) {
        return Err(format!(
            "{}: not a runs file of pdc-plots figure4 (its header is not {})",
            runs_path.display(),
            RUNS_HEADER.join(",")
        ));
    }
    let bad = |path: &Path, line: usize, what: &str| {
        format!("{}: row {line}: a bad {what}", path.display())
    };
    let mut runs = Vec::new();
    for (i, r) in rows.iter().enumerate() {
        let field = |k: usize| r.get(k).unwrap_or_default();
        let seed = field(2)
            .parse()
            .map_err(|_| bad(&runs_path, i + 2, "seed"))?;
        let finished = field(3)
            .parse()
            .map_err(|_| bad(&runs_path, i + 2, "finished"))?;
        let facts = match (field(5).parse(), field(6).parse()) {
            (Ok(slots), Ok(budget)) => Some(RunFacts {
                slots,
                budget,
                learner: field(7).to_string(),
            }),
            _ => None,
        };
        runs.push(RunCurves {
            setting: field(0).to_string(),
            method: field(1).to_string(),
            seed,
            finished,
            facts,
            series: BTreeMap::new(),
        });
    }
    let seeds_path = seeds_file(dir, name);
    let (header, rows) = protocol::tables::read_csv(&seeds_path).map_err(|e| e.to_string())?;
    if header.iter().ne(SEEDS_HEADER) {
        return Err(format!(
            "{}: not a per-seed curves file of pdc-plots figure4 (its header is not {})",
            seeds_path.display(),
            SEEDS_HEADER.join(",")
        ));
    }
    for (i, r) in rows.iter().enumerate() {
        let field = |k: usize| r.get(k).unwrap_or_default();
        let line = i + 2;
        let seed: u64 = field(2)
            .parse()
            .map_err(|_| bad(&seeds_path, line, "seed"))?;
        let quantity =
            Quantity::from_name(field(3)).ok_or_else(|| bad(&seeds_path, line, "quantity"))?;
        let x: f64 = field(4)
            .parse()
            .map_err(|_| bad(&seeds_path, line, "env_steps"))?;
        let y: f64 = field(5)
            .parse()
            .map_err(|_| bad(&seeds_path, line, "value"))?;
        let run = runs
            .iter_mut()
            .find(|run| run.key() == (field(0), field(1), seed))
            .ok_or_else(|| {
                format!(
                    "{}: row {line}: {} {} seed {seed} is not in {}",
                    seeds_path.display(),
                    field(0),
                    field(1),
                    runs_path.display()
                )
            })?;
        run.series.entry(quantity).or_default().push((x, y));
    }
    Ok(runs)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(method: &str, seed: u64, finished: bool, last: f64) -> RunCurves {
        let series = Quantity::ALL
            .into_iter()
            .map(|q| (q, vec![(1400.0, -1.5), (2800.0, last)]))
            .collect();
        RunCurves {
            setting: "multiwalker-6".into(),
            method: method.into(),
            seed,
            finished,
            facts: Some(RunFacts {
                slots: 2,
                budget: 10_000_000,
                learner: "this project's learning (fused engine)".into(),
            }),
            series,
        }
    }

    #[test]
    fn written_curves_read_back_and_fill_in_only_the_missing_runs() {
        let dir = std::env::temp_dir().join(format!("pdc-seeds-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let written = vec![
            run("priority", 1, true, 40.25),
            run("roundrobin", 1, false, 7.5),
        ];
        write(&written, &dir, "f4").unwrap();
        assert_eq!(read(&dir, "f4").unwrap(), written);

        // A folder of seed 1's priority run is here again, further along: it stays; the
        // round-robin run of seed 1 comes from the kept files.
        let mut here = vec![
            run("priority", 1, true, 99.0),
            run("priority", 2, false, 1.0),
        ];
        assert_eq!(keep_earlier(&mut here, &dir, "f4").unwrap(), 1);
        assert_eq!(here.len(), 3);
        assert_eq!(here[0].series[&Quantity::Paper][1].1, 99.0);
        assert_eq!(here[2], written[1]);

        // A file of another shape is refused with its name.
        std::fs::write(dir.join("bad-runs.csv"), "setting,method\n").unwrap();
        let e = read(&dir, "bad").unwrap_err();
        assert!(
            e.contains("bad-runs.csv") && e.contains("not a runs file"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
