//! Heat maps: a grid of values on a sequential colour scale, each value printed in its cell.

use crate::draw::{Rect, Rgb, AXIS, BLACK, WHITE};
use crate::font::{draw_text, draw_text_up, text_height, text_width};
use crate::{Image, PlotError};

/// The colour of cells without data (NaN).
pub(crate) const NO_DATA: Rgb = [190, 190, 190];

/// Largest image a heat map may produce, in pixels.
const MAX_PIXELS: u64 = 1 << 28;

/// Viridis at t = 0, 1/8, ..., 1; colours in between are interpolated.
const VIRIDIS: [Rgb; 9] = [
    [68, 1, 84],
    [71, 44, 122],
    [59, 81, 139],
    [44, 113, 142],
    [33, 144, 141],
    [39, 173, 129],
    [92, 200, 99],
    [170, 220, 50],
    [253, 231, 37],
];

/// The colour for `t` in 0..=1 (clamped) on the viridis-like scale.
pub(crate) fn colormap(t: f64) -> Rgb {
    let t = if t.is_nan() { 0.0 } else { t.clamp(0.0, 1.0) };
    let x = t * (VIRIDIS.len() - 1) as f64;
    let i = (x.floor() as usize).min(VIRIDIS.len() - 2);
    let f = x - i as f64;
    let (a, b) = (VIRIDIS[i], VIRIDIS[i + 1]);
    [0, 1, 2].map(|k| (f64::from(a[k]) + (f64::from(b[k]) - f64::from(a[k])) * f).round() as u8)
}

/// Black or white, whichever reads better on `bg`.
pub(crate) fn text_color(bg: Rgb) -> Rgb {
    let luma = 0.299 * f64::from(bg[0]) + 0.587 * f64::from(bg[1]) + 0.114 * f64::from(bg[2]);
    if luma > 140.0 {
        BLACK
    } else {
        WHITE
    }
}

/// A grid of values, e.g. a metric over two hyperparameters. Row 0 is drawn at the top.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct HeatMap {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    /// One label per column, left to right.
    pub x_ticks: Vec<String>,
    /// One label per row, top to bottom.
    pub y_ticks: Vec<String>,
    /// `values[row][col]`; NaN is "no data", drawn grey without a number. Infinite values take
    /// the colour of the nearer end of the scale.
    pub values: Vec<Vec<f64>>,
    /// The values at the two ends of the colour scale; `None` (or a range that is not finite and
    /// increasing) uses the min and max of the finite values. Values outside are clamped.
    pub range: Option<(f64, f64)>,
}

/// Where everything goes in a rendered heat map.
#[derive(Debug, Clone)]
pub(crate) struct HeatLayout {
    pub width: u32,
    pub height: u32,
    pub scale: u32,
    /// The cells, `cell` pixels square each.
    pub grid: Rect,
    pub x_ticks_up: bool,
    pub bar: Rect,
    /// Scale of the numbers in the cells; `None` when they do not fit.
    pub value_scale: Option<u32>,
}

