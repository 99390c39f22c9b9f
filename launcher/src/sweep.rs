//! `offcomm sweep SWEEP.toml`: many training runs from one file (datasets x methods x seeds),
//! scheduled over the machine's cores, resumable.
//!
//! A sweep file:
//!
//! ```toml
//! # config/sweeps/NAME.toml
//! [sweep]
//! seeds = [1, 2, 3]
//! parallel = 2                      # runs at once (default: cores / 2, at least 1)
//! set = ["learner.steps=3000"]      # overrides for every training run
//!
//! [[sweep.prepare]]                 # `offcomm run` once before the datasets, unless done
//!                                   # (`--prepare-set`, not `--set`, reaches it)
//! config = "../room-medium-train.toml"
//!
//! [[sweep.datasets]]
//! name = "Room-expert-expert"
//! config = "../room-expert-expert.toml"
//! set = ["learner.steps=6000"]      # optional: this dataset's collection and runs
//!
//! [[sweep.methods]]
//! name = "MHCI"
//! set = ["learner.method=\"mhci\""]
//! ```
//!
//! A training run gets the overrides general to particular, the sweep's, its dataset's, its
//! method's, and the command line's `--set` last (the last of one key wins); a collection gets
//! its dataset's, then `--set`.
//!
//! Each dataset is collected once into `<out>/datasets/<name>/` and served read-only (a
//! mixture over it) to every run that trains on it, so concurrent runs share it safely. Run
//! (dataset, method, seed) trains into `<out>/<dataset>/<method>/seed<seed>/` with its label in
//! `run.json`; a finished run leaves `done` and is not redone; an interrupted one resumes from
//! its checkpoint the next time. `offcomm report <out>` makes the tables.
//!
//! A finished run is passed over only if its resolved config, folders aside, is the one the
//! sweep would train it with ([`Finished`]); otherwise the sweep stops and lists the keys that
//! differ. The one difference it may act on is a longer budget: with `--extend`, a run that
//! finished with fewer `learner.steps` resumes from its checkpoint to the new budget.
//!
//! `--seeds`, `--datasets` and `--methods` run part of a sweep into the same folder (the rest
//! can follow later, nothing is redone; `--seeds` may also name seeds the file does not list,
//! to add seeds to a finished sweep); with `--datasets`, a prepare entry runs only if one of
//! the kept datasets collects with the policy it trains (`collect.policy` is its
//! `learner/policy.bin`).
//!
//! A prepare run is shared by every sweep whose datasets collect with its policy (it trains in
//! `runs/<config stem>/`), so it takes only `--prepare-set`: `--set learner.steps=6000` lengthens
//! the sweep's training runs and leaves the medium policy alone. One prepared before is reused
//! only if its resolved config is the one this sweep would write; otherwise the sweep stops and
//! says which keys differ.
//!
//! `reuse = ["runs/table1-room"]` in the file (or `--reuse DIR`) names other sweeps' folders: a
//! run whose resolved config (but for its folders) is that of a finished run there, on a
//! dataset with the same episodes, is copied from there instead of trained again, and says so
//! in `reused-from`. Training is deterministic on one machine, so the copy is the run this
//! sweep would have trained there (on another CPU the digits would differ: docs/results.md,
//! "Reproducibility").

use std::collections::{HashMap, VecDeque};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::Ordering;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};

