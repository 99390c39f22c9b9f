//! Line charts: learning curves with optional shaded bands, nice ticks, a legend.

use crate::draw::{Rect, Rgb, AXIS, BLACK, GRID, MUTED, WHITE};
use crate::font::{draw_text, draw_text_up, text_height, text_width};
use crate::Image;

/// Series colours, in order (Okabe-Ito, colour-blind safe); series beyond eight reuse them.
pub(crate) const PALETTE: [Rgb; 8] = [
    [0, 114, 178],   // blue
    [230, 159, 0],   // orange
    [0, 158, 115],   // bluish green
    [213, 94, 0],    // vermillion
    [204, 121, 167], // reddish purple
    [86, 180, 233],  // sky blue
    [240, 228, 66],  // yellow
    [0, 0, 0],       // black
];

/// Weight of a band's colour over the background.
const BAND_ALPHA: f64 = 0.2;

/// One named curve of a [`LineChart`].
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Series {
    /// Shown in the legend; a series with an empty name has no legend entry.
    pub name: String,
    /// (x, y), joined in the order given; a point with a non-finite coordinate is skipped and
    /// breaks the line (a gap). A point with no finite neighbour is drawn as a dot.
    pub points: Vec<(f64, f64)>,
    /// Optional (x, low, high) band shaded in the series colour, e.g. mean +- std over seeds;
    /// entries with a non-finite value break the band.
    pub band: Option<Vec<(f64, f64, f64)>>,
}

impl Series {
    /// A series without a band.
    pub fn new(name: impl Into<String>, points: Vec<(f64, f64)>) -> Series {
        Series { name: name.into(), points, band: None }
    }
}

/// A chart of one or more series against shared axes.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LineChart {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    /// The y axis range; `None` (or a range that is not finite and increasing) fits the data with
    /// a 5% margin. Lines outside it are clipped.
    pub y_range: Option<(f64, f64)>,
}

/// One axis: its data range and the ticks shown.
#[derive(Debug, Clone)]
pub(crate) struct Axis {
    pub lo: f64,
    pub hi: f64,
    pub ticks: Vec<f64>,
    pub labels: Vec<String>,
}

/// Where everything goes in a rendered chart.
#[derive(Debug, Clone)]
pub(crate) struct Layout {
    /// Text scale for ticks, labels and legend; the title is one larger.
    pub scale: u32,
    /// The plot area; series are drawn only inside it.
    pub plot: Rect,
    pub x: Axis,
    pub y: Axis,
    /// Legend entries (series index, shown name), and the legend's left edge.
    pub legend: Vec<(usize, String)>,
    pub legend_scale: u32,
    pub legend_x: i64,
}

impl Layout {
    pub fn map_x(&self, v: f64) -> f64 {
        map(v, self.x.lo, self.x.hi, self.plot.x0 as f64, (self.plot.x1 - 1) as f64)
    }

    pub fn map_y(&self, v: f64) -> f64 {
        map(v, self.y.lo, self.y.hi, (self.plot.y1 - 1) as f64, self.plot.y0 as f64)
    }
}

/// Linear map of `v` from `lo..hi` onto `a..b`, kept within +-1e9 so later arithmetic stays
/// finite; NaN for a non-finite `v`.
fn map(v: f64, lo: f64, hi: f64, a: f64, b: f64) -> f64 {
    if !v.is_finite() {
        return f64::NAN;
    }
    let t = (v - lo) / (hi - lo);
    let p = a + t * (b - a);
    if p.is_nan() {
        f64::NAN
    } else {
        p.clamp(-1e9, 1e9)
    }
}

