//! The imaginary game's grids (paper Figures 1, 6 and 7): evaluation accuracy over a grid of
//! agent counts n and state dimensions p, fitting the dataset communication against learning it
//! from scratch, many runs per cell, each on a freshly drawn game and dataset.
//!
//! A grid file (`offcomm sweep` runs it, like a sweep file):
//!
//! ```toml
//! # config/sweeps/figure1-game.toml
//! [grid]
//! agents = [2, 4, 6, 8, 10]     # n, the rows
//! p = [4, 8, 12, 16, 20]        # the columns; cells with n q < p are left out
//! q = 2
//! size = 1000                   # dataset episodes per run (full batch)
//! runs = 100                    # per cell, each a new game (game_seed) and dataset
//! methods = ["fit", "scratch"]
//! parallel = 2                  # worker threads, one libtorch thread each
//! # hidden = 64, lr = 0.1, patience = 30, eval_every = 1, max_steps = 5000, eval_size = 1000, seed = 0
//! ```
//!
//! Run r of cell (n, p) draws its game from `game_seed = mix(seed, n, p, r)` and collects its
//! datasets with the game's `dataset` source through the same episode code the actors run
//! ([`offcomm_envs::run_episode`]), in process: `size` training episodes, `eval_size` for early
//! stopping and `eval_size` for the reported test accuracy, on three disjoint seed ranges. Every
//! method trains on the same game and data from the same initial weights, so the comparison is
//! paired. Each finished run is appended to `<out>/runs.csv` (flushed), so an interrupted grid
//! resumes where it stopped; `offcomm report <out>` draws the heat maps.

use std::collections::{BTreeMap, BTreeSet};
use std::fmt::Write as _;
use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::sync::atomic::Ordering;
use std::sync::{mpsc, Mutex};
use std::time::Instant;

use anyhow::{bail, Context, Result};
use offcomm_envs::{Game, GameConfig, GameDataset};
use offcomm_learner::game::{train_game, GameData, GameMethod, GameResult, GameTraining};
use offcomm_plots::HeatMap;
use serde::{Deserialize, Serialize};

use crate::signals;

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct File {
    grid: Grid,
}

/// The `[grid]` table.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Grid {
    pub agents: Vec<u32>,
    pub p: Vec<u32>,
    #[serde(default = "default_q")]
    pub q: u32,
    #[serde(default = "default_size")]
    pub size: u32,
    #[serde(default = "default_size")]
    pub eval_size: u32,
    #[serde(default = "default_runs")]
    pub runs: u32,
    #[serde(default = "default_methods")]
    pub methods: Vec<String>,
    #[serde(default)]
    pub parallel: Option<usize>,
    #[serde(default = "default_hidden")]
    pub hidden: i64,
    #[serde(default = "default_lr")]
    pub lr: f64,
    #[serde(default = "default_patience")]
    pub patience: u32,
    #[serde(default = "default_eval_every")]
    pub eval_every: u32,
    #[serde(default = "default_max_steps")]
    pub max_steps: u32,
    #[serde(default)]
    pub seed: u64,
    /// Output folder [default: runs/<file name>].
    #[serde(default)]
    pub out: Option<PathBuf>,
}

fn default_q() -> u32 {
    2
}
fn default_size() -> u32 {
    1000
}
fn default_runs() -> u32 {
    100
}
fn default_methods() -> Vec<String> {
    vec!["fit".into(), "scratch".into()]
}
fn default_hidden() -> i64 {
    GameTraining::default().hidden
}
fn default_lr() -> f64 {
    GameTraining::default().lr
}
fn default_patience() -> u32 {
    GameTraining::default().patience
}
fn default_eval_every() -> u32 {
    GameTraining::default().eval_every
}
fn default_max_steps() -> u32 {
    GameTraining::default().max_steps
}

/// Whether `path` is a grid file (has a `[grid]` table) rather than a sweep.
pub fn is_grid(path: &Path) -> bool {
    std::fs::read_to_string(path)
        .ok()
        .and_then(|t| t.parse::<toml::Table>().ok())
        .is_some_and(|t| t.contains_key("grid"))
}

