//! Writes a demo line chart and heat map (and, given a third path, both side by side):
//! `cargo run -p offcomm-plots --example demo -- chart.png heat.png [row.png]`.

use std::path::PathBuf;

use offcomm_plots::{row, HeatMap, LineChart, Series};

fn main() {
    let paths: Vec<PathBuf> = std::env::args_os().skip(1).map(PathBuf::from).collect();
    if paths.len() < 2 || paths.len() > 3 {
        eprintln!("usage: demo <line-chart.png> <heat-map.png> [<both.png>]");
        std::process::exit(2);
    }

    // Learning curves: mean +- std over seeds, for three methods; one has a missing evaluation.
    let curve = |rate: f64, top: f64, noise: f64| -> Series {
        let steps: Vec<f64> = (0..=50).map(|i| f64::from(i) * 20_000.0).collect();
        let mean: Vec<f64> = steps.iter().map(|&s| top * (1.0 - (-s * rate).exp())).collect();
        let std: Vec<f64> =
            steps.iter().enumerate().map(|(i, _)| noise * (1.0 + (i as f64 * 0.7).sin().abs())).collect();
        Series {
            name: String::new(),
            points: steps.iter().zip(&mean).map(|(&s, &m)| (s, m)).collect(),
            band: Some(
                steps.iter().zip(mean.iter().zip(&std)).map(|(&s, (&m, &d))| (s, m - d, m + d)).collect(),
            ),
        }
    };
    let mut offline = Series { name: "offline comm (ours)".into(), ..curve(4e-6, 0.92, 0.03) };
    offline.points[30].1 = f64::NAN;
    let chart = LineChart {
        title: "Room, 3 agents".into(),
        x_label: "learner steps".into(),
        y_label: "success rate".into(),
        series: vec![
            offline,
            Series { name: "no comm".into(), ..curve(3e-6, 0.55, 0.04) },
            Series { name: "random messages".into(), ..curve(2e-6, 0.4, 0.05) },
        ],
        y_range: Some((0.0, 1.0)),
    };
    let chart_img = chart.render(800, 500);

    let sizes = ["1", "2", "4", "8", "16"];
    let noises = ["0.0", "0.1", "0.2", "0.5"];
    let values = noises
        .iter()
        .enumerate()
        .map(|(r, _)| {
            sizes
                .iter()
                .enumerate()
                .map(
                    |(c, _)| {
                        if (r, c) == (3, 0) {
                            f64::NAN
                        } else {
                            0.9 - 0.2 * r as f64 + 0.02 * c as f64
                        }
                    },
                )
                .collect()
        })
        .collect();
    let heat = HeatMap {
        title: "final success rate".into(),
        x_label: "message size".into(),
        y_label: "channel noise".into(),
        x_ticks: sizes.iter().map(|s| s.to_string()).collect(),
        y_ticks: noises.iter().map(|s| s.to_string()).collect(),
        values,
        range: None,
    };
    let heat_img = heat.render(64).unwrap_or_else(|e| panic!("heat map: {e}"));

    let write = |img: &offcomm_plots::Image, path: &PathBuf| {
        img.write_png(path).unwrap_or_else(|e| panic!("writing {}: {e}", path.display()));
        println!("wrote {} ({}x{})", path.display(), img.width, img.height);
    };
    write(&chart_img, &paths[0]);
    write(&heat_img, &paths[1]);
    if let Some(path) = paths.get(2) {
        write(&row(&[chart_img, heat_img], 16), path);
    }
}