impl LineChart {
    /// Draws the chart into a `width` x `height` image (each at least 1). Text is scaled with the
    /// image size; degenerate data (no series, no finite points, one point, constant values)
    /// gives a chart with default or widened axes, never a panic.
    pub fn render(&self, width: u32, height: u32) -> Image {
        let (width, height) = (width.max(1), height.max(1));
        let layout = self.layout(width, height);
        let mut img = Image::filled(width, height, WHITE);
        let s = layout.scale;
        let si = i64::from(s);
        let plot = layout.plot;
        let tick_len = 3 * si;
        let gap = 4 * si;
        let char_h = text_height(s);

        // Grid.
        for &t in &layout.x.ticks {
            let px = layout.map_x(t).round() as i64;
            img.fill_rect(px, plot.y0, 1, plot.height(), GRID);
        }
        for &t in &layout.y.ticks {
            let py = layout.map_y(t).round() as i64;
            img.fill_rect(plot.x0, py, plot.width(), 1, GRID);
        }

        // Bands first, so every line lies on top of every band.
        for (i, series) in self.series.iter().enumerate() {
            if let Some(band) = &series.band {
                draw_band(&mut img, &layout, band, PALETTE[i % PALETTE.len()]);
            }
        }
        let half_width = if s >= 3 { 1.5 } else { 1.0 };
        for (i, series) in self.series.iter().enumerate() {
            draw_series(&mut img, &layout, &series.points, half_width, PALETTE[i % PALETTE.len()]);
        }

        // Frame, one pixel outside the plot area, and ticks with their numbers.
        img.outline(Rect { x0: plot.x0 - 1, y0: plot.y0 - 1, x1: plot.x1 + 1, y1: plot.y1 + 1 }, AXIS);
        let tick_w = (si / 2).max(1);
        for (t, label) in layout.x.ticks.iter().zip(&layout.x.labels) {
            let px = layout.map_x(*t).round() as i64;
            img.fill_rect(px - tick_w / 2, plot.y1, tick_w, tick_len, AXIS);
            let w = text_width(label, s);
            draw_text(&mut img, px - w / 2, plot.y1 + tick_len + gap, label, s, AXIS);
        }
        for (t, label) in layout.y.ticks.iter().zip(&layout.y.labels) {
            let py = layout.map_y(*t).round() as i64;
            img.fill_rect(plot.x0 - 1 - tick_len, py - tick_w / 2, tick_len, tick_w, AXIS);
            let w = text_width(label, s);
            draw_text(&mut img, plot.x0 - 1 - tick_len - gap - w, py - char_h / 2, label, s, AXIS);
        }

        // Axis labels and title.
        let pad = 6 * si;
        if !self.x_label.is_empty() {
            let w = text_width(&self.x_label, s);
            let x = (plot.x0 + (plot.width() - w) / 2).max(pad);
            draw_text(&mut img, x, plot.y1 + tick_len + gap + char_h + gap, &self.x_label, s, BLACK);
        }
        if !self.y_label.is_empty() {
            let h = text_width(&self.y_label, s);
            let y = (plot.y0 + (plot.height() - h) / 2).max(0);
            draw_text_up(&mut img, pad, y, &self.y_label, s, BLACK);
        }
        if !self.title.is_empty() {
            let ts = s + 1;
            let w = text_width(&self.title, ts);
            let x = (plot.x0 + (plot.width() - w) / 2).min(i64::from(width) - pad - w).max(pad);
            draw_text(&mut img, x, pad, &self.title, ts, BLACK);
        }

        // Legend, to the right of the plot.
        let ls = layout.legend_scale;
        let lsi = i64::from(ls);
        let (swatch, legend_char_h) = (14 * lsi, text_height(ls));
        for (k, (i, name)) in layout.legend.iter().enumerate() {
            let y = plot.y0 + k as i64 * (legend_char_h + 4 * lsi);
            let mid = (y + legend_char_h / 2) as f64;
            let color = PALETTE[i % PALETTE.len()];
            let x0 = layout.legend_x as f64;
            img.line(img.bounds(), (x0, mid), (x0 + swatch as f64, mid), half_width, color);
            draw_text(&mut img, layout.legend_x + swatch + 4 * lsi, y, name, ls, BLACK);
        }

        if !self.has_data() {
            let note = "no data";
            let w = text_width(note, s);
            let x = plot.x0 + (plot.width() - w) / 2;
            draw_text(&mut img, x, plot.y0 + (plot.height() - char_h) / 2, note, s, MUTED);
        }
        img
    }

