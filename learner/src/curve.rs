//! `curve.png` from a learner folder's `train.csv` and `eval.csv`: the evaluation score (and
//! success rate) against training steps beside the three losses.

use std::path::Path;

use anyhow::{Context, Result};
use offcomm_plots::{row, LineChart, Series};

/// Reads the columns of a CSV written by the learner: (header, rows of numbers; an empty field
/// is NaN).
pub fn read_csv(path: &Path) -> Result<(Vec<String>, Vec<Vec<f64>>)> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let mut lines = text.lines();
    let header: Vec<String> = lines.next().unwrap_or_default().split(',').map(str::to_string).collect();
    let rows = lines
        .filter(|l| !l.is_empty())
        .map(|l| l.split(',').map(|f| f.parse::<f64>().unwrap_or(f64::NAN)).collect())
        .collect();
    Ok((header, rows))
}

fn column(header: &[String], rows: &[Vec<f64>], name: &str) -> Vec<(f64, f64)> {
    let Some(i) = header.iter().position(|h| h == name) else { return Vec::new() };
    rows.iter().filter(|r| r.len() > i).map(|r| (r[0], r[i])).collect()
}

/// Writes `<dir>/curve.png`.
pub fn plot(dir: &Path) -> Result<()> {
    let (th, train) = read_csv(&dir.join("train.csv"))?;
    let (eh, eval) = read_csv(&dir.join("eval.csv"))?;
    let score = LineChart {
        title: "evaluation".into(),
        x_label: "training step".into(),
        y_label: "mean return".into(),
        series: vec![Series { name: "return".into(), points: column(&eh, &eval, "mean_return"), band: None }],
        y_range: None,
    };
    let mut panels = vec![score.render(480, 320)];
    let success = column(&eh, &eval, "success_rate");
    if success.iter().any(|p| p.1.is_finite()) {
        let chart = LineChart {
            title: "evaluation".into(),
            x_label: "training step".into(),
            y_label: "success rate".into(),
            series: vec![Series { name: "success".into(), points: success, band: None }],
            y_range: Some((0.0, 1.0)),
        };
        panels.push(chart.render(480, 320));
    }
    let losses = LineChart {
        title: "training losses".into(),
        x_label: "training step".into(),
        y_label: "loss".into(),
        series: ["critic_loss", "actor_loss", "imitation_loss"]
            .iter()
            .map(|c| Series {
                name: c.trim_end_matches("_loss").into(),
                points: column(&th, &train, c),
                band: None,
            })
            .collect(),
        y_range: None,
    };
    panels.push(losses.render(480, 320));
    let path = dir.join("curve.png");
    row(&panels, 8).write_png(&path).with_context(|| format!("writing {}", path.display()))
}
