//! `pdc-plots animation`: an evaluated Multiwalker episode's frames as a looping GIF.

use std::collections::BTreeMap;
use std::path::Path;

use crate::figure5::read_trace;
use crate::write_atomic;

pub(crate) fn animation(
    eval_dir: &Path,
    out: &Path,
    name: &str,
    width: u32,
    every: usize,
) -> Result<(), String> {
    use plots::animation::{self, AnimationOptions};
    let frames = animation::frames(eval_dir).map_err(|e| e.to_string())?;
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
        svgs.push(animation::with_caption(&svg, &caption).map_err(|e| e.to_string())?);
    }
    let options = AnimationOptions {
        width,
        delay_cs: (4 * every.max(1)) as u16,
        font: std::env::var("PDC_FONT")
            .unwrap_or_else(|_| "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf".into())
            .into(),
    };
    let bytes = animation::gif(&svgs, &options).map_err(|e| e.to_string())?;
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