    fn has_data(&self) -> bool {
        let (x, y) = self.bounds();
        x.is_some() && y.is_some()
    }

    /// The range of the finite x values and of the finite y values (points and bands).
    fn bounds(&self) -> (Span, Span) {
        let mut x = Extent::default();
        let mut y = Extent::default();
        for series in &self.series {
            for &(px, py) in &series.points {
                if px.is_finite() && py.is_finite() {
                    x.add(px);
                    y.add(py);
                }
            }
            for &(bx, lo, hi) in series.band.iter().flatten() {
                if bx.is_finite() && lo.is_finite() && hi.is_finite() {
                    x.add(bx);
                    y.add(lo);
                    y.add(hi);
                }
            }
        }
        (x.get(), y.get())
    }

    /// Computes margins, axis ranges and ticks for a `width` x `height` image.
    pub(crate) fn layout(&self, width: u32, height: u32) -> Layout {
        let s = (width.min(height) / 220).clamp(1, 4);
        let si = i64::from(s);
        let (w, h) = (i64::from(width), i64::from(height));
        let pad = 6 * si;
        let tick_len = 3 * si;
        let gap = 4 * si;
        let char_h = text_height(s);
        let char_w = 6 * si;

        let (xb, yb) = self.bounds();
        let (x_lo, x_hi) = widen(xb, 0.0);
        let (y_lo, y_hi) = match self.y_range {
            Some((lo, hi)) if lo.is_finite() && hi.is_finite() && lo < hi && (hi - lo).is_finite() => {
                (lo, hi)
            }
            _ => widen(yb, 0.05),
        };

        let top = if self.title.is_empty() { pad } else { pad + text_height(s + 1) + pad };
        let x_label_h = if self.x_label.is_empty() { 0 } else { char_h + gap };
        let bottom = pad + x_label_h + char_h + gap + tick_len;
        let plot_h = (h - top - bottom).max(1);
        let y = choose_ticks(y_lo, y_hi, plot_h, |_, spacing| spacing >= (4 * char_h) as f64);

        let y_label_w = if self.y_label.is_empty() { 0 } else { char_h + gap };
        let y_ticks_w = y.labels.iter().map(|l| text_width(l, s)).max().unwrap_or(0);
        let left = pad + y_label_w + y_ticks_w + gap + tick_len + 1;

        // Legend: named series, in 30% of the width at most: smaller text when the names do
        // not fit, and names cut when they still do not.
        let max_legend_w = w * 3 / 10;
        let names: Vec<(usize, &str)> = self
            .series
            .iter()
            .enumerate()
            .filter(|(_, series)| !series.name.is_empty())
            .map(|(i, series)| (i, series.name.as_str()))
            .collect();
        let legend_w_at = |ls: u32, chars: usize| {
            let lsi = i64::from(ls);
            14 * lsi + 4 * lsi + (chars as i64 * 6 - 1) * lsi + pad
        };
        let widest_name = names.iter().map(|(_, n)| n.chars().count()).max().unwrap_or(0);
        let legend_scale = if s > 1 && legend_w_at(s, widest_name) > max_legend_w { s - 1 } else { s };
        let lsi = i64::from(legend_scale);
        let room = ((max_legend_w - pad - 18 * lsi + lsi) / (6 * lsi)).max(3) as usize;
        let max_chars = widest_name.min(room);
        let legend: Vec<(usize, String)> = names.iter().map(|&(i, n)| (i, shorten(n, max_chars))).collect();
        let legend_w = if legend.is_empty() { 0 } else { legend_w_at(legend_scale, max_chars) };
        let mut right = pad + legend_w;

        let x_fits = |labels: &[String], spacing: f64| {
            let widest = labels.iter().map(|l| text_width(l, s)).max().unwrap_or(0);
            spacing >= (widest + 2 * char_w).max(4 * char_w) as f64
        };
        let mut x = choose_ticks(x_lo, x_hi, (w - left - right).max(1), x_fits);
        // Room for half of the last tick number past the right end of the plot.
        if let (Some(&t), Some(label)) = (x.ticks.last(), x.labels.last()) {
            let plot_w = (w - left - right).max(1) as f64;
            let overhang = text_width(label, s) / 2 - ((x_hi - t) / (x_hi - x_lo) * plot_w) as i64;
            if legend.is_empty() && overhang + pad > right {
                right = overhang + pad;
                x = choose_ticks(x_lo, x_hi, (w - left - right).max(1), x_fits);
            }
        }

        let plot = Rect { x0: left, y0: top, x1: left + (w - left - right).max(1), y1: top + plot_h };
        Layout { scale: s, plot, x, y, legend, legend_scale, legend_x: plot.x1 + 1 + pad }
    }
}