use crate::signals;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct File {
    sweep: Sweep,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sweep {
    pub seeds: Vec<u64>,
    #[serde(default)]
    pub parallel: Option<usize>,
    /// Overrides for every collection and run (before a dataset's, a method's and the
    /// command line's); not for the prepare runs, which `--prepare-set` reaches.
    #[serde(default)]
    pub set: Vec<String>,
    #[serde(default)]
    pub prepare: Vec<Prepare>,
    pub datasets: Vec<Named>,
    pub methods: Vec<Method>,
    /// Output folder [default: runs/<sweep file name>].
    #[serde(default)]
    pub out: Option<PathBuf>,
    /// Other sweeps' output folders (relative to the working directory) whose finished runs
    /// this sweep copies instead of training again: see [`Reusable`]. A folder that does not
    /// exist is passed over.
    #[serde(default)]
    pub reuse: Vec<PathBuf>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Prepare {
    pub config: PathBuf,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Named {
    pub name: String,
    pub config: PathBuf,
    /// Overrides for this dataset's collection and runs (after the sweep's, before the method's
    /// and the command line's).
    #[serde(default)]
    pub set: Vec<String>,
    /// Zero some senders' messages in a share of the episodes after collection (paper,
    /// appendix G), as `offcomm dataset mask` does; the runs train on the masked copy.
    #[serde(default)]
    pub mask: Option<Mask>,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Mask {
    /// Groups of senders, e.g. `["0-3", "4-7"]`.
    pub senders: Vec<String>,
    /// Share of each source's episodes per group (the last may go without).
    #[serde(default)]
    pub share: Vec<f64>,
    #[serde(default)]
    pub seed: u64,
}

#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Method {
    pub name: String,
    #[serde(default)]
    pub set: Vec<String>,
}

/// The label of one run, `run.json` in its folder.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunLabel {
    pub dataset: String,
    pub method: String,
    pub seed: u64,
}

/// Reads a sweep file; `out` overrides its `out`.
pub fn load(path: &Path, out: Option<&Path>) -> Result<(Sweep, PathBuf)> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading the sweep {}", path.display()))?;
    let file: File =
        toml::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {}", path.display(), e.message()))?;
    let mut s = file.sweep;
    // Config paths are relative to the sweep file.
    let base = path.parent().unwrap_or(Path::new("."));
    for c in s.prepare.iter_mut().map(|p| &mut p.config).chain(s.datasets.iter_mut().map(|d| &mut d.config)) {
        if c.is_relative() {
            *c = base.join(&*c);
        }
    }
    if s.seeds.is_empty() || s.datasets.is_empty() || s.methods.is_empty() {
        bail!("{}: a sweep needs at least one seed, one dataset and one method", path.display());
    }
    for names in [
        s.datasets.iter().map(|d| d.name.as_str()).collect::<Vec<_>>(),
        s.methods.iter().map(|m| m.name.as_str()).collect(),
    ] {
        for (i, n) in names.iter().enumerate() {
            if n.is_empty() || n.contains(['/', '\\']) || names[..i].contains(n) {
                bail!("{}: names must be distinct, non-empty and without slashes: `{n}`", path.display());
            }
        }
    }
    let out = out_dir(path, out, s.out.as_deref())?;
    Ok((s, out))
}

/// The output folder of a sweep or grid file: `--out`, else the file's `out`, else
/// `runs/<file name>`; relative to the working directory.
pub(crate) fn out_dir(path: &Path, cli: Option<&Path>, file: Option<&Path>) -> Result<PathBuf> {
    let out = match cli.or(file) {
        Some(o) => o.to_path_buf(),
        None => PathBuf::from("runs").join(path.file_stem().unwrap_or_default()),
    };
    Ok(if out.is_absolute() { out } else { std::env::current_dir()?.join(out) })
}

/// A prepare entry resolved with the sweep's `--prepare-set`: the config `offcomm run` of it
/// trains with (and writes beside its outputs) and the policy file it leaves there, whose
/// presence means it is done.
fn prepare_run(p: &Prepare, prepare_extra: &[String]) -> Result<(offcomm_settings::Config, PathBuf)> {
    let cfg = offcomm_settings::Config::load(&p.config, prepare_extra, None)
        .with_context(|| format!("reading the prepare config {}", p.config.display()))?;
    let policy = offcomm_learner::run::learner_dir(&cfg).join("policy.bin");
    Ok((cfg, policy))
}

/// Keeps the datasets named in `only` (an unknown name is an error) and the prepare entries
/// (resolved with `--prepare-set`) whose policy one of them collects with (`collect.policy`,
/// after the overrides its collection gets: [`collection_sets`]).
fn only_datasets(s: &mut Sweep, only: &[String], extra: &[String], prepare_extra: &[String]) -> Result<()> {
    all_known("dataset", s.datasets.iter().map(|d| d.name.as_str()), only)?;
    s.datasets.retain(|d| only.contains(&d.name));
    let mut policies = Vec::new();
    for d in &s.datasets {
        let sets: Vec<String> = collection_sets(s, d, extra).cloned().collect();
        let cfg = offcomm_settings::Config::load(&d.config, &sets, None)
            .with_context(|| format!("reading the dataset config {}", d.config.display()))?;
        policies.extend(cfg.collect.policy);
    }
    let mut kept = Vec::new();
    for p in std::mem::take(&mut s.prepare) {
        if policies.contains(&prepare_run(&p, prepare_extra)?.1) {
            kept.push(p);
        }
    }
    s.prepare = kept;
    Ok(())
}

/// Keeps the methods named in `only` (an unknown name is an error).
fn only_methods(s: &mut Sweep, only: &[String]) -> Result<()> {
    all_known("method", s.methods.iter().map(|m| m.name.as_str()), only)?;
    s.methods.retain(|m| only.contains(&m.name));
    Ok(())
}

/// An error naming the first of `only` that is not a `what` of the sweep, and the ones it has.
fn all_known<'a>(what: &str, known: impl Iterator<Item = &'a str>, only: &[String]) -> Result<()> {
    let known: Vec<&str> = known.collect();
    match only.iter().find(|n| !known.contains(&n.as_str())) {
        Some(bad) => bail!("no {what} `{bad}` in the sweep; it has {}", known.join(", ")),
        None => Ok(()),
    }
}

