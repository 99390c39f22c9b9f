//! Synthetic batches shaped like Room's, for tests and benchmarks: no environment needed.
//!
//! Agent i's observation is a one-hot column x_i (n wide), a one-hot of the goal owner it sees
//! (n wide, zeros if none), then zeros up to `obs_dim`. Episodes alternate between two sources,
//! `expert1` and `expert2`, whose protocols are Room's with opposite signs:
//! `m_ij = [+-(1 + x_i) * 10, 0, ...]` while i sees j's goal, zero otherwise. Everything else
//! (state, actions, rewards) is random.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use offcomm_wire::{Batch, EnvSpec};

/// Room's default shape: 8 agents, obs 21, state 32, 5 actions, comm_dim 3, limit 20.
pub fn room_spec() -> EnvSpec {
    EnvSpec {
        name: "room-8x4".into(),
        n_agents: 8,
        obs_dim: 21,
        state_dim: 32,
        n_actions: 5,
        comm_dim: 3,
        episode_limit: 20,
    }
}

/// B episodes with the given lengths (each at most `max(lengths)` = T), padded as the dataset
/// server pads them. An episode shorter than T ends with a terminal step; one of length T is
/// truncated. Needs `obs_dim >= 2 n`.
pub fn batch(spec: &EnvSpec, lengths: &[usize], seed: u64) -> Batch {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (n, o, s, a, p) = (
        spec.n_agents as usize,
        spec.obs_dim as usize,
        spec.state_dim as usize,
        spec.n_actions as usize,
        spec.comm_dim as usize,
    );
    assert!(o >= 2 * n, "synthetic observations need obs_dim >= 2 n_agents");
    let b = lengths.len();
    let t = lengths.iter().copied().max().unwrap_or(0);
    let mut out = Batch {
        spec: spec.clone(),
        batch_size: b as u32,
        max_steps: t as u32,
        sources: vec!["expert1".into(), "expert2".into()],
        source: (0..b).map(|e| (e % 2) as u16).collect(),
        ids: (0..b).map(|e| (0, e as u64)).collect(),
        obs: vec![0.0; b * (t + 1) * n * o],
        state: vec![0.0; b * (t + 1) * s],
        avail: vec![1; b * (t + 1) * n * a],
        actions: vec![0; b * t * n],
        messages: vec![0.0; b * t * n * n * p],
        reward: vec![0.0; b * t],
        terminated: vec![0; b * t],
        filled: vec![0; b * t],
    };
    for (e, &len) in lengths.iter().enumerate() {
        let sign = if e % 2 == 0 { 1.0 } else { -1.0 };
        for step in 0..=len {
            for v in &mut out.state[(e * (t + 1) + step) * s..][..s] {
                *v = rng.gen_range(0.0..1.0);
            }
            for i in 0..n {
                let row = &mut out.obs[((e * (t + 1) + step) * n + i) * o..][..o];
                let x = rng.gen_range(0..n);
                row[x] = 1.0;
                let sees = rng.gen_bool(0.5).then(|| rng.gen_range(0..n));
                if let Some(j) = sees {
                    row[n + j] = 1.0;
                }
                if step < len {
                    out.actions[(e * t + step) * n + i] = rng.gen_range(0..a) as u16;
                    if let Some(j) = sees {
                        if p > 0 {
                            out.messages[(((e * t + step) * n + i) * n + j) * p] =
                                sign * (1.0 + x as f32) * 10.0;
                        }
                    }
                }
            }
            if step < len {
                out.reward[e * t + step] = if rng.gen_bool(0.2) { 1.0 } else { 0.0 };
                out.filled[e * t + step] = 1;
            }
        }
        if len > 0 && len < t {
            out.terminated[e * t + len - 1] = 1;
        }
    }
    out
}
