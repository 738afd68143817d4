//! `pdc-plots`: the paper's figures and tables from experiment folders, drawn by the
//! project (plotters; SVG and PNG).
//!
//! - `pdc-plots figure4 EXP_DIR --out results/`: one panel per setting, the priority
//!   method against round-robin, mean ± 1 std over seeds against environment steps, the
//!   priority method's control reward alone dashed; drawn in the paper's quantity
//!   (`NAME.svg/png`) and as the mean episode return (`NAME-return.svg/png`); every
//!   curve in `NAME.csv`.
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

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use launch::results::{self, Band, Quantity, Series};
use plotters::coord::Shift;
use plotters::prelude::*;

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
    },
    /// Each run's finals (last tenth of agent 0's updates: the paper's quantity, episode
    /// return, KL, clip fraction, log-std range, priority levels) and the same-seed
    /// differences of the paper's quantity with their 95 % interval: `finals.csv` and
    /// `paired.csv`. Unfinished runs count as far as they got (their env steps say).
    Finals {
        exp_dir: PathBuf,
        #[arg(long, default_value = "results")]
        out: PathBuf,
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
        } => figure4(&exp_dir, &out, &name, bins),
        Cmd::Bandwidth { exp_dir, out } => bandwidth(&exp_dir, &out),
        Cmd::Finals { exp_dir, out } => finals(&exp_dir, &out),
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

fn animation(
    eval_dir: &Path,
    out: &Path,
    name: &str,
    width: u32,
    every: usize,
) -> Result<(), String> {
    use launch::animation::{self, AnimationOptions};
    let frames = animation::frames(eval_dir)?;
    let rows = read_trace(&eval_dir.join("trace.csv"))?;
    let mut captions: BTreeMap<u64, (Vec<String>, Vec<usize>)> = BTreeMap::new();
    for r in &rows {
        let c = captions.entry(r.step as u64).or_default();
        c.0.push(if r.level.is_finite() {
            format!("{}", r.level)
        } else {
            "-".into()
        });
        if r.slot {
            c.1.push(r.agent);
        }
    }
    let mut svgs = Vec::new();
    for (step, path) in frames.iter().step_by(every.max(1)) {
        let svg = std::fs::read_to_string(path).map_err(|e| format!("{}: {e}", path.display()))?;
        let caption = match captions.get(step) {
            Some((levels, winners)) => format!(
                "levels {} | slot: {}",
                levels.join(" "),
                if winners.is_empty() {
                    "none".to_string()
                } else {
                    winners
                        .iter()
                        .map(|w| format!("walker {w}"))
                        .collect::<Vec<_>>()
                        .join(", ")
                }
            ),
            None => String::new(),
        };
        svgs.push(animation::with_caption(&svg, &caption)?);
    }
    let options = AnimationOptions {
        width,
        delay_cs: (4 * every.max(1)) as u16,
        font: std::env::var("PDC_FONT")
            .unwrap_or_else(|_| "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf".into())
            .into(),
    };
    let bytes = animation::gif(&svgs, &options)?;
    std::fs::create_dir_all(out).map_err(|e| format!("{}: {e}", out.display()))?;
    let path = out.join(format!("{name}.gif"));
    write_atomic(&path, &bytes)?;
    println!(
        "{} ({} frames, {} KB)",
        path.display(),
        svgs.len(),
        bytes.len() / 1024
    );
    Ok(())
}

/// The settings in the paper's order; others after them, alphabetically.
fn setting_order(setting: &str) -> (usize, String) {
    let known = [
        "coverage-3",
        "multiwalker-3",
        "multiwalker-6",
        "formation-8",
    ];
    (
        known
            .iter()
            .position(|k| *k == setting)
            .unwrap_or(known.len()),
        setting.to_string(),
    )
}

/// Per (setting, method): each quantity's per-seed series and their band.
type MethodCurves = BTreeMap<Quantity, (Vec<Series>, Band)>;
type Curves = BTreeMap<(String, String), MethodCurves>;

fn load_curves(exp_dir: &Path, bins: usize) -> Result<Curves, String> {
    let mut curves = Curves::new();
    for (key, dirs) in results::group_runs(exp_dir)? {
        let mut per_q: BTreeMap<Quantity, Vec<Series>> = BTreeMap::new();
        for dir in &dirs {
            match results::read_run(dir) {
                Ok(r) => {
                    for (q, s) in r {
                        per_q.entry(q).or_default().push(s);
                    }
                }
                Err(e) => eprintln!("pdc-plots: skipping {}: {e}", dir.display()),
            }
        }
        let entry = curves.entry(key).or_default();
        for (q, series) in per_q {
            let band = results::aggregate(&series, bins);
            entry.insert(q, (series, band));
        }
    }
    if curves.is_empty() {
        return Err(format!("{}: no runs with metrics", exp_dir.display()));
    }
    Ok(curves)
}

