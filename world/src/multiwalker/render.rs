//! SVG pictures of a Multiwalker instance: terrain, hulls, legs and package, in a window
//! that follows the package.

use std::fmt::Write;

use super::Multiwalker;
use crate::env::Environment;

/// One frame as an SVG document (800 × 400 px, 40 px per metre).
pub fn svg(env: &Multiwalker, caption: &str) -> String {
    let (px, py, _) = env.package_position();
    let scale = 40.0;
    let (w, h) = (800.0f32, 400.0f32);
    let x0 = px - w / scale / 2.0;
    let y0 = py - h / scale * 0.6;
    let tx = |x: f32| (x - x0) * scale;
    let ty = |y: f32| h - (y - y0) * scale;
    let mut s = String::new();
    let _ = write!(
        s,
        r##"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" viewBox="0 0 {w} {h}"><rect width="{w}" height="{h}" fill="#eef4fb"/>"##
    );
    let (xs, ys) = env.terrain();
    let mut ground = format!("M {:.1} {:.1}", tx(xs[0]), h);
    for (x, y) in xs.iter().zip(ys) {
        let _ = write!(ground, " L {:.1} {:.1}", tx(*x), ty(*y));
    }
    let _ = write!(ground, " L {:.1} {:.1} Z", tx(*xs.last().unwrap()), h);
    let _ = write!(
        s,
        r##"<path d="{ground}" fill="#8fbf6a" stroke="#4d7a33" stroke-width="1.5"/>"##
    );
    for (kind, pts) in env.outlines() {
        let fill = match kind {
            1 => "#7a5fd6",
            2 => "#c9a0ff",
            _ => "#d9822b",
        };
        let points: Vec<String> = pts
            .iter()
            .map(|(x, y)| format!("{:.1},{:.1}", tx(*x), ty(*y)))
            .collect();
        let _ = write!(
            s,
            r##"<polygon points="{}" fill="{fill}" stroke="#222" stroke-width="1"/>"##,
            points.join(" ")
        );
    }
    // Each walker's index above its hull, as the traces and captions number them.
    for w in 0..env.n_agents() {
        let (hx, hy, _) = env.hull_position(w);
        let _ = write!(
            s,
            r##"<text x="{:.1}" y="{:.1}" font-family="monospace" font-size="16" fill="#222" text-anchor="middle">{w}</text>"##,
            tx(hx),
            ty(hy) - 28.0
        );
    }
    let _ = write!(
        s,
        r##"<text x="10" y="20" font-family="monospace" font-size="14" fill="#222">{caption} — package x = {px:.2} m</text></svg>"##
    );
    s
}