/// A min and max, `None` without values.
type Span = Option<(f64, f64)>;

/// Running min and max.
#[derive(Default)]
struct Extent(Span);

impl Extent {
    fn add(&mut self, v: f64) {
        let v = v.clamp(-1e300, 1e300);
        self.0 = Some(match self.0 {
            None => (v, v),
            Some((lo, hi)) => (lo.min(v), hi.max(v)),
        });
    }

    fn get(&self) -> Span {
        self.0
    }
}

/// An axis range for data spanning `bounds`: 0..1 without data, widened around a single value,
/// and otherwise extended by `margin` of the span on each side.
fn widen(bounds: Span, margin: f64) -> (f64, f64) {
    let Some((lo, hi)) = bounds else { return (0.0, 1.0) };
    if hi - lo <= lo.abs().max(hi.abs()) * 1e-12 {
        let mid = lo + (hi - lo) / 2.0;
        let d = if mid.abs() > 1e-300 { mid.abs() * 0.1 } else { 1.0 };
        (mid - d, mid + d)
    } else {
        let m = (hi - lo) * margin;
        (lo - m, hi + m)
    }
}

/// The coarsest "nice" step (1, 2 or 5 x 10^k) at least `raw`.
pub(crate) fn nice_step(raw: f64) -> f64 {
    let base = 10f64.powf(raw.log10().floor());
    let f = raw / base;
    let m = if f <= 1.0 + 1e-9 {
        1.0
    } else if f <= 2.0 + 1e-9 {
        2.0
    } else if f <= 5.0 + 1e-9 {
        5.0
    } else {
        10.0
    };
    m * base
}

/// Multiples of a nice step inside `lo..=hi`, about `target` of them, and the step.
pub(crate) fn ticks(lo: f64, hi: f64, target: usize) -> (Vec<f64>, f64) {
    let span = hi - lo;
    if !(span > 0.0 && span.is_finite()) {
        return (Vec::new(), 0.0);
    }
    let step = nice_step(span / target.max(1) as f64);
    if !(step > 0.0 && step.is_finite()) {
        return (Vec::new(), 0.0);
    }
    let first = (lo / step - 1e-9).ceil();
    let mut out = Vec::new();
    for k in 0..1000 {
        let mut t = (first + k as f64) * step;
        if t > hi + step * 1e-9 {
            break;
        }
        if t.abs() < step * 1e-9 {
            t = 0.0;
        }
        out.push(t);
    }
    (out, step)
}

/// Formats tick `v` of an axis stepping by `step`: with as many decimals as the step needs, or
/// in scientific notation ("2e5", "1.5e-5") for steps of 1e5 and more or under 1e-4.
pub(crate) fn format_tick(v: f64, step: f64) -> String {
    if v == 0.0 {
        return "0".to_string();
    }
    let step_exp = step.log10().floor() as i32;
    let text = if !(1e-4..1e5).contains(&step) {
        // The shortest mantissa that tells neighbouring ticks apart.
        (0..=16)
            .map(|p| format!("{v:.p$e}"))
            .find(|t| t.parse::<f64>().is_ok_and(|back| (back - v).abs() <= step * 1e-6))
            .unwrap_or_else(|| format!("{v:e}"))
    } else {
        format!("{:.*}", (-step_exp).max(0) as usize, v)
    };
    if text.starts_with('-') && text[1..].chars().all(|c| c == '0' || c == '.') {
        text[1..].to_string()
    } else {
        text
    }
}