fn figure4(exp_dir: &Path, out: &Path, name: &str, bins: usize) -> Result<(), String> {
    let curves = load_curves(exp_dir, bins)?;
    std::fs::create_dir_all(out).map_err(|e| format!("{}: {e}", out.display()))?;
    register_font()?;
    let mut rows = Vec::new();
    for ((setting, method), qs) in &curves {
        for (q, (_, band)) in qs {
            for i in 0..band.x.len() {
                rows.push((
                    setting,
                    method,
                    q.name(),
                    format!("{:.0}", band.x[i]),
                    format!("{:.4}", band.mean[i]),
                    format!("{:.4}", band.std[i]),
                    band.n[i],
                ));
            }
        }
    }
    let header = [
        "setting",
        "method",
        "quantity",
        "env_steps",
        "mean",
        "std",
        "seeds",
    ];
    write_csv(&out.join(format!("{name}.csv")), &header, rows)?;
    for (suffix, main, control, ylabel) in [
        (
            "",
            Quantity::Paper,
            Quantity::PaperControl,
            "375 x mean reward per step (paper's quantity)",
        ),
        (
            "-return",
            Quantity::EpisodeReturn,
            Quantity::EpisodeReturnControl,
            "mean episode return",
        ),
    ] {
        let svg = out.join(format!("{name}{suffix}.svg"));
        let png = out.join(format!("{name}{suffix}.png"));
        let size = (1400, 1000);
        draw_panels(
            SVGBackend::new(&svg, size).into_drawing_area(),
            &curves,
            main,
            control,
            ylabel,
        )?;
        draw_panels(
            BitMapBackend::new(&png, size).into_drawing_area(),
            &curves,
            main,
            control,
            ylabel,
        )?;
        println!("{}\n{}", svg.display(), png.display());
    }
    Ok(())
}

fn draw_panels<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    curves: &Curves,
    main: Quantity,
    control: Quantity,
    ylabel: &str,
) -> Result<(), String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| format!("drawing: {e:?}");
    root.fill(&WHITE).map_err(err)?;
    let mut settings: Vec<&String> = curves.keys().map(|(s, _)| s).collect();
    settings.dedup();
    settings.sort_by_key(|s| setting_order(s));
    let cols = if settings.len() > 1 { 2 } else { 1 };
    let rows = settings.len().div_ceil(cols);
    let panels = root.split_evenly((rows, cols));
    for (area, setting) in panels.iter().zip(&settings) {
        let methods: Vec<(&String, &MethodCurves)> = curves
            .iter()
            .filter(|((s, _), _)| s == *setting)
            .map(|((_, m), q)| (m, q))
            .collect();
        let bands: Vec<&Band> = methods
            .iter()
            .flat_map(|(_, q)| [q.get(&main), q.get(&control)])
            .flatten()
            .map(|(_, b)| b)
            .collect();
        let x_max = bands
            .iter()
            .filter_map(|b| b.x.last())
            .fold(0.0f64, |a, &b| a.max(b))
            / 1e6;
        let (lo, hi) = bands
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |acc, b| {
                b.mean
                    .iter()
                    .zip(&b.std)
                    .fold(acc, |(lo, hi), (m, s)| (lo.min(m - s), hi.max(m + s)))
            });
        if !(lo.is_finite() && hi.is_finite() && x_max > 0.0) {
            continue;
        }
        let pad = (hi - lo).max(1e-6) * 0.05;
        let seeds = methods
            .iter()
            .filter_map(|(_, q)| q.get(&main).map(|(s, _)| s.len()))
            .max()
            .unwrap_or(0);
        let mut chart = ChartBuilder::on(area)
            .caption(
                format!(
                    "{setting} ({seeds} seed{})",
                    if seeds == 1 { "" } else { "s" }
                ),
                ("sans-serif", 22),
            )
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(0.0..x_max, (lo - pad)..(hi + pad))
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("environment steps (millions)")
            .y_desc(ylabel)
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(err)?;
        for (method, q) in &methods {
            let color = if method.as_str() == "priority" {
                RGBColor(31, 119, 180)
            } else {
                RGBColor(214, 39, 40)
            };
            if let Some((_, band)) = q.get(&main) {
                let upper = band.x.iter().zip(&band.mean).zip(&band.std);
                let mut polygon: Vec<(f64, f64)> =
                    upper.clone().map(|((x, m), s)| (x / 1e6, m + s)).collect();
                polygon.extend(upper.rev().map(|((x, m), s)| (x / 1e6, m - s)));
                chart
                    .draw_series(std::iter::once(Polygon::new(polygon, color.mix(0.18))))
                    .map_err(err)?;
                chart
                    .draw_series(LineSeries::new(
                        band.x.iter().zip(&band.mean).map(|(x, m)| (x / 1e6, *m)),
                        color.stroke_width(2),
                    ))
                    .map_err(err)?
                    .label(method.replace('_', "-"))
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                    });
            }
            if method.as_str() == "priority" {
                if let Some((_, band)) = q.get(&control) {
                    chart
                        .draw_series(DashedLineSeries::new(
                            band.x.iter().zip(&band.mean).map(|(x, m)| (x / 1e6, *m)),
                            6,
                            4,
                            color.stroke_width(1),
                        ))
                        .map_err(err)?
                        .label("priority, control reward alone")
                        .legend(move |(x, y)| {
                            PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(1))
                        });
                }
            }
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()
            .map_err(err)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

