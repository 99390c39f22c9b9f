//! The learner process: batches from the dataset server, training steps, weights to the
//! evaluation actors, their scores back, and everything a run leaves in `<out>/learner/`:
//!
//! - `train.csv`: every `log_every` steps, the losses and statistics of that step;
//! - `eval.csv`: per published weights version, the evaluation's episodes, mean return and
//!   success rate (absent where the environment has no notion of success);
//! - `curve.png`: both, plotted;
//! - `heads.csv`: which head each source's messages go to (paper Table 5), over held-out
//!   batches at the end, for the methods that imitate;
//! - `actor_weights.csv`: per source, its share of the actor loss's agent-steps and of the
//!   actor's weight on them (`k_i(s) B w`, see `ActorWeights`), the mean and deviation of its
//!   steps' advantages, the share of its actions that are the critic's best and its effective
//!   number of steps in the actor's loss (as a share of its steps) and the policy's mean
//!   probability of its actions, over the same batches;
//! - `checkpoint.ot`, every `checkpoint_every` steps and at the end; a restarted learner
//!   resumes from it, and the rest of its curve is the one the uninterrupted run would have
//!   drawn (batch k is a function of the seed and k, evaluation episodes of the version);
//! - `policy.bin`: the final weights as a `Weights` frame (what the `medium` source loads).
//!
//! Evaluation is kept in step with training: the learner publishes version s and goes on, but
//! waits for the score of s before it publishes the next one, so every version is scored.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use offcomm_dataset::batches::{BatchClient, BatchClientOptions};
use offcomm_settings::{topics, Config};
use offcomm_transport::{Subscriber, Transport};
use offcomm_wire::{EvalResult, Message, Weights};

use crate::{ActorWeights, HeadCounts, StepStats, Trainer};

/// How long the learner waits for the score of one weights version.
const EVAL_TIMEOUT: Duration = Duration::from_secs(300);
/// How long one batch request may take (a server restart included).
const BATCH_TIMEOUT: Duration = Duration::from_secs(60);
/// Batches beyond training that the head table is computed over.
const HEAD_BATCHES: u64 = 8;

/// One row of `eval.csv`.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalPoint {
    pub step: u64,
    pub episodes: u64,
    pub mean_return: f64,
    pub success_rate: Option<f64>,
}

/// What a learner run did.
#[derive(Debug, Clone)]
pub struct RunSummary {
    pub steps: u64,
    /// The step the run resumed from (0 for a fresh run).
    pub resumed_from: u64,
    pub last_eval: Option<EvalPoint>,
    pub heads: Option<HeadCounts>,
    pub dir: PathBuf,
}

/// The folder a run's learner writes into.
pub fn learner_dir(cfg: &Config) -> PathBuf {
    cfg.out_dir().join("learner")
}

