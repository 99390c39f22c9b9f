//! `offcomm report DIR...`: the tables and figures of training runs, with the paper's numbers
//! beside ours.
//!
//! A run is any folder under the given ones that holds `config.toml` and `learner/eval.csv`.
//! Its label is its `run.json` (written by `offcomm sweep`: dataset, method, seed) or, for a
//! run of its own, its folder name, `learner.method` and `learner.seed`. Its score is the last
//! evaluation's mean return, normalised as the paper does: 100 x return / the expert's return
//! on the same held-out seeds (the environment's scripted expert: `expert1` in Room, `expert` on
//! the StarCraft-like maps, the dataset communication in the game).
//!
//! The last evaluation has `eval.episodes` episodes (64 in the paper's sweeps), few enough that
//! it moves a seed's score by a point or two. `--episodes N` scores each finished run's final
//! policy (`learner/policy.bin`) on the first N of the same held-out seeds instead, in worker
//! threads over the cores, as `offcomm eval` would with `eval.episodes=N`; the score is kept in
//! `learner/final-N.json` with the policy file's checksum and the evaluation settings, and is
//! computed again only if one of those changed (an extended run, another `eval.seed`) or the
//! file does not read back.
//!
//! The report (`report.md`, printed and written into every given folder) has the normalised
//! scores as mean +- std over seeds per dataset and method, the paper's beside them where the
//! paper has that cell (a cell whose seeds trained different `learner.steps`, as a partly
//! extended sweep leaves, is marked and its budgets listed), each run's score by seed, MHCI's
//! mean against each other method's per dataset (the difference in Welch standard errors, and
//! whether it is beyond both deviations: the paper's claim for MHCI), the head table of the
//! methods that imitate (paper Table 5), and a figure per dataset: the normalised evaluation
//! score against training steps, mean +- std over seeds per method (`curves-<dataset>.png`).

use std::collections::BTreeMap;
use std::fmt::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::Mutex;

use anyhow::{bail, Context, Result};
use offcomm_learner::curve::read_csv;
use offcomm_plots::{LineChart, Series};
use offcomm_settings::Config;
use serde::{Deserialize, Serialize};

use crate::sweep::RunLabel;

/// The paper's normalised scores (mean, std): Tables 1, 2, 6 and 7, by dataset and column.
const PAPER: &[(&str, &str, f64, f64)] = &[
    ("3b_vs_1h1m-medium-random", "MHCI", 38.1, 7.6),
    ("3b_vs_1h1m-medium-random", "scratch", 16.3, 4.8),
    ("3b_vs_1h1m-medium-random", "imitation", 25.7, 15.5),
    ("1o10b_vs_1r-medium-random", "MHCI", 52.2, 13.4),
    ("1o10b_vs_1r-medium-random", "scratch", 35.3, 1.9),
    ("1o10b_vs_1r-medium-random", "imitation", 60.4, 6.3),
    ("5z_vs_1ul-medium-random", "MHCI", 47.9, 23.0),
    ("5z_vs_1ul-medium-random", "scratch", 25.0, 10.2),
    ("5z_vs_1ul-medium-random", "imitation", 50.0, 13.5),
    ("MMM-medium-random", "MHCI", 17.6, 2.9),
    ("MMM-medium-random", "scratch", 5.7, 3.1),
    ("MMM-medium-random", "imitation", 10.0, 1.2),
    ("1o2r_vs_4r-medium-random", "MHCI", 59.7, 29.5),
    ("1o2r_vs_4r-medium-random", "scratch", 65.3, 8.4),
    ("1o2r_vs_4r-medium-random", "imitation", 63.1, 15.2),
    ("Room-medium", "MHCI", 82.5, 6.3),
    ("Room-medium", "scratch", 74.2, 3.5),
    ("Room-medium", "imitation", 95.4, 3.6),
    ("Room-expert-expert", "MHCI", 86.3, 5.8),
    ("Room-expert-expert", "scratch", 58.2, 0.4),
    ("Room-expert-expert", "imitation", 58.7, 0.5),
    ("Room-expert-expert-medium", "MHCI", 69.4, 6.7),
    ("Room-expert-expert-medium", "scratch", 59.7, 1.5),
    ("Room-expert-expert-medium", "imitation", 55.7, 2.5),
    ("Room-medium-random", "MHCI", 67.2, 6.4),
    ("Room-medium-random", "scratch", 49.9, 1.7),
    ("Room-medium-random", "imitation", 61.0, 1.2),
    ("6o1b_vs_1r-medium-random", "MHCI", 45.0, 5.7),
    ("6o1b_vs_1r-medium-random", "scratch", 44.0, 6.5),
    ("6o1b_vs_1r-medium-random", "imitation", 44.0, 1.4),
    ("Room-expert-expert", "closest", 79.2, 7.3),
    ("3b_vs_1h1m-medium-random", "closest", 1.7, 1.6),
    ("Room-expert-expert", "PCA", 66.5, 11.8),
    ("Room-expert-expert", "hidden", 55.3, 2.9),
    ("3b_vs_1h1m-medium-random", "PCA", 28.7, 11.7),
    ("3b_vs_1h1m-medium-random", "hidden", 8.1, 4.7),
    ("Room-medium", "random matrix", 88.2, 4.2),
    ("Room-medium", "learned matrix", 88.3, 1.2),
    ("Room-expert-expert", "random matrix", 84.5, 3.8),
    ("Room-expert-expert", "learned matrix", 81.7, 3.0),
    ("Room-expert-expert-medium", "random matrix", 66.1, 4.7),
    ("Room-expert-expert-medium", "learned matrix", 64.8, 6.1),
    ("Room-medium-random", "random matrix", 63.9, 6.5),
    ("Room-medium-random", "learned matrix", 62.8, 5.0),
    // Table 7 (appendix G): Room-medium with senders 1-4 masked in half the episodes, 5-8 in
    // the other half; the paper's scratch cell is its unmasked Room-medium scratch, which
    // never reads the dataset's messages.
    ("Room-medium-masked", "MHCI", 82.0, 11.4),
    ("Room-medium-masked", "scratch", 74.2, 3.5),
];