/// Checks that the run folder of `want` (a prepare entry's config with this sweep's
/// `--prepare-set`) was trained with exactly `want`: its resolved `config.toml` must load to the
/// same config. The error lists the keys that differ and how to go on.
fn same_as_prepared(want: &offcomm_settings::Config) -> Result<()> {
    let written = want.out_dir().join("config.toml");
    let had = offcomm_settings::Config::load(&written, &[], None).with_context(|| {
        format!("reading {}, the config the prepared policy was trained with", written.display())
    })?;
    if had == *want {
        return Ok(());
    }
    bail!(
        "{} was prepared with other settings than this sweep's:\n{}\nremove that folder to prepare it \
         again with this sweep's, or pass the --prepare-set it was made with",
        written.parent().unwrap_or(&written).display(),
        differences(&had, want).join("\n")
    )
}

/// The keys in which `had` (written there) and `want` (this sweep's) differ, one line each:
/// `  there: learner.steps = 3000`, then `  this sweep: learner.steps = 6000`.
fn differences(had: &offcomm_settings::Config, want: &offcomm_settings::Config) -> Vec<String> {
    let (had, want) = (flat(&had.to_toml()), flat(&want.to_toml()));
    let mut diff: Vec<String> =
        had.iter().filter(|l| !want.contains(l)).map(|l| format!("  there: {l}")).collect();
    diff.extend(want.iter().filter(|l| !had.contains(l)).map(|l| format!("  this sweep: {l}")));
    diff
}

/// How a finished run's resolved config (`<dir>/config.toml`) stands to the one this sweep
/// would train it with, folders aside ([`offcomm_settings::Config::without_places`]: a sweep
/// folder may have been moved or copied).
#[derive(Debug, PartialEq)]
enum Finished {
    /// Trained as this sweep would: nothing to do.
    Same,
    /// Trained as this sweep would but for a shorter budget (`learner.steps`, given): its
    /// checkpoint is where a longer run would be at that step, so `--extend` trains it on.
    Shorter(u64),
    /// Trained otherwise: these keys differ ([`differences`]).
    Other(Vec<String>),
}

fn finished_as(dir: &Path, want: &offcomm_settings::Config) -> Result<Finished> {
    let written = dir.join("config.toml");
    let had = offcomm_settings::Config::load(&written, &[], None)
        .with_context(|| format!("reading {}, the config this finished run trained with", written.display()))?
        .without_places();
    let want = want.without_places();
    if had == want {
        return Ok(Finished::Same);
    }
    let mut longer = had.clone();
    longer.learner.steps = want.learner.steps;
    if longer == want && had.learner.steps < want.learner.steps {
        return Ok(Finished::Shorter(had.learner.steps));
    }
    Ok(Finished::Other(differences(&had, &want)))
}

/// The lines of a TOML document as `table.key = value` (for listing differences).
fn flat(toml: &str) -> Vec<String> {
    let mut table = String::new();
    let mut out = Vec::new();
    for line in toml.lines().map(str::trim).filter(|l| !l.is_empty()) {
        if let Some(name) = line.strip_prefix('[').and_then(|l| l.strip_suffix(']')) {
            table = format!("{name}.");
        } else {
            out.push(format!("{table}{line}"));
        }
    }
    out
}

struct Job {
    label: RunLabel,
    dir: PathBuf,
    args: Vec<String>,
    /// A finished run trained on to a longer budget: its `done` goes when it starts.
    extends: bool,
}

struct Running {
    job: Job,
    child: Child,
    started: Instant,
}

/// `--seeds`: these seeds instead of the sweep file's, each once, in the order given (seeds the
/// file does not list add runs to the same folder: `--seeds 4,5` after a sweep of 1, 2, 3).
fn pick_seeds(these: &[u64]) -> Result<Vec<u64>> {
    let mut seeds = Vec::new();
    for &x in these {
        if seeds.contains(&x) {
            bail!("--seeds names seed {x} twice");
        }
        seeds.push(x);
    }
    if seeds.is_empty() {
        bail!("--seeds names no seed");
    }
    Ok(seeds)
}

/// The command line's choices for one sweep (`offcomm sweep --help`).
#[derive(Debug)]
pub struct Options<'a> {
    /// `--set`: after the file's overrides, in every collection and training run.
    pub extra: &'a [String],
    /// `--prepare-set`: the prepare runs' overrides.
    pub prepare_extra: &'a [String],
    /// `--seeds`, `--datasets`, `--methods`: part of the sweep (or seeds the file lacks).
    pub seeds: Option<&'a [u64]>,
    pub datasets: Option<&'a [String]>,
    pub methods: Option<&'a [String]>,
    /// `--reuse`: added to the file's `reuse`.
    pub reuse: &'a [PathBuf],
    /// `--extend`: finished runs with a shorter `learner.steps` train on from their checkpoints.
    pub extend: bool,
}

