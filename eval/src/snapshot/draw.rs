//! Drawing primitives for the snapshot: an RGB8 canvas with clipped pixel
//! writes, alpha blending, filled rectangles, thick solid / dashed /
//! multi-colour strokes along lines and closed polygons, text in the shared
//! 5x7 font ([`ecofusion_drivers::font`]), and blits. Everything outside the
//! canvas is clipped; no coordinate (huge, negative, NaN) panics.
//!
//! ```
//! use ecofusion_eval::snapshot::draw::{Canvas, Stroke};
//! let mut c = Canvas::new(8, 6, [0, 0, 0]);
//! c.rect([1.0, 1.0, 4.0, 3.0], &Stroke::solid([255, 0, 0], 1));
//! assert_eq!(c.pixel(1, 1), Some([255, 0, 0]));
//! assert_eq!(c.pixel(2, 2), Some([0, 0, 0])); // outline only
//! c.rect([-1e12, 2.0, 1e12, f64::NAN], &Stroke::solid([9, 9, 9], 3)); // clipped / skipped
//! ```

use ecofusion_drivers::font;

/// An RGB colour.
pub type Rgb = [u8; 3];

/// A tightly packed RGB8 image.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Canvas {
    width: usize,
    height: usize,
    data: Vec<u8>,
}

/// How a line is drawn: `width` pixels thick (a square brush), along a
/// repeating pattern of `dash`-pixel segments whose colours are `pattern`
/// in turn (`None`: a gap).
#[derive(Debug, Clone, PartialEq)]
pub struct Stroke {
    /// Brush size, pixels (0 draws nothing).
    pub width: usize,
    /// Length of each pattern segment, pixels.
    pub dash: f64,
    /// Segment colours in turn; `None` leaves a gap.
    pub pattern: Vec<Option<Rgb>>,
}

impl Stroke {
    /// One colour, unbroken.
    pub fn solid(c: Rgb, width: usize) -> Self {
        Stroke { width, dash: 1.0, pattern: vec![Some(c)] }
    }
    /// `c` for `dash` pixels, then a gap of `dash` pixels.
    pub fn dashed(c: Rgb, width: usize, dash: f64) -> Self {
        Stroke { width, dash, pattern: vec![Some(c), None] }
    }
    /// `dash`-pixel segments cycling through `colours` with no gap (a box
    /// fused from several branches). Empty `colours` draws nothing.
    pub fn multi(colours: &[Rgb], width: usize, dash: f64) -> Self {
        Stroke { width, dash, pattern: colours.iter().map(|&c| Some(c)).collect() }
    }

    fn colour_at(&self, s: f64) -> Option<Rgb> {
        if self.pattern.is_empty() {
            return None;
        }
        let dash = if self.dash.is_finite() && self.dash > 0.0 { self.dash } else { 1.0 };
        let k = (s / dash).floor().rem_euclid(self.pattern.len() as f64) as usize;
        self.pattern[k.min(self.pattern.len() - 1)]
    }
}

/// Blends `c` over `base` with opacity `alpha` in [0, 1].
///
/// ```
/// use ecofusion_eval::snapshot::draw::blend;
/// assert_eq!(blend([100, 0, 255], [200, 255, 255], 0.5), [150, 128, 255]);
/// ```
pub fn blend(base: Rgb, c: Rgb, alpha: f32) -> Rgb {
    let a = if alpha.is_nan() { 0.0 } else { alpha.clamp(0.0, 1.0) };
    std::array::from_fn(|k| (base[k] as f32 * (1.0 - a) + c[k] as f32 * a).round() as u8)
}

/// Clips the segment `a`-`b` to the box `[lo, hi]` (Liang-Barsky); returns
/// the parameters `t0 <= t1` in [0, 1] of the part inside, `None` if none is.
fn clip_segment(a: [f64; 2], b: [f64; 2], lo: [f64; 2], hi: [f64; 2]) -> Option<(f64, f64)> {
    let d = [b[0] - a[0], b[1] - a[1]];
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for k in 0..2 {
        for (p, q) in [(-d[k], a[k] - lo[k]), (d[k], hi[k] - a[k])] {
            if p == 0.0 {
                if q < 0.0 {
                    return None;
                }
            } else {
                let r = q / p;
                if p < 0.0 {
                    t0 = t0.max(r);
                } else {
                    t1 = t1.min(r);
                }
            }
        }
    }
    (t0 <= t1).then_some((t0, t1))
}

impl Canvas {
    /// A `width` x `height` canvas filled with `bg`.
    pub fn new(width: usize, height: usize, bg: Rgb) -> Self {
        let mut data = Vec::with_capacity(width * height * 3);
        for _ in 0..width * height {
            data.extend_from_slice(&bg);
        }
        Canvas { width, height, data }
    }

