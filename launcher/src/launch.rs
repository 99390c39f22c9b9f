//! The launcher: starts the dataset server and the actors of a config, shows progress, reaps
//! and restarts children that die (bounded), and stops everything on completion, Ctrl-C or a
//! fatal error, saying which process failed and why.

use std::io::IsTerminal;
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use offcomm_settings::{topics, Config};
use offcomm_transport::{Client, Transport};
use offcomm_wire::{Message, ServerStatus, StatusRequest};

use crate::signals;
use crate::supervise::{describe, spawn, Proc, Role};

const TICK: Duration = Duration::from_millis(200);
const READY_TIMEOUT: Duration = Duration::from_secs(60);
const GRACE: Duration = Duration::from_secs(10);

/// How the watch loop ended.
enum Outcome {
    Done,
    Interrupted,
    Failed(String),
}

/// `offcomm collect` (and `run` until the learner lands).
pub fn collect(cfg: &Config) -> Result<i32> {
    let stop = signals::install();
    let config_path = cfg
        .write_resolved()
        .with_context(|| format!("writing the resolved config into {}", cfg.out_dir().display()))?;
    eprintln!("offcomm: run folder {} (resolved config: {})", cfg.out_dir().display(), config_path.display());
    if cfg.collect.sources.iter().any(|s| s == offcomm_actors::MEDIUM) {
        // Checked here, once, rather than by every actor as it starts.
        offcomm_actors::build_source(cfg, offcomm_actors::MEDIUM).context("the `medium` source")?;
    }
    let transport = Transport::new(cfg.transport.as_peer());
    transport.cleanup_dead().context("removing what dead processes left in shared memory")?;

    let mut server = spawn(Role::Server, &config_path, 0)?;
    let mut status = transport.client(topics::STATUS, 1 << 20)?;
    wait_ready(&mut server, status.as_mut(), stop)?;
    let n = cfg.actor_count();
    eprintln!(
        "offcomm: collecting {} episodes of {} from {} with {n} actor process{} over {:?}",
        cfg.collect.episodes,
        cfg.env.build()?.spec().name,
        cfg.collect.sources.join(", "),
        if n == 1 { "" } else { "es" },
        cfg.transport.kind,
    );
    let mut actors =
        (0..n as u32).map(|i| spawn(Role::Actor(i), &config_path, 0)).collect::<Result<Vec<_>>>()?;

    let progress = Progress::new(cfg.collect.episodes);
    let say = |line: &str| progress.say(line);
    let watch = Watch { transport: &transport, config: &config_path, stop, say: &say };
    let outcome = loop {
        if stop.load(Ordering::SeqCst) {
            break Outcome::Interrupted;
        }
        if let Some(why) = watch.server(&mut server, &mut status, cfg.dataset.max_restarts)? {
            break Outcome::Failed(why);
        }
        if let Some(why) = watch.children(&mut actors, cfg.actors.max_restarts)? {
            break Outcome::Failed(why);
        }
        if let Ok(s) = query(status.as_mut()) {
            progress.update(&s);
            if s.episodes >= s.target {
                break Outcome::Done;
            }
            if actors.iter_mut().all(|a| !a.running()) {
                break Outcome::Failed(format!(
                    "the actors finished but the dataset holds {} of {} episodes ({} rejected: {})",
                    s.episodes,
                    s.target,
                    s.rejected.iter().map(|(_, n)| n).sum::<u64>(),
                    s.rejected.iter().map(|(why, n)| format!("{n} x {why}")).collect::<Vec<_>>().join(", "),
                ));
            }
        }
        std::thread::sleep(TICK);
    };
    let last = query(status.as_mut()).ok();
    progress.finish();

    // Actors first (they hold nothing the server has not acknowledged), then the server, which
    // syncs and writes its manifest on the way out.
    let _ = offcomm_actors::publish_stop(&transport);
    for a in actors.iter_mut() {
        if let Ok(st) = a.stop(GRACE) {
            if !st.success() && matches!(outcome, Outcome::Done) {
                eprintln!("offcomm: {} ended with {} during shutdown", a.role, describe(st));
            }
        }
    }
    let server_exit = server.stop(GRACE)?;
    transport.cleanup_dead()?;

    match outcome {
        Outcome::Done => {
            if !server_exit.success() {
                bail!("the dataset server ended with {} during shutdown", describe(server_exit));
            }
            if let Some(s) = last {
                eprintln!("offcomm: collected {} episodes ({} duplicates dropped)", s.episodes, s.duplicates);
            }
            print!("{}", offcomm_dataset::tools::info(&cfg.dataset.dir)?);
            println!("dataset: {}", cfg.dataset.dir.display());
            Ok(0)
        }
        Outcome::Interrupted => {
            eprintln!("offcomm: interrupted; every process stopped, and the dataset keeps every acknowledged episode");
            Ok(130)
        }
        Outcome::Failed(why) => bail!("{why}; every process stopped"),
    }
}