/// Runs the learner of `cfg` until `learner.steps`, a `Stop` on the control topic or `stop`.
pub fn run_learner(cfg: &Config, stop: &AtomicBool) -> Result<RunSummary> {
    let lc = &cfg.learner;
    let spec = cfg.env.build()?.spec();
    let dir = learner_dir(cfg);
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let mut trainer = Trainer::new(&spec, lc, lc.seed)?;
    let checkpoint = dir.join("checkpoint.ot");
    let resumed_from = if checkpoint.exists() {
        trainer
            .load_checkpoint(&checkpoint)
            .with_context(|| format!("resuming from {}", checkpoint.display()))?;
        eprintln!("learner: resuming from {} at step {}", checkpoint.display(), trainer.steps());
        trainer.steps()
    } else {
        0
    };
    let start = trainer.steps();
    let mut log = Csv::open(&dir.join("train.csv"), TRAIN_COLUMNS, |step| step <= start)?;
    let mut evals = Csv::open(&dir.join("eval.csv"), EVAL_COLUMNS, |step| step < start)?;
    let learner_json = serde_json::to_string(lc).expect("the learner section serializes");

    let transport = Transport::new(cfg.transport.as_peer());
    let mut batches = BatchClient::start(
        &transport,
        BatchClientOptions {
            batch_size: lc.batch_size as u32,
            weights: lc.sources.to_wire()?,
            seed: lc.seed,
            first_index: start,
            prefetch: lc.prefetch,
            timeout: BATCH_TIMEOUT,
        },
    );
    let mut weights =
        transport.publisher(topics::WEIGHTS, topics::weights_opts()).context("opening the weights topic")?;
    let mut results =
        transport.subscriber(topics::EVAL, topics::eval_opts()).context("opening the eval topic")?;
    let mut control = transport.subscriber(topics::CONTROL, topics::control_opts())?;
    let evaluating = cfg.eval.actors > 0 && cfg.eval.episodes > 0;
    let mut scores = Scores { want: cfg.eval.episodes, pending: None, got: BTreeMap::new() };
    let mut last_eval = None;

    let frame = |trainer: &Trainer| -> Result<Vec<u8>> {
        let blob = trainer.export_weights()?;
        Ok(Weights { version: trainer.steps(), spec: spec.clone(), learner: learner_json.clone(), blob }
            .encode())
    };

    let mut progress = Ticker::new(lc.steps);
    let mut last: Option<StepStats> = None;
    let mut interrupted = false;
    loop {
        let s = trainer.steps();
        if evaluating && (s.is_multiple_of(lc.eval_every) || s == lc.steps) && scores.pending != Some(s) {
            if !settle(&mut scores, results.as_mut(), control.as_mut(), stop, &mut evals, &mut last_eval)? {
                interrupted = true;
                break;
            }
            weights.send(&frame(&trainer)?).context("publishing weights")?;
            scores.start(s);
        }
        if s >= lc.steps {
            break;
        }
        if stop.load(Ordering::Relaxed) || topics::stop_requested(control.as_mut())? {
            interrupted = true;
            break;
        }
        let batch = batches.next_batch().context("asking the dataset server for a batch")?;
        let stats = trainer.step(&batch)?;
        if stats.step.is_multiple_of(lc.log_every) || stats.step == lc.steps {
            log.row(stats.step, &train_fields(&stats))?;
        }
        if let Some(p) = scores.poll(results.as_mut())? {
            record(&mut evals, &mut last_eval, p)?;
        }
        if stats.step.is_multiple_of(lc.checkpoint_every) {
            // Every version before the checkpoint is scored and on disk first: a learner that
            // resumes from it keeps the rows before it and publishes from it on.
            if !settle(&mut scores, results.as_mut(), control.as_mut(), stop, &mut evals, &mut last_eval)? {
                interrupted = true;
                break;
            }
            log.flush()?;
            evals.flush()?;
            trainer.save_checkpoint(&checkpoint)?;
        }
        progress.tick(&stats, last_eval.as_ref());
        last = Some(stats);
    }
    if !interrupted
        && !settle(&mut scores, results.as_mut(), control.as_mut(), stop, &mut evals, &mut last_eval)?
    {
        interrupted = true;
    }
    log.flush()?;
    evals.flush()?;
    if scores.pending.is_none() {
        // (With a version still unscored, the last periodic checkpoint stays the resume point:
        // one from here would skip that version's score.)
        trainer.save_checkpoint(&checkpoint)?;
    }
    if let Some(stats) = &last {
        progress.finish(stats, last_eval.as_ref());
    }
    if interrupted {
        eprintln!(
            "learner: stopped at step {}; `offcomm train` resumes from the checkpoint",
            trainer.steps()
        );
        return Ok(RunSummary { steps: trainer.steps(), resumed_from, last_eval, heads: None, dir });
    }

    // The end of a complete run: final weights (already published when evaluating, at the
    // last step), head table, actor weights, curve.
    let frame = frame(&trainer)?;
    if !evaluating {
        weights.send(&frame).context("publishing weights")?;
    }
    write_atomic(&dir.join("policy.bin"), &frame)?;
    let mut heads = lc.imitates().then(HeadCounts::default);
    let mut actor = ActorWeights::default();
    for _ in 0..HEAD_BATCHES {
        let batch = batches.next_batch().context("asking for a batch for the end-of-run tables")?;
        if let Some(table) = heads.as_mut() {
            table.add(&trainer.head_assignment(&batch)?);
        }
        actor.add(&trainer.actor_weights(&batch)?);
    }
    drop(batches);
    if let Some(table) = &heads {
        write_atomic(&dir.join("heads.csv"), heads_csv(table).as_bytes())?;
    }
    write_atomic(&dir.join("actor_weights.csv"), actor_weights_csv(&actor).as_bytes())?;
    crate::curve::plot(&dir).context("plotting the learning curve")?;
    Ok(RunSummary { steps: trainer.steps(), resumed_from, last_eval, heads, dir })
}

