//! `pdc-curves RUN_DIR... [--bins B]`: learning curves from runs' agent metrics: the mean
//! episode return (penalty included, as the paper plots it) per tenth of the run, and the
//! final return (mean over the last tenth of updates; also without the priority
//! penalty), one line per run.

use std::path::PathBuf;

use clap::Parser;

#[derive(Parser)]
struct Args {
    runs: Vec<PathBuf>,
    #[arg(long, default_value_t = 10)]
    bins: usize,
}

fn main() {
    let args = Args::parse();
    for run in &args.runs {
        let path = run.join("metrics-agent-0.csv");
        let Ok((header, records)) = protocol::tables::read_csv(&path)
            .or_else(|_| protocol::tables::read_csv(&run.join("metrics-agent-0.csv.partial")))
        else {
            eprintln!("{}: no metrics", run.display());
            continue;
        };
        let col = |name| protocol::tables::column(&header, &records, name);
        let (Some(steps), Some(returns), Some(control)) = (
            col("env_steps"),
            col("mean_return"),
            col("mean_return_control"),
        ) else {
            eprintln!("{}: no metrics rows yet", run.display());
            continue;
        };
        let rows: Vec<(f64, f64, f64)> = (0..records.len())
            .map(|i| (steps[i], returns[i], control[i]))
            .filter(|r| r.0.is_finite() && r.1.is_finite() && r.2.is_finite())
            .collect();
        if rows.is_empty() {
            eprintln!("{}: no metrics rows yet", run.display());
            continue;
        }
        let chunk = rows.len().div_ceil(args.bins);
        let curve: Vec<String> = rows
            .chunks(chunk)
            .map(|c| format!("{:.2}", c.iter().map(|r| r.1).sum::<f64>() / c.len() as f64))
            .collect();
        let last = &rows[rows.len() - chunk..];
        let final_return = last.iter().map(|r| r.1).sum::<f64>() / last.len() as f64;
        let final_control = last.iter().map(|r| r.2).sum::<f64>() / last.len() as f64;
        println!(
            "{}: {:.2}M env steps, final return {final_return:.2} (control reward alone {final_control:.2}); curve: {}",
            run.file_name().unwrap_or_default().to_string_lossy(),
            rows.last().unwrap().0 / 1e6,
            curve.join(" ")
        );
    }
}
