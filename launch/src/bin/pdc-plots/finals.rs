//! `pdc-plots finals`: each run's finals and the same-seed differences with their
//! interval.

use std::path::Path;

use launch::results;

use crate::write_csv;

pub(crate) fn finals(exp_dir: &Path, out: &Path) -> Result<(), String> {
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
    rows.sort_by(|a, b| (&a.setting, a.seed, &a.method).cmp(&(&b.setting, b.seed, &b.method)));
    let paired = results::paired(&rows);
    write_csv(
        &out.join("finals.csv"),
        &results::FINALS_HEADER,
        rows.iter().map(finals_row),
    )?;
    write_csv(&out.join("paired.csv"), &results::PAIRED_HEADER, &paired)?;
    for p in &paired {
        println!(
            "{} seed {}: priority {:.1}, round-robin {:.1}, difference {:+.1} [{:.1}, {:.1}]",
            p.setting, p.seed, p.priority, p.round_robin, p.difference, p.ci_low, p.ci_high
        );
    }
    Ok(())
}

/// A finals row flat (the levels one column each), as FINALS_HEADER names them.
fn finals_row(f: &results::RunFinals) -> Vec<String> {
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
        .map(|v| format!("{v:.4}")),
    );
    row
}
