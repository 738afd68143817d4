//! `pdc-plots figure4`: learning curves per setting, priority against round-robin,
//! mean ± 1 std over seeds, in the paper's quantity and as the mean episode return.

use std::collections::BTreeMap;
use std::path::Path;

use launch::results::{self, Band, Quantity, Series};
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;

use crate::{register_font, write_csv};

/// The settings in the paper's order; others after them, alphabetically.
pub(crate) fn setting_order(setting: &str) -> (usize, String) {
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

pub(crate) fn load_curves(exp_dir: &Path, bins: usize) -> Result<Curves, String> {
    let mut curves = Curves::new();
    for (key, dirs) in results::group_runs(exp_dir).map_err(|e| e.to_string())? {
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

pub(crate) fn figure4(exp_dir: &Path, out: &Path, name: &str, bins: usize) -> Result<(), String> {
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
        let Some((x_max, lo, hi)) = extent(&bands) else {
            continue;
        };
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
            draw_method(&mut chart, method, q, main, control)?;
        }
        crate::draw_legend(&mut chart, SeriesLabelPosition::LowerRight)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

/// The panel's extent: the last step in millions, and the lowest and highest of
/// mean ± std over its bands (None where there is nothing finite to draw).
fn extent(bands: &[&Band]) -> Option<(f64, f64, f64)> {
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
    (lo.is_finite() && hi.is_finite() && x_max > 0.0).then_some((x_max, lo, hi))
}

/// The priority method in blue, round-robin in red (matplotlib's first and fourth).
fn method_color(method: &str) -> RGBColor {
    if method == "priority" {
        RGBColor(31, 119, 180)
    } else {
        RGBColor(214, 39, 40)
    }
}

/// One method's curve in a panel: its mean ± std band and mean line, and for the
/// priority method its control reward alone, dashed.
fn draw_method<DB: DrawingBackend>(
    chart: &mut ChartContext<'_, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    method: &str,
    q: &MethodCurves,
    main: Quantity,
    control: Quantity,
) -> Result<(), String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| format!("drawing: {e:?}");
    let color = method_color(method);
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
    if method == "priority" {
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

    Ok(())
}
