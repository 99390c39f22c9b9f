//! Figures for reports and learning curves, drawn by hand into RGBA pixels and written as PNG.
//!
//! - [`LineChart`]: series of (x, y) points with optional shaded bands (e.g. mean +- std over
//!   seeds), "nice" ticks (1, 2, 5 x 10^k), axis labels, a title and a legend, in a colour-blind
//!   safe palette (Okabe-Ito). Non-finite points are gaps; empty or constant data never panics.
//! - [`HeatMap`]: a grid of values (e.g. a metric over two hyperparameters) on a viridis-like
//!   scale, each value printed in its cell, with tick labels and a colour bar.
//! - [`row`]: panels side by side in one figure.
//!
//! Text uses an embedded 5x7 bitmap font (printable ASCII, other characters print as '?') at an
//! integer scale, so no font file is needed. The only dependency is the `png` encoder.

mod chart;
mod draw;
mod font;
mod heatmap;

use std::io::Write;
use std::path::Path;

pub use chart::{LineChart, Series};
pub use heatmap::HeatMap;

use draw::WHITE;

/// An RGBA image, row-major, 4 bytes per pixel.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Image {
    pub width: u32,
    pub height: u32,
    pub rgba: Vec<u8>,
}

impl Image {
    /// The image as an 8-bit RGBA PNG.
    ///
    /// # Panics
    ///
    /// If a dimension is 0 or `rgba` is not `width * height * 4` bytes (see [`Image::write_png`],
    /// which reports these as errors instead).
    pub fn encode_png(&self) -> Vec<u8> {
        self.try_encode_png().unwrap_or_else(|e| panic!("cannot encode image as PNG: {e}"))
    }

    fn try_encode_png(&self) -> std::io::Result<Vec<u8>> {
        let invalid = |msg: String| std::io::Error::new(std::io::ErrorKind::InvalidInput, msg);
        if self.width == 0 || self.height == 0 {
            return Err(invalid(format!("{}x{} image has no pixels", self.width, self.height)));
        }
        let expected = self.width as usize * self.height as usize * 4;
        if self.rgba.len() != expected {
            return Err(invalid(format!(
                "{}x{} image needs {expected} bytes of RGBA, has {}",
                self.width,
                self.height,
                self.rgba.len()
            )));
        }
        let mut out = Vec::new();
        let mut encoder = png::Encoder::new(&mut out, self.width, self.height);
        encoder.set_color(png::ColorType::Rgba);
        encoder.set_depth(png::BitDepth::Eight);
        let mut writer = encoder.write_header().map_err(std::io::Error::other)?;
        writer.write_image_data(&self.rgba).map_err(std::io::Error::other)?;
        writer.finish().map_err(std::io::Error::other)?;
        Ok(out)
    }

    /// Writes the image as PNG to `path` atomically: into a temporary file beside it, then
    /// renamed over `path`, so readers never see a partial file.
    pub fn write_png(&self, path: &Path) -> std::io::Result<()> {
        let bytes = self.try_encode_png()?;
        let name = path.file_name().ok_or_else(|| {
            std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                format!("{} is not a file path", path.display()),
            )
        })?;
        let mut tmp_name = std::ffi::OsString::from(".");
        tmp_name.push(name);
        tmp_name.push(format!(".{}.tmp", std::process::id()));
        let tmp = path.with_file_name(tmp_name);
        let result = (|| {
            let mut file = std::fs::File::create(&tmp)?;
            file.write_all(&bytes)?;
            file.sync_all()?;
            std::fs::rename(&tmp, path)
        })();
        if result.is_err() {
            let _ = std::fs::remove_file(&tmp);
        }
        result
    }
}

/// Why a figure could not be drawn.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PlotError {
    /// A heat map has `rows` rows of values but `y_ticks` y tick labels.
    RowCount { rows: usize, y_ticks: usize },
    /// Row `row` of a heat map has `len` values but there are `x_ticks` x tick labels.
    RowLength { row: usize, len: usize, x_ticks: usize },
    /// A heat map's cell size is 0.
    ZeroCell,
    /// The figure would be `width` x `height`, more than 2^28 pixels.
    TooLarge { width: u64, height: u64 },
}

impl std::fmt::Display for PlotError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PlotError::RowCount { rows, y_ticks } => {
                write!(f, "heat map has {rows} rows of values but {y_ticks} y tick labels")
            }
            PlotError::RowLength { row, len, x_ticks } => {
                write!(f, "heat map row {row} has {len} values but there are {x_ticks} x tick labels")
            }
            PlotError::ZeroCell => write!(f, "heat map cell size must be at least 1 pixel"),
            PlotError::TooLarge { width, height } => {
                write!(f, "figure would be {width}x{height} pixels, more than 2^28")
            }
        }
    }
}

impl std::error::Error for PlotError {}

/// Several images side by side (a figure with panels), `gap` pixels apart, top-aligned on a
/// white background; transparent pixels show the background. No images give a 1x1 white image.
pub fn row(images: &[Image], gap: u32) -> Image {
    let gaps = u64::from(gap) * images.len().saturating_sub(1) as u64;
    let width = images.iter().map(|i| u64::from(i.width)).sum::<u64>() + gaps;
    let height = images.iter().map(|i| i.height).max().unwrap_or(0);
    let mut out = Image::filled(width.clamp(1, u64::from(u32::MAX)) as u32, height.max(1), WHITE);
    let mut x0 = 0i64;
    for image in images {
        for y in 0..i64::from(image.height) {
            for x in 0..i64::from(image.width) {
                if let Some([r, g, b, a]) = image.get(x, y) {
                    out.blend(x0 + x, y, [r, g, b], f64::from(a) / 255.0);
                }
            }
        }
        x0 += i64::from(image.width) + i64::from(gap);
    }
    out
}

#[cfg(test)]
mod tests;