fn paper(dataset: &str, method: &str) -> Option<(f64, f64)> {
    PAPER
        .iter()
        .find(|(d, m, _, _)| d.eq_ignore_ascii_case(dataset) && m.eq_ignore_ascii_case(method))
        .map(|&(_, _, mean, std)| (mean, std))
}

/// One run found on disk.
struct Run {
    dir: PathBuf,
    label: RunLabel,
    cfg: Config,
    /// (step, mean return) of every evaluation.
    curve: Vec<(f64, f64)>,
    /// Per source, the share of its messages per head.
    heads: Option<Shares>,
}

/// Per source, the share of its messages per head.
type Shares = BTreeMap<String, Vec<f64>>;

fn find_runs(dir: &Path, depth: usize, out: &mut Vec<PathBuf>) {
    if dir.join("config.toml").exists() && dir.join("learner").join("eval.csv").exists() {
        out.push(dir.to_path_buf());
        return;
    }
    if depth == 0 {
        return;
    }
    let Ok(entries) = std::fs::read_dir(dir) else { return };
    let mut subdirs: Vec<PathBuf> = entries.flatten().map(|e| e.path()).filter(|p| p.is_dir()).collect();
    subdirs.sort();
    for d in subdirs {
        find_runs(&d, depth - 1, out);
    }
}

fn load_run(dir: &Path) -> Result<Run> {
    let cfg = Config::load(&dir.join("config.toml"), &[], None)
        .with_context(|| format!("reading the run in {}", dir.display()))?;
    let label = match std::fs::read(dir.join("run.json")) {
        Ok(bytes) => serde_json::from_slice(&bytes).with_context(|| format!("{}/run.json", dir.display()))?,
        Err(_) => RunLabel {
            dataset: dir.file_name().unwrap_or_default().to_string_lossy().into_owned(),
            method: crate::scores::key_name(&cfg.learner.method),
            seed: cfg.learner.seed,
        },
    };
    let (_, rows) = read_csv(&dir.join("learner").join("eval.csv"))?;
    let curve = rows.iter().filter(|r| r.len() > 2 && r[2].is_finite()).map(|r| (r[0], r[2])).collect();
    let heads = offcomm_learner::run::read_heads(&dir.join("learner").join("heads.csv"))
        .map(|rows| rows.into_iter().map(|r| (r.source, r.shares)).collect());
    Ok(Run { dir: dir.to_path_buf(), label, cfg, curve, heads })
}

