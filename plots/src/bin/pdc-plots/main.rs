//! `pdc-plots`: the paper's figures and tables from experiment folders, drawn by the
//! project (plotters; SVG and PNG).
//!
//! - `pdc-plots figure4 EXP_DIR --out results/`: one panel per setting, the priority
//!   method against round-robin, mean ± 1 std over seeds against environment steps, the
//!   priority method's control reward alone dashed; drawn in the paper's quantity
//!   (`NAME.svg/png`) and as the mean episode return (`NAME-return.svg/png`); every
//!   curve in `NAME.csv`, every run's in `NAME-seeds.csv` and `NAME-runs.csv`
//!   (`--keep DIR` draws the runs of such files that have no folder here).
//! - `pdc-plots figure5 RUN/eval-STEP/trace.csv --out results/`: one evaluation
//!   episode: each agent's 3-bit level over time, the slot winner marked, and (Multiwalker)
//!   the hulls' and the package's x below.
//! - `pdc-plots bandwidth EXP_DIR --out results/`: `bandwidth.csv` and `bandwidth.md`:
//!   per setting and method, bits on air per round, saving against full
//!   communication, final values ± std over seeds.
//! - `pdc-plots animation RUN/eval-STEP --out results/`: the evaluated Multiwalker
//!   episode (the world's `frames/`) as a looping GIF, each frame captioned with every
//!   walker's 3-bit level and the slot winners of that step.
//!
//! Text needs a TrueType font: DejaVu Sans from its Debian path, or `PDC_FONT`.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;

mod animation;
mod bandwidth;
mod figure4;
mod figure5;
mod finals;
mod seeds;

use animation::animation;
use bandwidth::bandwidth;
use figure4::figure4;
use figure5::figure5;
use finals::finals;

#[derive(Parser)]
#[command(about = "Figures and tables of experiments")]
struct Args {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Figure 4: learning curves per setting, priority vs round-robin.
    Figure4 {
        exp_dir: PathBuf,
        #[arg(long, default_value = "results")]
        out: PathBuf,
        /// Base name of the files written.
        #[arg(long, default_value = "figure4")]
        name: String,
        /// Points per curve.
        #[arg(long, default_value_t = 50)]
        bins: usize,
        /// A folder with an earlier output of the same NAME (its NAME-seeds.csv and
        /// NAME-runs.csv): its runs that have no folder in EXP_DIR (lost with another
        /// machine, or run in another stretch of work) are drawn from there.
        #[arg(long)]
        keep: Option<PathBuf>,
    },
    /// Figure 5: one evaluation episode's priorities (trace.csv of launch/evaluate.sh).
    Figure5 {
        trace: PathBuf,
        #[arg(long, default_value = "results")]
        out: PathBuf,
        #[arg(long, default_value = "figure5")]
        name: String,
    },
    /// A trained Multiwalker episode as a GIF (the frames of an evaluation folder).
    Animation {
        eval_dir: PathBuf,
        #[arg(long, default_value = "results")]
        out: PathBuf,
        #[arg(long, default_value = "animation")]
        name: String,
        /// Width of the GIF in pixels.
        #[arg(long, default_value_t = 480)]
        width: u32,
        /// Use every K-th frame (the world draws every second step).
        #[arg(long, default_value_t = 2)]
        every: usize,
    },
    /// The bandwidth table: bits per round, saving, final returns.
    Bandwidth {
        exp_dir: PathBuf,
        #[arg(long, default_value = "results")]
        out: PathBuf,
        /// An earlier finals.csv: its finished runs that have no folder in EXP_DIR count.
        #[arg(long)]
        keep: Option<PathBuf>,
    },
    /// Each run's finals (last tenth of agent 0's updates: the paper's quantity, episode
    /// return, KL, clip fraction, log-std range, priority levels) and the same-seed
    /// differences of the paper's quantity with their 95 % interval: `finals.csv` and
    /// `paired.csv`. Unfinished runs count as far as they got (their env steps say),
    /// unless --finished-only.
    Finals {
        exp_dir: PathBuf,
        #[arg(long, default_value = "results")]
        out: PathBuf,
        /// An earlier finals.csv: its runs that have no folder in EXP_DIR (lost with
        /// another machine, or run in another stretch of work) stay in the table and in
        /// the paired differences.
        #[arg(long)]
        keep: Option<PathBuf>,
        /// The two methods paired by seed, FIRST,SECOND (FIRST − SECOND): any two
        /// method names of the run folders, e.g. two variants run under their own names.
        #[arg(long, default_value = "priority,roundrobin")]
        pair: String,
        /// Only runs that finished (whose arbiter wrote its summary), in both files: the
        /// differences of a grid still running, from its finished seeds.
        #[arg(long)]
        finished_only: bool,
    },
}

fn main() -> ExitCode {
    match run(Args::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("pdc-plots: {e}");
            ExitCode::from(1)
        }
    }
}

fn run(args: Args) -> Result<(), String> {
    match args.command {
        Cmd::Figure4 {
            exp_dir,
            out,
            name,
            bins,
            keep,
        } => figure4(&exp_dir, &out, &name, bins, keep.as_deref()),
        Cmd::Bandwidth { exp_dir, out, keep } => bandwidth(&exp_dir, &out, keep.as_deref()),
        Cmd::Finals {
            exp_dir,
            out,
            keep,
            pair,
            finished_only,
        } => match pair.split_once(',') {
            Some((first, second)) => finals(
                &exp_dir,
                &out,
                keep.as_deref(),
                finished_only,
                (first, second),
            ),
            None => Err(format!("--pair {pair}: two method names, FIRST,SECOND")),
        },
        Cmd::Figure5 { trace, out, name } => figure5(&trace, &out, &name),
        Cmd::Animation {
            eval_dir,
            out,
            name,
            width,
            every,
        } => animation(&eval_dir, &out, &name, width, every),
    }
}

pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), String> {
    protocol::runtime::atomic_write(path, bytes).map_err(|e| e.to_string())
}

/// Writes a whole CSV file atomically: `header`, then a record per row.
pub(crate) fn write_csv<R: serde::Serialize>(
    path: &Path,
    header: &[&str],
    rows: impl IntoIterator<Item = R>,
) -> Result<(), String> {
    let bytes = protocol::tables::csv_bytes(header, rows)
        .map_err(|e| format!("{}: {e}", path.display()))?;
    write_atomic(path, &bytes)
}

/// Registers the font plotters lays text out with (ab_glyph needs one registered).
pub(crate) fn register_font() -> Result<(), String> {
    let path = std::env::var("PDC_FONT")
        .unwrap_or_else(|_| "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf".into());
    let bytes = std::fs::read(&path).map_err(|e| {
        format!("font {path}: {e} (install Debian's fonts-dejavu-core, or set PDC_FONT to a .ttf)")
    })?;
    let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
    plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
        .map_err(|_| format!("font {path}: not a TrueType font"))
}

/// A chart's legend as every figure draws it: boxed, half-transparent white, 14 px text.
pub(crate) fn draw_legend<'a, DB: DrawingBackend + 'a>(
    chart: &mut ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    position: SeriesLabelPosition,
) -> Result<(), String> {
    chart
        .configure_series_labels()
        .position(position)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 17))
        .draw()
        .map_err(|e| format!("drawing: {e:?}"))
}
