//! `pdc-plots figure4`: learning curves per setting, priority against round-robin,
//! mean ± 1 std over seeds, in the paper's quantity and as the mean episode return.

use std::collections::BTreeMap;
use std::path::Path;

use launch::results::{self, Band, Quantity, Series};
use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::element::DashedPathElement;
use plotters::prelude::*;
use protocol::config::{LearnConfig, LogStdHead, UpdateEngine};

use crate::seeds::{self, RunCurves};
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

/// What a figure's titles say of a (setting, method)'s runs, from the first run's
/// `config.toml`.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct RunFacts {
    pub slots: usize,
    /// Planned environment steps (steps × instances).
    pub budget: u64,
    pub learner: String,
}

/// How the runs learned, in words.
pub(crate) fn learner_label(learn: &LearnConfig) -> String {
    let base =
        if learn.recurrent && learn.input_layer_norm && learn.log_std_head == LogStdHead::Linear {
            "the paper code's learner"
        } else if learn.recurrent {
            "this project's learning with a GRU"
        } else {
            "this project's learning"
        };
    match learn.update_engine {
        UpdateEngine::Fused => format!("{base} (fused engine)"),
        UpdateEngine::Libtorch => base.to_string(),
    }
}

/// Environment steps in millions, without spurious decimals: "2 M", "0.5 M".
pub(crate) fn millions(steps: f64) -> String {
    let s = format!("{:.2}", steps / 1e6);
    s.trim_end_matches('0').trim_end_matches('.').to_string()
}

/// A method as a reader names it: "round-robin" for `roundrobin`.
fn method_title(method: &str) -> String {
    match method {
        "roundrobin" => "round-robin".to_string(),
        m => m.replace('_', "-"),
    }
}

/// "multiwalker-3" → "Multiwalker N = 3".
fn setting_title(setting: &str) -> String {
    match setting.rsplit_once('-') {
        Some((env, n)) if n.parse::<usize>().is_ok() => {
            let mut env = env.to_string();
            if let Some(first) = env.get_mut(0..1) {
                first.make_ascii_uppercase();
            }
            format!("{env} N = {n}")
        }
        _ => setting.to_string(),
    }
}

type Facts = BTreeMap<(String, String), RunFacts>;

/// Groups runs by (setting, method) and aggregates each quantity over seeds.
fn curves_and_facts(runs: Vec<RunCurves>, bins: usize) -> Result<(Curves, Facts), String> {
    let mut groups: BTreeMap<(String, String), Vec<RunCurves>> = BTreeMap::new();
    for run in runs {
        groups
            .entry((run.setting.clone(), run.method.clone()))
            .or_default()
            .push(run);
    }
    let mut curves = Curves::new();
    let mut facts = Facts::new();
    for (key, mut runs) in groups {
        // Seeds still running would cut the common grid short at their last step: where
        // a setting and method has finished runs, only those are drawn.
        let finished = runs.iter().filter(|r| r.finished).count();
        if finished > 0 && finished < runs.len() {
            eprintln!(
                "pdc-plots: {} {}: {} unfinished run(s) left out, {finished} finished drawn",
                key.0,
                key.1,
                runs.len() - finished
            );
            runs.retain(|r| r.finished);
        }
        runs.sort_by_key(|r| r.seed);
        if let Some(f) = runs.iter().find_map(|r| r.facts.clone()) {
            facts.insert(key.clone(), f);
        }
        let mut per_q: BTreeMap<Quantity, Vec<Series>> = BTreeMap::new();
        for run in runs {
            for (q, s) in run.series {
                per_q.entry(q).or_default().push(s);
            }
        }
        let entry = curves.entry(key).or_default();
        for (q, series) in per_q {
            let band = results::aggregate(&series, bins);
            entry.insert(q, (series, band));
        }
    }
    if curves.is_empty() {
        return Err("no runs with metrics".to_string());
    }
    Ok((curves, facts))
}

