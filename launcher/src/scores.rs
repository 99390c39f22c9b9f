//! The table a training run ends with: its evaluation curve and the head table, read back from
//! the files the learner wrote.

use std::fmt::Write;

use anyhow::Result;
use offcomm_learner::curve::read_csv;
use offcomm_settings::Config;

/// A config value as the config spells it (`mhci`, `learned_no_extra`).
pub fn key_name<T: serde::Serialize>(v: &T) -> String {
    match serde_json::to_value(v) {
        Ok(serde_json::Value::String(s)) => s,
        _ => String::from("?"),
    }
}

/// The scores of the run of `cfg`, as printed at the end of `offcomm train` and `run`.
pub fn table(cfg: &Config) -> Result<String> {
    let dir = offcomm_learner::run::learner_dir(cfg);
    let lc = &cfg.learner;
    let mut out = String::new();
    let spec = cfg.env.build()?.spec();
    writeln!(
        out,
        "\n{} on {}: {} (fusion {}) + ICQ, {} steps, batch {}",
        cfg.out_dir().display(),
        spec.name,
        crate::scores::key_name(&lc.method),
        crate::scores::key_name(&lc.fusion),
        lc.steps,
        lc.batch_size
    )?;
    let (header, rows) = read_csv(&dir.join("eval.csv"))?;
    if rows.is_empty() {
        writeln!(out, "no evaluation (eval.actors = 0)")?;
    } else {
        let with_success = header.iter().any(|h| h == "success_rate")
            && rows.iter().any(|r| r.get(3).is_some_and(|v| v.is_finite()));
        writeln!(
            out,
            "{:>8} {:>9} {:>12}{}",
            "step",
            "episodes",
            "mean return",
            if with_success { "      success" } else { "" }
        )?;
        for r in &rows {
            write!(out, "{:>8} {:>9} {:>12.3}", r[0], r[1], r[2])?;
            if with_success {
                write!(out, " {:>11.1}%", 100.0 * r.get(3).copied().unwrap_or(f64::NAN))?;
            }
            writeln!(out)?;
        }
    }
    if let Some(rows) = offcomm_learner::run::read_heads(&dir.join("heads.csv")) {
        writeln!(out, "\nshare of each source's messages per head (paper Table 5):")?;
        let k = rows.iter().map(|r| r.shares.len()).max().unwrap_or(0);
        let heads: String = (0..k).map(|h| format!(" {:>7}", format!("head{h}"))).collect();
        writeln!(out, "{:>10} {:>9}{heads}", "source", "messages")?;
        for r in &rows {
            let shares: String = r.shares.iter().map(|v| format!(" {:>6.1}%", 100.0 * v)).collect();
            writeln!(out, "{:>10} {:>9}{shares}", r.source, r.messages)?;
        }
    }
    writeln!(
        out,
        "\ncurve: {}, checkpoint and policy in {}",
        dir.join("curve.png").display(),
        dir.display()
    )?;
    Ok(out)
}