/// The expert's mean return on the first `episodes` of the run's evaluation seeds (cached per
/// environment config).
fn expert_return(cfg: &Config, episodes: u64, cache: &mut Vec<(String, f64)>) -> Result<f64> {
    let key = format!("{:?}|{}|{}", cfg.env, cfg.eval.seed, episodes);
    if let Some((_, v)) = cache.iter().find(|(k, _)| *k == key) {
        return Ok(*v);
    }
    let mut env = cfg.env.build()?;
    let mut source = ["expert1", "expert", "dataset"]
        .iter()
        .find_map(|name| offcomm_envs::make_source(name, &cfg.env).ok())
        .context("the environment has no expert source to normalise by")?;
    let n = episodes.max(1);
    let mut total = 0.0;
    for k in 0..n {
        let seed = offcomm_actors::learned::eval_seed(cfg.eval.seed, k);
        total += offcomm_envs::run_episode(env.as_mut(), source.as_mut(), seed, 0, k).ret() as f64;
    }
    let v = total / n as f64;
    cache.push((key, v));
    Ok(v)
}

/// A final policy's score as `learner/final-N.json` keeps it: valid while the policy file and
/// the evaluation settings are the ones it was computed with.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct FinalScore {
    /// Layout of this file; another is computed again, never trusted.
    format: u32,
    /// CRC-32 of `learner/policy.bin` as scored.
    policy_crc32: u32,
    /// The training step of the scored weights.
    step: u64,
    eval_seed: u64,
    greedy: bool,
    mute: bool,
    episodes: u64,
    mean_return: f64,
}

const FINAL_FORMAT: u32 = 1;

/// The mean return of the run's final policy on the first `episodes` evaluation seeds, from
/// `learner/final-N.json` where that matches the policy file and settings, else computed (and
/// kept there). `true` with it if it was computed.
fn final_score(r: &Run, episodes: u64) -> Result<(FinalScore, bool)> {
    let learner = r.dir.join("learner");
    let path = learner.join("policy.bin");
    let bytes =
        std::fs::read(&path).with_context(|| format!("reading the final policy {}", path.display()))?;
    let ev = &r.cfg.eval;
    let mut want = FinalScore {
        format: FINAL_FORMAT,
        policy_crc32: crc32fast::hash(&bytes),
        step: 0,
        eval_seed: ev.seed,
        greedy: ev.greedy,
        mute: ev.mute,
        episodes,
        mean_return: f64::NAN,
    };
    let kept = learner.join(format!("final-{episodes}.json"));
    if let Some(had) = std::fs::read(&kept).ok().and_then(|b| serde_json::from_slice::<FinalScore>(&b).ok()) {
        let same = FinalScore { step: had.step, mean_return: had.mean_return, ..want.clone() };
        if had.mean_return.is_finite() && had == same {
            return Ok((had, false));
        }
    }
    let weights = offcomm_wire::Weights::decode(&bytes)
        .with_context(|| format!("{} is not a policy file", path.display()))?;
    if weights.version != r.cfg.learner.steps {
        bail!(
            "{} holds the weights of step {}, but the run trained {} steps: it is not this run's final policy",
            path.display(),
            weights.version,
            r.cfg.learner.steps
        );
    }
    let mut env = r.cfg.env.build()?;
    let mut policy = offcomm_actors::learned::policy_from(&weights, &env.spec(), 0)?;
    policy.set_greedy(ev.greedy);
    let (_, mean, _) =
        offcomm_actors::learned::evaluate(env.as_mut(), &mut policy, ev.seed, 0..episodes, ev.mute)
            .with_context(|| format!("scoring {}", path.display()))?;
    want.step = weights.version;
    want.mean_return = mean;
    let tmp = learner.join(format!("final-{episodes}.json.tmp"));
    std::fs::write(&tmp, serde_json::to_vec_pretty(&want)?)
        .and_then(|()| std::fs::rename(&tmp, &kept))
        .with_context(|| format!("writing {}", kept.display()))?;
    Ok((want, true))
}