impl Grid {
    /// The cells (n, p) the grid trains: those whose game is valid (`2q <= p <= n q`).
    pub fn cells(&self) -> Vec<(u32, u32)> {
        let mut cells = Vec::new();
        for &n in &self.agents {
            for &p in &self.p {
                if self.game(n, p, 0).layout().is_ok() {
                    cells.push((n, p));
                }
            }
        }
        cells
    }

    fn game(&self, n: u32, p: u32, game_seed: u64) -> GameConfig {
        GameConfig { agents: n, p, q: self.q, comm_dim: None, game_seed }
    }

    fn training(&self) -> GameTraining {
        GameTraining {
            hidden: self.hidden,
            lr: self.lr,
            patience: self.patience,
            eval_every: self.eval_every,
            max_steps: self.max_steps,
        }
    }

    fn methods(&self) -> Result<Vec<GameMethod>> {
        self.methods
            .iter()
            .map(|m| {
                GameMethod::parse(m).with_context(|| format!("unknown grid method `{m}`: use fit or scratch"))
            })
            .collect()
    }
}

/// Reads a grid file; `out` overrides its `out`. Errors name the key.
pub fn load(path: &Path, out: Option<&Path>, sets: &[String]) -> Result<(Grid, PathBuf)> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading the grid {}", path.display()))?;
    let mut table: toml::Table =
        text.parse().map_err(|e: toml::de::Error| anyhow::anyhow!("{}: {}", path.display(), e.message()))?;
    for kv in sets {
        if !kv.trim_start().starts_with("grid.") {
            bail!("--set {kv}: a grid takes grid.KEY=VALUE");
        }
        offcomm_settings::apply_override(&mut table, kv)?;
    }
    let file: File = toml::Value::Table(table)
        .try_into()
        .map_err(|e: toml::de::Error| anyhow::anyhow!("{}: {}", path.display(), e.message()))?;
    let g = file.grid;
    if g.agents.is_empty() || g.p.is_empty() || g.runs == 0 || g.size == 0 || g.eval_size == 0 {
        bail!("{}: a grid needs agents, p, runs, size and eval_size, none empty or 0", path.display());
    }
    if g.hidden < 1 || !(g.lr > 0.0 && g.lr.is_finite()) || g.patience == 0 || g.eval_every == 0 {
        bail!("{}: hidden, lr, patience and eval_every must be positive", path.display());
    }
    g.methods()?;
    if g.cells().is_empty() {
        bail!("{}: no valid cell (each needs 2q <= p <= n q, q = {})", path.display(), g.q);
    }
    let out = crate::sweep::out_dir(path, out, g.out.as_deref())?;
    Ok((g, out))
}

/// SplitMix64 of the inputs, chained (each step is [`offcomm_actors::episode_seed`] of the
/// running value xor the next input): the seed of one run's game, data and networks.
fn mix(parts: &[u64]) -> u64 {
    parts.iter().fold(0x9E37_79B9_7F4A_7C15, |h, &p| offcomm_actors::episode_seed(h ^ p, 0))
}

/// `count` episodes of the game's dataset source on seeds `first..first + count`.
fn collect(game: &mut Game, source: &mut GameDataset, first: u64, count: u32) -> Result<GameData> {
    let eps: Vec<_> =
        (0..u64::from(count)).map(|k| offcomm_envs::run_episode(game, source, first + k, 0, k)).collect();
    GameData::from_episodes(&eps).map_err(|e| anyhow::anyhow!("game dataset: {e}"))
}

/// One finished run.
#[derive(Debug, Clone, PartialEq)]
pub struct Row {
    pub n: u32,
    pub p: u32,
    pub method: String,
    pub run: u32,
    pub result: GameResult,
}

const HEADER: &str = "n,p,method,run,accuracy,best_eval,best_step,steps";

impl Row {
    fn csv(&self) -> String {
        let r = &self.result;
        format!(
            "{},{},{},{},{:.6},{:.6},{},{}",
            self.n, self.p, self.method, self.run, r.accuracy, r.best_eval, r.best_step, r.steps
        )
    }

