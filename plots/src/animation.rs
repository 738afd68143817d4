//! The evaluation's animation: the SVG frames the world draws of instance 0's traced
//! episode (`frames/frame-STEP.svg`), each with a caption from `trace.csv` (every agent's
//! 3-bit level, the slot winners), rasterised (resvg) and encoded as one looping GIF.

use std::path::{Path, PathBuf};

use resvg::{tiny_skia, usvg};

/// Why an animation could not be made (the frames, the font or the encoding; the
/// message says which and why).
#[derive(Debug, thiserror::Error)]
#[error("animation: {0}")]
pub struct AnimationError(String);

impl From<String> for AnimationError {
    fn from(message: String) -> Self {
        Self(message)
    }
}

impl From<&str> for AnimationError {
    fn from(message: &str) -> Self {
        Self(message.to_string())
    }
}

/// How the animation is drawn.
#[derive(Debug, Clone)]
pub struct AnimationOptions {
    /// Width of the GIF in pixels (the frames are scaled, aspect kept).
    pub width: u32,
    /// Time each frame is shown, in hundredths of a second.
    pub delay_cs: u16,
    /// The TrueType font the frames' text is set in.
    pub font: PathBuf,
}

/// The frames of an evaluation folder in step order: `(step, path)`.
pub fn frames(eval_dir: &Path) -> Result<Vec<(u64, PathBuf)>, AnimationError> {
    let dir = eval_dir.join("frames");
    let entries = std::fs::read_dir(&dir).map_err(|e| {
        format!(
            "{}: {e} (frames are drawn by evaluations of Multiwalker runs)",
            dir.display()
        )
    })?;
    let mut frames = Vec::new();
    for entry in entries {
        let path = entry.map_err(|e| format!("{}: {e}", dir.display()))?.path();
        let step = path
            .file_name()
            .and_then(|n| n.to_str())
            .and_then(|n| n.strip_prefix("frame-"))
            .and_then(|n| n.strip_suffix(".svg"))
            .and_then(|n| n.parse::<u64>().ok());
        if let Some(step) = step {
            frames.push((step, path));
        }
    }
    if frames.is_empty() {
        return Err(format!("{}: no frame-STEP.svg files", dir.display()).into());
    }
    frames.sort();
    Ok(frames)
}

/// Adds one line of text at the bottom of an SVG document.
pub fn with_caption(svg: &str, caption: &str) -> Result<String, AnimationError> {
    let end = svg
        .rfind("</svg>")
        .ok_or("a frame is not an SVG document")?;
    let escaped = caption
        .replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;");
    Ok(format!(
        "{}<rect x=\"0\" y=\"370\" width=\"800\" height=\"30\" fill=\"#ffffffcc\"/>\
         <text x=\"10\" y=\"391\" font-family=\"monospace\" font-size=\"15\" fill=\"#222\">{escaped}</text>{}",
        &svg[..end],
        &svg[end..]
    ))
}

/// Rasterises `frames` (SVG documents, each with its caption) into one looping GIF.
pub fn gif(frames: &[String], options: &AnimationOptions) -> Result<Vec<u8>, AnimationError> {
    let mut usvg_options = usvg::Options::default();
    let db = usvg_options.fontdb_mut();
    let font = std::fs::read(&options.font)
        .map_err(|e| format!("font {}: {e}", options.font.display()))?;
    db.load_font_data(font);
    let family = db
        .faces()
        .next()
        .and_then(|f| f.families.first())
        .map(|(name, _)| name.clone())
        .ok_or_else(|| format!("font {}: no face in it", options.font.display()))?;
    db.set_monospace_family(family.clone());
    db.set_sans_serif_family(family);
    let mut images = Vec::with_capacity(frames.len());
    for svg in frames {
        let tree = usvg::Tree::from_str(svg, &usvg_options).map_err(|e| format!("a frame: {e}"))?;
        let scale = options.width as f32 / tree.size().width();
        let height = (tree.size().height() * scale).round().max(1.0) as u32;
        let mut pixmap =
            tiny_skia::Pixmap::new(options.width, height).ok_or("a frame of zero size")?;
        pixmap.fill(tiny_skia::Color::WHITE);
        resvg::render(
            &tree,
            tiny_skia::Transform::from_scale(scale, scale),
            &mut pixmap.as_mut(),
        );
        images.push(pixmap);
    }
    let first = images.first().ok_or("no frames")?;
    let size = (
        u16::try_from(first.width()).map_err(|_| "GIF wider than 65535 px")?,
        u16::try_from(first.height()).map_err(|_| "GIF taller than 65535 px")?,
    );
    let mut out = Vec::new();
    {
        let mut encoder =
            gif::Encoder::new(&mut out, size.0, size.1, &[]).map_err(|e| e.to_string())?;
        encoder
            .set_repeat(gif::Repeat::Infinite)
            .map_err(|e| e.to_string())?;
        for pixmap in images {
            if (pixmap.width(), pixmap.height()) != (size.0 as u32, size.1 as u32) {
                return Err("frames differ in size".into());
            }
            let mut rgba = pixmap.take();
            let mut frame = gif::Frame::from_rgba_speed(size.0, size.1, &mut rgba, 10);
            frame.delay = options.delay_cs;
            encoder.write_frame(&frame).map_err(|e| e.to_string())?;
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    const SVG: &str = r##"<svg xmlns="http://www.w3.org/2000/svg" width="800" height="400" viewBox="0 0 800 400"><rect width="800" height="400" fill="#eef4fb"/><rect x="100" y="100" width="50" height="50" fill="#d9822b"/></svg>"##;

    fn font() -> PathBuf {
        std::env::var("PDC_FONT")
            .unwrap_or_else(|_| "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf".into())
            .into()
    }

    #[test]
    fn caption_is_escaped_text_before_the_end_of_the_document() {
        let s = with_caption(SVG, "slot: walker 1 <a&b>").unwrap();
        assert!(s.ends_with("</svg>"));
        assert!(s.contains("slot: walker 1 &lt;a&amp;b&gt;"));
        assert!(with_caption("<g/>", "x").is_err());
    }

    #[test]
    fn gif_has_one_image_per_frame_at_the_asked_width() {
        let frames: Vec<String> = (0..3)
            .map(|i| with_caption(SVG, &format!("step {i}")).unwrap())
            .collect();
        let options = AnimationOptions {
            width: 400,
            delay_cs: 8,
            font: font(),
        };
        let bytes = gif(&frames, &options).unwrap();
        let mut decoder = gif::DecodeOptions::new()
            .read_info(bytes.as_slice())
            .unwrap();
        assert_eq!((decoder.width(), decoder.height()), (400, 200));
        let mut n = 0;
        while let Some(frame) = decoder.read_next_frame().unwrap() {
            assert_eq!(frame.delay, 8);
            n += 1;
        }
        assert_eq!(n, 3);
    }

    #[test]
    fn a_missing_frames_folder_is_named() {
        let e = frames(Path::new("/nonexistent/eval-1"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("/nonexistent/eval-1/frames"), "{e}");
    }
}