/// [`final_score`] of each of `runs`, in worker threads over the cores, with a line per run
/// scored; the first error stops the workers taking more.
fn final_scores(runs: &[&Run], episodes: u64) -> Result<Vec<f64>> {
    let next = AtomicUsize::new(0);
    let done = AtomicUsize::new(0);
    let failed = AtomicBool::new(false);
    let out: Mutex<Vec<Option<Result<f64>>>> = Mutex::new((0..runs.len()).map(|_| None).collect());
    let workers = crate::cores().clamp(1, runs.len().max(1));
    std::thread::scope(|s| {
        for _ in 0..workers {
            s.spawn(|| loop {
                if failed.load(Ordering::SeqCst) {
                    break;
                }
                let i = next.fetch_add(1, Ordering::SeqCst);
                let Some(r) = runs.get(i) else { break };
                let got = final_score(r, episodes).map(|(f, computed)| {
                    let k = done.fetch_add(1, Ordering::SeqCst) + 1;
                    if computed {
                        eprintln!(
                            "report: {}: final policy (step {}) on {episodes} episodes: mean return {:.3} ({k} of {})",
                            r.dir.display(),
                            f.step,
                            f.mean_return,
                            runs.len()
                        );
                    }
                    f.mean_return
                });
                failed.fetch_or(got.is_err(), Ordering::SeqCst);
                out.lock().unwrap()[i] = Some(got);
            });
        }
    });
    let got = out.into_inner().unwrap();
    if let Some(e) = got.iter().flatten().find_map(|r| r.as_ref().err()) {
        bail!("scoring the final policies: {e:#}");
    }
    Ok(got.into_iter().map(|r| r.and_then(Result::ok).expect("every run was scored")).collect())
}

pub(crate) fn mean_std(xs: &[f64]) -> (f64, f64) {
    let n = xs.len() as f64;
    let mean = xs.iter().sum::<f64>() / n;
    let var = if xs.len() > 1 { xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0) } else { 0.0 };
    (mean, var.sqrt())
}

/// Makes the report of the runs under `dirs`, writes it (and its figures) into each of them,
/// and returns the markdown. A grid folder (`offcomm sweep` of a grid file: `grid.toml` and
/// `runs.csv`) gets its accuracy tables and heat maps instead ([`crate::grid::report`]).
/// `episodes`: score the final policies on that many episodes (see the module doc).
pub fn report(dirs: &[PathBuf], episodes: Option<u64>) -> Result<String> {
    if episodes == Some(0) {
        bail!("--episodes 0: the final policies need at least one episode to be scored on");
    }
    let (grids, others): (Vec<PathBuf>, Vec<PathBuf>) =
        dirs.iter().cloned().partition(|d| d.join("grid.toml").exists());
    // A grid's cells keep no policy to score, so `--episodes` on grids alone would change nothing.
    if let (Some(n), true) = (episodes, others.is_empty()) {
        bail!(
            "--episodes {n} scores training runs' final policies, and {} (a grid's cells keep \
             no policy); leave --episodes out, or add the training folders",
            if grids.len() == 1 { "this is a grid folder" } else { "these are all grid folders" }
        );
    }
    let mut md = String::new();
    for g in &grids {
        let (text, figure) = crate::grid::report(g)?;
        std::fs::write(g.join("report.md"), &text)
            .with_context(|| format!("writing {}/report.md", g.display()))?;
        figure.write_png(&g.join("grid.png")).with_context(|| format!("writing {}/grid.png", g.display()))?;
        md.push_str(&text);
    }
    if !others.is_empty() {
        md.push_str(&training_report(&others, episodes)?);
    }
    Ok(md)
}