fn bandwidth(exp_dir: &Path, out: &Path) -> Result<(), String> {
    let curves = load_curves(exp_dir, 1)?;
    let groups = results::group_runs(exp_dir)?;
    std::fs::create_dir_all(out).map_err(|e| format!("{}: {e}", out.display()))?;
    let mut rows = Vec::new();
    let mut md = String::from(
        "| setting | method | seeds | bits on air per round | full communication | saving | final, paper's quantity | final mean episode return | evaluation return | package displacement |\n|---|---|---|---|---|---|---|---|---|---|\n",
    );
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
        let evals: Vec<(f64, f64)> = dirs
            .iter()
            .filter_map(|d| results::read_evaluation(d))
            .collect();
        let (er, ed) = if evals.is_empty() {
            (f64::NAN, f64::NAN)
        } else {
            let k = evals.len() as f64;
            (
                evals.iter().map(|e| e.0).sum::<f64>() / k,
                evals.iter().map(|e| e.1).sum::<f64>() / k,
            )
        };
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
        let _ = writeln!(
            md,
            "| {} | {} | {} | {bits:.1} | {full:.1} | {:.1} % | {p:.1} ± {ps:.1} | {r:.1} ± {rs:.1} | {} | {} |",
            key.0,
            key.1,
            radio.len(),
            100.0 * saving,
            shown(er, ""),
            shown(ed, " m")
        );
    }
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

/// One step of one agent in an evaluation trace.
struct TraceRow {
    step: f64,
    agent: usize,
    level: f64,
    slot: bool,
    hull_x: Option<f64>,
    package_x: Option<f64>,
}

fn read_trace(path: &Path) -> Result<Vec<TraceRow>, String> {
    let mut r = csv::Reader::from_path(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let h = r.headers().map_err(|e| e.to_string())?.clone();
    let col = |n: &str| {
        h.iter()
            .position(|c| c == n)
            .ok_or_else(|| format!("{}: no column {n}", path.display()))
    };
    let (step, agent, level, slot, hull, package) = (
        col("step")?,
        col("agent")?,
        col("level")?,
        col("slot")?,
        col("hull_x")?,
        col("package_x")?,
    );
    let mut rows = Vec::new();
    for rec in r.records() {
        let rec = rec.map_err(|e| format!("{}: {e}", path.display()))?;
        let num = |i: usize| rec.get(i).and_then(|v| v.parse::<f64>().ok());
        rows.push(TraceRow {
            step: num(step).ok_or("a step")?,
            agent: num(agent).ok_or("an agent")? as usize,
            level: num(level).unwrap_or(f64::NAN),
            slot: rec.get(slot) == Some("1"),
            hull_x: num(hull),
            package_x: num(package),
        });
    }
    if rows.is_empty() {
        return Err(format!("{}: no rows", path.display()));
    }
    Ok(rows)
}

fn figure5(trace: &Path, out: &Path, name: &str) -> Result<(), String> {
    let rows = read_trace(trace)?;
    std::fs::create_dir_all(out).map_err(|e| format!("{}: {e}", out.display()))?;
    register_font()?;
    let svg = out.join(format!("{name}.svg"));
    let png = out.join(format!("{name}.png"));
    draw_trace(
        SVGBackend::new(&svg, (1400, 900)).into_drawing_area(),
        &rows,
    )?;
    draw_trace(
        BitMapBackend::new(&png, (1400, 900)).into_drawing_area(),
        &rows,
    )?;
    println!("{}\n{}", svg.display(), png.display());
    Ok(())
}

const AGENT_COLORS: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
];

