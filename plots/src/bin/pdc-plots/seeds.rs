//! Each run's curves as `pdc-plots figure4` draws them, written beside the figure
//! (`NAME-seeds.csv`: every quantity at most [`KEPT_POINTS`] times per run; `NAME-runs.csv`:
//! what each run was and how far it got) and read back with `--keep`, so that a run whose folder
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
    /// How far the run got: its last update's env steps. Carried, not read off the
    /// series, because a kept copy's last point is the mean of its last thinned group.
    pub env_steps: f64,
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

/// The most points per run and quantity `NAME-seeds.csv` holds: four times the figure's
/// 50 bins, so that a redrawn figure matches one drawn from the folders to well within a
/// line's width, while the 24 runs of Figure 4 at 10 M (7 142 updates each) stay under a
/// megabyte instead of 14.
pub(crate) const KEPT_POINTS: usize = 200;

/// A series of at most `max` points: consecutive runs of `ceil(len / max)` updates
/// averaged, in env steps and in value (so the curve keeps its extent and its mean).
fn thin(series: &Series, max: usize) -> Series {
    if series.len() <= max || max == 0 {
        return series.clone();
    }
    let group = series.len().div_ceil(max);
    series
        .chunks(group)
        .map(|c| {
            let n = c.len() as f64;
            (
                c.iter().map(|p| p.0).sum::<f64>() / n,
                c.iter().map(|p| p.1).sum::<f64>() / n,
            )
        })
        .collect()
}

/// Refuses a file whose header is not `expected`, naming the file and what it should be.
fn check_header(
    path: &Path,
    header: &protocol::tables::CsvRecord,
    expected: &[&str],
    what: &str,
) -> Result<(), String> {
    if header.iter().ne(expected.iter().copied()) {
        return Err(format!(
            "{}: not {what} of pdc-plots figure4 (its header is not {})",
            path.display(),
            expected.join(",")
        ));
    }
    Ok(())
}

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
                    env_steps: last_env_steps(&series),
                    facts: run_facts(&dir),
                    series,
                }),
                Err(e) => eprintln!("pdc-plots: skipping {}: {e}", dir.display()),
            }
        }
    }
    Ok(runs)
}

/// The env steps of a run's last update (of its paper's-quantity series; 0 if none).
fn last_env_steps(series: &BTreeMap<Quantity, Series>) -> f64 {
    series
        .get(&Quantity::Paper)
        .and_then(|s| s.last())
        .map_or(0.0, |p| p.0)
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

/// Writes `NAME-seeds.csv` (each series thinned to [`KEPT_POINTS`]) and `NAME-runs.csv`
/// into `out`.
pub(crate) fn write(runs: &[RunCurves], out: &Path, name: &str) -> Result<(), String> {
    let mut sorted: Vec<&RunCurves> = runs.iter().collect();
    sorted.sort_by(|a, b| a.key().cmp(&b.key()));
    let rows = sorted.iter().flat_map(|r| {
        r.series.iter().flat_map(move |(q, s)| {
            thin(s, KEPT_POINTS).into_iter().map(move |(x, y)| {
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
        let facts = r.facts.as_ref();
        (
            &r.setting,
            &r.method,
            r.seed,
            r.finished,
            format!("{:.0}", r.env_steps),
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
    check_header(&runs_path, &header, &RUNS_HEADER, "a runs file")?;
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
        let env_steps = field(4)
            .parse()
            .map_err(|_| bad(&runs_path, i + 2, "env_steps"))?;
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
            env_steps,
            facts,
            series: BTreeMap::new(),
        });
    }
    let seeds_path = seeds_file(dir, name);
    let (header, rows) = protocol::tables::read_csv(&seeds_path).map_err(|e| e.to_string())?;
    check_header(
        &seeds_path,
        &header,
        &SEEDS_HEADER,
        "a per-seed curves file",
    )?;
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
            env_steps: 2800.0,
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

    /// A kept run says how far it got as its folder did, though its thinned series ends
    /// on the mean of its last group (a 10 M run read back at 9 989 700, not 9 998 800).
    #[test]
    fn a_kept_run_is_as_far_along_as_its_folder_said() {
        let dir = std::env::temp_dir().join(format!("pdc-seeds-far-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let mut long = run("priority", 1, true, 0.0);
        for s in long.series.values_mut() {
            *s = (1..=7142).map(|i| (i as f64 * 1400.0, 1.0)).collect();
        }
        long.env_steps = last_env_steps(&long.series);
        assert_eq!(long.env_steps, 9_998_800.0);
        write(std::slice::from_ref(&long), &dir, "far").unwrap();
        let kept = read(&dir, "far").unwrap();
        assert_eq!(kept[0].env_steps, 9_998_800.0);
        assert!(kept[0].series[&Quantity::Paper].last().unwrap().0 < 9_998_800.0);
        // Written again from the kept copy, it still says so.
        let again = dir.join("again");
        std::fs::create_dir_all(&again).unwrap();
        write(&kept, &again, "far").unwrap();
        assert_eq!(read(&again, "far").unwrap()[0].env_steps, 9_998_800.0);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn thinning_averages_consecutive_updates_and_keeps_short_series() {
        let short: Series = (1..=3).map(|i| (i as f64, i as f64)).collect();
        assert_eq!(thin(&short, 3), short);
        // 7 updates into at most 3 points: groups of 3, 3 and 1.
        let long: Series = (1..=7).map(|i| (i as f64 * 100.0, i as f64)).collect();
        assert_eq!(
            thin(&long, 3),
            vec![(200.0, 2.0), (500.0, 5.0), (700.0, 7.0)]
        );
        // A 10 M run's 7 142 updates come to at most KEPT_POINTS, the mean kept.
        let run: Series = (1..=7142)
            .map(|i| (i as f64 * 1400.0, (i % 10) as f64))
            .collect();
        let kept = thin(&run, KEPT_POINTS);
        // Groups of ceil(7142 / 200) = 36: 198 whole ones and the last 14 updates.
        assert_eq!(kept.len(), 199);
        assert_eq!(kept[0].0, 18.5 * 1400.0);
        assert!((kept[0].1 - 156.0 / 36.0).abs() < 1e-12, "{:?}", kept[0]);
        assert_eq!(kept.last().unwrap().0, 7135.5 * 1400.0);
    }
}