/// The report of training runs (every folder but grids).
fn training_report(dirs: &[PathBuf], episodes: Option<u64>) -> Result<String> {
    let mut found = Vec::new();
    for d in dirs {
        if !d.is_dir() {
            bail!("{}: not a folder", d.display());
        }
        find_runs(d, 4, &mut found);
    }
    if found.is_empty() {
        bail!(
            "no training runs (a folder with config.toml and learner/eval.csv) under {}",
            dirs.iter().map(|d| d.display().to_string()).collect::<Vec<_>>().join(", ")
        );
    }
    let runs: Vec<Run> = found.iter().map(|d| load_run(d)).collect::<Result<_>>()?;
    let mut cache = Vec::new();
    // dataset -> method -> per seed (normalised final score, normalised curve, budget, seed)
    type Cell = Vec<(f64, Vec<(f64, f64)>, u64, u64)>;
    let mut table: BTreeMap<String, BTreeMap<String, Cell>> = BTreeMap::new();
    let mut methods: Vec<String> = Vec::new();
    let mut skipped = Vec::new();
    let mut training = Vec::new();
    let mut finished: Vec<(&Run, f64)> = Vec::new();
    for r in &runs {
        let Some(&(step, last)) = r.curve.last() else {
            skipped.push(r.dir.display().to_string());
            continue;
        };
        // A run stopped or still going before its last step has no final score yet: its latest
        // evaluation beside the others' final ones would be a number the table does not mean.
        if step < r.cfg.learner.steps as f64 {
            training.push(format!("{} (step {step} of {})", r.dir.display(), r.cfg.learner.steps));
            continue;
        }
        finished.push((r, last));
    }
    if let Some(n) = episodes {
        let these: Vec<&Run> = finished.iter().map(|f| f.0).collect();
        for (f, score) in finished.iter_mut().zip(final_scores(&these, n)?) {
            f.1 = score;
        }
    }
    for &(r, last) in &finished {
        let curve_expert = expert_return(&r.cfg, r.cfg.eval.episodes, &mut cache)?;
        let expert = match episodes {
            Some(n) => expert_return(&r.cfg, n, &mut cache)?,
            None => curve_expert,
        };
        let norm_by = |v: f64, e: f64| if e.abs() > 1e-12 { 100.0 * v / e } else { f64::NAN };
        let curve = r.curve.iter().map(|&(s, v)| (s, norm_by(v, curve_expert))).collect();
        if !methods.contains(&r.label.method) {
            methods.push(r.label.method.clone());
        }
        table.entry(r.label.dataset.clone()).or_default().entry(r.label.method.clone()).or_default().push((
            norm_by(last, expert),
            curve,
            r.cfg.learner.steps,
            r.label.seed,
        ));
    }

    let mut md = String::new();
    writeln!(md, "# Report\n")?;
    let scored = match episodes {
        Some(n) => format!("the final policy's mean return on {n} held-out episodes"),
        None => "the final evaluation's mean return".into(),
    };
    writeln!(
        md,
        "Normalised score (100 x {scored} / the scripted expert's on the same held-out seeds), mean +- std over seeds (n = seeds); the paper's in brackets where it has the cell.\n"
    )?;
    table_head(&mut md, methods.iter().cloned())?;
    let mut mixed = Vec::new();
    for (dataset, by_method) in &table {
        write!(md, "| {dataset} |")?;
        for m in &methods {
            match by_method.get(m) {
                Some(cell) => {
                    let scores: Vec<f64> = cell.iter().map(|c| c.0).collect();
                    let (mean, std) = mean_std(&scores);
                    write!(md, " {mean:.1} +- {std:.1} (n = {})", scores.len())?;
                    if let Some((pm, ps)) = paper(dataset, m) {
                        write!(md, " [{pm:.1} +- {ps:.1}]")?;
                    }
                    if let Some(budgets) = mixed_budgets(cell.iter().map(|c| (c.2, c.3))) {
                        write!(md, " *")?;
                        mixed.push(format!("{dataset} / {m}: {budgets}"));
                    }
                    write!(md, " |")?;
                }
                None => write!(md, " |")?,
            }
        }
        writeln!(md)?;
    }
    if !mixed.is_empty() {
        writeln!(
            md,
            "\n\\* Its seeds trained different budgets (`learner.steps`), so the cell mixes them and its \
             curve stops at the shortest: {}",
            mixed.join("; ")
        )?;
    }
    if !skipped.is_empty() {
        writeln!(md, "\nNot evaluated yet (left out): {}", skipped.join(", "))?;
    }
    if !training.is_empty() {
        writeln!(
            md,
            "\nNot finished (left out; an interrupted sweep resumes them): {}",
            training.join(", ")
        )?;
    }
    if !table.is_empty() {
        writeln!(md, "\n## Scores per seed\n")?;
        writeln!(md, "| dataset | method | per seed |")?;
        writeln!(md, "|---|---|---|")?;
        for (dataset, by_method) in &table {
            for m in &methods {
                let Some(cell) = by_method.get(m) else { continue };
                let mut seeds: Vec<(u64, f64)> = cell.iter().map(|c| (c.3, c.0)).collect();
                seeds.sort_by_key(|s| s.0);
                let list: Vec<String> = seeds.iter().map(|(s, v)| format!("seed {s}: {v:.1}")).collect();
                writeln!(md, "| {dataset} | {m} | {} |", list.join("; "))?;
            }
        }
    }
    let scores = |by_method: &BTreeMap<String, Cell>, m: &str| -> Option<Vec<f64>> {
        by_method.get(m).map(|cell| cell.iter().map(|c| c.0).collect())
    };
    let gaps: Vec<(String, Vec<String>)> = table
        .iter()
        .filter_map(|(dataset, by_method)| {
            let ours = scores(by_method, REFERENCE)?;
            let cells: Vec<String> = methods
                .iter()
                .filter(|m| *m != REFERENCE)
                .map(|m| scores(by_method, m).map_or(String::new(), |theirs| gap(&ours, &theirs)))
                .collect();
            Some((dataset.clone(), cells))
        })
        .collect();
    let others: Vec<&String> = methods.iter().filter(|m| *m != REFERENCE).collect();
    if !gaps.is_empty() && !others.is_empty() {
        writeln!(md, "\n## {REFERENCE} against the other methods\n")?;
        writeln!(
            md,
            "{REFERENCE}'s mean minus the other method's, in standard errors of that difference (Welch), and whether it is beyond both cells' standard deviations (the paper's claim for MHCI: above the baselines by more than the deviations).\n"
        )?;
        table_head(&mut md, others.iter().map(|m| format!("{REFERENCE} - {m}")))?;
        for (dataset, cells) in gaps {
            writeln!(md, "| {dataset} | {} |", cells.join(" | "))?;
        }
    }

    // Head table (paper Table 5). Which head is which is arbitrary in every seed (any
    // permutation of the heads is the same model), so shares are not averaged by head index:
    // per seed, each source's most probable head and its share.
    let mut heads: BTreeMap<(String, String), Vec<(u64, &Shares)>> = BTreeMap::new();
    for r in &runs {
        if let Some(h) = &r.heads {
            heads
                .entry((r.label.dataset.clone(), r.label.method.clone()))
                .or_default()
                .push((r.label.seed, h));
        }
    }
    if !heads.is_empty() {
        writeln!(md, "\n## Head classification (paper Table 5)\n")?;
        writeln!(
            md,
            "Per seed, the head that most of each source's messages go to and that share (head numbers are arbitrary per seed; sources on different heads is the separation).\n"
        )?;
        writeln!(md, "| dataset | method | source | per seed: head, share |")?;
        writeln!(md, "|---|---|---|---|")?;
        for ((dataset, method), mut tables) in heads {
            tables.sort_by_key(|t| t.0);
            let sources: Vec<String> = tables[0].1.keys().cloned().collect();
            for s in sources {
                let cells: Vec<String> = tables
                    .iter()
                    .filter_map(|(seed, t)| {
                        let row = t.get(&s)?;
                        let (h, v) = row.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1))?;
                        Some(format!("seed {seed}: h{h} {:.0}%", 100.0 * v))
                    })
                    .collect();
                writeln!(md, "| {dataset} | {method} | {s} | {} |", cells.join("; "))?;
            }
        }
    }

    // Figures.
    let mut figures = Vec::new();
    for (dataset, by_method) in &table {
        let series = by_method
            .iter()
            .map(|(m, cell)| {
                let curves: Vec<&Vec<(f64, f64)>> = cell.iter().map(|c| &c.1).collect();
                let steps: Vec<f64> = curves[0]
                    .iter()
                    .map(|p| p.0)
                    .filter(|s| curves.iter().all(|c| c.iter().any(|p| p.0 == *s)))
                    .collect();
                let at = |c: &Vec<(f64, f64)>, s: f64| c.iter().find(|p| p.0 == s).map_or(f64::NAN, |p| p.1);
                let stats: Vec<(f64, f64, f64)> = steps
                    .iter()
                    .map(|&s| {
                        let v: Vec<f64> = curves.iter().map(|c| at(c, s)).collect();
                        let (mean, std) = mean_std(&v);
                        (s, mean, std)
                    })
                    .collect();
                Series {
                    name: m.clone(),
                    points: stats.iter().map(|&(s, m, _)| (s, m)).collect(),
                    band: Some(stats.iter().map(|&(s, m, d)| (s, m - d, m + d)).collect()),
                }
            })
            .collect();
        let chart = LineChart {
            title: dataset.clone(),
            x_label: "training step".into(),
            y_label: "normalised score".into(),
            series,
            y_range: None,
        };
        figures.push((format!("curves-{dataset}.png"), chart.render(640, 400)));
    }
    if !figures.is_empty() {
        writeln!(md, "\n## Learning curves\n")?;
        for (name, _) in &figures {
            writeln!(md, "![{name}]({name})")?;
        }
    }
    writeln!(md, "\nRuns: {}", runs.len())?;
    for d in dirs {
        std::fs::write(d.join("report.md"), &md)
            .with_context(|| format!("writing {}/report.md", d.display()))?;
        for (name, img) in &figures {
            img.write_png(&d.join(name)).with_context(|| format!("writing {}/{name}", d.display()))?;
        }
    }
    Ok(md)
}