    fn parse(line: &str) -> Option<Row> {
        let f: Vec<&str> = line.split(',').collect();
        if f.len() != 8 {
            return None;
        }
        Some(Row {
            n: f[0].parse().ok()?,
            p: f[1].parse().ok()?,
            method: f[2].to_string(),
            run: f[3].parse().ok()?,
            result: GameResult {
                accuracy: f[4].parse().ok()?,
                best_eval: f[5].parse().ok()?,
                best_step: f[6].parse().ok()?,
                steps: f[7].parse().ok()?,
            },
        })
    }
}

/// The rows of `<dir>/runs.csv`, one per (n, p, method, run); a torn last line (an interrupted
/// write) is left out.
pub fn read_rows(dir: &Path) -> Result<Vec<Row>> {
    let path = dir.join("runs.csv");
    let text = match std::fs::read_to_string(&path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(e).with_context(|| format!("reading {}", path.display())),
    };
    let mut lines = text.lines();
    match lines.next() {
        Some(h) if h == HEADER => {}
        None => return Ok(Vec::new()),
        Some(h) => bail!("{}: unexpected header `{h}`", path.display()),
    }
    // A run redone after a crash between its methods' lines appears twice: the last one wins.
    let mut rows: BTreeMap<(u32, u32, String, u32), Row> = BTreeMap::new();
    for row in lines.filter_map(Row::parse) {
        rows.insert((row.n, row.p, row.method.clone(), row.run), row);
    }
    Ok(rows.into_values().collect())
}

/// Opens `runs.csv` to append rows to: a new file gets the header, and a last line cut off
/// by a crash is ended first, so the next row is not glued to it (and lost with it).
fn open_rows(path: &Path) -> Result<std::fs::File> {
    use std::io::{Read, Seek, SeekFrom};
    let open = || -> std::io::Result<std::fs::File> {
        let mut csv = std::fs::OpenOptions::new().create(true).read(true).append(true).open(path)?;
        if csv.metadata()?.len() == 0 {
            writeln!(csv, "{HEADER}")?;
        } else {
            // Only the last byte: appends go to the end whatever the position.
            let mut last = [0u8];
            csv.seek(SeekFrom::End(-1))?;
            csv.read_exact(&mut last)?;
            if last[0] != b'\n' {
                writeln!(csv)?;
            }
        }
        Ok(csv)
    };
    open().with_context(|| format!("opening {}", path.display()))
}

/// Trains every method on run `run` of cell (n, p).
fn one_run(g: &Grid, methods: &[GameMethod], n: u32, p: u32, run: u32) -> Result<Vec<Row>> {
    let base = mix(&[g.seed, u64::from(n), u64::from(p), u64::from(run)]);
    let cfg = g.game(n, p, base);
    let mut game = Game::new(&cfg)?;
    let mut source = GameDataset::new(game.layout().clone());
    let train = collect(&mut game, &mut source, 0, g.size)?;
    let eval = collect(&mut game, &mut source, 1 << 40, g.eval_size)?;
    let test = collect(&mut game, &mut source, 2 << 40, g.eval_size)?;
    let training = g.training();
    Ok(methods
        .iter()
        .map(|&m| Row {
            n,
            p,
            method: m.name().to_string(),
            run,
            result: train_game(&train, &eval, &test, m, &training, mix(&[base, 1])),
        })
        .collect())
}