    /// A canvas holding a packed image: `channels` 3 (RGB8) or 1 (Gray8,
    /// copied into all three channels), rows `stride` bytes apart. `None`
    /// if `data` is too short or `channels` is neither.
    pub fn from_image(width: usize, height: usize, stride: usize, channels: usize, data: &[u8]) -> Option<Self> {
        if !(channels == 1 || channels == 3) || stride < width * channels {
            return None;
        }
        if height > 0 && data.len() < (height - 1) * stride + width * channels {
            return None;
        }
        let mut out = Vec::with_capacity(width * height * 3);
        for y in 0..height {
            let row = &data[y * stride..y * stride + width * channels];
            if channels == 3 {
                out.extend_from_slice(row);
            } else {
                for &v in row {
                    out.extend_from_slice(&[v, v, v]);
                }
            }
        }
        Some(Canvas { width, height, data: out })
    }

    /// Width, pixels.
    pub fn width(&self) -> usize {
        self.width
    }
    /// Height, pixels.
    pub fn height(&self) -> usize {
        self.height
    }
    /// The RGB8 bytes, row by row.
    pub fn data(&self) -> &[u8] {
        &self.data
    }

    /// The pixel at `(x, y)`, `None` outside.
    pub fn pixel(&self, x: usize, y: usize) -> Option<Rgb> {
        (x < self.width && y < self.height).then(|| {
            let i = (y * self.width + x) * 3;
            [self.data[i], self.data[i + 1], self.data[i + 2]]
        })
    }

    /// Sets `(x, y)` to `c`; outside the canvas does nothing.
    pub fn put(&mut self, x: i64, y: i64, c: Rgb) {
        if x >= 0 && y >= 0 && (x as usize) < self.width && (y as usize) < self.height {
            let i = (y as usize * self.width + x as usize) * 3;
            self.data[i..i + 3].copy_from_slice(&c);
        }
    }

    /// Blends `c` over `(x, y)` with opacity `alpha`; outside does nothing.
    pub fn blend(&mut self, x: i64, y: i64, c: Rgb, alpha: f32) {
        if x >= 0 && y >= 0 && (x as usize) < self.width && (y as usize) < self.height {
            let i = (y as usize * self.width + x as usize) * 3;
            let b = blend([self.data[i], self.data[i + 1], self.data[i + 2]], c, alpha);
            self.data[i..i + 3].copy_from_slice(&b);
        }
    }

    /// Blends `c` with opacity `alpha` over the pixels `x0 <= x < x1`,
    /// `y0 <= y < y1` (clipped).
    pub fn fill_rect(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, c: Rgb, alpha: f32) {
        let (x0, x1) = (x0.max(0), x1.min(self.width as i64));
        let (y0, y1) = (y0.max(0), y1.min(self.height as i64));
        for y in y0..y1 {
            for x in x0..x1 {
                self.blend(x, y, c, alpha);
            }
        }
    }

    fn brush(&mut self, x: f64, y: f64, width: usize, c: Rgb) {
        let (px, py) = (x.floor() as i64, y.floor() as i64);
        let lo = (width as i64 - 1) / 2;
        for dy in 0..width as i64 {
            for dx in 0..width as i64 {
                self.put(px - lo + dx, py - lo + dy, c);
            }
        }
    }