/// Picks the most ticks (up to 8) over `lo..hi` drawn on `len` pixels that `fits` accepts,
/// given their labels and the pixel spacing between neighbours; the coarsest when none fits.
fn choose_ticks(lo: f64, hi: f64, len: i64, fits: impl Fn(&[String], f64) -> bool) -> Axis {
    let mut best = Axis { lo, hi, ticks: Vec::new(), labels: Vec::new() };
    for target in (1..=8).rev() {
        let (ticks, step) = ticks(lo, hi, target);
        let labels: Vec<String> = ticks.iter().map(|&t| format_tick(t, step)).collect();
        let spacing = step / (hi - lo) * (len - 1).max(1) as f64;
        let ok = fits(&labels, spacing);
        best = Axis { lo, hi, ticks, labels };
        if ok {
            break;
        }
    }
    best
}

/// `name`, cut to `max_chars` characters with ".." at the end when longer.
fn shorten(name: &str, max_chars: usize) -> String {
    if name.chars().count() <= max_chars {
        name.to_string()
    } else {
        let keep = max_chars.saturating_sub(2);
        name.chars().take(keep).chain("..".chars()).take(max_chars).collect()
    }
}

/// Lines between consecutive finite points, dots for isolated ones.
fn draw_series(img: &mut Image, layout: &Layout, points: &[(f64, f64)], half_width: f64, color: Rgb) {
    let mapped: Vec<Option<(f64, f64)>> = points
        .iter()
        .map(|&(x, y)| {
            let p = (layout.map_x(x), layout.map_y(y));
            (p.0.is_finite() && p.1.is_finite()).then_some(p)
        })
        .collect();
    for (i, p) in mapped.iter().enumerate() {
        let Some(p) = *p else { continue };
        let prev = i.checked_sub(1).and_then(|j| mapped[j]);
        let next = mapped.get(i + 1).copied().flatten();
        match next {
            Some(q) => img.line(layout.plot, p, q, half_width, color),
            None if prev.is_none() => img.disk(layout.plot, p, half_width + 1.5, color),
            None => {}
        }
    }
}

/// Shades between low and high of consecutive finite band entries, column by column.
fn draw_band(img: &mut Image, layout: &Layout, band: &[(f64, f64, f64)], color: Rgb) {
    let mapped: Vec<Option<(f64, f64, f64)>> = band
        .iter()
        .map(|&(x, lo, hi)| {
            let p = (layout.map_x(x), layout.map_y(lo), layout.map_y(hi));
            (p.0.is_finite() && p.1.is_finite() && p.2.is_finite()).then_some(p)
        })
        .collect();
    let plot = layout.plot;
    for i in 0..mapped.len().saturating_sub(1) {
        let (Some(a), Some(b)) = (mapped[i], mapped[i + 1]) else { continue };
        let (a, b) = if a.0 <= b.0 { (a, b) } else { (b, a) };
        // Columns a.0 <= c < b.0, plus b.0 itself where the band ends there.
        let last = mapped.get(i + 2).copied().flatten().is_none();
        let c0 = (a.0.ceil() as i64).max(plot.x0);
        let c1 = if last { b.0.floor() as i64 + 1 } else { b.0.ceil() as i64 }.min(plot.x1);
        for c in c0..c1 {
            let t = if b.0 > a.0 { ((c as f64 - a.0) / (b.0 - a.0)).clamp(0.0, 1.0) } else { 0.0 };
            let lo = a.1 + t * (b.1 - a.1);
            let hi = a.2 + t * (b.2 - a.2);
            let (top, bottom) = (lo.min(hi), lo.max(hi));
            let r0 = (top.ceil() as i64).max(plot.y0);
            let r1 = (bottom.floor() as i64 + 1).min(plot.y1);
            img.blend_rect(Rect { x0: c, y0: r0, x1: c + 1, y1: r1 }, color, BAND_ALPHA);
        }
    }
}