/// Runs the grid; returns the exit code (0 done, 130 interrupted).
pub fn run(path: &Path, out: Option<&Path>, sets: &[String]) -> Result<i32> {
    let stop = signals::install();
    let (g, out) = load(path, out, sets)?;
    let methods = g.methods()?;
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    let rows = read_rows(&out)?;
    if !rows.is_empty() {
        check_resumable(&g, &out)?;
    }
    // The resolved grid beside its outputs.
    std::fs::write(out.join("grid.toml"), format!("# {}\n{}", path.display(), resolved(&g)?))?;
    // Per cell and method, the accuracies so far (for the line at a cell's end).
    let mut accuracies: BTreeMap<(u32, u32), BTreeMap<String, Vec<f64>>> = BTreeMap::new();
    for r in &rows {
        accuracies
            .entry((r.n, r.p))
            .or_default()
            .entry(r.method.clone())
            .or_default()
            .push(r.result.accuracy);
    }
    let cells = g.cells();
    // The finished runs of this grid's cells and run numbers: a folder may hold more (a
    // resume may ask for fewer cells or runs), which are kept but not counted.
    let done: BTreeSet<(u32, u32, u32)> = {
        let mut per: BTreeMap<(u32, u32, u32), usize> = BTreeMap::new();
        for r in rows.iter().filter(|r| r.run < g.runs && cells.contains(&(r.n, r.p))) {
            *per.entry((r.n, r.p, r.run)).or_default() += 1;
        }
        per.into_iter().filter(|&(_, c)| c >= methods.len()).map(|(k, _)| k).collect()
    };
    let csv_path = out.join("runs.csv");
    let mut csv = open_rows(&csv_path)?;
    // Run-major: every cell gets its run r before any gets r + 1, so an interrupted grid has
    // about as many runs in every cell.
    let todo: Vec<(u32, u32, u32)> = (0..g.runs)
        .flat_map(|r| cells.iter().map(move |&(n, p)| (n, p, r)))
        .filter(|k| !done.contains(k))
        .collect();
    let total = cells.len() as u64 * u64::from(g.runs);
    let parallel = g.parallel.unwrap_or_else(crate::cores).max(1);
    eprintln!(
        "grid: {} cells x {} runs x {} methods ({} runs done before), {parallel} at a time, in {}",
        cells.len(),
        g.runs,
        methods.len(),
        done.len(),
        out.display()
    );
    offcomm_learner::init_torch(1, "cpu")?;
    let queue = Mutex::new(todo.into_iter());
    // Each run's rows with the seconds it took.
    let (tx, rx) = mpsc::channel::<Result<(Vec<Row>, f64)>>();
    let started = Instant::now();
    let mut finished = done.len() as u64;
    let mut per_cell: BTreeMap<(u32, u32), u32> = BTreeMap::new();
    for &(n, p, _) in &done {
        *per_cell.entry((n, p)).or_default() += 1;
    }
    let mut failure = None;
    std::thread::scope(|scope| {
        for _ in 0..parallel {
            let tx = tx.clone();
            let (queue, g, methods) = (&queue, &g, &methods);
            scope.spawn(move || loop {
                if stop.load(Ordering::SeqCst) {
                    break;
                }
                let next = queue.lock().unwrap_or_else(|e| e.into_inner()).next();
                let Some((n, p, r)) = next else { break };
                let t = Instant::now();
                let rows = one_run(g, methods, n, p, r).map(|rows| (rows, t.elapsed().as_secs_f64()));
                if tx.send(rows).is_err() {
                    break;
                }
            });
        }
        drop(tx);
        for result in rx {
            match result {
                Ok((rows, secs)) => {
                    // On disk before the run counts as done: a crash of the machine loses no
                    // finished run, and a full disk stops the grid rather than dropping rows.
                    let written = rows
                        .iter()
                        .try_for_each(|row| writeln!(csv, "{}", row.csv()))
                        .and_then(|()| csv.flush())
                        .and_then(|()| csv.sync_data());
                    if let Err(e) = written {
                        stop.store(true, Ordering::SeqCst);
                        failure.get_or_insert(
                            anyhow::Error::new(e).context(format!("writing {}", csv_path.display())),
                        );
                        continue;
                    }
                    for row in &rows {
                        let cell = accuracies.entry((row.n, row.p)).or_default();
                        cell.entry(row.method.clone()).or_default().push(row.result.accuracy);
                    }
                    finished += 1;
                    let (n, p) = (rows[0].n, rows[0].p);
                    let c = per_cell.entry((n, p)).or_default();
                    *c += 1;
                    let accs: Vec<String> = rows
                        .iter()
                        .map(|r| format!("{} {:.3} ({} steps)", r.method, r.result.accuracy, r.result.steps))
                        .collect();
                    eprintln!(
                        "grid: [{finished}/{total}] n = {n}, p = {p}, run {}: {} ({secs:.0} s, {:.0} s in all)",
                        rows[0].run,
                        accs.join(", "),
                        started.elapsed().as_secs_f64()
                    );
                    if *c == g.runs {
                        eprintln!(
                            "grid: cell n = {n}, p = {p} done: {} ({:.0} s in all)",
                            cell_summary(&accuracies[&(n, p)]),
                            started.elapsed().as_secs_f64()
                        );
                    }
                }
                Err(e) => {
                    stop.store(true, Ordering::SeqCst);
                    failure.get_or_insert(e);
                }
            }
        }
    });
    if let Some(e) = failure {
        return Err(e.context("a grid run failed; the finished runs are kept in runs.csv"));
    }
    if stop.load(Ordering::SeqCst) {
        eprintln!(
            "grid: interrupted after {:.0} s; {finished}/{total} runs done; the same command resumes",
            started.elapsed().as_secs_f64()
        );
        return Ok(130);
    }
    eprintln!("grid: {finished}/{total} runs in {:.0} s", started.elapsed().as_secs_f64());
    Ok(0)
}