/// The head of a table with a `dataset` column and one column per name in `columns`.
fn table_head(md: &mut String, columns: impl Iterator<Item = String>) -> std::fmt::Result {
    let mut n = 0;
    write!(md, "| dataset |")?;
    for c in columns {
        write!(md, " {c} |")?;
        n += 1;
    }
    writeln!(md)?;
    writeln!(md, "|---|{}", "---|".repeat(n))
}

/// The method the others are measured against in the report's comparison table.
const REFERENCE: &str = "MHCI";

/// One cell of the comparison table: `ours`' mean minus `theirs'`, that difference in standard
/// errors (Welch: sqrt(s1^2/n1 + s2^2/n2)), and whether it is beyond both standard deviations;
/// a cell with fewer than two seeds on either side has no deviation to compare with.
fn gap(ours: &[f64], theirs: &[f64]) -> String {
    let ((m1, s1), (m2, s2)) = (mean_std(ours), mean_std(theirs));
    let d = m1 - m2;
    if ours.len() < 2 || theirs.len() < 2 {
        return format!("{d:+.1} (one seed: no deviation)");
    }
    let se = (s1 * s1 / ours.len() as f64 + s2 * s2 / theirs.len() as f64).sqrt();
    let z = if se > 0.0 { format!("{:.1} SE", d / se) } else { "no spread".into() };
    let verdict = if d.abs() > s1.max(s2) {
        if d > 0.0 {
            "above by more than the deviations"
        } else {
            "below by more than the deviations"
        }
    } else {
        "within the deviations"
    };
    format!("{d:+.1} ({z}; {verdict})")
}

