//! `pdc-plots figure5`: one evaluation episode's priority levels, slot winners and
//! (Multiwalker) the hulls' and the package's x.

use std::path::Path;

use plotters::coord::Shift;
use plotters::element::DashedPathElement;
use plotters::prelude::*;

use crate::register_font;

/// One step of one agent in an evaluation trace.
pub(crate) struct TraceRow {
    pub(crate) step: f64,
    pub(crate) agent: usize,
    pub(crate) level: f64,
    pub(crate) slot: bool,
    pub(crate) hull_x: Option<f64>,
    pub(crate) package_x: Option<f64>,
}

pub(crate) fn read_trace(path: &Path) -> Result<Vec<TraceRow>, String> {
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

pub(crate) fn figure5(trace: &Path, out: &Path, name: &str) -> Result<(), String> {
    let rows = read_trace(trace)?;
    std::fs::create_dir_all(out).map_err(|e| format!("{}: {e}", out.display()))?;
    register_font()?;
    let svg = out.join(format!("{name}.svg"));
    let png = out.join(format!("{name}.png"));
    let source = trace_source(trace);
    draw_trace(
        SVGBackend::new(&svg, (1400, 900)).into_drawing_area(),
        &rows,
        &source,
    )?;
    draw_trace(
        BitMapBackend::new(&png, (1400, 900)).into_drawing_area(),
        &rows,
        &source,
    )?;
    println!("{}\n{}", svg.display(), png.display());
    Ok(())
}

/// Which policy the trace shows, from its path `RUN/eval-STEP/trace.csv`: the run,
/// its seed and the checkpoint's step ("multiwalker-6 priority, seed 1, checkpoint at
/// step 714286"); the path itself where it is not laid out so.
pub(crate) fn trace_source(trace: &Path) -> String {
    let named = || {
        let eval = trace.parent()?;
        let step = eval.file_name()?.to_str()?.strip_prefix("eval-")?;
        let run = eval.parent()?.file_name()?.to_str()?;
        let (setting, method, seed) = launch::results::parse_run_name(run)?;
        Some(format!(
            "{setting} {method}, seed {seed}, checkpoint at step {step}"
        ))
    };
    named().unwrap_or_else(|| trace.display().to_string())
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
    source: &str,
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
    draw_levels(&top, rows, n, steps, source)?;
    if let Some(bottom) = bottom {
        draw_positions(&bottom, rows, n, steps)?;
    }
    root.present().map_err(err)?;
    Ok(())
}

/// The upper panel: each agent's 3-bit level over the steps, the slot winner marked.
fn draw_levels<DB: DrawingBackend>(
    top: &DrawingArea<DB, Shift>,
    rows: &[TraceRow],
    n: usize,
    steps: f64,
    source: &str,
) -> Result<(), String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| format!("drawing: {e:?}");
    let mut chart = ChartBuilder::on(top)
        .caption(
            format!("Each agent's 3-bit priority level, slot winner marked: {source}"),
            ("sans-serif", 22),
        )
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..steps.max(1.0), -0.5..7.5)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("step")
        .y_desc("priority level")
        .label_style(("sans-serif", 18))
        .axis_desc_style(("sans-serif", 18))
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_labels(8)
        .y_label_formatter(&|y| format!("{y:.0}"))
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
    crate::draw_legend(&mut chart, SeriesLabelPosition::UpperRight)?;
    Ok(())
}

/// The lower panel (Multiwalker): every hull's x and the package's, dashed.
fn draw_positions<DB: DrawingBackend>(
    bottom: &DrawingArea<DB, Shift>,
    rows: &[TraceRow],
    n: usize,
    steps: f64,
) -> Result<(), String> {
    let err = |e: DrawingAreaErrorKind<DB::ErrorType>| format!("drawing: {e:?}");
    let xs = rows.iter().flat_map(|r| [r.hull_x, r.package_x]).flatten();
    let (lo, hi) = xs.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
        (a.min(x), b.max(x))
    });
    let mut chart = ChartBuilder::on(bottom)
        .margin(12)
        .x_label_area_size(45)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..steps.max(1.0), (lo - 0.5)..(hi + 0.5))
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("step")
        .y_desc("x (m)")
        .label_style(("sans-serif", 18))
        .axis_desc_style(("sans-serif", 18))
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_label_formatter(&|y| format!("{y:.0}"))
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
        .legend(|(x, y)| {
            DashedPathElement::new(vec![(x, y), (x + 24, y)], 6, 4, BLACK.stroke_width(2))
        });
    crate::draw_legend(&mut chart, SeriesLabelPosition::UpperLeft)?;

    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_trace_names_its_run_seed_and_checkpoint() {
        let p = Path::new("/x/runs/fig/multiwalker-6-priority-s2/eval-714286/trace.csv");
        assert_eq!(
            trace_source(p),
            "multiwalker-6 priority, seed 2, checkpoint at step 714286"
        );
        let odd = Path::new("elsewhere/trace.csv");
        assert_eq!(trace_source(odd), "elsewhere/trace.csv");
    }
}
