//! The learner's policy in the environment: evaluation of published weights (the evaluation
//! actors) and the `medium` behaviour source (collection with a trained policy's weights).

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use offcomm_envs::{Env, Source};
use offcomm_learner::{LearnerConfig, Policy};
use offcomm_settings::{topics, Config};
use offcomm_transport::Transport;
use offcomm_wire::{EnvSpec, EvalResult, Message, Weights};

use crate::episode_seed;

/// Keeps evaluation seeds apart from collection's: collection resets episode k with
/// `episode_seed(collect.seed, k)`, evaluation with `episode_seed(eval.seed ^ EVAL_DOMAIN, k)`.
const EVAL_DOMAIN: u64 = 0x5EED_E7A1_0000_0000;

/// The environment seed of evaluation episode `k`.
pub fn eval_seed(base: u64, k: u64) -> u64 {
    episode_seed(base ^ EVAL_DOMAIN, k)
}

/// A policy built from a `Weights` frame, on one CPU thread (the actors' share of the cores).
pub fn policy_from(weights: &Weights, spec: &EnvSpec, seed: u64) -> Result<Policy> {
    if &weights.spec != spec {
        bail!("the weights are for {:?}, this environment is {:?}", weights.spec, spec);
    }
    let mut cfg: LearnerConfig =
        serde_json::from_str(&weights.learner).context("the weights' learner section is not valid")?;
    cfg.threads = 1;
    cfg.device = "cpu".into();
    Ok(Policy::new(spec, &cfg, &weights.blob, seed)?)
}

/// Reads a policy file (`<run>/learner/policy.bin`).
pub fn read_policy_file(path: &Path) -> Result<Weights> {
    let bytes = std::fs::read(path).with_context(|| format!("reading the policy file {}", path.display()))?;
    Weights::decode(&bytes).with_context(|| format!("{} is not a policy file", path.display()))
}

/// The score of one episode.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeScore {
    pub ret: f64,
    pub success: Option<bool>,
}

/// Runs one episode of `policy` from `seed`. Messages reach their receivers as the environment
/// delivers them (a communication range zeroes some), whatever their width; `mute` delivers
/// none (every received message zero).
pub fn play(env: &mut dyn Env, policy: &mut Policy, seed: u64, mute: bool) -> Result<EpisodeScore> {
    let spec = env.spec();
    let n = spec.n_agents as usize;
    let (p, w) = (spec.comm_dim as usize, policy.message_width());
    let mut obs = vec![0.0; n * spec.obs_dim as usize];
    let mut avail = vec![0u8; n * spec.n_actions as usize];
    let ones = vec![1.0f32; n * n * p];
    let mut mask = vec![0.0f32; n * n * p];
    env.reset(seed);
    policy.reset();
    policy.reseed(seed);
    let mut ret = 0.0;
    for _ in 0..=spec.episode_limit {
        env.obs(&mut obs);
        env.avail(&mut avail);
        let mut messages = policy.communicate(&obs)?;
        if p > 0 {
            env.deliver(&ones, &mut mask);
        }
        withhold(&mut messages, w, &mask, p, mute);
        let actions = policy.act_on(&obs, &messages, &avail)?;
        let out = env.step(&actions);
        ret += out.reward as f64;
        if out.terminated || out.truncated {
            return Ok(EpisodeScore { ret, success: env.success() });
        }
    }
    bail!("the environment did not end its episode within its limit of {} steps", spec.episode_limit)
}

/// Zeroes the messages (`w` floats per sender-receiver pair) that do not arrive: those the
/// environment did not deliver (`mask`, `p` floats per pair, 0 = dropped; nothing is dropped
/// when `p` is 0), or every one if `mute`.
fn withhold(messages: &mut [f32], w: usize, mask: &[f32], p: usize, mute: bool) {
    if mute {
        messages.fill(0.0);
    } else if p > 0 {
        for (pair, m) in messages.chunks_mut(w).enumerate() {
            if mask[pair * p] == 0.0 {
                m.fill(0.0);
            }
        }
    }
}

/// Evaluation episodes `ks` of `policy` (messages muted if `mute`, see [`play`]):
/// (episodes, mean return, successes if known).
pub fn evaluate(
    env: &mut dyn Env,
    policy: &mut Policy,
    base_seed: u64,
    ks: impl Iterator<Item = u64>,
    mute: bool,
) -> Result<(u32, f64, Option<u32>)> {
    let (mut count, mut total, mut wins) = (0u32, 0.0, Some(0u32));
    for k in ks {
        let s = play(env, policy, eval_seed(base_seed, k), mute)?;
        count += 1;
        total += s.ret;
        wins = match (wins, s.success) {
            (Some(w), Some(ok)) => Some(w + ok as u32),
            _ => None,
        };
    }
    Ok((count, if count == 0 { 0.0 } else { total / count as f64 }, wins))
}

