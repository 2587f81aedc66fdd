//! A tiny palette rasteriser: convex polygons, thick lines, 8×8 bitmap text.

use font8x8::UnicodeFonts;

/// The palette (index = discriminant).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u8)]
pub enum Color {
    Grass = 0,
    Road,
    Marking,
    Ego,
    Circulating,
    Interacting,
    Exiting,
    Outline,
    Crash,
    HudBg,
    HudText,
}

/// RGB triples of [`Color`], flattened, padded to 16 entries.
pub fn palette() -> Vec<u8> {
    let rgb: [[u8; 3]; 16] = [
        [96, 140, 84],   // grass
        [100, 100, 100], // road
        [240, 240, 240], // marking
        [220, 40, 40],   // ego: red
        [245, 150, 30],  // circulating: orange
        [20, 150, 140],  // interacting: teal
        [40, 90, 210],   // exiting: blue
        [20, 20, 20],    // outline
        [255, 230, 0],   // crash marker: yellow
        [30, 30, 30],    // HUD background
        [235, 235, 235], // HUD text
        [0, 0, 0],
        [0, 0, 0],
        [0, 0, 0],
        [0, 0, 0],
        [0, 0, 0],
    ];
    rgb.concat()
}

pub struct Canvas {
    pub width: usize,
    pub height: usize,
    pub pixels: Vec<u8>,
}

impl Canvas {
    pub fn new(width: usize, height: usize, bg: Color) -> Self {
        Self {
            width,
            height,
            pixels: vec![bg as u8; width * height],
        }
    }

    #[inline]
    fn put(&mut self, x: i64, y: i64, c: Color) {
        if x >= 0 && y >= 0 && (x as usize) < self.width && (y as usize) < self.height {
            self.pixels[y as usize * self.width + x as usize] = c as u8;
        }
    }

    pub fn fill_rect(&mut self, x0: usize, y0: usize, w: usize, h: usize, c: Color) {
        for y in y0..(y0 + h).min(self.height) {
            for x in x0..(x0 + w).min(self.width) {
                self.pixels[y * self.width + x] = c as u8;
            }
        }
    }

    /// Fills a convex polygon (pixel centres inside all edges, either winding).
    pub fn fill_polygon(&mut self, pts: &[[f64; 2]], c: Color) {
        let (mut x0, mut y0, mut x1, mut y1) = (
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        );
        for p in pts {
            x0 = x0.min(p[0]);
            y0 = y0.min(p[1]);
            x1 = x1.max(p[0]);
            y1 = y1.max(p[1]);
        }
        if x1 < 0.0 || y1 < 0.0 || x0 > self.width as f64 || y0 > self.height as f64 {
            return;
        }
        let n = pts.len();
        for y in (y0.floor().max(0.0) as i64)..=(y1.ceil().min(self.height as f64 - 1.0) as i64) {
            for x in (x0.floor().max(0.0) as i64)..=(x1.ceil().min(self.width as f64 - 1.0) as i64)
            {
                let (px, py) = (x as f64 + 0.5, y as f64 + 0.5);
                let (mut pos, mut neg) = (false, false);
                for k in 0..n {
                    let (a, b) = (pts[k], pts[(k + 1) % n]);
                    let cross = (b[0] - a[0]) * (py - a[1]) - (b[1] - a[1]) * (px - a[0]);
                    pos |= cross > 0.0;
                    neg |= cross < 0.0;
                }
                if !(pos && neg) {
                    self.put(x, y, c);
                }
            }
        }
    }

    /// A line of the given width (pixels).
    pub fn line(&mut self, a: [f64; 2], b: [f64; 2], width: f64, c: Color) {
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let len = (dx * dx + dy * dy).sqrt();
        if len < 1e-9 {
            return;
        }
        let (nx, ny) = (-dy / len * width / 2.0, dx / len * width / 2.0);
        let quad = [
            [a[0] + nx, a[1] + ny],
            [b[0] + nx, b[1] + ny],
            [b[0] - nx, b[1] - ny],
            [a[0] - nx, a[1] - ny],
        ];
        self.fill_polygon(&quad, c);
    }

    /// Draws ASCII text with the 8×8 bitmap font.
    pub fn text(&mut self, x: usize, y: usize, s: &str, c: Color) {
        for (k, ch) in s.chars().enumerate() {
            let Some(glyph) = font8x8::BASIC_FONTS.get(ch) else {
                continue;
            };
            for (row, bits) in glyph.iter().enumerate() {
                for col in 0..8 {
                    if bits & (1 << col) != 0 {
                        self.put((x + 8 * k + col) as i64, (y + row) as i64, c);
                    }
                }
            }
        }
    }
}
