//! One episode of a source in an environment.

use offcomm_wire::{Episode, EpisodeBuilder, Step};

use crate::{Env, EnvError, Source};

/// Runs one episode: reset with `seed`, then observe, communicate, deliver, act and step until
/// the episode terminates or is truncated. The episode stores the messages as *sent* (what
/// each agent said), labelled with `source.name()`.
///
/// Panics if the result fails the wire's validation (a non-finite message, an unavailable
/// action): a bug in the source or the environment. [`try_run_episode`] returns it instead.
pub fn run_episode(
    env: &mut dyn Env,
    source: &mut dyn Source,
    seed: u64,
    actor_id: u32,
    seq: u64,
) -> Episode {
    try_run_episode(env, source, seed, actor_id, seq).unwrap_or_else(|e| panic!("{e}"))
}

/// [`run_episode`], returning an episode that fails validation as an error; for sources whose
/// output is not trusted (learned networks).
pub fn try_run_episode(
    env: &mut dyn Env,
    source: &mut dyn Source,
    seed: u64,
    actor_id: u32,
    seq: u64,
) -> Result<Episode, EnvError> {
    let spec = env.spec();
    let n = spec.n_agents as usize;
    let mut obs = vec![0.0; n * spec.obs_dim as usize];
    let mut state = vec![0.0; spec.state_dim as usize];
    let mut avail = vec![0u8; n * spec.n_actions as usize];
    let mut sent = vec![0.0; n * n * spec.comm_dim as usize];
    let mut received = vec![0.0; sent.len()];
    let mut actions = vec![0u16; n];

    env.reset(seed);
    source.begin(&spec, seed);
    let mut ep = EpisodeBuilder::new(spec, source.name(), actor_id, seq, seed);
    loop {
        env.obs(&mut obs);
        env.state(&mut state);
        env.avail(&mut avail);
        ep.observe(&obs, &state, &avail);
        source.communicate(&obs, &mut sent);
        env.deliver(&sent, &mut received);
        source.act(&obs, &received, &avail, &mut actions);
        let out = env.step(&actions);
        ep.step(Step { actions: &actions, messages: &sent, reward: out.reward, terminated: out.terminated });
        if out.terminated || out.truncated {
            env.obs(&mut obs);
            env.state(&mut state);
            env.avail(&mut avail);
            ep.observe(&obs, &state, &avail);
            break;
        }
    }
    ep.finish().map_err(|error| EnvError::Episode { source_name: source.name().to_string(), error })
}