/// Waits until the version in flight (if any) is scored and records its row; false if a stop
/// came first and it is still unscored.
fn settle(
    scores: &mut Scores,
    results: &mut dyn Subscriber,
    control: &mut dyn Subscriber,
    stop: &AtomicBool,
    evals: &mut Csv,
    last: &mut Option<EvalPoint>,
) -> Result<bool> {
    if let Some(p) = scores.wait(results, control, stop)? {
        record(evals, last, p)?;
    }
    Ok(scores.pending.is_none())
}

/// Writes an evaluation's row (on disk at once: rows are rare) and keeps it as the latest.
fn record(evals: &mut Csv, last: &mut Option<EvalPoint>, p: EvalPoint) -> Result<()> {
    evals.row(p.step, &p.fields())?;
    evals.flush()?;
    *last = Some(p);
    Ok(())
}

/// The evaluation results of the version in flight, summed over the evaluation actors.
struct Scores {
    want: u64,
    pending: Option<u64>,
    /// Per actor: (episodes, return sum, successes if known).
    got: BTreeMap<u32, (u64, f64, Option<u64>)>,
}

impl Scores {
    fn start(&mut self, version: u64) {
        self.pending = Some(version);
        self.got.clear();
    }

    /// Takes the results that arrived; the complete evaluation, if it now is.
    fn poll(&mut self, results: &mut dyn Subscriber) -> Result<Option<EvalPoint>> {
        self.collect(results, Duration::ZERO)
    }

    /// Blocks until the version in flight is scored (`None` if there is none, or on a stop).
    fn wait(
        &mut self,
        results: &mut dyn Subscriber,
        control: &mut dyn Subscriber,
        stop: &AtomicBool,
    ) -> Result<Option<EvalPoint>> {
        let Some(version) = self.pending else { return Ok(None) };
        let deadline = Instant::now() + EVAL_TIMEOUT;
        loop {
            if let Some(p) = self.collect(results, Duration::from_millis(200))? {
                return Ok(Some(p));
            }
            if stop.load(Ordering::Relaxed) || topics::stop_requested(control)? {
                return Ok(None);
            }
            if Instant::now() > deadline {
                bail!(
                    "no complete evaluation of weights version {version} within {EVAL_TIMEOUT:?} \
                     ({} of {} episodes scored): are the evaluation actors running (eval.actors)?",
                    self.got.values().map(|g| g.0).sum::<u64>(),
                    self.want
                );
            }
        }
    }