/// For the (budget, seed) pairs of one cell: `None` if they share one budget, else each budget
/// with its seeds, e.g. `3000 steps (seeds 1, 2), 6000 steps (seed 3)`.
fn mixed_budgets(runs: impl Iterator<Item = (u64, u64)>) -> Option<String> {
    let mut by: BTreeMap<u64, Vec<u64>> = BTreeMap::new();
    for (steps, seed) in runs {
        by.entry(steps).or_default().push(seed);
    }
    (by.len() > 1).then(|| {
        let parts: Vec<String> = by
            .into_iter()
            .map(|(steps, mut seeds)| {
                seeds.sort_unstable();
                let list: Vec<String> = seeds.iter().map(u64::to_string).collect();
                let word = if seeds.len() == 1 { "seed" } else { "seeds" };
                format!("{steps} steps ({word} {})", list.join(", "))
            })
            .collect();
        parts.join(", ")
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A run folder as `offcomm sweep` leaves it, evaluated at `evaluated` of 4 steps.
    fn run(dir: &Path, seed: u64, evaluated: &[u64]) {
        run_of(dir, seed, 4, evaluated)
    }

    /// The same with a budget of `steps`.
    fn run_of(dir: &Path, seed: u64, steps: u64, evaluated: &[u64]) {
        let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/room-expert-expert.toml");
        let sets = [format!("learner.steps={steps}"), "eval.episodes=2".into()];
        Config::load(&file, &sets, Some(dir)).unwrap().write_resolved().unwrap();
        let label = RunLabel { dataset: "Room-expert-expert".into(), method: "MHCI".into(), seed };
        std::fs::write(dir.join("run.json"), serde_json::to_vec(&label).unwrap()).unwrap();
        let mut csv = String::from("step,episodes,mean_return,success_rate\n");
        for s in evaluated {
            csv += &format!("{s},2,{}.0,1.0\n", s);
        }
        std::fs::create_dir_all(dir.join("learner")).unwrap();
        std::fs::write(dir.join("learner").join("eval.csv"), csv).unwrap();
    }

    #[test]
    fn an_unfinished_run_is_named_and_left_out_of_the_scores() {
        let out = tempfile::tempdir().unwrap();
        let (done, going) = (out.path().join("seed1"), out.path().join("seed2"));
        run(&done, 1, &[2, 4]);
        run(&going, 2, &[2]);
        let md = report(&[out.path().to_path_buf()], None).unwrap();
        assert!(md.contains("(n = 1)"), "{md}");
        let note = md.lines().find(|l| l.starts_with("Not finished")).expect("a line for the unfinished run");
        assert!(note.contains(&format!("{} (step 2 of 4)", going.display())), "{note}");
        assert!(!note.contains(&done.display().to_string()), "{note}");
        assert!(!md.contains("different budgets"), "{md}");
    }

    #[test]
    fn episodes_on_grid_folders_alone_are_refused() {
        let out = tempfile::tempdir().unwrap();
        std::fs::write(out.path().join("grid.toml"), "").unwrap();
        let err = report(&[out.path().to_path_buf()], Some(64)).unwrap_err().to_string();
        assert!(err.starts_with("--episodes 64 scores training runs' final policies"), "{err}");
        assert!(err.contains("this is a grid folder"), "{err}");
    }

    #[test]
    fn a_gap_is_measured_in_standard_errors_and_against_both_deviations() {
        // Means 10 and 7, deviations 2/sqrt(3) and 4/sqrt(3), 4 seeds each:
        // SE = sqrt((4/3)/4 + (16/3)/4) = 1.291, and 3 / 1.291 = 2.32.
        let (ours, theirs) = ([9.0, 9.0, 11.0, 11.0], [5.0, 5.0, 9.0, 9.0]);
        let (_, s1) = mean_std(&ours);
        let (_, s2) = mean_std(&theirs);
        assert!((s1 - 1.1547).abs() < 1e-3 && (s2 - 2.3094).abs() < 1e-3, "{s1} {s2}");
        assert_eq!(gap(&ours, &theirs), "+3.0 (2.3 SE; above by more than the deviations)");
        assert_eq!(gap(&theirs, &ours), "-3.0 (-2.3 SE; below by more than the deviations)");
        assert_eq!(gap(&ours, &[8.0, 9.0, 10.0, 11.0]), "+0.5 (0.6 SE; within the deviations)");
        assert_eq!(gap(&ours, &[7.0]), "+3.0 (one seed: no deviation)");
        assert_eq!(gap(&[1.0, 1.0], &[0.0, 0.0]), "+1.0 (no spread; above by more than the deviations)");
    }

    #[test]
    fn a_cell_whose_seeds_trained_different_budgets_says_so() {
        let out = tempfile::tempdir().unwrap();
        run_of(&out.path().join("seed1"), 1, 4, &[2, 4]);
        run_of(&out.path().join("seed2"), 2, 8, &[2, 4, 6, 8]);
        run_of(&out.path().join("seed3"), 3, 4, &[2, 4]);
        let md = report(&[out.path().to_path_buf()], None).unwrap();
        assert!(md.contains("(n = 3) [86.3 +- 5.8] * |"), "{md}");
        // Each seed's own score, in seed order (return 4 or 8 of the expert's 8).
        assert!(
            md.contains("| Room-expert-expert | MHCI | seed 1: 50.0; seed 2: 100.0; seed 3: 50.0 |"),
            "{md}"
        );
        let note = md.lines().find(|l| l.contains("different budgets")).expect("a note on the budgets");
        assert!(
            note.ends_with("Room-expert-expert / MHCI: 4 steps (seeds 1, 3), 8 steps (seed 2)"),
            "{note}"
        );
    }
}
