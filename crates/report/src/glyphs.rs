//! Horizontal glyph metrics of the embedded TrueType font.
//!
//! Why: plotters 0.3.7 rasterises text with ab_glyph but places each glyph's
//! ink box at the pen position, dropping the glyph's left side bearing
//! (`px_bounds().min.x`). Letters then sit unevenly ("D T", "1. 5"). The
//! figures therefore draw PNG text one glyph at a time and add the bearing
//! themselves; this module reads the bearings (and advances) from the font's
//! `hhea`, `hmtx` and `cmap` tables. A minimal reader suffices because the
//! font is fixed and known to have a format-4 Unicode cmap.

/// Metrics needed to place glyphs the way ab_glyph would.
#[derive(Debug)]
pub(crate) struct Glyphs {
    data: &'static [u8],
    /// `ascender - descender` in font units: ab_glyph scales a font of
    /// "size" px so that this height spans `size` pixels.
    height_units: f32,
    hmtx: usize,
    n_hmetrics: u16,
    /// Offset of the (platform 3, encoding 1) format-4 cmap subtable.
    cmap4: usize,
}

fn u16_at(d: &[u8], off: usize) -> Option<u16> {
    Some(u16::from_be_bytes([*d.get(off)?, *d.get(off + 1)?]))
}

fn i16_at(d: &[u8], off: usize) -> Option<i16> {
    u16_at(d, off).map(|v| v as i16)
}

fn u32_at(d: &[u8], off: usize) -> Option<u32> {
    Some(u32::from_be_bytes([
        *d.get(off)?,
        *d.get(off + 1)?,
        *d.get(off + 2)?,
        *d.get(off + 3)?,
    ]))
}

impl Glyphs {
    /// Reads the tables; `None` if the font lacks what is needed.
    pub(crate) fn parse(data: &'static [u8]) -> Option<Self> {
        let n_tables = u16_at(data, 4)? as usize;
        let table = |tag: &[u8; 4]| -> Option<usize> {
            (0..n_tables).find_map(|i| {
                let rec = 12 + 16 * i;
                (data.get(rec..rec + 4)? == tag).then_some(())?;
                Some(u32_at(data, rec + 8)? as usize)
            })
        };
        let hhea = table(b"hhea")?;
        let ascender = f32::from(i16_at(data, hhea + 4)?);
        let descender = f32::from(i16_at(data, hhea + 6)?);
        let n_hmetrics = u16_at(data, hhea + 34)?;
        let hmtx = table(b"hmtx")?;
        let cmap = table(b"cmap")?;
        let n_sub = u16_at(data, cmap + 2)? as usize;
        let cmap4 = (0..n_sub).find_map(|i| {
            let rec = cmap + 4 + 8 * i;
            let (platform, encoding) = (u16_at(data, rec)?, u16_at(data, rec + 2)?);
            let sub = cmap + u32_at(data, rec + 4)? as usize;
            (platform == 3 && encoding == 1 && u16_at(data, sub)? == 4).then_some(sub)
        })?;
        let height_units = ascender - descender;
        (height_units > 0.0 && n_hmetrics > 0).then_some(Self {
            data,
            height_units,
            hmtx,
            n_hmetrics,
            cmap4,
        })
    }

    /// Glyph id of `c` via the format-4 cmap (Basic Multilingual Plane only).
    fn glyph_id(&self, c: char) -> Option<u16> {
        let cp = u16::try_from(u32::from(c)).ok()?;
        let (d, sub) = (self.data, self.cmap4);
        let seg_x2 = u16_at(d, sub + 6)? as usize;
        let ends = sub + 14;
        let starts = ends + seg_x2 + 2;
        let deltas = starts + seg_x2;
        let ranges = deltas + seg_x2;
        for i in 0..seg_x2 / 2 {
            if cp > u16_at(d, ends + 2 * i)? {
                continue;
            }
            let start = u16_at(d, starts + 2 * i)?;
            if cp < start {
                return None;
            }
            let delta = u16_at(d, deltas + 2 * i)?;
            let range_off = u16_at(d, ranges + 2 * i)? as usize;
            let gid = if range_off == 0 {
                cp.wrapping_add(delta)
            } else {
                let at = ranges + 2 * i + range_off + 2 * usize::from(cp - start);
                match u16_at(d, at)? {
                    0 => return None,
                    g => g.wrapping_add(delta),
                }
            };
            return (gid != 0).then_some(gid);
        }
        None
    }

    /// (advance width, left side bearing) of `c` in font units.
    fn h_metrics(&self, c: char) -> Option<(u16, i16)> {
        let gid = self.glyph_id(c)?;
        let n = self.n_hmetrics;
        if gid < n {
            let rec = self.hmtx + 4 * usize::from(gid);
            Some((u16_at(self.data, rec)?, i16_at(self.data, rec + 2)?))
        } else {
            // Glyphs past the last full record share its advance.
            let last = self.hmtx + 4 * usize::from(n - 1);
            let lsb = self.hmtx + 4 * usize::from(n) + 2 * usize::from(gid - n);
            Some((u16_at(self.data, last)?, i16_at(self.data, lsb)?))
        }
    }

    /// Pixels per font unit at plotters font size `size`.
    fn scale(&self, size: f64) -> f32 {
        size as f32 / self.height_units
    }

    /// Advance of `c` in pixels at font size `size` (0 for unknown glyphs).
    pub(crate) fn advance_px(&self, c: char, size: f64) -> f32 {
        self.h_metrics(c)
            .map_or(0.0, |(adv, _)| f32::from(adv) * self.scale(size))
    }

    /// Left side bearing of `c` in pixels at font size `size` (0 for
    /// unknown glyphs, which is what plotters assumes for every glyph).
    pub(crate) fn bearing_px(&self, c: char, size: f64) -> f32 {
        self.h_metrics(c)
            .map_or(0.0, |(_, lsb)| f32::from(lsb) * self.scale(size))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_dejavu_metrics() {
        let g = Glyphs::parse(crate::figures::text::FONT_BYTES).expect("font parses");
        // DejaVu Sans: ascender 1901, descender -483, 2048 units per em.
        assert_eq!(g.height_units, 2384.0);
        let (adv_a, _) = g.h_metrics('a').unwrap();
        let (adv_0, _) = g.h_metrics('0').unwrap();
        let (adv_1, lsb_1) = g.h_metrics('1').unwrap();
        // Digits are tabular; "1" has a wide bearing, which is what made
        // "1.512" look like "1. 512".
        assert_eq!(adv_0, adv_1);
        assert!(lsb_1 > 200, "lsb of '1' = {lsb_1}");
        assert!(adv_a > 1000 && adv_a < 1400);
        assert!(g.h_metrics('=').is_some() && g.h_metrics('–').is_some());
        assert_eq!(g.glyph_id('\u{10FFFF}'), None);
    }
}
