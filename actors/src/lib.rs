//! Actor processes: each runs a behaviour source in an environment and publishes whole episodes
//! to the dataset server, keeping every episode until the server acknowledges it.
//!
//! Collection is a fixed list of episode indices `0..collect.episodes`; actor `a` of `N` takes
//! `a, a + N, a + 2N, ...`. Episode k's seed and source depend only on the config and k, so the
//! dataset is the same whatever the actor count, and an actor restarted after a crash simply
//! produces its indices again: the server answers `Duplicate` for those it already stored.
//!
//! Flow control: at most `actors.in_flight` episodes are unacknowledged; one not acknowledged
//! within `actors.resend_ms` is sent again (the server drops duplicates by actor and sequence).

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
pub mod learned;

use offcomm_envs::{make_source, try_run_episode, Env, RandomSource, Source};
use offcomm_settings::{topics, Config, RandomWeights};
use offcomm_transport::{Publisher, Transport};
use offcomm_wire::{AckStatus, Acks, Control, Message};

/// The seed that episode `k` of a collection with base seed `base` resets its environment with
/// (SplitMix64 of both, so neighbouring k give unrelated seeds).
pub fn episode_seed(base: u64, k: u64) -> u64 {
    let mut z = base.wrapping_add(k.wrapping_add(1).wrapping_mul(0x9E37_79B9_7F4A_7C15));
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The indices actor `id` of `count` collects.
pub fn assigned(id: u32, count: usize, episodes: u64) -> impl Iterator<Item = u64> {
    (id as u64..episodes).step_by(count.max(1))
}

/// What one actor did.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct ActorSummary {
    /// Episodes the server stored from this actor.
    pub stored: u64,
    /// Episodes the server had already (after a restart).
    pub duplicates: u64,
    /// Episodes the server refused.
    pub rejected: u64,
    /// Sends beyond the first of an episode.
    pub resent: u64,
    /// True if the server said it had all it needed before this actor finished.
    pub server_full: bool,
}

/// How long an actor waits for a dataset server to appear.
const SERVER_WAIT: Duration = Duration::from_secs(60);

struct InFlight {
    frame: Vec<u8>,
    sent: Instant,
}

/// Runs actor `id` until its episodes are all acknowledged, the server is full, a `Stop`
/// arrives on the control topic, or `stop` is set (SIGTERM).
pub fn run_actor(cfg: &Config, id: u32, stop: &AtomicBool) -> Result<ActorSummary> {
    let count = cfg.actor_count();
    anyhow::ensure!((id as usize) < count, "actor id {id} is not below actors.count = {count}");
    let transport = Transport::new(cfg.transport.as_peer());
    let in_flight = cfg.actors.in_flight;
    let mut acks = transport
        .subscriber(&topics::acks(id), topics::ack_opts(in_flight))
        .context("opening the ack topic")?;
    let mut control =
        transport.subscriber(topics::CONTROL, topics::control_opts()).context("opening the control topic")?;
    let mut episodes = transport
        .publisher(topics::EPISODES, topics::episode_opts(in_flight))
        .context("opening the episode topic")?;

    // A queued frame sent before the server's subscription is connected reaches no one: wait for
    // the server first (it may still be starting, or restarting after a crash).
    let deadline = Instant::now() + SERVER_WAIT;
    while !episodes.wait_for_subscriber(Duration::from_millis(200))? {
        if stop.load(Ordering::Relaxed) || topics::stop_requested(control.as_mut())? {
            return Ok(ActorSummary::default());
        }
        anyhow::ensure!(
            Instant::now() < deadline,
            "no dataset server on the episode topic within {SERVER_WAIT:?}"
        );
    }
    let mut env: Box<dyn Env> = cfg.env.build()?;
    let mut sources: Vec<Box<dyn Source>> =
        cfg.collect.sources.iter().map(|s| build_source(cfg, s)).collect::<Result<_>>()?;
    let resend = Duration::from_millis(cfg.actors.resend_ms);

    let mut todo = assigned(id, count, cfg.collect.episodes).peekable();
    let mut window: BTreeMap<u64, InFlight> = BTreeMap::new();
    let mut summary = ActorSummary::default();
    loop {
        if stop.load(Ordering::Relaxed) || topics::stop_requested(control.as_mut())? {
            break;
        }
        while window.len() < in_flight && !summary.server_full {
            let Some(k) = todo.next() else { break };
            let which = (k % sources.len() as u64) as usize;
            let source = sources[which].as_mut();
            let seed = episode_seed(cfg.collect.seed, k);
            // Whatever the source (a learned one's output is not trusted), an episode that fails
            // validation is an error naming it, not a panic.
            let frame = try_run_episode(env.as_mut(), source, seed, id, k)
                .with_context(|| format!("episode {k} of source `{}`", cfg.collect.sources[which]))?
                .encode();
            episodes.send(&frame).context("sending an episode")?;
            window.insert(k, InFlight { frame, sent: Instant::now() });
        }
        if window.is_empty() && (todo.peek().is_none() || summary.server_full) {
            break;
        }
        // Wait for acks until the oldest episode is due for a resend.
        let oldest = window.values().map(|f| f.sent).min().unwrap_or_else(Instant::now);
        let wait =
            (oldest + resend).saturating_duration_since(Instant::now()).min(Duration::from_millis(100));
        let mut timeout = wait;
        while acks.recv(timeout, &mut |bytes| handle_ack(bytes, id, &mut window, &mut summary))? {
            timeout = Duration::ZERO;
        }
        if summary.server_full {
            // Whatever is still in flight the server will not store: it has enough.
            window.clear();
        }
        let now = Instant::now();
        for f in window.values_mut().filter(|f| now.duration_since(f.sent) >= resend) {
            episodes.send(&f.frame).context("resending an episode")?;
            f.sent = now;
            summary.resent += 1;
        }
    }
    Ok(summary)
}