/// What the watch loops of `collect` and `train` share: reaping the children and restarting
/// those that died, each role a bounded number of times.
struct Watch<'a> {
    transport: &'a Transport,
    config: &'a Path,
    stop: &'a AtomicBool,
    say: &'a dyn Fn(&str),
}

impl Watch<'_> {
    /// Reaps the dataset server; one that died is started again (up to `max` times) and waited
    /// for. Returns why the run must end, if it must. A server that dies again before it is
    /// ready is reaped by the next call, which counts one more restart.
    fn server(&self, server: &mut Proc, status: &mut Box<dyn Client>, max: u32) -> Result<Option<String>> {
        let Some(st) = server.poll()? else { return Ok(None) };
        if server.restarts >= max {
            return Ok(Some(format!(
                "the dataset server died {} times; last: {}",
                server.restarts + 1,
                describe(st)
            )));
        }
        (self.say)(&format!(
            "dataset server died ({}); restarting it ({}/{max})",
            describe(st),
            server.restarts + 1
        ));
        self.transport.cleanup_dead()?;
        *server = spawn(Role::Server, self.config, server.restarts + 1)?;
        *status = self.transport.client(topics::STATUS, 1 << 20)?;
        if let Err(e) = wait_ready(server, status.as_mut(), self.stop) {
            if server.poll()?.is_none() && !self.stop.load(Ordering::SeqCst) {
                return Ok(Some(format!("{e:#}")));
            }
        }
        Ok(None)
    }

    /// Reaps the other children and starts each one that failed again (up to `max` times; a
    /// learner resumes from its checkpoint). A child that exited cleanly is left as it is.
    /// Returns why the run must end, if it must.
    fn children(&self, procs: &mut [Proc], max: u32) -> Result<Option<String>> {
        for p in procs.iter_mut() {
            let Some(st) = p.poll()? else { continue };
            if st.success() {
                continue;
            }
            if p.restarts >= max {
                return Ok(Some(format!("{} died {} times; last: {}", p.role, p.restarts + 1, describe(st))));
            }
            let resume = if p.role == Role::Learner { "; it resumes from its checkpoint" } else { "" };
            (self.say)(&format!(
                "{} died ({}); restarting it ({}/{max}){resume}",
                p.role,
                describe(st),
                p.restarts + 1
            ));
            self.transport.cleanup_dead()?;
            *p = spawn(p.role.clone(), self.config, p.restarts + 1)?;
        }
        Ok(None)
    }
}

/// Waits until the server answers a status request (its readiness signal).
fn wait_ready(server: &mut Proc, status: &mut dyn Client, stop: &AtomicBool) -> Result<()> {
    let deadline = Instant::now() + READY_TIMEOUT;
    loop {
        if query(status).is_ok() {
            return Ok(());
        }
        if let Some(st) = server.poll()? {
            bail!("the dataset server exited before it was ready: {}", describe(st));
        }
        if stop.load(Ordering::SeqCst) {
            bail!("interrupted while waiting for the dataset server");
        }
        if Instant::now() > deadline {
            bail!("the dataset server (pid {}) did not answer within {READY_TIMEOUT:?}", server.pid());
        }
    }
}

fn query(status: &mut dyn Client) -> Result<ServerStatus> {
    let reply = status.request(&StatusRequest {}.encode(), Duration::from_millis(500))?;
    Ok(ServerStatus::decode(&reply)?)
}

/// A bar on a terminal; a line every few seconds otherwise (logs, CI).
struct Progress {
    bar: ProgressBar,
    tty: bool,
    last_line: std::cell::Cell<Instant>,
}

impl Progress {
    fn new(target: u64) -> Progress {
        let tty = std::io::stderr().is_terminal();
        let bar = if tty { ProgressBar::new(target) } else { ProgressBar::hidden() };
        bar.set_style(
            ProgressStyle::with_template("{bar:30} {pos}/{len} episodes [{elapsed}] {msg}")
                .expect("valid template"),
        );
        Progress { bar, tty, last_line: std::cell::Cell::new(Instant::now()) }
    }

    fn update(&self, s: &ServerStatus) {
        let by_source =
            s.sources.iter().map(|c| format!("{} {}", c.source, c.episodes)).collect::<Vec<_>>().join(", ");
        self.bar.set_position(s.episodes);
        self.bar.set_message(by_source.clone());
        if !self.tty && self.last_line.get().elapsed() >= Duration::from_secs(2) {
            self.last_line.set(Instant::now());
            eprintln!("offcomm: {}/{} episodes ({by_source})", s.episodes, s.target);
        }
    }