/// Draws Figure 4 from an experiment's run folders and, with `keep`, the runs of an
/// earlier output of the same name whose folders are not here; writes every run's
/// curves beside the figure (`NAME-seeds.csv`, `NAME-runs.csv`) so that a later call can
/// keep them.
pub(crate) fn figure4(
    exp_dir: &Path,
    out: &Path,
    name: &str,
    bins: usize,
    keep: Option<&Path>,
) -> Result<(), String> {
    let mut runs = seeds::from_run_folders(exp_dir)?;
    if let Some(keep) = keep {
        let kept = seeds::keep_earlier(&mut runs, keep, name)?;
        eprintln!(
            "pdc-plots: {kept} run(s) kept from {} that have no folder in {}",
            keep.display(),
            exp_dir.display()
        );
    }
    std::fs::create_dir_all(out).map_err(|e| format!("{}: {e}", out.display()))?;
    seeds::write(&runs, out, name)?;
    let (curves, facts) =
        curves_and_facts(runs, bins).map_err(|e| format!("{}: {e}", exp_dir.display()))?;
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
        let figure = Figure {
            curves: &curves,
            facts: &facts,
            main,
            control,
            ylabel,
        };
        draw_panels(SVGBackend::new(&svg, size).into_drawing_area(), &figure)?;
        draw_panels(BitMapBackend::new(&png, size).into_drawing_area(), &figure)?;
        println!("{}\n{}", svg.display(), png.display());
    }
    Ok(())
}

/// What one figure draws: the curves, what their runs were, and which quantity.
struct Figure<'a> {
    curves: &'a Curves,
    facts: &'a Facts,
    main: Quantity,
    control: Quantity,
    ylabel: &'a str,
}

impl Figure<'_> {
    /// The figure's title: budget, learner and seeds, each listed once where the
    /// settings share it.
    fn title(&self) -> String {
        let distinct = |f: &dyn Fn(&RunFacts) -> String| {
            let mut v: Vec<String> = self.facts.values().map(f).collect();
            v.sort();
            v.dedup();
            v.join(" / ")
        };
        let seeds = self
            .seed_counts()
            .iter()
            .map(|n| n.to_string())
            .collect::<Vec<_>>()
            .join(" / ");
        let band = if seeds == "1" {
            "1 seed".to_string()
        } else {
            format!("mean ± 1 std over {seeds} seeds")
        };
        format!(
            "{} M env steps · {} · {band}",
            distinct(&|f| millions(f.budget as f64)),
            distinct(&|f| f.learner.clone())
        )
    }

    /// The numbers of seeds the curves have, sorted, each once.
    fn seed_counts(&self) -> Vec<usize> {
        let mut v: Vec<usize> = self
            .curves
            .values()
            .filter_map(|q| q.get(&self.main).map(|(s, _)| s.len()))
            .collect();
        v.sort();
        v.dedup();
        v
    }

    /// A panel's caption: the setting and each method's slots.
    fn caption(&self, setting: &str, methods: &[&String]) -> String {
        let slots: Vec<String> = methods
            .iter()
            .filter_map(|m| {
                let f = self.facts.get(&(setting.to_string(), m.to_string()))?;
                let unit = if f.slots == 1 { "slot" } else { "slots" };
                Some(format!("{} {} {unit}", method_title(m), f.slots))
            })
            .collect();
        match slots.is_empty() {
            true => setting_title(setting),
            false => format!("{} ({})", setting_title(setting), slots.join(", ")),
        }
    }
}

