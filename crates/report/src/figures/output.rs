//! Output: renders a [`Figure`] on the PNG and the SVG backend and writes
//! `<stem>.png` and `<stem>.svg`.

use std::ffi::OsString;
use std::path::{Path, PathBuf};

use plotters::prelude::*;

use super::text::Painter;
use super::{DrawResult, FigureError};
use crate::glyphs::Glyphs;

/// A figure drawable on any backend: plotters' backends are distinct types
/// and closures cannot be generic, so each figure kind implements this.
pub(super) trait Figure {
    fn draw<DB: DrawingBackend>(&self, p: &Painter<'_, DB>) -> DrawResult<DB>;
}

/// Renders `fig` to `<stem>.png` and `<stem>.svg`.
pub(super) fn write_both(
    stem: &Path,
    size: (u32, u32),
    glyphs: &'static Glyphs,
    fig: &impl Figure,
) -> Result<[PathBuf; 2], FigureError> {
    let png = with_ext(stem, "png");
    let svg = with_ext(stem, "svg");
    let draw_err = |file: &Path, message: String| FigureError::Draw {
        file: file.display().to_string(),
        message,
    };
    if let Some(dir) = png.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .map_err(|e| draw_err(&png, format!("creating {}: {e}", dir.display())))?;
    }
    {
        // Render into memory and encode with the png crate at its best compression:
        // these files are committed, and plotters' own saving uses `image`'s fastest level.
        let mut rgb = vec![0u8; 3 * size.0 as usize * size.1 as usize];
        {
            let root = BitMapBackend::with_buffer(&mut rgb, size).into_drawing_area();
            let painter = Painter {
                root: &root,
                glyphs: Some(glyphs),
            };
            fig.draw(&painter)
                .map_err(|e| draw_err(&png, e.to_string()))?;
            root.present().map_err(|e| draw_err(&png, e.to_string()))?;
        }
        let bytes = encode_png(size, &rgb).map_err(|e| draw_err(&png, e.to_string()))?;
        std::fs::write(&png, bytes).map_err(|e| draw_err(&png, e.to_string()))?;
    }
    {
        let root = SVGBackend::new(&svg, size).into_drawing_area();
        // SVG keeps whole strings as <text> elements: crisp, searchable and
        // editable; the viewer's text engine does the glyph placement.
        let painter = Painter {
            root: &root,
            glyphs: None,
        };
        fig.draw(&painter)
            .map_err(|e| draw_err(&svg, e.to_string()))?;
        root.present().map_err(|e| draw_err(&svg, e.to_string()))?;
    }
    Ok([png, svg])
}

/// 8-bit RGB pixels (rows top to bottom) as a PNG file.
fn encode_png(size: (u32, u32), rgb: &[u8]) -> Result<Vec<u8>, png::EncodingError> {
    let mut out = Vec::new();
    let mut enc = png::Encoder::new(&mut out, size.0, size.1);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    enc.set_compression(png::Compression::Best);
    enc.write_header()?.write_image_data(rgb)?;
    Ok(out)
}

/// `<stem>.<ext>`, appending rather than replacing so stems containing dots
/// (e.g. `fig.speed`) keep their full name.
pub(super) fn with_ext(stem: &Path, ext: &str) -> PathBuf {
    let mut s = OsString::from(stem.as_os_str());
    s.push(".");
    s.push(ext);
    PathBuf::from(s)
}