/// Runs the sweep; returns the exit code (0 done, 130 interrupted).
pub fn run(path: &Path, out: Option<&Path>, o: &Options) -> Result<i32> {
    let (extra, prepare_extra) = (o.extra, o.prepare_extra);
    let stop = signals::install();
    let (mut s, out) = load(path, out)?;
    s.reuse.extend(o.reuse.iter().cloned());
    if let Some(these) = o.seeds {
        s.seeds = pick_seeds(these)?;
    }
    if let Some(only) = o.datasets {
        only_datasets(&mut s, only, extra, prepare_extra)?;
    }
    if let Some(only) = o.methods {
        only_methods(&mut s, only)?;
    }
    std::fs::create_dir_all(&out).with_context(|| format!("creating {}", out.display()))?;
    std::fs::copy(path, out.join("sweep.toml")).context("copying the sweep file beside its outputs")?;
    let exe = std::env::current_exe().context("locating the offcomm executable")?;

    for p in &s.prepare {
        let (want, done) = prepare_run(p, prepare_extra)?;
        if done.exists() {
            same_as_prepared(&want)?;
            eprintln!("sweep: prepared already: {} ({})", p.config.display(), done.display());
            continue;
        }
        eprintln!("sweep: preparing {}", p.config.display());
        let stem = p.config.file_stem().unwrap_or_default().to_string_lossy();
        step(
            &exe,
            &with_sets(vec!["run".into(), p.config.display().to_string()], prepare_extra),
            &out.join(format!("prepare-{stem}.log")),
        )?;
    }
    let mut served = Vec::new();
    for d in &s.datasets {
        let dir = out.join("datasets").join(&d.name);
        let mix = dir.join("served");
        if !mix.join("mixture.json").exists() {
            eprintln!("sweep: collecting {} ({})", d.name, d.config.display());
            let log = dir.with_extension("log");
            std::fs::create_dir_all(&dir)?;
            let args = vec![
                "collect".into(),
                d.config.display().to_string(),
                "--out".into(),
                dir.display().to_string(),
            ];
            step(&exe, &with_sets(args, collection_sets(&s, d, extra)), &log)?;
            let mut store = dir.join("dataset").display().to_string();
            if let Some(m) = &d.mask {
                let masked = dir.join("masked");
                if masked.exists() {
                    std::fs::remove_dir_all(&masked)?; // a mask interrupted before its mixture
                }
                let mut args = vec![
                    "dataset".into(),
                    "mask".into(),
                    store,
                    "--out".into(),
                    masked.display().to_string(),
                ];
                for (i, g) in m.senders.iter().enumerate() {
                    args.extend(["--senders".to_string(), g.clone()]);
                    if let Some(share) = m.share.get(i) {
                        args.extend(["--share".to_string(), share.to_string()]);
                    }
                }
                args.extend(["--seed".to_string(), m.seed.to_string()]);
                step(&exe, &args, &log)?;
                store = masked.display().to_string();
            }
            step(
                &exe,
                &[
                    "dataset".into(),
                    "mix".into(),
                    store,
                    "--out".into(),
                    mix.display().to_string(),
                    "--name".into(),
                    d.name.clone(),
                ],
                &log,
            )?;
        }
        served.push(mix);
    }

    let mut reusable = Reusable::scan(&s.reuse, &out)?;
    let mut todo = VecDeque::new();
    let (mut skipped, mut reused, mut extended) = (0, 0, 0);
    let mut shorter = Vec::new();
    for (d, mix) in s.datasets.iter().zip(&served) {
        for m in &s.methods {
            for &seed in &s.seeds {
                let dir = out.join(&d.name).join(&m.name).join(format!("seed{seed}"));
                let label = RunLabel { dataset: d.name.clone(), method: m.name.clone(), seed };
                let sets = train_sets(&s, d, m, seed, mix, extra);
                let want = offcomm_settings::Config::load(&d.config, &sets, Some(&dir))
                    .with_context(|| format!("resolving the config of {}", dir.display()))?;
                let mut extends = false;
                if dir.join("done").exists() {
                    match finished_as(&dir, &want)? {
                        Finished::Same => {
                            skipped += 1;
                            continue;
                        }
                        Finished::Shorter(had) if o.extend => {
                            eprintln!(
                                "sweep: extending {} / {} / seed {seed} from {had} to {} steps",
                                d.name, m.name, want.learner.steps
                            );
                            extended += 1;
                            extends = true;
                        }
                        Finished::Shorter(had) => {
                            shorter.push(format!("{} ({had} steps)", dir.display()));
                            continue;
                        }
                        Finished::Other(diff) => bail!(
                            "{} finished with other settings than this sweep's:\n{}\nremove that run \
                             folder to train it again with this sweep's, or give the sweep another --out",
                            dir.display(),
                            diff.join("\n")
                        ),
                    }
                } else if !reusable.is_empty() {
                    if let Some(from) = reusable.find(&want, mix) {
                        copy_run(&from, &dir, &want, &label)?;
                        reused += 1;
                        let score = score_line(&dir);
                        eprintln!(
                            "sweep: reused {} / {} / seed {seed} from {}: {score}",
                            d.name,
                            m.name,
                            from.display()
                        );
                        continue;
                    }
                }
                let args = with_sets(
                    vec![
                        "train".to_string(),
                        d.config.display().to_string(),
                        "--out".into(),
                        dir.display().to_string(),
                    ],
                    &sets,
                );
                todo.push_back(Job { label, dir, args, extends });
            }
        }
    }
    if let Some(first) = shorter.first() {
        bail!(
            "{} finished runs trained fewer steps than this sweep's learner.steps, e.g. {first}: pass \
             --extend to train them on from their checkpoints (the curve goes on as one longer run's \
             would), or give the sweep another --out",
            shorter.len()
        );
    }
    let total = todo.len() + skipped + reused;
    let parallel = s.parallel.unwrap_or_else(|| (crate::cores() / 2).max(1)).max(1);
    let copied = if reused > 0 { format!(", {reused} reused") } else { String::new() };
    let longer = if extended > 0 { format!(", {extended} to extend") } else { String::new() };
    eprintln!(
        "sweep: {total} runs ({skipped} done before{copied}{longer}), {parallel} at a time, in {}",
        out.display()
    );
    let started = Instant::now();
    let mut running: Vec<Running> = Vec::new();
    let mut finished = skipped + reused;
    let mut failed = Vec::new();
    loop {
        if stop.load(Ordering::SeqCst) {
            for r in running.iter_mut() {
                // SAFETY: kill(2) on our own unreaped child; its launcher stops its processes.
                unsafe { libc::kill(r.child.id() as i32, libc::SIGTERM) };
            }
            for r in running.iter_mut() {
                let _ = r.child.wait();
            }
            eprintln!(
                "sweep: interrupted after {:.0} s; {finished}/{total} runs done; the same command resumes",
                started.elapsed().as_secs_f64()
            );
            return Ok(130);
        }
        while running.len() < parallel {
            let Some(job) = todo.pop_front() else { break };
            std::fs::create_dir_all(&job.dir)?;
            if job.extends {
                std::fs::remove_file(job.dir.join("done"))?;
            }
            std::fs::write(job.dir.join("run.json"), serde_json::to_vec_pretty(&job.label)?)?;
            let log = std::fs::File::create(job.dir.join("log.txt"))?;
            let child = Command::new(&exe)
                .args(&job.args)
                .stdin(Stdio::null())
                .stdout(log.try_clone()?)
                .stderr(log)
                .spawn()
                .with_context(|| format!("starting {}", job.dir.display()))?;
            eprintln!("sweep: start {} / {} / seed {}", job.label.dataset, job.label.method, job.label.seed);
            running.push(Running { job, child, started: Instant::now() });
        }
        if running.is_empty() {
            break;
        }
        let mut i = 0;
        while i < running.len() {
            if let Some(status) = running[i].child.try_wait()? {
                let r = running.swap_remove(i);
                finished += 1;
                let secs = r.started.elapsed().as_secs_f64();
                let RunLabel { dataset, method, seed } = &r.job.label;
                if status.success() {
                    std::fs::write(r.job.dir.join("done"), b"")?;
                    let score = score_line(&r.job.dir);
                    eprintln!(
                        "sweep: [{finished}/{total}] {dataset} / {method} / seed {seed}: {score} ({secs:.0} s, {:.0} s in all)",
                        started.elapsed().as_secs_f64()
                    );
                } else {
                    eprintln!(
                        "sweep: [{finished}/{total}] {dataset} / {method} / seed {seed} FAILED ({}): see {}",
                        crate::supervise::describe(status),
                        r.job.dir.join("log.txt").display()
                    );
                    failed.push(r.job.dir);
                }
            } else {
                i += 1;
            }
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    eprintln!("sweep: {finished}/{total} runs in {:.0} s", started.elapsed().as_secs_f64());
    if !failed.is_empty() {
        bail!(
            "{} runs failed (the same command retries them): {}",
            failed.len(),
            failed.iter().map(|d| d.display().to_string()).collect::<Vec<_>>().join(", ")
        );
    }
    Ok(0)
}

/// The `--set` overrides of one run on the served mixture `mix` (the run trains with
/// `offcomm train <dataset config> --out <its folder>` and these): the file's overrides, general
/// to particular, then the command line's `extra` (the last of one key wins).
fn train_sets(s: &Sweep, d: &Named, m: &Method, seed: u64, mix: &Path, extra: &[String]) -> Vec<String> {
    let own = [format!("dataset.dir=\"{}\"", mix.display()), format!("learner.seed={seed}")];
    own.into_iter().chain(s.set.iter().chain(&d.set).chain(&m.set).chain(extra).cloned()).collect()
}

/// The finished runs of other sweeps' folders (`reuse`) that a run of this sweep may copy: one
/// is reused when its resolved config equals the run's but for their folders
/// ([`offcomm_settings::Config::without_places`]) and its dataset holds the same episodes as
/// the run's ([`offcomm_dataset::tools::difference`], once per pair of datasets).
struct Reusable {
    /// Each finished run: its folder, its config without places, the dataset it trained on.
    runs: Vec<(PathBuf, offcomm_settings::Config, PathBuf)>,
    /// (this sweep's dataset, another's) -> the same episodes.
    same: HashMap<(PathBuf, PathBuf), bool>,
}

impl Reusable {
    /// The finished runs (`<dir>/<dataset>/<method>/seed<n>/done`) under `dirs`, except those
    /// of `out` itself; a folder that does not exist is passed over with a note, and so is a
    /// run whose config does not load (it is trained again).
    fn scan(dirs: &[PathBuf], out: &Path) -> Result<Reusable> {
        let mut runs = Vec::new();
        let children = |dir: &Path| -> Vec<PathBuf> {
            let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
                .map(|r| r.flatten().map(|e| e.path()).filter(|p| p.is_dir()).collect())
                .unwrap_or_default();
            v.sort();
            v
        };
        for dir in dirs {
            let dir = if dir.is_absolute() { dir.clone() } else { std::env::current_dir()?.join(dir) };
            if !dir.is_dir() {
                eprintln!("sweep: nothing to reuse in {} (no such folder)", dir.display());
                continue;
            }
            if dir.canonicalize().ok() == out.canonicalize().ok() {
                continue;
            }
            let before = runs.len();
            for run in children(&dir).iter().flat_map(|d| children(d)).flat_map(|m| children(&m)) {
                let config = run.join("config.toml");
                if !run.join("done").exists() || !config.exists() {
                    continue;
                }
                match offcomm_settings::Config::load(&config, &[], None) {
                    Ok(cfg) => {
                        let data = cfg.dataset.dir.clone();
                        runs.push((run, cfg.without_places(), data));
                    }
                    Err(e) => eprintln!("sweep: not reusing {}: {:#}", run.display(), anyhow::Error::from(e)),
                }
            }
            eprintln!("sweep: {} finished runs to reuse from in {}", runs.len() - before, dir.display());
        }
        Ok(Reusable { runs, same: HashMap::new() })
    }

    fn is_empty(&self) -> bool {
        self.runs.is_empty()
    }

    /// A finished run that trained as `want` would, on the episodes of `mix`.
    fn find(&mut self, want: &offcomm_settings::Config, mix: &Path) -> Option<PathBuf> {
        let key = want.without_places();
        for (run, cfg, theirs) in &self.runs {
            if *cfg != key {
                continue;
            }
            let same = self.same.entry((mix.to_path_buf(), theirs.clone())).or_insert_with(|| {
                match offcomm_dataset::tools::difference(mix, theirs) {
                    Ok(None) => true,
                    Ok(Some(why)) => {
                        eprintln!("sweep: not reusing runs on {}: {why}", theirs.display());
                        false
                    }
                    Err(e) => {
                        let e = anyhow::Error::from(e);
                        eprintln!("sweep: not reusing runs on {}: {e:#}", theirs.display());
                        false
                    }
                }
            });
            if *same {
                return Some(run.clone());
            }
        }
        None
    }
}

/// Copies the finished run `from` to `to` as this sweep's run `label` with the resolved config
/// `want` (its own folders), `reused-from` naming the original. The copy is made beside `to`
/// and renamed over it (an unfinished run there is replaced), and marked `done` last, so an
/// interrupted copy leaves no run that looks finished.
fn copy_run(from: &Path, to: &Path, want: &offcomm_settings::Config, label: &RunLabel) -> Result<()> {
    fn copy_tree(from: &Path, to: &Path) -> std::io::Result<()> {
        std::fs::create_dir_all(to)?;
        for e in std::fs::read_dir(from)? {
            let e = e?;
            let (src, dst) = (e.path(), to.join(e.file_name()));
            if e.file_type()?.is_dir() {
                copy_tree(&src, &dst)?;
            } else if !matches!(
                e.file_name().to_str(),
                Some("config.toml" | "run.json" | "done" | "reused-from")
            ) {
                std::fs::copy(&src, &dst)?;
            }
        }
        Ok(())
    }
    let tmp = to.with_extension("reusing");
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp)?;
    }
    copy_tree(from, &tmp).with_context(|| format!("copying {} to {}", from.display(), tmp.display()))?;
    std::fs::write(tmp.join("config.toml"), want.to_toml())?;
    std::fs::write(tmp.join("run.json"), serde_json::to_vec_pretty(label)?)?;
    std::fs::write(tmp.join("reused-from"), format!("{}\n", from.display()))?;
    if to.exists() {
        std::fs::remove_dir_all(to)?;
    }
    std::fs::rename(&tmp, to).with_context(|| format!("moving the copy into {}", to.display()))?;
    std::fs::write(to.join("done"), b"")?;
    Ok(())
}