impl HeatMap {
    /// Draws the map with square cells of `cell` pixels. Errors when `values` does not have one
    /// row per y tick and one value per x tick in every row, when `cell` is 0, or when the image
    /// would be larger than 2^28 pixels.
    pub fn render(&self, cell: u32) -> Result<Image, PlotError> {
        self.check_shape()?;
        let layout = self.layout(cell)?;
        let (lo, hi) = self.scale_range();
        let s = layout.scale;
        let si = i64::from(s);
        let c = i64::from(cell);
        let gap = 4 * si;
        let pad = 6 * si;
        let char_h = text_height(s);
        let mut img = Image::filled(layout.width, layout.height, WHITE);
        let grid = layout.grid;

        for (r, row) in self.values.iter().enumerate() {
            for (k, &v) in row.iter().enumerate() {
                let x = grid.x0 + k as i64 * c;
                let y = grid.y0 + r as i64 * c;
                let bg = if v.is_nan() { NO_DATA } else { colormap(unit(v, lo, hi)) };
                img.fill_rect(x, y, c, c, bg);
                if let (Some(vs), false) = (layout.value_scale, v.is_nan()) {
                    let text = format_value(v);
                    let w = text_width(&text, vs);
                    let h = text_height(vs);
                    draw_text(&mut img, x + (c - w) / 2, y + (c - h) / 2, &text, vs, text_color(bg));
                }
            }
        }
        if grid.width() > 0 && grid.height() > 0 {
            img.outline(Rect { x0: grid.x0 - 1, y0: grid.y0 - 1, x1: grid.x1 + 1, y1: grid.y1 + 1 }, AXIS);
        }

        // Tick labels: rows right-aligned at the left, columns below (turned up when too wide).
        for (r, label) in self.y_ticks.iter().enumerate() {
            let w = text_width(label, s);
            let y = grid.y0 + r as i64 * c + (c - char_h) / 2;
            draw_text(&mut img, grid.x0 - 1 - gap - w, y, label, s, AXIS);
        }
        let x_ticks_h = self.x_ticks_height(s, layout.x_ticks_up);
        for (k, label) in self.x_ticks.iter().enumerate() {
            let w = text_width(label, s);
            let x = grid.x0 + k as i64 * c;
            if layout.x_ticks_up {
                draw_text_up(
                    &mut img,
                    x + (c - char_h) / 2,
                    grid.y1 + 1 + gap + x_ticks_h - w,
                    label,
                    s,
                    AXIS,
                );
            } else {
                draw_text(&mut img, x + (c - w) / 2, grid.y1 + 1 + gap, label, s, AXIS);
            }
        }

        // Axis labels and title.
        if !self.x_label.is_empty() {
            let w = text_width(&self.x_label, s);
            let x = (grid.x0 + (grid.width() - w) / 2).max(pad);
            draw_text(&mut img, x, grid.y1 + 1 + gap + x_ticks_h + gap, &self.x_label, s, BLACK);
        }
        if !self.y_label.is_empty() {
            let h = text_width(&self.y_label, s);
            let y = (grid.y0 + (grid.height() - h) / 2).max(0);
            draw_text_up(&mut img, pad, y, &self.y_label, s, BLACK);
        }
        if !self.title.is_empty() {
            let ts = s + 1;
            let w = text_width(&self.title, ts);
            let x = (grid.x0 + (grid.width() - w) / 2).min(i64::from(layout.width) - pad - w).max(pad);
            draw_text(&mut img, x, pad, &self.title, ts, BLACK);
        }

        // Colour bar: max at the top, min at the bottom.
        let bar = layout.bar;
        for y in bar.y0..bar.y1 {
            let t = (bar.y1 - 1 - y) as f64 / (bar.height() - 1).max(1) as f64;
            img.fill_rect(bar.x0, y, bar.width(), 1, colormap(t));
        }
        img.outline(Rect { x0: bar.x0 - 1, y0: bar.y0 - 1, x1: bar.x1 + 1, y1: bar.y1 + 1 }, AXIS);
        let (lo_text, hi_text) = (format_value(lo), format_value(hi));
        draw_text(&mut img, bar.x1 + 1 + gap, bar.y0, &hi_text, s, AXIS);
        draw_text(&mut img, bar.x1 + 1 + gap, bar.y1 - char_h, &lo_text, s, AXIS);
        Ok(img)
    }

    fn check_shape(&self) -> Result<(), PlotError> {
        if self.values.len() != self.y_ticks.len() {
            return Err(PlotError::RowCount { rows: self.values.len(), y_ticks: self.y_ticks.len() });
        }
        for (row, values) in self.values.iter().enumerate() {
            if values.len() != self.x_ticks.len() {
                return Err(PlotError::RowLength { row, len: values.len(), x_ticks: self.x_ticks.len() });
            }
        }
        Ok(())
    }

    /// The values at the bottom and top of the colour scale.
    pub(crate) fn scale_range(&self) -> (f64, f64) {
        if let Some((lo, hi)) = self.range {
            if lo.is_finite() && hi.is_finite() && lo < hi {
                return (lo, hi);
            }
        }
        let finite = self.values.iter().flatten().copied().filter(|v| v.is_finite());
        finite
            .fold(None, |acc: Option<(f64, f64)>, v| match acc {
                None => Some((v, v)),
                Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
            })
            .unwrap_or((0.0, 1.0))
    }