/// Evaluation actor `id` of `eval.actors`: scores every weights version the learner publishes
/// on its share of the `eval.episodes` held-out episodes, until a `Stop` or `stop`.
pub fn run_evaluator(cfg: &Config, id: u32, stop: &AtomicBool) -> Result<u64> {
    let count = cfg.eval.actors;
    anyhow::ensure!((id as usize) < count, "evaluation actor {id} is not below eval.actors = {count}");
    let transport = Transport::new(cfg.transport.as_peer());
    let mut weights =
        transport.subscriber(topics::WEIGHTS, topics::weights_opts()).context("opening the weights topic")?;
    let mut results =
        transport.publisher(topics::EVAL, topics::eval_opts()).context("opening the eval topic")?;
    let mut control = transport.subscriber(topics::CONTROL, topics::control_opts())?;
    let mut env = cfg.env.build()?;
    let spec = env.spec();
    let mut last: Option<u64> = None;
    let mut scored = 0;
    let mut idle_since = Instant::now();
    loop {
        if stop.load(Ordering::Relaxed) || topics::stop_requested(control.as_mut())? {
            return Ok(scored);
        }
        let mut latest = None;
        let mut bad = None;
        weights.recv(Duration::from_millis(200), &mut |bytes| match Weights::decode(bytes) {
            // Every publication is scored, a repeated version too (a restarted learner
            // publishes its checkpoint's version again and waits for its score).
            Ok(w) => latest = Some(w),
            Err(e) => bad = Some(e),
        })?;
        if let Some(e) = bad {
            eprintln!("evaluation actor {id}: ignoring bad weights: {e}");
        }
        let Some(w) = latest else {
            if idle_since.elapsed() > Duration::from_secs(30) && last.is_none() {
                idle_since = Instant::now();
                eprintln!("evaluation actor {id}: no weights from a learner yet");
            }
            continue;
        };
        let mut policy =
            policy_from(&w, &spec, 0).context("building the policy from the learner's weights")?;
        policy.set_greedy(cfg.eval.greedy);
        let ks = (id as u64..cfg.eval.episodes).step_by(count);
        let (episodes, mean_return, successes) =
            evaluate(env.as_mut(), &mut policy, cfg.eval.seed, ks, cfg.eval.mute)?;
        let r = EvalResult { actor_id: id, weights_version: w.version, episodes, mean_return, successes };
        // The learner may have gone (the run ended): a result nobody reads is not an error.
        let _ = results.wait_for_subscriber(Duration::from_secs(5))?;
        results.send(&r.encode()).context("publishing an evaluation result")?;
        last = Some(w.version);
        scored += 1;
    }
}

/// The `medium` source: a trained policy's messages and actions (its weights from a policy
/// file), labelled `medium` in the dataset. Its messages must have the dataset's width.
pub struct LearnedSource {
    policy: Policy,
    name: String,
}

impl LearnedSource {
    pub fn new(weights: &Weights, spec: &EnvSpec, name: &str) -> Result<LearnedSource> {
        let policy = policy_from(weights, spec, 0)?;
        if policy.message_width() != spec.comm_dim as usize {
            bail!(
                "the policy sends messages of {} floats, the environment's are {}: a medium source \
                 needs learner.comm_dim unset and a fusion other than `hidden`",
                policy.message_width(),
                spec.comm_dim
            );
        }
        Ok(LearnedSource { policy, name: name.into() })
    }
}

impl Source for LearnedSource {
    fn name(&self) -> &str {
        &self.name
    }

    fn begin(&mut self, _spec: &EnvSpec, seed: u64) {
        self.policy.reset();
        self.policy.reseed(seed);
    }

    fn communicate(&mut self, obs: &[f32], sent: &mut [f32]) {
        // The shapes were checked when the source was built; an error here is a bug.
        let m = self.policy.communicate(obs).expect("the policy's shapes match the environment");
        sent.copy_from_slice(&m);
    }

    fn act(&mut self, obs: &[f32], received: &[f32], avail: &[u8], actions: &mut [u16]) {
        let a = self.policy.act_on(obs, received, avail).expect("the policy's shapes match the environment");
        actions.copy_from_slice(&a);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn undelivered_messages_are_withheld_and_mute_withholds_every_one() {
        // Two pairs, messages 2 floats wide (the hidden fusion's width), delivery 3 per pair.
        let sent = [1.0, 2.0, 3.0, 4.0];
        let mask = [1.0, 1.0, 1.0, 0.0, 0.0, 0.0];
        let mut m = sent;
        withhold(&mut m, 2, &mask, 3, false);
        assert_eq!(m, [1.0, 2.0, 0.0, 0.0], "the second pair was not delivered");
        let mut m = sent;
        withhold(&mut m, 2, &[1.0; 6], 3, false);
        assert_eq!(m, sent, "everything delivered");
        let mut m = sent;
        withhold(&mut m, 2, &[], 0, false);
        assert_eq!(m, sent, "an environment without a delivery mask drops nothing");
        for (mask, p) in [(&[1.0; 6][..], 3), (&[][..], 0)] {
            let mut m = sent;
            withhold(&mut m, 2, mask, p, true);
            assert_eq!(m, [0.0; 4], "muted");
        }
    }
}