/// The `[grid]` keys a resumed grid may change: which cells, methods and run numbers it trains
/// (`agents`, `p`, `methods`, `runs`), how many at a time (`parallel`) and where (`out`). Run r
/// of cell (n, p) depends on nothing else, so grids that differ only in these keys give the same
/// rows and may share a `runs.csv`. Every other key says how a run is trained and is compared,
/// a key added later included.
const RESUMABLE_KEYS: &[&str] = &["agents", "p", "runs", "methods", "parallel", "out"];

/// The settings `a` and `b` train differently with, as `key = a's value here, b's value there`.
fn training_differences(a: &Grid, b: &Grid) -> Result<Vec<String>> {
    let table = |g: &Grid| -> Result<toml::Table> {
        toml::Table::try_from(g).context("comparing the grid's settings")
    };
    let (a, b) = (table(a)?, table(b)?);
    let keys: BTreeSet<&String> = a.keys().chain(b.keys()).collect();
    let shown = |v: Option<&toml::Value>| v.map_or("unset".to_string(), toml::Value::to_string);
    Ok(keys
        .into_iter()
        .filter(|k| !RESUMABLE_KEYS.contains(&k.as_str()) && a.get(*k) != b.get(*k))
        .map(|k| format!("{k} = {} here, {} there", shown(a.get(k)), shown(b.get(k))))
        .collect())
}

/// Refuses to add runs to `out`'s `runs.csv` unless its `grid.toml` trained them as `g` trains:
/// a grid resumed with other settings (or into another grid's folder) would mix two
/// experiments' runs in one table without a word.
fn check_resumable(g: &Grid, out: &Path) -> Result<()> {
    let (before, _) = load(&out.join("grid.toml"), Some(out), &[]).with_context(|| {
        format!(
            "{} holds finished runs but no readable grid.toml to say how they were trained",
            out.display()
        )
    })?;
    let differences = training_differences(g, &before)?;
    if !differences.is_empty() {
        bail!(
            "{} holds runs trained with other settings ({}); resume with those, or give another --out",
            out.display(),
            differences.join("; ")
        );
    }
    Ok(())
}

/// The grid as a `[grid]` file, every key with its value (the defaults filled in).
fn resolved(g: &Grid) -> Result<String> {
    toml::to_string(&File { grid: g.clone() }).context("writing the resolved grid")
}

/// "fit 0.912 +- 0.050, scratch 0.801 +- 0.070 (100 runs)" for one cell's accuracies by method.
fn cell_summary(by: &BTreeMap<String, Vec<f64>>) -> String {
    let runs = by.values().map(Vec::len).max().unwrap_or(0);
    let parts: Vec<String> = by
        .iter()
        .map(|(m, v)| {
            let (mean, std) = crate::report::mean_std(v);
            format!("{m} {mean:.3} +- {std:.3}")
        })
        .collect();
    format!("{} ({runs} runs)", parts.join(", "))
}