fn handle_ack(bytes: &[u8], id: u32, window: &mut BTreeMap<u64, InFlight>, s: &mut ActorSummary) {
    let frame = match Acks::decode(bytes) {
        Ok(f) if f.actor_id == id => f,
        Ok(f) => {
            eprintln!("actor {id}: ignoring acks addressed to actor {}", f.actor_id);
            return;
        }
        Err(e) => {
            eprintln!("actor {id}: ignoring a bad ack frame: {e}");
            return;
        }
    };
    let acks = match frame.entries() {
        Ok(a) => a,
        Err(e) => {
            eprintln!("actor {id}: ignoring a bad ack frame: {e}");
            return;
        }
    };
    for ack in acks {
        if window.remove(&ack.seq).is_none() && ack.status != AckStatus::Full {
            continue; // a second ack for a resent episode
        }
        match ack.status {
            AckStatus::Stored => s.stored += 1,
            AckStatus::Duplicate => s.duplicates += 1,
            AckStatus::Rejected(why) => {
                s.rejected += 1;
                eprintln!("actor {id}: episode {} rejected by the server: {why}", ack.seq);
            }
            AckStatus::Full => s.server_full = true,
        }
    }
}

/// The source name of a trained policy's episodes (`collect.policy` names its weights).
pub const MEDIUM: &str = "medium";

/// A behaviour source of `cfg` by name: the environment's own, or `medium`.
pub fn build_source(cfg: &Config, name: &str) -> Result<Box<dyn Source>> {
    if name == MEDIUM {
        let path = cfg.collect.policy.as_ref().context("the `medium` source needs collect.policy")?;
        let weights = learned::read_policy_file(path)?;
        let spec = cfg.env.build()?.spec();
        return Ok(Box::new(learned::LearnedSource::new(&weights, &spec, MEDIUM)?));
    }
    if name == "random" && cfg.collect.random_weights == RandomWeights::Collection {
        return Ok(Box::new(RandomSource::fixed(cfg.collect.seed)));
    }
    Ok(make_source(name, &cfg.env)?)
}

/// Sends `Stop` to every process of the run.
pub fn publish_stop(transport: &Transport) -> Result<()> {
    let mut p: Box<dyn Publisher> = transport.publisher(topics::CONTROL, topics::control_opts())?;
    p.send(&Control::Stop.encode())?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn assignment_covers_every_index_once() {
        for count in 1..5 {
            let mut all: Vec<u64> = (0..count as u32).flat_map(|a| assigned(a, count, 23)).collect();
            all.sort();
            assert_eq!(all, (0..23).collect::<Vec<_>>());
        }
    }

    /// What the `random` source of a config with `random_weights` sends for one observation,
    /// in an episode of seed 1 and one of seed 2.
    fn random_messages(random_weights: &str) -> [Vec<f32>; 2] {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("random.toml");
        let text = format!(
            "[env]\nname = \"room\"\n[collect]\nsources = [\"random\"]\nseed = 3\nrandom_weights = \"{random_weights}\"\n"
        );
        std::fs::write(&path, text).unwrap();
        let cfg = Config::load(&path, &[], Some(dir.path())).unwrap();
        let mut env = cfg.env.build().unwrap();
        let spec = env.spec();
        let mut obs = vec![0.0; (spec.n_agents * spec.obs_dim) as usize];
        env.reset(7);
        env.obs(&mut obs);
        let mut source = build_source(&cfg, "random").unwrap();
        [1, 2].map(|seed| {
            source.begin(&spec, seed);
            let mut sent = vec![0.0; (spec.n_agents * spec.n_agents * spec.comm_dim) as usize];
            source.communicate(&obs, &mut sent);
            sent
        })
    }

    #[test]
    fn random_weights_setting_picks_the_random_networks() {
        let [e1, e2] = random_messages("episode");
        assert_ne!(e1, e2, "each episode draws its own networks");
        let [c1, c2] = random_messages("collection");
        assert_eq!(c1, c2, "one network for the collection");
        assert_ne!(c1, e1);
    }

    #[test]
    fn seeds_depend_on_base_and_index() {
        assert_ne!(episode_seed(0, 0), episode_seed(0, 1));
        assert_ne!(episode_seed(0, 1), episode_seed(1, 0));
        assert_eq!(episode_seed(5, 9), episode_seed(5, 9));
    }
}