    fn collect(&mut self, results: &mut dyn Subscriber, timeout: Duration) -> Result<Option<EvalPoint>> {
        let Some(version) = self.pending else { return Ok(None) };
        let mut timeout = timeout;
        let mut bad = None;
        while results.recv(timeout, &mut |bytes| match EvalResult::decode(bytes) {
            Ok(r) if r.weights_version == version && r.mean_return.is_finite() => {
                let successes = r.successes.map(u64::from);
                self.got
                    .insert(r.actor_id, (r.episodes as u64, r.mean_return * r.episodes as f64, successes));
            }
            Ok(_) => {} // a score of an older version (resent after a restart)
            Err(e) => bad = Some(e),
        })? {
            timeout = Duration::ZERO;
        }
        if let Some(e) = bad {
            eprintln!("learner: ignoring a bad evaluation result: {e}");
        }
        let episodes: u64 = self.got.values().map(|g| g.0).sum();
        if episodes < self.want {
            return Ok(None);
        }
        let total: f64 = self.got.values().map(|g| g.1).sum();
        let successes: Option<u64> = self.got.values().map(|g| g.2).sum();
        self.pending = None;
        Ok(Some(EvalPoint {
            step: version,
            episodes,
            mean_return: total / episodes as f64,
            success_rate: successes.map(|s| s as f64 / episodes as f64),
        }))
    }
}

impl EvalPoint {
    fn fields(&self) -> Vec<String> {
        vec![
            self.episodes.to_string(),
            format!("{:.6}", self.mean_return),
            self.success_rate.map_or(String::new(), |s| format!("{s:.6}")),
        ]
    }
}

pub(crate) const TRAIN_COLUMNS: &[&str] = &[
    "step",
    "critic_loss",
    "actor_loss",
    "imitation_loss",
    "td_error_abs",
    "q_taken_mean",
    "target_mean",
    "critic_grad_norm",
    "actor_grad_norm",
    "comm_grad_norm",
];
pub(crate) const EVAL_COLUMNS: &[&str] = &["step", "episodes", "mean_return", "success_rate"];

fn train_fields(s: &StepStats) -> Vec<String> {
    [
        s.critic_loss,
        s.actor_loss,
        s.imitation_loss,
        s.td_error_abs,
        s.q_taken_mean,
        s.target_mean,
        s.critic_grad_norm,
        s.actor_grad_norm,
        s.comm_grad_norm,
    ]
    .iter()
    .map(|v| format!("{v:.6e}"))
    .collect()
}

/// A CSV file keyed by step in its first column. Opening keeps the rows `keep` accepts (those
/// before the checkpoint a run resumes from) and drops the rest, so a resumed run writes the
/// same file an uninterrupted one would.
struct Csv {
    path: PathBuf,
    out: std::io::BufWriter<std::fs::File>,
}

impl Csv {
    fn open(path: &Path, columns: &[&str], keep: impl Fn(u64) -> bool) -> Result<Csv> {
        let header = columns.join(",");
        let mut kept = vec![header.clone()];
        if let Ok(text) = std::fs::read_to_string(path) {
            let mut lines = text.lines();
            if lines.next() != Some(header.as_str()) {
                bail!("{}: not a file of this learner (other columns); move it away", path.display());
            }
            for line in lines {
                let step = line.split(',').next().and_then(|s| s.parse::<u64>().ok());
                match step {
                    Some(s) if keep(s) => kept.push(line.to_string()),
                    Some(_) => {}
                    None => break, // a torn last line
                }
            }
        }
        let mut text = kept.join("\n");
        text.push('\n');
        write_atomic(path, text.as_bytes())?;
        let file = std::fs::OpenOptions::new()
            .append(true)
            .open(path)
            .with_context(|| format!("opening {}", path.display()))?;
        Ok(Csv { path: path.to_path_buf(), out: std::io::BufWriter::new(file) })
    }

    fn row(&mut self, step: u64, fields: &[String]) -> Result<()> {
        writeln!(self.out, "{step},{}", fields.join(","))
            .with_context(|| format!("writing {}", self.path.display()))
    }

    fn flush(&mut self) -> Result<()> {
        self.out.flush().with_context(|| format!("writing {}", self.path.display()))?;
        self.out.get_ref().sync_data().with_context(|| format!("syncing {}", self.path.display()))
    }
}