/// The overrides a dataset's collection gets, in order: the sweep's `set`, the dataset's own,
/// then the command line's (a training run gets the method's between the last two).
fn collection_sets<'a>(s: &'a Sweep, d: &'a Named, extra: &'a [String]) -> impl Iterator<Item = &'a String> {
    s.set.iter().chain(&d.set).chain(extra)
}

/// `args` followed by `--set KV` for each override.
fn with_sets<'a>(mut args: Vec<String>, sets: impl IntoIterator<Item = &'a String>) -> Vec<String> {
    for kv in sets {
        args.extend(["--set".to_string(), kv.clone()]);
    }
    args
}

/// One preparatory command, its output into `log`; an error names the log.
fn step(exe: &Path, args: &[String], log: &Path) -> Result<()> {
    let file = std::fs::OpenOptions::new().create(true).append(true).open(log)?;
    let status = Command::new(exe)
        .args(args)
        .stdin(Stdio::null())
        .stdout(file.try_clone()?)
        .stderr(file)
        .status()
        .with_context(|| format!("running offcomm {}", args.join(" ")))?;
    if !status.success() {
        bail!(
            "offcomm {} failed ({}): see {}",
            args.join(" "),
            crate::supervise::describe(status),
            log.display()
        );
    }
    Ok(())
}

