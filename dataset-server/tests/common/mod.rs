//! Episodes and stores for the tests: deterministic, of a small spec, from several sources.

#![allow(dead_code)]

use std::path::{Path, PathBuf};

use offcomm_dataset::store::{Appended, Store, StoreOptions};
use offcomm_wire::{EnvSpec, Episode, EpisodeBuilder, Step};

pub fn spec() -> EnvSpec {
    EnvSpec {
        name: "room".into(),
        n_agents: 3,
        obs_dim: 4,
        state_dim: 3,
        n_actions: 5,
        comm_dim: 2,
        episode_limit: 12,
    }
}

/// Deterministic numbers in [0, 1) (xorshift), so episodes differ but tests repeat.
pub struct Noise(pub u64);

impl Noise {
    pub fn next(&mut self) -> f32 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 40) as f32 / (1u64 << 24) as f32
    }
    pub fn below(&mut self, n: u64) -> u64 {
        (self.next() as f64 * n as f64) as u64
    }
}

/// An episode of 1 to `episode_limit` steps; every message is non-zero.
pub fn episode(source: &str, actor_id: u32, seq: u64) -> Episode {
    let spec = spec();
    let mut noise = Noise(0x9e37_79b9_7f4a_7c15 ^ ((actor_id as u64) << 32) ^ seq.wrapping_mul(0x2545_f491));
    let n = spec.n_agents as usize;
    let steps = 1 + noise.below(spec.episode_limit as u64) as usize;
    let mut b = EpisodeBuilder::new(spec.clone(), source, actor_id, seq, seq * 7 + 1);
    let observe = |b: &mut EpisodeBuilder, noise: &mut Noise| {
        let obs: Vec<f32> = (0..n * spec.obs_dim as usize).map(|_| noise.next()).collect();
        let state: Vec<f32> = (0..spec.state_dim as usize).map(|_| noise.next()).collect();
        b.observe(&obs, &state, &vec![1u8; n * spec.n_actions as usize]);
    };
    observe(&mut b, &mut noise);
    for t in 0..steps {
        let actions: Vec<u16> = (0..n).map(|_| noise.below(spec.n_actions as u64) as u16).collect();
        let messages: Vec<f32> = (0..n * n * spec.comm_dim as usize).map(|_| 0.5 + noise.next()).collect();
        let reward = noise.next();
        b.step(Step { actions: &actions, messages: &messages, reward, terminated: t + 1 == steps });
        observe(&mut b, &mut noise);
    }
    b.finish().expect("a valid episode")
}

/// `counts[k]` episodes of source `sources[k]`, interleaved, from two actors.
pub fn episodes(sources: &[&str], counts: &[u64]) -> Vec<Episode> {
    let mut left = counts.to_vec();
    let mut out = Vec::new();
    let mut k = 0u64;
    while left.iter().any(|&c| c > 0) {
        for (s, c) in sources.iter().zip(left.iter_mut()) {
            if *c > 0 {
                *c -= 1;
                out.push(episode(s, (k % 2) as u32, k / 2));
                k += 1;
            }
        }
    }
    out
}

/// A closed store at `dir` holding `eps`.
pub fn store_at(dir: &Path, eps: &[Episode]) {
    let (mut store, _) = Store::open(dir, StoreOptions::new(spec())).unwrap();
    for ep in eps {
        assert_eq!(store.append_episode(ep).unwrap(), Appended::Stored);
    }
    store.close().unwrap();
}

/// A store in a fresh temporary folder.
pub fn store_with(eps: &[Episode]) -> (tempfile::TempDir, PathBuf) {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("store");
    store_at(&dir, eps);
    (tmp, dir)
}