/// The report of a grid folder: per method a table and heat map of the mean test accuracy per
/// (n, p), and the difference fit - scratch; the figure is written as `grid.png`.
pub fn report(dir: &Path) -> Result<(String, offcomm_plots::Image)> {
    let rows = read_rows(dir)?;
    if rows.is_empty() {
        bail!("{}: no finished grid runs in runs.csv", dir.display());
    }
    let ns: Vec<u32> = rows.iter().map(|r| r.n).collect::<BTreeSet<_>>().into_iter().collect();
    let ps: Vec<u32> = rows.iter().map(|r| r.p).collect::<BTreeSet<_>>().into_iter().collect();
    let mut methods: Vec<String> = Vec::new();
    let mut acc: BTreeMap<(String, u32, u32), Vec<f64>> = BTreeMap::new();
    for r in &rows {
        if !methods.contains(&r.method) {
            methods.push(r.method.clone());
        }
        acc.entry((r.method.clone(), r.n, r.p)).or_default().push(r.result.accuracy);
    }
    let name = dir.file_name().unwrap_or_default().to_string_lossy().into_owned();
    let mut md = String::new();
    writeln!(md, "## {name}: evaluation accuracy over n (rows) and p (columns)\n")?;
    writeln!(md, "Test accuracy at the best evaluation step, mean +- std over runs (each a new game and dataset); `-` where n q < p.\n")?;
    let stats = |m: &str, n: u32, p: u32| acc.get(&(m.to_string(), n, p)).map(|v| crate::report::mean_std(v));
    let mut maps = Vec::new();
    for m in &methods {
        writeln!(md, "**{m}**\n")?;
        let values = table(&mut md, &ns, &ps, |n, p| {
            let v = acc.get(&(m.clone(), n, p))?;
            let (mean, std) = crate::report::mean_std(v);
            Some((mean, format!("{mean:.3} +- {std:.3} (n = {})", v.len())))
        })?;
        maps.push(heat(format!("{name}: {m}"), &ns, &ps, values, Some((0.5, 1.0))));
    }
    if methods.iter().any(|m| m == "fit") && methods.iter().any(|m| m == "scratch") {
        writeln!(md, "**fit - scratch** (mean accuracy difference; positive: fitting the dataset communication is better)\n")?;
        let values = table(&mut md, &ns, &ps, |n, p| {
            let (f, _) = stats("fit", n, p)?;
            let (s, _) = stats("scratch", n, p)?;
            Some((f - s, format!("{:+.3}", f - s)))
        })?;
        maps.push(heat(format!("{name}: fit - scratch"), &ns, &ps, values, None));
    }
    let images = maps.into_iter().map(|m| m.render(56)).collect::<Result<Vec<_>, _>>()?;
    writeln!(md, "![grid.png](grid.png)\n")?;
    Ok((md, offcomm_plots::row(&images, 24)))
}

/// A markdown table with a row per n and a column per p, `-` where `cell` has nothing; returns
/// the values (NaN for the gaps) for a heat map.
fn table(
    md: &mut String,
    ns: &[u32],
    ps: &[u32],
    cell: impl Fn(u32, u32) -> Option<(f64, String)>,
) -> Result<Vec<Vec<f64>>> {
    writeln!(md, "| n \\ p |{}", ps.iter().map(|p| format!(" {p} |")).collect::<String>())?;
    writeln!(md, "|---|{}", "---|".repeat(ps.len()))?;
    let mut values = Vec::new();
    for &n in ns {
        write!(md, "| {n} |")?;
        let mut row = Vec::new();
        for &p in ps {
            let (v, text) = cell(n, p).unwrap_or((f64::NAN, "-".into()));
            write!(md, " {text} |")?;
            row.push(v);
        }
        writeln!(md)?;
        values.push(row);
    }
    writeln!(md)?;
    Ok(values)
}