/// A finished run's last evaluation as its progress line says it.
fn score_line(run: &Path) -> String {
    last_eval(run)
        .map_or(String::from("no evaluation"), |(step, ret)| format!("return {ret:.3} at step {step}"))
}

/// The last row of a run's `eval.csv`: (step, mean return).
pub fn last_eval(run: &Path) -> Option<(u64, f64)> {
    let (_, rows) = offcomm_learner::curve::read_csv(&run.join("learner").join("eval.csv")).ok()?;
    rows.last().map(|r| (r[0] as u64, r[2]))
}

#[cfg(test)]
mod tests {
    use super::*;
    use offcomm_settings::Config;

    #[test]
    fn seeds_replace_the_files_once_each_in_order() {
        assert_eq!(pick_seeds(&[4, 5]).unwrap(), vec![4, 5]);
        assert_eq!(pick_seeds(&[3, 1]).unwrap(), vec![3, 1]);
        assert!(pick_seeds(&[2, 2]).unwrap_err().to_string().contains("seed 2 twice"));
        assert!(pick_seeds(&[]).is_err());
    }

    #[test]
    fn a_prepared_policy_is_reused_only_with_the_settings_it_was_made_with() {
        let dir = tempfile::tempdir().unwrap();
        let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/room-medium-train.toml");
        let load = |sets: &[&str]| {
            let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
            Config::load(&file, &sets, Some(dir.path())).unwrap()
        };
        load(&[]).write_resolved().unwrap(); // as `offcomm run` of the prepare entry leaves it
        same_as_prepared(&load(&[])).unwrap();
        let e = format!("{:#}", same_as_prepared(&load(&["learner.steps=500"])).unwrap_err());
        assert!(
            e.contains("there: learner.steps = 1750") && e.contains("this sweep: learner.steps = 500"),
            "{e}"
        );
        assert!(!e.contains("collect."), "only the differing keys: {e}");
        // Nothing prepared there: an error that names the file, not a panic.
        std::fs::remove_file(dir.path().join("config.toml")).unwrap();
        let e = format!("{:#}", same_as_prepared(&load(&[])).unwrap_err());
        assert!(e.contains("config.toml"), "{e}");
    }

