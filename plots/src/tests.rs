use super::*;
use crate::chart::{format_tick, nice_step, ticks, PALETTE};
use crate::draw::{Rect, BLACK};
use crate::font::{draw_text, text_width};
use crate::heatmap::{colormap, NO_DATA};

fn rising(n: usize) -> Vec<(f64, f64)> {
    (0..n).map(|i| (i as f64, i as f64 * 0.5)).collect()
}

fn is_coloured(p: [u8; 4]) -> bool {
    let max = p[0].max(p[1]).max(p[2]);
    let min = p[0].min(p[1]).min(p[2]);
    max - min > 60
}

/// Coloured pixels in `r`.
fn coloured_in(img: &Image, r: Rect) -> usize {
    let mut n = 0;
    for y in r.y0..r.y1 {
        for x in r.x0..r.x1 {
            if img.get(x, y).is_some_and(is_coloured) {
                n += 1;
            }
        }
    }
    n
}

fn count(img: &Image, r: Rect, color: [u8; 3]) -> usize {
    let mut n = 0;
    for y in r.y0..r.y1 {
        for x in r.x0..r.x1 {
            if img.get(x, y) == Some([color[0], color[1], color[2], 255]) {
                n += 1;
            }
        }
    }
    n
}

fn decode(bytes: &[u8]) -> (u32, u32, Vec<u8>) {
    let decoder = png::Decoder::new(bytes);
    let mut reader = decoder.read_info().expect("png header");
    let mut buf = vec![0; reader.output_buffer_size()];
    let info = reader.next_frame(&mut buf).expect("png frame");
    assert_eq!(info.color_type, png::ColorType::Rgba);
    assert_eq!(info.bit_depth, png::BitDepth::Eight);
    buf.truncate(info.buffer_size());
    (info.width, info.height, buf)
}

fn chart(series: Vec<Series>) -> LineChart {
    LineChart {
        title: "Return".into(),
        x_label: "env steps".into(),
        y_label: "mean return".into(),
        series,
        y_range: None,
    }
}

#[test]
fn png_round_trip_keeps_size_and_pixels() {
    let img = chart(vec![Series::new("a", rising(50))]).render(320, 200);
    assert_eq!((img.width, img.height), (320, 200));
    assert_eq!(img.rgba.len(), 320 * 200 * 4);
    let (w, h, pixels) = decode(&img.encode_png());
    assert_eq!((w, h), (320, 200));
    assert!(pixels == img.rgba, "decoded pixels differ");
}