fn heat(title: String, ns: &[u32], ps: &[u32], values: Vec<Vec<f64>>, range: Option<(f64, f64)>) -> HeatMap {
    HeatMap {
        title,
        x_label: "p (state dimension)".into(),
        y_label: "n (agents)".into(),
        x_ticks: ps.iter().map(u32::to_string).collect(),
        y_ticks: ns.iter().map(u32::to_string).collect(),
        values,
        range,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_round_trip_a_torn_line_is_left_out_and_a_redone_run_counts_once() {
        let row = Row {
            n: 4,
            p: 8,
            method: "fit".into(),
            run: 3,
            result: GameResult { accuracy: 0.75, best_eval: 0.8, best_step: 12, steps: 42 },
        };
        assert_eq!(Row::parse(&row.csv()), Some(row.clone()));
        let dir = std::env::temp_dir().join(format!("offcomm-grid-rows-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let older = Row { result: GameResult { accuracy: 0.5, ..row.result.clone() }, ..row.clone() };
        let text = format!("{HEADER}\n{}\n{}\n4,8,fit,4,0.7", older.csv(), row.csv());
        std::fs::write(dir.join("runs.csv"), text).unwrap();
        assert_eq!(read_rows(&dir).unwrap(), vec![row.clone()]);
        // The next row, appended after the torn line, is read back.
        let next = Row { run: 5, ..row.clone() };
        writeln!(open_rows(&dir.join("runs.csv")).unwrap(), "{}", next.csv()).unwrap();
        assert_eq!(read_rows(&dir).unwrap(), vec![row, next.clone()]);
        // An empty runs.csv (a crash before its header) gets the header.
        std::fs::write(dir.join("runs.csv"), "").unwrap();
        writeln!(open_rows(&dir.join("runs.csv")).unwrap(), "{}", next.csv()).unwrap();
        assert_eq!(read_rows(&dir).unwrap(), vec![next]);
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_grid_resumes_only_runs_trained_with_its_settings() {
        let dir = tempfile::tempdir().unwrap();
        let grid = |extra: &str| -> Grid {
            toml::from_str::<File>(&format!("[grid]\np = [4, 8]\n{extra}")).unwrap().grid
        };
        let before = grid("agents = [2, 4]\nruns = 10\nlr = 0.1\n");
        std::fs::write(dir.path().join("grid.toml"), format!("# x.toml\n{}", resolved(&before).unwrap()))
            .unwrap();
        // More runs, other cells, other methods, another parallelism: the same runs.
        let more = grid("agents = [2, 4, 6]\nruns = 100\nmethods = [\"fit\"]\nparallel = 1\nlr = 0.1\n");
        check_resumable(&more, dir.path()).unwrap();
        let err = check_resumable(&grid("agents = [2]\nlr = 0.2\nmax_steps = 7\n"), dir.path())
            .unwrap_err()
            .to_string();
        assert!(err.contains("lr = 0.2 here, 0.1 there") && err.contains("max_steps = 7 here"), "{err}");
        // Every key outside the resumable ones is compared, including ones added later.
        let err =
            check_resumable(&grid("agents = [2, 4]\nruns = 10\nlr = 0.1\nseed = 3\nq = 3\n"), dir.path())
                .unwrap_err()
                .to_string();
        assert!(err.contains("seed = 3 here, 0 there") && err.contains("q = 3 here, 2 there"), "{err}");
        std::fs::remove_file(dir.path().join("grid.toml")).unwrap();
        let err = format!("{:#}", check_resumable(&before, dir.path()).unwrap_err());
        assert!(err.contains("no readable grid.toml"), "{err}");
    }

    #[test]
    fn invalid_cells_are_left_out() {
        let g: Grid = toml::from_str::<File>("[grid]\nagents = [2, 4]\np = [4, 8]\n").unwrap().grid;
        assert_eq!(g.cells(), vec![(2, 4), (4, 4), (4, 8)]);
    }

    #[test]
    fn the_resolved_grid_loads_back_as_the_same_grid() {
        let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/sweeps/figure1-game.toml");
        let (g, _) = load(&file, Some(Path::new("/tmp/unused")), &["grid.runs=7".into()]).unwrap();
        let text = resolved(&g).unwrap();
        let back: Grid = toml::from_str::<File>(&text).unwrap().grid;
        assert_eq!(format!("{back:?}"), format!("{g:?}"));
        assert_eq!(back.runs, 7);
    }
}