    #[test]
    fn a_finished_run_is_the_same_wherever_its_folder_and_only_longer_budgets_extend_it() {
        let (dir, moved) = (tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap());
        let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/room-expert-expert.toml");
        let load = |sets: &[&str], out: &Path| {
            let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
            Config::load(&file, &sets, Some(out)).unwrap()
        };
        load(&["learner.steps=3000", "dataset.dir=\"a/served\""], dir.path()).write_resolved().unwrap();
        let as_now = |sets: &[&str]| finished_as(dir.path(), &load(sets, moved.path())).unwrap();
        assert_eq!(as_now(&["learner.steps=3000", "dataset.dir=\"b/served\""]), Finished::Same);
        assert_eq!(as_now(&["learner.steps=6000"]), Finished::Shorter(3000));
        // A shorter budget does not cut a run back, and a longer one with another change is
        // not an extension.
        let Finished::Other(diff) = as_now(&["learner.steps=1000"]) else { panic!("shorter budget") };
        assert_eq!(diff, ["  there: learner.steps = 3000", "  this sweep: learner.steps = 1000"]);
        let Finished::Other(diff) = as_now(&["learner.steps=6000", "learner.seed=2"]) else { panic!("seed") };
        assert!(diff.contains(&"  this sweep: learner.seed = 2".to_string()), "{diff:?}");
        std::fs::remove_file(dir.path().join("config.toml")).unwrap();
        let e = format!("{:#}", finished_as(dir.path(), &load(&[], moved.path())).unwrap_err());
        assert!(e.contains("config.toml"), "{e}");
    }