#[test]
fn write_png_writes_a_decodable_file_and_no_temp_file() {
    let dir = std::env::temp_dir().join(format!("offcomm-plots-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("chart.png");
    let img = chart(vec![Series::new("a", rising(10))]).render(200, 120);
    img.write_png(&path).unwrap();
    img.write_png(&path).unwrap(); // replaces
    let (w, h, pixels) = decode(&std::fs::read(&path).unwrap());
    assert_eq!((w, h), (200, 120));
    assert!(pixels == img.rgba);
    let names: Vec<_> = std::fs::read_dir(&dir).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(names, vec![std::ffi::OsString::from("chart.png")]);
    let bad = Image { width: 2, height: 2, rgba: vec![0; 3] };
    assert_eq!(bad.write_png(&dir.join("bad.png")).unwrap_err().kind(), std::io::ErrorKind::InvalidInput);
    assert!(!dir.join("bad.png").exists());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn rising_series_goes_from_lower_left_to_upper_right() {
    let c = chart(vec![Series::new("rising", rising(100))]);
    let (w, h) = (640, 400);
    let img = c.render(w, h);
    let plot = c.layout(w, h).plot;
    // Quadrants of the plot area, leaving out a band around the middle the line crosses.
    let mx = (plot.x0 + plot.x1) / 2;
    let my = (plot.y0 + plot.y1) / 2;
    let (bx, by) = (plot.width() / 10, plot.height() / 10);
    let lower_left = Rect { x0: plot.x0, y0: my + by, x1: mx - bx, y1: plot.y1 };
    let upper_right = Rect { x0: mx + bx, y0: plot.y0, x1: plot.x1, y1: my - by };
    let upper_left = Rect { x0: plot.x0, y0: plot.y0, x1: mx - bx, y1: my - by };
    let lower_right = Rect { x0: mx + bx, y0: my + by, x1: plot.x1, y1: plot.y1 };
    let blue = PALETTE[0];
    assert!(count(&img, lower_left, blue) > 20, "series colour missing lower left");
    assert!(count(&img, upper_right, blue) > 20, "series colour missing upper right");
    assert_eq!(coloured_in(&img, upper_left), 0, "coloured pixels upper left");
    assert_eq!(coloured_in(&img, lower_right), 0, "coloured pixels lower right");
    // Text and axes are drawn: dark pixels outside the plot area.
    let dark = img.rgba.chunks(4).filter(|p| p[0] < 100 && p[1] < 100 && p[2] < 100).count();
    assert!(dark > 200, "only {dark} dark pixels");
}

#[test]
fn series_get_distinct_colours_and_a_legend() {
    let falling: Vec<_> = (0..50).map(|i| (i as f64, 25.0 - i as f64 * 0.5)).collect();
    let c = chart(vec![Series::new("up", rising(50)), Series::new("down", falling)]);
    let img = c.render(600, 400);
    let layout = c.layout(600, 400);
    assert_eq!(
        layout.legend.iter().map(|(i, n)| (*i, n.as_str())).collect::<Vec<_>>(),
        [(0, "up"), (1, "down")]
    );
    assert!(count(&img, layout.plot, PALETTE[0]) > 50);
    assert!(count(&img, layout.plot, PALETTE[1]) > 50);
    let legend = Rect { x0: layout.legend_x, y0: 0, x1: 600, y1: 400 };
    assert!(count(&img, legend, PALETTE[0]) > 0 && count(&img, legend, PALETTE[1]) > 0);
    // A long name is cut so that the legend keeps to 30% of the width.
    let long = chart(vec![Series::new("x".repeat(200), rising(5)), Series::new("", rising(3))]);
    let layout = long.layout(600, 400);
    assert_eq!(layout.legend.len(), 1, "unnamed series have no legend entry");
    assert!(layout.legend[0].1.ends_with("..") && layout.legend[0].1.len() < 60);
    assert!(layout.plot.width() > 600 / 2, "plot is only {} wide", layout.plot.width());
}

#[test]
fn band_is_shaded_between_low_and_high() {
    let mut s = Series::new("mean", (0..=10).map(|i| (i as f64, 0.0)).collect());
    s.band = Some((0..=10).map(|i| (i as f64, -1.0, 1.0)).collect());
    let c = LineChart { y_range: Some((-2.0, 2.0)), ..chart(vec![s]) };
    let img = c.render(400, 300);
    let layout = c.layout(400, 300);
    let x = layout.map_x(5.0).round() as i64;
    let inside = img.get(x, layout.map_y(0.6).round() as i64).unwrap();
    let outside = img.get(x, layout.map_y(1.4).round() as i64).unwrap();
    let bluish = |p: [u8; 4]| i32::from(p[2]) - i32::from(p[0]);
    assert!(bluish(inside) > 20, "band not shaded: {inside:?}");
    assert!(inside != [PALETTE[0][0], PALETTE[0][1], PALETTE[0][2], 255], "band is opaque");
    assert!(!is_coloured(outside) && bluish(outside) <= 5, "shaded outside the band: {outside:?}");
}

#[test]
fn degenerate_inputs_do_not_panic() {
    let nan_gap = vec![(0.0, 1.0), (1.0, f64::NAN), (2.0, 3.0), (f64::INFINITY, 4.0), (4.0, 2.0), (5.0, 5.0)];
    let cases: Vec<Vec<Series>> = vec![
        vec![],
        vec![Series::new("empty", vec![])],
        vec![Series::new("one", vec![(3.0, 7.0)])],
        vec![Series::new("flat", rising(10).into_iter().map(|(x, _)| (x, 2.5)).collect())],
        vec![Series::new("zero", vec![(0.0, 0.0), (0.0, 0.0)])],
        vec![Series::new("nan", nan_gap.clone())],
        vec![Series::new("all nan", vec![(f64::NAN, f64::NAN), (1.0, f64::NEG_INFINITY)])],
        vec![Series::new("huge", vec![(-1e308, -1e308), (1e308, 1e308), (0.0, f64::MAX)])],
        vec![Series::new("tiny", vec![(0.0, 1e-310), (1.0, 2e-310)])],
        vec![Series {
            name: "band only".into(),
            points: vec![],
            band: Some(vec![(0.0, 1.0, 2.0), (f64::NAN, 0.0, 0.0), (1.0, 3.0, 1.0), (0.5, 0.0, 5.0)]),
        }],
        (0..12).map(|i| Series::new(format!("a very long series name number {i}"), rising(i))).collect(),
    ];
    for series in cases {
        for y_range in [None, Some((0.0, 1.0)), Some((1.0, 1.0)), Some((f64::NAN, 2.0)), Some((5.0, -5.0))] {
            let c = LineChart { y_range, ..chart(series.clone()) };
            for (w, h) in [(640, 400), (120, 80), (1, 1), (0, 0), (3000, 40)] {
                let img = c.render(w, h);
                assert_eq!((img.width, img.height), (w.max(1), h.max(1)));
                assert_eq!(img.rgba.len(), img.width as usize * img.height as usize * 4);
            }
        }
    }
    // The gap splits the line but both sides are drawn.
    let c = chart(vec![Series::new("nan", nan_gap)]);
    let img = c.render(400, 300);
    let layout = c.layout(400, 300);
    let near = |x: f64, y: f64| {
        let (px, py) = (layout.map_x(x).round() as i64, layout.map_y(y).round() as i64);
        count(&img, Rect { x0: px - 2, y0: py - 2, x1: px + 3, y1: py + 3 }, PALETTE[0]) > 0
    };
    assert!(near(0.0, 1.0) && near(2.0, 3.0) && near(4.5, 3.5), "a side of the gap is missing");
    assert!(!near(1.0, 2.0), "a line was drawn across the NaN gap");
}

#[test]
fn ticks_are_nice() {
    for raw in [0.0003, 0.7, 1.0, 1.3, 2.0, 4.9, 7.0, 42.0, 1234.0] {
        let step = nice_step(raw);
        assert!(step >= raw * (1.0 - 1e-12), "{step} < {raw}");
        let m = step / 10f64.powf(step.log10().floor());
        assert!([1.0, 2.0, 5.0, 10.0].iter().any(|n| (m - n).abs() < 1e-9), "{step} is not nice");
    }
    let (t, step) = ticks(0.0, 1.0, 5);
    assert_eq!(step, 0.2);
    let labels: Vec<_> = t.iter().map(|&v| format_tick(v, step)).collect();
    assert_eq!(labels, ["0", "0.2", "0.4", "0.6", "0.8", "1.0"]);
    let (t, step) = ticks(-3.0, 47.0, 5);
    let labels: Vec<_> = t.iter().map(|&v| format_tick(v, step)).collect();
    assert_eq!(labels, ["0", "10", "20", "30", "40"]);
    let (t, step) = ticks(0.0, 3e6, 3);
    let labels: Vec<_> = t.iter().map(|&v| format_tick(v, step)).collect();
    assert_eq!(labels, ["0", "1e6", "2e6", "3e6"]);
    let (t, step) = ticks(0.0, 1e6, 2);
    let labels: Vec<_> = t.iter().map(|&v| format_tick(v, step)).collect();
    assert_eq!(labels, ["0", "5e5", "1e6"]);
    assert_eq!(format_tick(1.5e-5, 5e-6), "1.5e-5");
    assert_eq!(format_tick(-1e-17, 0.1), "0.0");
    assert!(ticks(1.0, 1.0, 5).0.is_empty() && ticks(0.0, f64::NAN, 5).0.is_empty());
}

fn heat(values: Vec<Vec<f64>>) -> HeatMap {
    HeatMap {
        title: "success rate".into(),
        x_label: "message size".into(),
        y_label: "noise".into(),
        x_ticks: vec!["1".into(), "2".into(), "4".into()],
        y_ticks: vec!["0.0".into(), "0.1".into()],
        values,
        range: None,
    }
}

#[test]
fn heat_map_rejects_mismatched_shapes() {
    let too_few_rows = heat(vec![vec![1.0, 2.0, 3.0]]);
    assert_eq!(too_few_rows.render(30).unwrap_err(), PlotError::RowCount { rows: 1, y_ticks: 2 });
    let short_row = heat(vec![vec![1.0, 2.0, 3.0], vec![1.0, 2.0]]);
    assert_eq!(short_row.render(30).unwrap_err(), PlotError::RowLength { row: 1, len: 2, x_ticks: 3 });
    let ok = heat(vec![vec![1.0, 2.0, 3.0], vec![4.0, 5.0, 6.0]]);
    assert_eq!(ok.render(0).unwrap_err(), PlotError::ZeroCell);
    assert!(matches!(ok.render(u32::MAX).unwrap_err(), PlotError::TooLarge { .. }));
    assert!(ok.render(1).is_ok() && ok.render(30).is_ok());
    let empty = HeatMap { x_ticks: vec![], y_ticks: vec![], values: vec![], ..heat(vec![]) };
    assert!(empty.render(20).is_ok());
}

#[test]
fn heat_map_colours_cells_by_value() {
    let m = heat(vec![vec![0.1, 0.5, f64::NAN], vec![0.3, 0.9, 0.2]]);
    let cell = 48;
    let img = m.render(cell).unwrap();
    let layout = m.layout(cell).unwrap();
    let corner = |row: i64, col: i64| {
        let g = layout.grid;
        let p = img.get(g.x0 + col * i64::from(cell) + 2, g.y0 + row * i64::from(cell) + 2).unwrap();
        [p[0], p[1], p[2]]
    };
    assert_eq!(corner(1, 1), colormap(1.0), "max cell");
    assert_eq!(corner(0, 0), colormap(0.0), "min cell");
    assert_eq!(corner(0, 2), NO_DATA, "NaN cell");
    assert_ne!(colormap(0.0), colormap(1.0));
    // The colour bar has the max colour at its top and the min colour at its bottom.
    let bar = layout.bar;
    let top = img.get(bar.x0 + 1, bar.y0).unwrap();
    let bottom = img.get(bar.x0 + 1, bar.y1 - 1).unwrap();
    assert_eq!([top[0], top[1], top[2]], colormap(1.0));
    assert_eq!([bottom[0], bottom[1], bottom[2]], colormap(0.0));
    // Values are printed: black on the bright max cell, white on the dark min cell.
    let cell_rect = |row: i64, col: i64| {
        let (x, y) = (layout.grid.x0 + col * i64::from(cell), layout.grid.y0 + row * i64::from(cell));
        Rect { x0: x, y0: y, x1: x + i64::from(cell), y1: y + i64::from(cell) }
    };
    assert!(layout.value_scale.is_some());
    assert!(count(&img, cell_rect(1, 1), BLACK) > 10, "no dark text on the max cell");
    assert!(count(&img, cell_rect(0, 0), [255, 255, 255]) > 10, "no light text on the min cell");
    assert_eq!(count(&img, cell_rect(0, 2), NO_DATA), (cell * cell) as usize, "text in the NaN cell");
    // A fixed range clamps: everything above it takes the max colour.
    let fixed = HeatMap { range: Some((0.0, 0.5)), ..m.clone() };
    let img = fixed.render(cell).unwrap();
    let p = img.get(layout.grid.x0 + 2, layout.grid.y0 + i64::from(cell) + 2).unwrap();
    assert_eq!([p[0], p[1], p[2]], colormap(0.6));
}

#[test]
fn text_draws_pixels_for_letters_and_none_for_space() {
    let blank = Image::filled(40, 20, draw::WHITE);
    let mut img = blank.clone();
    draw_text(&mut img, 2, 2, " ", 2, BLACK);
    assert!(img == blank, "a space drew pixels");
    draw_text(&mut img, 2, 2, "A", 2, BLACK);
    let dark = img.rgba.chunks(4).filter(|p| p[0] == 0).count();
    assert!(dark >= 4 * 10, "'A' drew only {dark} pixels");
    // Every printable character but space has a glyph, and all glyphs differ.
    let mut seen = std::collections::HashSet::new();
    for code in 33u8..=126 {
        let c = code as char;
        let bits: Vec<bool> =
            (0..5).flat_map(|col| (0..7).map(move |row| font::pixel(c, col, row))).collect();
        assert!(bits.iter().any(|&b| b), "{c:?} has no pixels");
        assert!(seen.insert(bits), "{c:?} looks like another character");
    }
    assert_eq!(text_width("ab", 1), 11);
    assert_eq!(text_width("", 3), 0);
}

#[test]
fn row_places_panels_side_by_side() {
    let red = Image { width: 2, height: 3, rgba: [255, 0, 0, 255].repeat(6) };
    let blue = Image { width: 1, height: 1, rgba: vec![0, 0, 255, 255] };
    let out = row(&[red, blue], 2);
    assert_eq!((out.width, out.height), (5, 3));
    assert_eq!(out.get(1, 2), Some([255, 0, 0, 255]));
    assert_eq!(out.get(2, 0), Some([255, 255, 255, 255]));
    assert_eq!(out.get(4, 0), Some([0, 0, 255, 255]));
    assert_eq!(out.get(4, 1), Some([255, 255, 255, 255]));
    let empty = row(&[], 5);
    assert_eq!((empty.width, empty.height), (1, 1));
}
