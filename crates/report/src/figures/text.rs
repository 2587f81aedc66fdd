//! Text: the embedded font, its registration with plotters, and a
//! [`Painter`] that places text the same way on every backend (glyph by
//! glyph for PNG, whole strings for SVG). Also the formatting of numbers
//! shown as text (tick labels, marker values).

use std::path::Path;
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};
use plotters::style::{FontStyle, FontTransform};

use super::{DrawResult, FigureError};
use crate::glyphs::Glyphs;

/// DejaVu Sans (Bitstream Vera licence, see `assets/LICENSE-DejaVu.txt`).
pub(crate) static FONT_BYTES: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");
/// Family name the font is registered under (plotters' default family).
const FONT: &str = "sans-serif";

/// Registers the embedded font with plotters once per process and reads its
/// glyph metrics. The outcome is cached, so a broken font is reported on
/// every call instead of panicking.
pub(super) fn ensure_font(stem: &Path) -> Result<&'static Glyphs, FigureError> {
    static FONT_STATE: OnceLock<Option<Glyphs>> = OnceLock::new();
    FONT_STATE
        .get_or_init(|| {
            plotters::style::register_font(FONT, FontStyle::Normal, FONT_BYTES).ok()?;
            Glyphs::parse(FONT_BYTES)
        })
        .as_ref()
        .ok_or_else(|| FigureError::Draw {
            file: stem.display().to_string(),
            message: "embedded DejaVu Sans font could not be loaded".into(),
        })
}

/// The root drawing area plus the text placement strategy for its backend.
pub(super) struct Painter<'a, DB: DrawingBackend> {
    pub(super) root: &'a DrawingArea<DB, Shift>,
    /// `Some` for raster output: draw text glyph by glyph with corrected
    /// bearings; `None`: hand whole strings to the backend.
    pub(super) glyphs: Option<&'static Glyphs>,
}

fn font(size: f64, colour: RGBColor) -> TextStyle<'static> {
    (FONT, size).into_font().color(&colour)
}

/// Width of `s` in pixels as plotters lays it out (advances plus kerning).
pub(super) fn text_width(s: &str, size: f64) -> i32 {
    (FONT, size)
        .into_font()
        .box_size(s)
        .map_or(s.chars().count() as i32 * (size * 0.5) as i32, |(w, _)| {
            w as i32
        })
}

/// Size, colour and anchoring of one piece of text.
#[derive(Clone, Copy)]
pub(super) struct Txt {
    size: f64,
    colour: RGBColor,
    h: HPos,
    v: VPos,
    /// Rotated to read bottom-to-top (y axis labels).
    vertical: bool,
}

impl Txt {
    pub(super) fn new(size: f64, colour: RGBColor, h: HPos, v: VPos) -> Self {
        Self {
            size,
            colour,
            h,
            v,
            vertical: false,
        }
    }

    pub(super) fn vertical(self) -> Self {
        Self {
            vertical: true,
            ..self
        }
    }
}

impl<DB: DrawingBackend> Painter<'_, DB> {
    /// Draws `s` anchored at `pos` (absolute pixels).
    pub(super) fn text(&self, s: &str, pos: (i32, i32), t: Txt) -> DrawResult<DB> {
        let Txt {
            size,
            colour,
            h,
            v,
            vertical,
        } = t;
        let transform = if vertical {
            FontTransform::Rotate270
        } else {
            FontTransform::None
        };
        debug_assert!(size % 2.0 == 0.0, "odd font size {size}");
        let Some(glyphs) = self.glyphs else {
            let style = font(size, colour).pos(Pos::new(h, v)).transform(transform);
            return self.root.draw_text(s, &style, pos);
        };
        let style = font(size, colour)
            .pos(Pos::new(HPos::Left, v))
            .transform(transform);
        let total = text_width(s, size) as f32;
        let start = match h {
            HPos::Left => 0.0,
            HPos::Center => -total / 2.0,
            HPos::Right => -total,
        };
        let mut buf = [0u8; 4];
        for (i, c) in s.char_indices() {
            if c.is_whitespace() {
                continue;
            }
            // Pen position from plotters' own layout of the prefix (so
            // kerning matches its width estimate), plus the bearing that
            // plotters' rasteriser drops.
            let end = i + c.len_utf8();
            let pen = text_width(&s[..end], size) as f32 - glyphs.advance_px(c, size);
            let off = (start + pen).round() as i32 + glyphs.bearing_px(c, size).floor() as i32;
            let at = if vertical {
                (pos.0, pos.1 - off)
            } else {
                (pos.0 + off, pos.1)
            };
            self.root.draw_text(c.encode_utf8(&mut buf), &style, at)?;
        }
        Ok(())
    }
}

/// Tick labels with the fewest decimals that still show every tick value
/// exactly (plotters' defaults can print `5.0` or float noise).
pub(super) fn tick_labels(ticks: &[f64]) -> Vec<String> {
    let mut sorted: Vec<f64> = ticks.to_vec();
    sorted.sort_by(f64::total_cmp);
    let step = sorted
        .windows(2)
        .map(|w| w[1] - w[0])
        .filter(|d| *d > 0.0)
        .fold(f64::INFINITY, f64::min);
    let scale = if step.is_finite() {
        step
    } else {
        sorted.first().map_or(1.0, |v| v.abs().max(1e-12))
    };
    let decimals = (0..=12)
        .find(|&d| {
            let f = 10f64.powi(d);
            sorted
                .iter()
                .all(|v| ((v * f).round() / f - v).abs() <= scale * 1e-6)
        })
        .unwrap_or(12) as usize;
    ticks
        .iter()
        // `+ 0.0` turns -0.0 into 0.0 so no "-0" label appears.
        .map(|v| format!("{:.*}", decimals, v + 0.0))
        .collect()
}

/// Marker values: 3 decimals for values of order one (entropies in nats),
/// one for large values.
pub(super) fn fmt_value(v: f64) -> String {
    if v.abs() >= 100.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.3}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tick_labels_use_just_enough_decimals() {
        let l = |t: &[f64]| tick_labels(t);
        assert_eq!(l(&[5.0, 10.0, 15.0]), ["5", "10", "15"]);
        assert_eq!(l(&[0.0, 0.2, 0.4]), ["0.0", "0.2", "0.4"]);
        assert_eq!(l(&[0.25, 0.5, 0.75]), ["0.25", "0.50", "0.75"]);
        assert_eq!(l(&[-0.0, 1e-5, 2e-5]), ["0.00000", "0.00001", "0.00002"]);
        assert_eq!(l(&[0.1 + 0.2, 0.4]), ["0.3", "0.4"]);
        assert_eq!(l(&[3.0]), ["3"]);
        assert!(l(&[]).is_empty());
    }
}
