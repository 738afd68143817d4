//! `pdc-plots bandwidth`: bits on air per round and the saving against full
//! communication, per setting and method, as CSV and Markdown, from each finished run's
//! finals (its folder's, or an earlier `finals.csv`'s for a run whose folder is gone).

use std::collections::BTreeMap;
use std::path::Path;

use launch::results::{self, mean_std, RunFinals};

use crate::figure4::setting_order;
use crate::{write_atomic, write_csv};

/// Each setting's full communication in bits per round from an earlier `bandwidth.csv`
/// (none if there is no such file; a file of another shape is refused with its name).
fn earlier_full_bits(path: &Path) -> Result<BTreeMap<String, f64>, String> {
    if !path.exists() {
        return Ok(BTreeMap::new());
    }
    let (header, rows) = protocol::tables::read_csv(path).map_err(|e| e.to_string())?;
    let col = |name: &str| {
        header.iter().position(|h| h == name).ok_or_else(|| {
            format!(
                "{}: not a bandwidth table (no {name} column)",
                path.display()
            )
        })
    };
    let (setting, full) = (col("setting")?, col("full_bits_per_round")?);
    Ok(rows
        .iter()
        .filter_map(|r| {
            let bits: f64 = r.get(full)?.parse().ok()?;
            let setting = r.get(setting)?.to_string();
            bits.is_finite().then_some((setting, bits))
        })
        .collect())
}

pub(crate) fn bandwidth(exp_dir: &Path, out: &Path, keep: Option<&Path>) -> Result<(), String> {
    let groups = results::group_runs(exp_dir).map_err(|e| e.to_string())?;
    // Full communication (every agent's frame every round) is a setting's, whichever
    // method ran: read from any finished run of the setting that has its folder here.
    let mut full_bits: BTreeMap<String, f64> = BTreeMap::new();
    let mut runs: Vec<RunFinals> = Vec::new();
    for ((setting, _), dirs) in &groups {
        for dir in dirs {
            if let Ok(radio) = results::read_bandwidth(dir) {
                full_bits.insert(setting.clone(), 8.0 * radio.full_bytes_per_round);
            }
            match results::run_finals(dir, 0.1) {
                Ok(f) => runs.push(f),
                Err(e) => eprintln!("pdc-plots bandwidth: skipping {e}"),
            }
        }
    }
    let runs = crate::finals::with_kept(runs, keep)?;
    // A setting none of whose runs has its folder here: full communication from the
    // bandwidth.csv beside the kept finals (the table drawn when its folders were there).
    if let Some(keep) = keep {
        for (setting, full) in earlier_full_bits(&keep.with_file_name("bandwidth.csv"))? {
            full_bits.entry(setting).or_insert(full);
        }
    }
    // A run counts once it finished.
    let mut by_key: BTreeMap<(String, String), Vec<&RunFinals>> = BTreeMap::new();
    for f in &runs {
        let key = (f.setting.clone(), f.method.clone());
        let entry = by_key.entry(key).or_default();
        if f.finished() {
            entry.push(f);
        }
    }
    std::fs::create_dir_all(out).map_err(|e| format!("{}: {e}", out.display()))?;
    let mut rows = Vec::new();
    let md_header = [
        "setting",
        "method",
        "seeds",
        "bits on air per round",
        "full communication",
        "saving",
        "final, paper's quantity",
        "final mean episode return",
        "evaluation return",
        "package displacement",
    ];
    let mut md_rows: Vec<Vec<String>> = Vec::new();
    let mut keys: Vec<&(String, String)> = by_key.keys().collect();
    keys.sort_by_key(|(s, m)| (setting_order(s), m.clone()));
    for key in keys {
        let finished = &by_key[key];
        if finished.is_empty() {
            eprintln!(
                "pdc-plots: {} {}: no finished run (no arbiter summary)",
                key.0, key.1
            );
            continue;
        }
        let over =
            |f: fn(&RunFinals) -> f64| mean_std(&finished.iter().map(|r| f(r)).collect::<Vec<_>>());
        let (bits, _, seeds) = over(|r| r.bits_per_round);
        let full = full_bits.get(&key.0).copied().unwrap_or(f64::NAN);
        let saving = 1.0 - bits / full;
        let (p, ps, _) = over(|r| r.paper);
        let (r, rs, _) = over(|r| r.episode_return);
        let (er, _, _) = over(|r| r.eval_return);
        let (ed, _, _) = over(|r| r.eval_displacement);
        let shown = |v: f64, unit: &str| {
            if v.is_finite() {
                format!("{v:.1}{unit}")
            } else {
                "—".to_string()
            }
        };
        rows.push((
            key.0.clone(),
            key.1.clone(),
            seeds,
            [
                format!("{bits:.1}"),
                format!("{full:.1}"),
                format!("{saving:.4}"),
                format!("{p:.2}"),
                format!("{ps:.2}"),
                format!("{r:.2}"),
                format!("{rs:.2}"),
                format!("{er:.2}"),
                format!("{ed:.3}"),
            ],
        ));
        md_rows.push(vec![
            key.0.clone(),
            key.1.clone(),
            seeds.to_string(),
            format!("{bits:.1}"),
            shown(full, ""),
            shown(100.0 * saving, " %"),
            over_seeds(p, ps, seeds),
            over_seeds(r, rs, seeds),
            shown(er, ""),
            shown(ed, " m"),
        ]);
    }
    let mut md = protocol::tables::markdown(&md_header, &md_rows);
    md.push_str(
        "\nBits on air per round: the 3N-bit priority aggregate (priority method) plus 136 bits per observation frame sent (postcard: sender id + 4 × f32). Final values: the mean over each finished run's last tenth of updates, then mean ± std over seeds (a setting with one seed shows its value). Evaluation: each run's latest `eval-STEP/eval.csv` (launch/evaluate.sh), mean over episodes, then over seeds.\n",
    );
    let header = [
        "setting",
        "method",
        "seeds",
        "bits_per_round",
        "full_bits_per_round",
        "saving",
        "final_paper",
        "final_paper_std",
        "final_return",
        "final_return_std",
        "eval_return",
        "eval_displacement",
    ];
    write_csv(&out.join("bandwidth.csv"), &header, rows)?;
    write_atomic(&out.join("bandwidth.md"), md.as_bytes())?;
    println!("{}", out.join("bandwidth.md").display());
    Ok(())
}

/// A final value over seeds as the table shows it: mean ± std, or the one seed's value
/// named as such (the std of one value is 0, which would read as no spread).
fn over_seeds(mean: f64, std: f64, seeds: usize) -> String {
    match seeds {
        1 => format!("{mean:.1} (one seed)"),
        _ => format!("{mean:.1} ± {std:.1}"),
    }
}

#[cfg(test)]
mod tests {
    use super::over_seeds;

    #[test]
    fn one_seed_is_named_not_given_a_zero_spread() {
        assert_eq!(over_seeds(65.98, 0.0, 1), "66.0 (one seed)");
        assert_eq!(over_seeds(186.17, 56.04, 3), "186.2 ± 56.0");
    }
}