    #[test]
    fn the_command_line_overrides_the_files_per_dataset_settings() {
        let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/sweeps/table1-room.toml");
        let (s, _) = load(&file, Some(Path::new("/tmp/unused"))).unwrap();
        let steps = |d: &Named, extra: &[String]| {
            let args = train_sets(&s, d, &s.methods[0], 1, Path::new("m"), extra);
            let last = args.iter().rev().find(|a| a.starts_with("learner.steps=")).cloned();
            last.unwrap().trim_start_matches("learner.steps=").to_string()
        };
        let mixture = s.datasets.iter().find(|d| d.name == "Room-medium-random").unwrap();
        let plain = s.datasets.iter().find(|d| d.name == "Room-medium").unwrap();
        assert_eq!((steps(plain, &[]), steps(mixture, &[])), ("3000".into(), "6000".into()));
        let extra = ["learner.steps=4".to_string()];
        assert_eq!((steps(plain, &extra), steps(mixture, &extra)), ("4".into(), "4".into()));
    }

    #[test]
    fn the_sweeps_own_settings_reach_the_collections() {
        let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/sweeps/table1-room-limit10.toml");
        let (s, _) = load(&file, Some(Path::new("/tmp/unused"))).unwrap();
        assert!(s.set.contains(&"env.episode_limit=10".to_string()), "{:?}", s.set);
        for d in &s.datasets {
            let limit = |sets: Vec<String>| {
                let cfg = offcomm_settings::Config::load(&d.config, &sets, None).unwrap();
                match cfg.env {
                    offcomm_envs::EnvConfig::Room(room) => room.episode_limit,
                    other => panic!("{}: not Room: {other:?}", d.name),
                }
            };
            assert_eq!(limit(collection_sets(&s, d, &[]).cloned().collect()), 10, "{}", d.name);
            let cli = ["env.episode_limit=7".to_string()];
            assert_eq!(limit(collection_sets(&s, d, &cli).cloned().collect()), 7, "{}: --set last", d.name);
        }
    }

    #[test]
    fn a_dataset_subset_keeps_the_prepare_entries_it_collects_with() {
        let file = Path::new(env!("CARGO_MANIFEST_DIR")).join("../config/sweeps/table1-smac.toml");
        let (mut s, _) = load(&file, Some(Path::new("/tmp/unused"))).unwrap();
        assert_eq!((s.datasets.len(), s.prepare.len()), (6, 6));
        let only = ["MMM-medium-random".to_string(), "5z_vs_1ul-medium-random".to_string()];
        only_datasets(&mut s, &only, &[], &[]).unwrap();
        let names: Vec<_> = s.datasets.iter().map(|d| d.name.as_str()).collect();
        assert_eq!(names, ["5z_vs_1ul-medium-random", "MMM-medium-random"]);
        let prepared: Vec<_> =
            s.prepare.iter().map(|p| p.config.file_stem().unwrap().to_string_lossy().into_owned()).collect();
        assert_eq!(prepared, ["5z_vs_1ul-medium-train", "MMM-medium-train"]);
        // An override that moves a dataset's policy drops its prepare entry.
        let (mut s, _) = load(&file, Some(Path::new("/tmp/unused"))).unwrap();
        only_datasets(&mut s, &only[..1], &["collect.policy=\"elsewhere.bin\"".into()], &[]).unwrap();
        assert!(s.prepare.is_empty());
        let err = only_datasets(&mut s, &["Room-nope".into()], &[], &[]).unwrap_err().to_string();
        assert!(err.contains("no dataset `Room-nope`"), "{err}");
    }
}