fn draw_trace<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    rows: &[TraceRow],
) -> Result<(), String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| format!("drawing: {e:?}");
    root.fill(&WHITE).map_err(err)?;
    let n = rows.iter().map(|r| r.agent).max().unwrap_or(0) + 1;
    let steps = rows.iter().map(|r| r.step).fold(0.0, f64::max);
    let has_positions = rows.iter().any(|r| r.hull_x.is_some());
    let (top, bottom) = if has_positions {
        let (top, bottom) = root.split_vertically(540);
        (top, Some(bottom))
    } else {
        (root.clone(), None)
    };
    let mut chart = ChartBuilder::on(&top)
        .caption(
            "Evaluation episode: each agent's 3-bit priority level; slot winner marked",
            ("sans-serif", 22),
        )
        .margin(12)
        .x_label_area_size(35)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..steps.max(1.0), -0.5..7.5)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("step")
        .y_desc("priority level")
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(err)?;
    for agent in 0..n {
        let color = AGENT_COLORS[agent % AGENT_COLORS.len()];
        // Offset each agent slightly so equal levels stay visible.
        let dy = (agent as f64 - (n as f64 - 1.0) / 2.0) * 0.08;
        let mine: Vec<&TraceRow> = rows.iter().filter(|r| r.agent == agent).collect();
        chart
            .draw_series(LineSeries::new(
                mine.iter().map(|r| (r.step, r.level + dy)),
                color.stroke_width(1),
            ))
            .map_err(err)?
            .label(format!("agent {agent}"))
            .legend(move |(x, y)| Circle::new((x + 10, y), 4, color.filled()));
        chart
            .draw_series(
                mine.iter()
                    .filter(|r| r.slot)
                    .map(|r| Circle::new((r.step, r.level + dy), 3, color.filled())),
            )
            .map_err(err)?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .draw()
        .map_err(err)?;
    if let Some(bottom) = bottom {
        let xs = rows.iter().flat_map(|r| [r.hull_x, r.package_x]).flatten();
        let (lo, hi) = xs.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
            (a.min(x), b.max(x))
        });
        let mut chart = ChartBuilder::on(&bottom)
            .margin(12)
            .x_label_area_size(35)
            .y_label_area_size(50)
            .build_cartesian_2d(0.0..steps.max(1.0), (lo - 0.5)..(hi + 0.5))
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("step")
            .y_desc("x (m)")
            .label_style(("sans-serif", 14))
            .draw()
            .map_err(err)?;
        for agent in 0..n {
            let color = AGENT_COLORS[agent % AGENT_COLORS.len()];
            chart
                .draw_series(LineSeries::new(
                    rows.iter()
                        .filter(|r| r.agent == agent)
                        .filter_map(|r| Some((r.step, r.hull_x?))),
                    color.stroke_width(2),
                ))
                .map_err(err)?
                .label(format!("hull {agent}"))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                });
        }
        chart
            .draw_series(DashedLineSeries::new(
                rows.iter()
                    .filter(|r| r.agent == 0)
                    .filter_map(|r| Some((r.step, r.package_x?))),
                6,
                4,
                BLACK.stroke_width(2),
            ))
            .map_err(err)?
            .label("package")
            .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK.stroke_width(2)));
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperLeft)
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()
            .map_err(err)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

fn finals(exp_dir: &Path, out: &Path) -> Result<(), String> {
    std::fs::create_dir_all(out).map_err(|e| format!("{}: {e}", out.display()))?;
    let mut rows = Vec::new();
    for dirs in results::group_runs(exp_dir)?.values() {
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

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), String> {
    protocol::runtime::atomic_write(path, bytes).map_err(|e| e.to_string())
}

/// Writes a whole CSV file atomically: `header`, then a record per row.
fn write_csv<R: serde::Serialize>(
    path: &Path,
    header: &[&str],
    rows: impl IntoIterator<Item = R>,
) -> Result<(), String> {
    let bytes = protocol::tables::csv_bytes(header, rows)
        .map_err(|e| format!("{}: {e}", path.display()))?;
    write_atomic(path, &bytes)
}

/// Registers the font plotters lays text out with (ab_glyph needs one registered).
fn register_font() -> Result<(), String> {
    let path = std::env::var("PDC_FONT")
        .unwrap_or_else(|_| "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf".into());
    let bytes = std::fs::read(&path).map_err(|e| {
        format!("font {path}: {e} (install Debian's fonts-dejavu-core, or set PDC_FONT to a .ttf)")
    })?;
    let bytes: &'static [u8] = Box::leak(bytes.into_boxed_slice());
    plotters::style::register_font("sans-serif", FontStyle::Normal, bytes)
        .map_err(|_| format!("font {path}: not a TrueType font"))
}
