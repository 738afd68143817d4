//! `pdc-plots finals`: each run's finals and the same-seed differences with their
//! interval.

use std::path::Path;

use launch::results::{self, RunFinals};

use crate::write_csv;

/// Each run folder's finals, then those runs of an earlier finals.csv (`keep`) that have
/// no folder here (lost with another machine, or run in another stretch of work).
pub(crate) fn with_kept(
    mut rows: Vec<RunFinals>,
    keep: Option<&Path>,
) -> Result<Vec<RunFinals>, String> {
    if let Some(keep) = keep {
        for f in results::read_finals(keep).map_err(|e| e.to_string())? {
            let here = rows
                .iter()
                .any(|r| (&r.setting, &r.method, r.seed) == (&f.setting, &f.method, f.seed));
            if !here {
                rows.push(f);
            }
        }
    }
    Ok(rows)
}

pub(crate) fn finals(
    exp_dir: &Path,
    out: &Path,
    keep: Option<&Path>,
    finished_only: bool,
    (first, second): (&str, &str),
) -> Result<(), String> {
    std::fs::create_dir_all(out).map_err(|e| format!("{}: {e}", out.display()))?;
    let mut rows = Vec::new();
    for dirs in results::group_runs(exp_dir)
        .map_err(|e| e.to_string())?
        .values()
    {
        for dir in dirs {
            match results::run_finals(dir, 0.1) {
                Ok(f) => rows.push(f),
                Err(e) => eprintln!("pdc-plots finals: skipping {e}"),
            }
        }
    }
    let mut rows = with_kept(rows, keep)?;
    if finished_only {
        rows.retain(RunFinals::finished);
    }
    rows.sort_by(|a, b| (&a.setting, a.seed, &a.method).cmp(&(&b.setting, b.seed, &b.method)));
    let paired = results::paired_by(&rows, first, second);
    write_csv(
        &out.join("finals.csv"),
        &results::FINALS_HEADER,
        rows.iter().map(results::finals_record),
    )?;
    let header = results::paired_header(first, second);
    let header: Vec<&str> = header.iter().map(String::as_str).collect();
    write_csv(&out.join("paired.csv"), &header, &paired)?;
    for p in &paired {
        println!(
            "{} seed {}: {first} {:.1}, {second} {:.1}, difference {:+.1} [{:.1}, {:.1}]",
            p.setting, p.seed, p.priority, p.round_robin, p.difference, p.ci_low, p.ci_high
        );
    }
    Ok(())
}
