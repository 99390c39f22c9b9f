//! Pixel primitives on an [`Image`]: rectangles, anti-aliased thick lines and disks, all clipped.

use crate::Image;

/// What the primitives draw on.
pub(crate) type Canvas = Image;

/// An opaque colour.
pub(crate) type Rgb = [u8; 3];

pub(crate) const WHITE: Rgb = [255, 255, 255];
pub(crate) const BLACK: Rgb = [0, 0, 0];
pub(crate) const AXIS: Rgb = [51, 51, 51];
pub(crate) const GRID: Rgb = [230, 230, 230];
pub(crate) const MUTED: Rgb = [128, 128, 128];

/// A pixel rectangle, half-open: `x0 <= x < x1`, `y0 <= y < y1`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Rect {
    pub x0: i64,
    pub y0: i64,
    pub x1: i64,
    pub y1: i64,
}

impl Rect {
    pub fn width(&self) -> i64 {
        self.x1 - self.x0
    }

    pub fn height(&self) -> i64 {
        self.y1 - self.y0
    }
}

impl Image {
    /// A `width` x `height` image filled with `background`.
    pub(crate) fn filled(width: u32, height: u32, background: Rgb) -> Image {
        let n = width as usize * height as usize;
        let mut rgba = Vec::with_capacity(n * 4);
        for _ in 0..n {
            rgba.extend_from_slice(&[background[0], background[1], background[2], 255]);
        }
        Image { width, height, rgba }
    }

    /// The whole image as a rectangle.
    pub(crate) fn bounds(&self) -> Rect {
        Rect { x0: 0, y0: 0, x1: i64::from(self.width), y1: i64::from(self.height) }
    }

    fn offset(&self, x: i64, y: i64) -> Option<usize> {
        if x < 0 || y < 0 || x >= i64::from(self.width) || y >= i64::from(self.height) {
            return None;
        }
        let i = (y as usize * self.width as usize + x as usize) * 4;
        (i + 4 <= self.rgba.len()).then_some(i)
    }

    /// The RGBA value at (`x`, `y`), `None` outside the image.
    pub(crate) fn get(&self, x: i64, y: i64) -> Option<[u8; 4]> {
        self.offset(x, y).map(|i| [self.rgba[i], self.rgba[i + 1], self.rgba[i + 2], self.rgba[i + 3]])
    }

    /// Mixes `color` into the pixel with weight `alpha` (0..=1); pixels outside are ignored.
    pub(crate) fn blend(&mut self, x: i64, y: i64, color: Rgb, alpha: f64) {
        let Some(i) = self.offset(x, y) else { return };
        if alpha.is_nan() || alpha <= 0.0 {
            return;
        }
        let a = alpha.min(1.0);
        for (k, &c) in color.iter().enumerate() {
            let old = f64::from(self.rgba[i + k]);
            self.rgba[i + k] = (old + (f64::from(c) - old) * a).round().clamp(0.0, 255.0) as u8;
        }
        self.rgba[i + 3] = 255;
    }

    /// Fills a `w` x `h` rectangle at (`x`, `y`), clipped to the image.
    pub(crate) fn fill_rect(&mut self, x: i64, y: i64, w: i64, h: i64, color: Rgb) {
        self.blend_rect(Rect { x0: x, y0: y, x1: x.saturating_add(w), y1: y.saturating_add(h) }, color, 1.0);
    }

    /// Mixes `color` with weight `alpha` into every pixel of `r`, clipped to the image.
    pub(crate) fn blend_rect(&mut self, r: Rect, color: Rgb, alpha: f64) {
        let b = self.bounds();
        for y in r.y0.max(b.y0)..r.y1.min(b.y1) {
            for x in r.x0.max(b.x0)..r.x1.min(b.x1) {
                self.blend(x, y, color, alpha);
            }
        }
    }

