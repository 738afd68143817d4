//! `pdc-plots bandwidth`: bits on air per round and the saving against full
//! communication, per setting and method, as CSV and Markdown.

use std::path::Path;

use launch::results::{self, Quantity};

use crate::figure4::{load_curves, setting_order};
use crate::{write_atomic, write_csv};

pub(crate) fn bandwidth(exp_dir: &Path, out: &Path) -> Result<(), String> {
    let curves = load_curves(exp_dir, 1)?;
    let groups = results::group_runs(exp_dir).map_err(|e| e.to_string())?;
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
    let mut keys: Vec<&(String, String)> = groups.keys().collect();
    keys.sort_by_key(|(s, m)| (setting_order(s), m.clone()));
    for key in keys {
        let dirs = &groups[key];
        let radio: Vec<results::Bandwidth> = dirs
            .iter()
            .filter_map(|d| results::read_bandwidth(d).ok())
            .collect();
        if radio.is_empty() {
            eprintln!(
                "pdc-plots: {} {}: no finished run (no arbiter summary)",
                key.0, key.1
            );
            continue;
        }
        let mean = |f: fn(&results::Bandwidth) -> f64| {
            radio.iter().map(f).sum::<f64>() / radio.len() as f64
        };
        let (bits, full, saving) = (
            8.0 * mean(|b| b.bytes_per_round),
            8.0 * mean(|b| b.full_bytes_per_round),
            mean(|b| b.saving),
        );
        let last = |q: Quantity| {
            curves
                .get(key)
                .and_then(|c| c.get(&q))
                .map(|(s, _)| results::final_value(s, 0.1))
                .unwrap_or((f64::NAN, f64::NAN, 0))
        };
        let (er, ed) = mean_evaluation(dirs);
        let shown = |v: f64, unit: &str| {
            if v.is_finite() {
                format!("{v:.1}{unit}")
            } else {
                "—".to_string()
            }
        };
        let (p, ps, _) = last(Quantity::Paper);
        let (r, rs, _) = last(Quantity::EpisodeReturn);
        rows.push((
            key.0.clone(),
            key.1.clone(),
            radio.len(),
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
            radio.len().to_string(),
            format!("{bits:.1}"),
            format!("{full:.1}"),
            format!("{:.1} %", 100.0 * saving),
            format!("{p:.1} ± {ps:.1}"),
            format!("{r:.1} ± {rs:.1}"),
            shown(er, ""),
            shown(ed, " m"),
        ]);
    }
    let mut md = protocol::tables::markdown(&md_header, &md_rows);
    md.push_str(
        "\nBits on air per round: the 3N-bit priority aggregate (priority method) plus 136 bits per observation frame sent (postcard: sender id + 4 × f32). Final values: the mean over each run's last tenth of updates, then mean ± std over seeds. Evaluation: each run's latest `eval-STEP/eval.csv` (launch/evaluate.sh), mean over episodes, then over seeds.\n",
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

/// The mean over runs of each run's latest evaluation: return and package displacement
/// (NaN where no run was evaluated).
fn mean_evaluation(dirs: &[std::path::PathBuf]) -> (f64, f64) {
    let evals: Vec<(f64, f64)> = dirs
        .iter()
        .filter_map(|d| results::read_evaluation(d))
        .collect();
    if evals.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let k = evals.len() as f64;
    (
        evals.iter().map(|e| e.0).sum::<f64>() / k,
        evals.iter().map(|e| e.1).sum::<f64>() / k,
    )
}