    /// Strokes the segment `a`-`b`, the pattern starting at arc length
    /// `phase`; returns the arc length at `b` (to continue a pattern along
    /// a path). Pixels: the brush is centred on `floor` of each sample point,
    /// one sample per pixel step. Non-finite points draw nothing.
    pub fn line_from(&mut self, a: [f64; 2], b: [f64; 2], stroke: &Stroke, phase: f64) -> f64 {
        let len = ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2)).sqrt();
        if !len.is_finite() || a.iter().chain(&b).any(|v| !v.is_finite()) || stroke.width == 0 {
            return phase;
        }
        let m = stroke.width as f64 + 1.0;
        let Some((t0, t1)) = clip_segment(a, b, [-m, -m], [self.width as f64 + m, self.height as f64 + m]) else {
            return phase + len;
        };
        let (dx, dy) = (b[0] - a[0], b[1] - a[1]);
        let steps = ((dx.abs().max(dy.abs())) * (t1 - t0)).ceil().max(0.0) as usize;
        for k in 0..=steps {
            let t = if steps == 0 { t0 } else { t0 + (t1 - t0) * k as f64 / steps as f64 };
            if let Some(c) = stroke.colour_at(phase + t * len) {
                self.brush(a[0] + t * dx, a[1] + t * dy, stroke.width, c);
            }
        }
        phase + len
    }

    /// Strokes the segment `a`-`b`.
    pub fn line(&mut self, a: [f64; 2], b: [f64; 2], stroke: &Stroke) {
        self.line_from(a, b, stroke, 0.0);
    }

    /// Strokes the closed polygon through `points`, the pattern running on
    /// around it.
    pub fn polygon(&mut self, points: &[[f64; 2]], stroke: &Stroke) {
        let mut s = 0.0;
        for i in 0..points.len() {
            s = self.line_from(points[i], points[(i + 1) % points.len()], stroke, s);
        }
    }

    /// Strokes the outline of the box `[x1, y1, x2, y2]` (pixels; the
    /// corner pixels `floor(x1), floor(y1)` and `floor(x2), floor(y2)` are on it).
    pub fn rect(&mut self, b: [f64; 4], stroke: &Stroke) {
        self.polygon(&[[b[0], b[1]], [b[2], b[1]], [b[2], b[3]], [b[0], b[3]]], stroke);
    }

    /// Draws `s` in the 5x7 font, each font pixel a `scale` x `scale`
    /// block, top-left at `(x, y)`; with `shadow`, a dark copy one pixel
    /// down and right first.
    pub fn text(&mut self, x: i64, y: i64, s: &str, scale: usize, c: Rgb, shadow: bool) {
        let sc = scale as i64;
        let passes: &[(i64, Rgb)] = if shadow { &[(1, [0, 0, 0]), (0, c)] } else { &[(0, c)] };
        for &(off, colour) in passes {
            for (gx, gy) in font::text_cells(s) {
                for dy in 0..sc {
                    for dx in 0..sc {
                        self.put(x + gx as i64 * sc + dx + off, y + gy as i64 * sc + dy + off, colour);
                    }
                }
            }
        }
    }

    /// Copies `src` with its top-left at `(x, y)` (clipped).
    pub fn blit(&mut self, src: &Canvas, x: i64, y: i64) {
        for sy in 0..src.height {
            for sx in 0..src.width {
                let i = (sy * src.width + sx) * 3;
                self.put(x + sx as i64, y + sy as i64, [src.data[i], src.data[i + 1], src.data[i + 2]]);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const BG: Rgb = [10, 20, 30];
    const RED: Rgb = [255, 0, 0];

    fn changed(c: &Canvas) -> Vec<(usize, usize)> {
        let mut v = Vec::new();
        for y in 0..c.height() {
            for x in 0..c.width() {
                if c.pixel(x, y) != Some(BG) {
                    v.push((x, y));
                }
            }
        }
        v
    }

    #[test]
    fn a_box_at_known_coordinates_changes_exactly_its_outline() {
        let mut c = Canvas::new(40, 30, BG);
        c.rect([10.0, 5.0, 20.0, 12.0], &Stroke::solid(RED, 1));
        let mut want = Vec::new();
        for y in 5..=12 {
            for x in 10..=20 {
                if x == 10 || x == 20 || y == 5 || y == 12 {
                    want.push((x, y));
                }
            }
        }
        assert_eq!(changed(&c), want);
        assert!(want.iter().all(|&(x, y)| c.pixel(x, y) == Some(RED)));
        // Fractional corners land on their floor.
        let mut d = Canvas::new(40, 30, BG);
        d.rect([10.6, 5.2, 20.9, 12.99], &Stroke::solid(RED, 1));
        assert_eq!(changed(&d), want);
    }

    #[test]
    fn thick_strokes_grow_inwards_and_outwards() {
        let mut c = Canvas::new(40, 30, BG);
        c.line([5.0, 10.0], [15.0, 10.0], &Stroke::solid(RED, 3));
        let ch = changed(&c);
        assert_eq!(ch.len(), 13 * 3);
        assert!(ch.iter().all(|&(x, y)| (4..=16).contains(&x) && (9..=11).contains(&y)), "{ch:?}");
        let mut c = Canvas::new(40, 30, BG);
        c.line([5.0, 10.0], [15.0, 10.0], &Stroke::solid(RED, 2));
        assert!(changed(&c).iter().all(|&(_, y)| y == 10 || y == 11));
    }

    #[test]
    fn dashes_alternate_and_multi_colour_cycles_without_gaps() {
        let mut c = Canvas::new(30, 3, BG);
        c.line([0.0, 1.0], [19.0, 1.0], &Stroke::dashed(RED, 1, 4.0));
        let row: Vec<bool> = (0..20).map(|x| c.pixel(x, 1) == Some(RED)).collect();
        let want: Vec<bool> = (0..20).map(|x| (x / 4) % 2 == 0).collect();
        assert_eq!(row, want);
        let (a, b) = ([0, 255, 0], [0, 0, 255]);
        let mut c = Canvas::new(30, 3, BG);
        c.line([0.0, 1.0], [19.0, 1.0], &Stroke::multi(&[a, b], 1, 5.0));
        for x in 0..20 {
            assert_eq!(c.pixel(x, 1), Some(if (x / 5) % 2 == 0 { a } else { b }), "x {x}");
        }
        // The pattern runs on around a polygon: the second side starts where the first ended.
        let mut c = Canvas::new(30, 30, BG);
        c.rect([0.0, 0.0, 6.0, 6.0], &Stroke::multi(&[a, b], 1, 4.0));
        assert_eq!(c.pixel(6, 1), Some(b), "arc length 7 is in the second dash");
        assert_eq!(c.pixel(6, 3), Some(a), "arc length 9 is in the third dash");
    }

    #[test]
    fn out_of_image_and_non_finite_shapes_are_clipped_not_panics() {
        let mut c = Canvas::new(20, 10, BG);
        c.rect([-50.0, -50.0, 500.0, 5.0], &Stroke::solid(RED, 2));
        // Only the bottom edge (y = 5, thickness 2: rows 5 and 6) is inside.
        let ch = changed(&c);
        assert_eq!(ch.len(), 20 * 2, "{ch:?}");
        assert!(ch.iter().all(|&(_, y)| y == 5 || y == 6));
        let t = std::time::Instant::now();
        for b in [
            [-1e15, -1e15, 1e15, 1e15],
            [f64::NAN, 0.0, 5.0, 5.0],
            [0.0, f64::INFINITY, 5.0, 5.0],
            [1e300, 1e300, -1e300, 1e300],
            [100.0, 100.0, 200.0, 200.0],
        ] {
            let mut d = Canvas::new(20, 10, BG);
            d.rect(b, &Stroke::dashed(RED, 3, 2.0));
        }
        assert!(t.elapsed().as_secs_f64() < 1.0, "clipping, not stepping through 1e15 pixels");
        let mut d = Canvas::new(20, 10, BG);
        d.rect([100.0, 100.0, 200.0, 200.0], &Stroke::solid(RED, 3));
        assert!(changed(&d).is_empty());
        d.fill_rect(-5, -5, 1000, 2, RED, 1.0);
        assert_eq!(changed(&d).len(), 20 * 2);
        d.text(-100, -100, "car 0.9", 3, RED, true);
        d.text(15, 8, "xyz", 2, RED, true);
        d.blit(&Canvas::new(50, 50, RED), -10, -10);
        assert_eq!(changed(&d).len(), 200);
        let _ = Canvas::new(0, 0, BG).pixel(0, 0);
    }

    #[test]
    fn alpha_blending_and_image_import() {
        let mut c = Canvas::new(4, 4, [100, 100, 100]);
        c.fill_rect(0, 0, 2, 2, [200, 0, 100], 0.25);
        assert_eq!(c.pixel(1, 1), Some([125, 75, 100]));
        assert_eq!(c.pixel(2, 2), Some([100, 100, 100]));
        c.blend(3, 3, [0, 0, 0], f32::NAN);
        assert_eq!(c.pixel(3, 3), Some([100, 100, 100]));
        // Gray8 with a padded stride.
        let g = Canvas::from_image(2, 2, 3, 1, &[1, 2, 99, 3, 4]).unwrap();
        assert_eq!(g.data(), &[1, 1, 1, 2, 2, 2, 3, 3, 3, 4, 4, 4]);
        assert!(Canvas::from_image(2, 2, 3, 1, &[1, 2, 99, 3]).is_none(), "too short");
        assert!(Canvas::from_image(2, 2, 6, 4, &[0; 24]).is_none(), "RGBA is not accepted");
    }

    #[test]
    fn text_draws_the_shared_font_scaled() {
        let mut c = Canvas::new(20, 20, BG);
        c.text(2, 3, "-", 2, RED, false);
        // "-" is row 3 of the glyph, five font pixels: a 10 x 2 block at y 3 + 6.
        let ch = changed(&c);
        assert_eq!(ch.len(), 20);
        assert!(ch.iter().all(|&(x, y)| (2..12).contains(&x) && (9..11).contains(&y)), "{ch:?}");
        let mut c = Canvas::new(20, 20, BG);
        c.text(2, 3, "-", 1, RED, true);
        assert_eq!(c.pixel(2, 6), Some(RED));
        assert_eq!(c.pixel(7, 7), Some([0, 0, 0]), "shadow one pixel down-right of the last font pixel");
    }
}