    fn say(&self, line: &str) {
        self.bar.suspend(|| eprintln!("offcomm: {line}"));
    }

    fn finish(&self) {
        self.bar.finish_and_clear();
    }
}

/// `offcomm train`: the dataset server over the stored dataset, the evaluation actors and the
/// learner; restarts any of them that dies (bounded; a restarted learner resumes from its
/// checkpoint), and prints the scores at the end.
pub fn train(cfg: &Config) -> Result<i32> {
    let stop = signals::install();
    let dir = &cfg.dataset.dir;
    let stored = offcomm_dataset::tools::info(dir).with_context(|| {
        format!("no dataset to train on in {}: run `offcomm collect` with this config first", dir.display())
    })?;
    if stored.episodes == 0 {
        bail!("the dataset in {} is empty: run `offcomm collect` with this config first", dir.display());
    }
    let config_path = cfg
        .write_resolved()
        .with_context(|| format!("writing the resolved config into {}", cfg.out_dir().display()))?;
    let transport = Transport::new(cfg.transport.as_peer());
    transport.cleanup_dead().context("removing what dead processes left in shared memory")?;
    let lc = &cfg.learner;
    eprintln!(
        "offcomm: training {} (fusion {}) with ICQ for {} steps on {} episodes of {}, {} evaluation actor{}",
        crate::scores::key_name(&lc.method),
        crate::scores::key_name(&lc.fusion),
        lc.steps,
        stored.episodes,
        dir.display(),
        cfg.eval.actors,
        if cfg.eval.actors == 1 { "" } else { "s" },
    );
    let mut server = spawn(Role::Server, &config_path, 0)?;
    let mut status = transport.client(topics::STATUS, 1 << 20)?;
    wait_ready(&mut server, status.as_mut(), stop)?;
    let mut procs: Vec<Proc> = (0..cfg.eval.actors as u32)
        .map(|i| spawn(Role::Evaluator(i), &config_path, 0))
        .collect::<Result<_>>()?;
    procs.push(spawn(Role::Learner, &config_path, 0)?);
    let say = |line: &str| eprintln!("offcomm: {line}");
    let watch = Watch { transport: &transport, config: &config_path, stop, say: &say };
    let outcome = loop {
        if stop.load(Ordering::SeqCst) {
            break Outcome::Interrupted;
        }
        if let Some(why) = watch.server(&mut server, &mut status, cfg.dataset.max_restarts)? {
            break Outcome::Failed(why);
        }
        if let Some(why) = watch.children(&mut procs, cfg.actors.max_restarts)? {
            break Outcome::Failed(why);
        }
        if procs.iter().any(|p| p.role == Role::Learner && p.exited.is_some_and(|st| st.success())) {
            break Outcome::Done;
        }
        std::thread::sleep(TICK);
    };
    let _ = offcomm_actors::publish_stop(&transport);
    for p in procs.iter_mut() {
        let _ = p.stop(GRACE);
    }
    let _ = server.stop(GRACE)?;
    transport.cleanup_dead()?;
    match outcome {
        Outcome::Done => {
            print!("{}", crate::scores::table(cfg)?);
            Ok(0)
        }
        Outcome::Interrupted => {
            eprintln!("offcomm: interrupted; every process stopped; `offcomm train` with this config resumes from the checkpoint");
            Ok(130)
        }
        Outcome::Failed(why) => bail!("{why}; every process stopped"),
    }
}

/// `offcomm eval`: a policy file scored in this process on `eval.episodes` held-out seeds.
pub fn eval(cfg: &Config, policy: Option<&std::path::Path>) -> Result<i32> {
    let default = offcomm_learner::run::learner_dir(cfg).join("policy.bin");
    let path = policy.unwrap_or(&default);
    let weights = offcomm_actors::learned::read_policy_file(path)?;
    let mut env = cfg.env.build()?;
    let spec = env.spec();
    let mut p = offcomm_actors::learned::policy_from(&weights, &spec, 0)?;
    p.set_greedy(cfg.eval.greedy);
    let (n, mean, wins) = offcomm_actors::learned::evaluate(
        env.as_mut(),
        &mut p,
        cfg.eval.seed,
        0..cfg.eval.episodes,
        cfg.eval.mute,
    )?;
    let success =
        wins.map_or(String::new(), |w| format!(", success {:.1}% ({w}/{n})", 100.0 * w as f64 / n as f64));
    println!(
        "{}: weights of step {} on {} ({n} held-out episodes{}{}): mean return {mean:.3}{success}",
        path.display(),
        weights.version,
        spec.name,
        if cfg.eval.greedy { ", greedy" } else { "" },
        if cfg.eval.mute { ", messages muted" } else { "" }
    );
    Ok(0)
}