    fn x_ticks_height(&self, s: u32, up: bool) -> i64 {
        if up {
            self.x_ticks.iter().map(|l| text_width(l, s)).max().unwrap_or(0)
        } else if self.x_ticks.iter().any(|l| !l.is_empty()) {
            text_height(s)
        } else {
            0
        }
    }

    pub(crate) fn layout(&self, cell: u32) -> Result<HeatLayout, PlotError> {
        if cell == 0 {
            return Err(PlotError::ZeroCell);
        }
        let s = (cell / 32).clamp(1, 3);
        let si = i64::from(s);
        let c = i64::from(cell);
        let pad = 6 * si;
        let gap = 4 * si;
        let char_h = text_height(s);
        let rows = self.y_ticks.len() as i64;
        let cols = self.x_ticks.len() as i64;
        let (lo, hi) = self.scale_range();

        // Numbers in cells: the largest scale at which the widest one fits.
        let widest_value = self
            .values
            .iter()
            .flatten()
            .filter(|v| !v.is_nan())
            .map(|&v| format_value(v).chars().count())
            .max()
            .unwrap_or(0);
        let value_scale = (1..=s + 1).rev().find(|&vs| {
            let w = (widest_value as i64 * 6 - 1) * i64::from(vs);
            w <= c - 4 && text_height(vs) <= c - 4
        });

        let title_h = if self.title.is_empty() { 0 } else { text_height(s + 1) + pad };
        let top = pad + title_h;
        let y_label_w = if self.y_label.is_empty() { 0 } else { char_h + gap };
        let y_ticks_w = self.y_ticks.iter().map(|l| text_width(l, s)).max().unwrap_or(0);
        let left = pad + y_label_w + y_ticks_w + gap + 1;
        let grid_w = cols.saturating_mul(c);
        let grid_h = rows.saturating_mul(c);
        let grid =
            Rect { x0: left, y0: top, x1: left.saturating_add(grid_w), y1: top.saturating_add(grid_h) };

        let widest_x_tick = self.x_ticks.iter().map(|l| text_width(l, s)).max().unwrap_or(0);
        let x_ticks_up = widest_x_tick > c - 2;
        let x_ticks_h = self.x_ticks_height(s, x_ticks_up);
        let x_label_h = if self.x_label.is_empty() { 0 } else { gap + char_h };
        let bottom = 1 + gap + x_ticks_h + x_label_h + pad;

        let bar_w = 10 * si;
        let bar_h = grid_h.max(6 * char_h);
        let bar =
            Rect { x0: grid.x1 + 1 + 3 * gap, y0: top, x1: grid.x1 + 1 + 3 * gap + bar_w, y1: top + bar_h };
        let bar_labels_w = text_width(&format_value(lo), s).max(text_width(&format_value(hi), s));
        let mut width = bar.x1 + 1 + gap + bar_labels_w + pad;
        width = width.max(text_width(&self.title, s + 1) + 2 * pad);
        width = width.max(text_width(&self.x_label, s) + 2 * pad);
        let height = top + bar_h + bottom;
        let height = height.max(text_width(&self.y_label, s) + 2 * pad);

        let too_large = || PlotError::TooLarge { width: width.max(0) as u64, height: height.max(0) as u64 };
        if width > i64::from(u32::MAX) || height > i64::from(u32::MAX) {
            return Err(too_large());
        }
        if (width as u64).saturating_mul(height as u64) > MAX_PIXELS {
            return Err(too_large());
        }
        Ok(HeatLayout {
            width: width as u32,
            height: height as u32,
            scale: s,
            grid,
            x_ticks_up,
            bar,
            value_scale,
        })
    }
}

/// `v` on the scale `lo..hi` as 0..=1 (0.5 when the scale is a single value).
fn unit(v: f64, lo: f64, hi: f64) -> f64 {
    if hi > lo {
        ((v - lo) / (hi - lo)).clamp(0.0, 1.0)
    } else {
        0.5
    }
}

/// A value as printed in a cell: two decimals, no "-0.00".
pub(crate) fn format_value(v: f64) -> String {
    let text = format!("{v:.2}");
    if text == "-0.00" {
        "0.00".to_string()
    } else {
        text
    }
}