fn draw_panels<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    fig: &Figure,
) -> Result<(), String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| format!("drawing: {e:?}");
    root.fill(&WHITE).map_err(err)?;
    let root = root.titled(&fig.title(), ("sans-serif", 26)).map_err(err)?;
    let curves = fig.curves;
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
            .flat_map(|(_, q)| [q.get(&fig.main), q.get(&fig.control)])
            .flatten()
            .map(|(_, b)| b)
            .collect();
        let Some((x_max, lo, hi)) = extent(&bands) else {
            continue;
        };
        let pad = (hi - lo).max(1e-6) * 0.05;
        let names: Vec<&String> = methods.iter().map(|(m, _)| *m).collect();
        // Whole numbers where the range allows them; one decimal for a narrow one.
        let decimals = if hi - lo < 5.0 { 1 } else { 0 };
        let mut chart = ChartBuilder::on(area)
            .caption(fig.caption(setting, &names), ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(50)
            .y_label_area_size(80)
            .build_cartesian_2d(0.0..x_max, (lo - pad)..(hi + pad))
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("environment steps (millions)")
            .y_desc(fig.ylabel)
            .label_style(("sans-serif", 18))
            .axis_desc_style(("sans-serif", 18))
            .x_label_formatter(&|x| millions(x * 1e6))
            .y_label_formatter(&|y| format!("{y:.decimals$}"))
            .light_line_style(WHITE.mix(0.0))
            .draw()
            .map_err(err)?;
        // Where the panels differ in seeds (the title lists "3 / 5"), each curve names its own.
        let uneven = fig.seed_counts().len() > 1;
        for (place, (method, q)) in methods.iter().enumerate() {
            let color = method_color(method, place);
            let seeds = q.get(&fig.main).map_or(0, |(s, _)| s.len());
            let label = legend_label(method, seeds, uneven);
            draw_method(&mut chart, &label, method, color, q, fig.main, fig.control)?;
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

/// The priority method in blue, round-robin in red (matplotlib's first and fourth);
/// any other name (a variant run under its own name) by its place in the panel, in
/// matplotlib's next colours.
fn method_color(method: &str, place: usize) -> RGBColor {
    const OTHERS: [RGBColor; 4] = [
        RGBColor(44, 160, 44),
        RGBColor(255, 127, 14),
        RGBColor(148, 103, 189),
        RGBColor(140, 86, 75),
    ];
    match method {
        "priority" => RGBColor(31, 119, 180),
        "roundrobin" => RGBColor(214, 39, 40),
        _ => OTHERS[place % OTHERS.len()],
    }
}

/// A curve's legend entry: the method, and its seeds where `with_seeds`.
fn legend_label(method: &str, seeds: usize, with_seeds: bool) -> String {
    match (with_seeds, seeds) {
        (false, _) => method_title(method),
        (true, 1) => format!("{} (1 seed)", method_title(method)),
        (true, n) => format!("{} ({n} seeds)", method_title(method)),
    }
}

/// One method's curve in a panel, under `label`: its mean ± std band and mean line, and
/// for the priority method its control reward alone, dashed.
fn draw_method<'a, DB: DrawingBackend + 'a>(
    chart: &mut ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>,
    label: &str,
    method: &str,
    color: RGBColor,
    q: &MethodCurves,
    main: Quantity,
    control: Quantity,
) -> Result<(), String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| format!("drawing: {e:?}");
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
            .label(label)
            .legend(move |(x, y)| {
                // The band's shade behind the mean's line, as in the panel.
                EmptyElement::at((x, y))
                    + Rectangle::new([(0, -7), (24, 7)], color.mix(0.18).filled())
                    + PathElement::new(vec![(0, 0), (24, 0)], color.stroke_width(2))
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
                    DashedPathElement::new(vec![(x, y), (x + 24, y)], 6, 4, color.stroke_width(1))
                });
        }
    }

    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use protocol::Config;

    #[test]
    fn titles_name_setting_budget_and_learner_without_spurious_decimals() {
        assert_eq!(millions(10_000_000.0), "10");
        assert_eq!(millions(1_999_998.0), "2");
        assert_eq!(millions(500_000.0), "0.5");
        assert_eq!(millions(0.0), "0");
        assert_eq!(setting_title("multiwalker-6"), "Multiwalker N = 6");
        assert_eq!(setting_title("odd"), "odd");
        assert_eq!(method_title("roundrobin"), "round-robin");
        let defaults = LearnConfig::default();
        assert_eq!(learner_label(&defaults), "this project's learning");
        let fused = LearnConfig {
            update_engine: UpdateEngine::Fused,
            ..LearnConfig::default()
        };
        assert_eq!(
            learner_label(&fused),
            "this project's learning (fused engine)"
        );
        let sets: Vec<String> = protocol::config::PAPER_LEARN_OVERRIDES
            .iter()
            .map(|s| s.to_string())
            .collect();
        let base = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../launch/configs/coverage-3-priority.toml");
        let paper = Config::load(&base, &sets).unwrap().learn;
        assert_eq!(learner_label(&paper), "the paper code's learner");
    }

    #[test]
    fn curves_name_their_seeds_where_the_panels_differ() {
        assert_eq!(legend_label("roundrobin", 5, false), "round-robin");
        assert_eq!(legend_label("priority", 5, true), "priority (5 seeds)");
        assert_eq!(legend_label("roundrobin", 1, true), "round-robin (1 seed)");
    }
}