fn heads_csv(table: &HeadCounts) -> String {
    let mut out = String::from("source,messages");
    for h in 0..table.heads {
        out.push_str(&format!(",head{h}"));
    }
    out.push('\n');
    for (source, shares) in table.shares() {
        let total: u64 = table.counts[&source].iter().sum();
        out.push_str(&format!("{source},{total}"));
        for s in shares {
            out.push_str(&format!(",{s:.4}"));
        }
        out.push('\n');
    }
    out
}

fn actor_weights_csv(table: &ActorWeights) -> String {
    let mut out = String::from(
        "source,agent_steps,step_share,weight_share,mean_advantage,advantage_sd,critic_best_share,\
         effective_share,policy_prob\n",
    );
    for (source, (steps, weight)) in table.shares() {
        let x = &table.by_source[&source];
        let (mean, sd) = x.advantage_stats();
        let (best, effective, prob) = (x.critic_best_share(), x.effective_share(), x.mean_policy_prob());
        out.push_str(&format!(
            "{source},{},{steps:.4},{weight:.4},{mean:.5},{sd:.5},{best:.4},{effective:.4},{prob:.4}\n",
            x.steps
        ));
    }
    out
}

/// One row of `heads.csv`: a source, its messages counted, and their share per head.
#[derive(Debug, Clone, PartialEq)]
pub struct HeadRow {
    pub source: String,
    pub messages: u64,
    pub shares: Vec<f64>,
}

/// Reads the `heads.csv` that `heads_csv` wrote; `None` if there is none (a method that
/// does not imitate) or it is not of that form.
pub fn read_heads(path: &Path) -> Option<Vec<HeadRow>> {
    let text = std::fs::read_to_string(path).ok()?;
    text.lines()
        .skip(1)
        .map(|line| {
            let mut f = line.split(',');
            let source = f.next()?.to_string();
            let messages = f.next()?.parse().ok()?;
            let shares = f.map(|v| v.parse().ok()).collect::<Option<Vec<f64>>>()?;
            Some(HeadRow { source, messages, shares })
        })
        .collect()
}

/// Writes through a temporary file and a rename, so a reader never sees half a file.
pub(crate) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let tmp = path.with_extension("partial");
    std::fs::write(&tmp, bytes).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, path).with_context(|| format!("writing {}", path.display()))
}

/// A progress line every few seconds.
struct Ticker {
    total: u64,
    started: Instant,
    first_step: Option<u64>,
    last_line: Instant,
}

impl Ticker {
    fn new(total: u64) -> Ticker {
        let now = Instant::now();
        Ticker { total, started: now, first_step: None, last_line: now }
    }

    fn tick(&mut self, s: &StepStats, eval: Option<&EvalPoint>) {
        self.first_step.get_or_insert(s.step - 1);
        if self.last_line.elapsed() >= Duration::from_secs(5) {
            self.last_line = Instant::now();
            self.line(s, eval);
        }
    }

    fn finish(&mut self, s: &StepStats, eval: Option<&EvalPoint>) {
        self.line(s, eval);
    }

    fn line(&self, s: &StepStats, eval: Option<&EvalPoint>) {
        let done = s.step - self.first_step.unwrap_or(0);
        let rate = done as f64 / self.started.elapsed().as_secs_f64().max(1e-9);
        let score = eval.map_or(String::from("no evaluation yet"), |e| {
            let success = e.success_rate.map_or(String::new(), |r| format!(", success {:.0}%", 100.0 * r));
            format!("evaluation at step {}: return {:.2}{success}", e.step, e.mean_return)
        });
        eprintln!(
            "learner: step {}/{} ({rate:.1} steps/s), critic {:.3}, actor {:.3}, imitation {:.3}; {score}",
            s.step, self.total, s.critic_loss, s.actor_loss, s.imitation_loss
        );
    }
}
