//! run_episode: layout of the stored episode and determinism.

use offcomm_envs::{make_source, run_episode, EnvConfig, Episode, RoomConfig};

fn episode(source: &str, seed: u64) -> Episode {
    let cfg = EnvConfig::Room(RoomConfig::default());
    let mut env = cfg.build().unwrap();
    let mut source = make_source(source, &cfg).unwrap();
    run_episode(&mut *env, &mut *source, seed, 3, 11)
}

#[test]
fn same_seed_same_episode() {
    for source in ["expert1", "expert2", "random"] {
        for seed in [0, 1, 99, u64::MAX] {
            assert_eq!(episode(source, seed), episode(source, seed), "{source}, seed {seed}");
        }
        assert_ne!(episode(source, 1).obs, episode(source, 2).obs, "{source}");
    }
    // a source reused across episodes behaves as a fresh one
    let cfg = EnvConfig::Room(RoomConfig::default());
    let mut env = cfg.build().unwrap();
    let mut random = make_source("random", &cfg).unwrap();
    run_episode(&mut *env, &mut *random, 5, 3, 11);
    assert_eq!(run_episode(&mut *env, &mut *random, 8, 3, 11), episode("random", 8));
}

#[test]
fn episode_layout() {
    for (source, seed) in [("expert1", 4), ("expert2", 4), ("random", 4)] {
        let ep = episode(source, seed);
        let (t, n) = (ep.steps as usize, 8);
        assert_eq!(ep.source, source);
        assert_eq!((ep.actor_id, ep.seq, ep.seed), (3, 11, seed));
        assert_eq!(ep.spec.name, "room-8x4");
        assert_eq!((ep.spec.obs_dim, ep.spec.state_dim, ep.spec.n_actions), (8 + 4 + 8 + 1, 32, 5));
        assert_eq!(ep.obs.len(), (t + 1) * n * 21);
        assert_eq!(ep.state.len(), (t + 1) * 32);
        assert_eq!(ep.avail.len(), (t + 1) * n * 5);
        assert_eq!(ep.messages.len(), t * n * n * 3);
        assert_eq!(Episode::decode(&ep.encode()).unwrap(), ep);
        // an episode without a terminal ran to the limit
        let last = *ep.terminated.last().unwrap();
        assert!(last == 1 || t == 20, "{source}: T {t}, terminated {last}");
        // the first observation row is the reset: every agent in the bottom row
        for i in 0..n {
            assert_eq!(ep.obs[i * 21 + 8], 1.0, "{source}: agent {i} not at y = 0");
        }
    }
}

#[test]
fn expert_messages_are_stored_as_sent() {
    let ep = episode("expert1", 6);
    // with W = n every agent sees a goal from row H - 2 at step 2, its own or another's
    let per_step = 8 * 8 * 3;
    let step2 = &ep.messages[2 * per_step..3 * per_step];
    let sent: Vec<f32> = step2.iter().copied().filter(|&v| v != 0.0).collect();
    assert!(!sent.is_empty() && sent.len() <= 8);
    assert!(sent.iter().all(|&v| v > 0.0 && v % 10.0 == 0.0 && v <= 80.0));
    assert!(ep.messages[..2 * per_step].iter().all(|&v| v == 0.0));
}

/// Speaks NaN; stays put.
struct Babbler;

impl offcomm_envs::Source for Babbler {
    fn name(&self) -> &str {
        "babbler"
    }
    fn begin(&mut self, _: &offcomm_envs::EnvSpec, _: u64) {}
    fn communicate(&mut self, _: &[f32], sent: &mut [f32]) {
        sent.fill(f32::NAN);
    }
    fn act(&mut self, _: &[f32], _: &[f32], _: &[u8], actions: &mut [u16]) {
        actions.fill(0);
    }
}

#[test]
fn an_invalid_episode_is_an_error() {
    let mut env = EnvConfig::Room(RoomConfig::default()).build().unwrap();
    let err = offcomm_envs::try_run_episode(&mut *env, &mut Babbler, 0, 0, 0).err().unwrap();
    assert!(err.to_string().starts_with("source `babbler` produced an invalid episode"), "{err}");
}