    /// One-pixel outline of `r`.
    pub(crate) fn outline(&mut self, r: Rect, color: Rgb) {
        self.fill_rect(r.x0, r.y0, r.width(), 1, color);
        self.fill_rect(r.x0, r.y1 - 1, r.width(), 1, color);
        self.fill_rect(r.x0, r.y0, 1, r.height(), color);
        self.fill_rect(r.x1 - 1, r.y0, 1, r.height(), color);
    }

    /// An anti-aliased line from `a` to `b` (pixel centres at integer coordinates), `2 * half_width`
    /// pixels wide with round ends, drawn only inside `clip`.
    pub(crate) fn line(&mut self, clip: Rect, a: (f64, f64), b: (f64, f64), half_width: f64, color: Rgb) {
        let reach = half_width + 1.0;
        let window =
            (clip.x0 as f64 - reach, clip.y0 as f64 - reach, clip.x1 as f64 + reach, clip.y1 as f64 + reach);
        let Some((a, b)) = clip_segment(a, b, window) else { return };
        let x_lo = ((a.0.min(b.0) - reach).floor() as i64).max(clip.x0);
        let x_hi = ((a.0.max(b.0) + reach).ceil() as i64).min(clip.x1 - 1);
        let y_lo = ((a.1.min(b.1) - reach).floor() as i64).max(clip.y0);
        let y_hi = ((a.1.max(b.1) + reach).ceil() as i64).min(clip.y1 - 1);
        for y in y_lo..=y_hi {
            for x in x_lo..=x_hi {
                let d = distance_to_segment((x as f64, y as f64), a, b);
                self.blend(x, y, color, half_width + 0.5 - d);
            }
        }
    }

    /// An anti-aliased filled disk of `radius` around `c`, drawn only inside `clip`.
    pub(crate) fn disk(&mut self, clip: Rect, c: (f64, f64), radius: f64, color: Rgb) {
        if !(c.0.is_finite() && c.1.is_finite()) {
            return;
        }
        let reach = radius + 1.0;
        let x_lo = ((c.0 - reach).floor().max(clip.x0 as f64)) as i64;
        let x_hi = ((c.0 + reach).ceil().min((clip.x1 - 1) as f64)) as i64;
        let y_lo = ((c.1 - reach).floor().max(clip.y0 as f64)) as i64;
        let y_hi = ((c.1 + reach).ceil().min((clip.y1 - 1) as f64)) as i64;
        for y in y_lo..=y_hi {
            for x in x_lo..=x_hi {
                let d = ((x as f64 - c.0).powi(2) + (y as f64 - c.1).powi(2)).sqrt();
                self.blend(x, y, color, radius + 0.5 - d);
            }
        }
    }
}

fn distance_to_segment(p: (f64, f64), a: (f64, f64), b: (f64, f64)) -> f64 {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let len2 = dx * dx + dy * dy;
    let t = if len2 > 0.0 { (((p.0 - a.0) * dx + (p.1 - a.1) * dy) / len2).clamp(0.0, 1.0) } else { 0.0 };
    let (qx, qy) = (a.0 + t * dx, a.1 + t * dy);
    ((p.0 - qx).powi(2) + (p.1 - qy).powi(2)).sqrt()
}

/// The part of segment `a`-`b` inside the window (x0, y0, x1, y1) (Liang-Barsky); `None` when the
/// segment misses it or a coordinate is not finite.
fn clip_segment(
    a: (f64, f64),
    b: (f64, f64),
    (x0, y0, x1, y1): (f64, f64, f64, f64),
) -> Option<((f64, f64), (f64, f64))> {
    if ![a.0, a.1, b.0, b.1].iter().all(|v| v.is_finite()) {
        return None;
    }
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let (mut t0, mut t1) = (0.0f64, 1.0f64);
    for (p, q) in [(-dx, a.0 - x0), (dx, x1 - a.0), (-dy, a.1 - y0), (dy, y1 - a.1)] {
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
    if t0.is_nan() || t1.is_nan() || t0 > t1 || !(dx * t0).is_finite() || !(dy * t1).is_finite() {
        return None;
    }
    Some(((a.0 + t0 * dx, a.1 + t0 * dy), (a.0 + t1 * dx, a.1 + t1 * dy)))
}
