//! MHCI on real Room episodes (Room-expert-expert, both protocols), against pure imitation:
//! MHCI gives each protocol its own head and its policy scores clearly above imitation's,
//! whose one head averages the two opposite protocols into noise. Sized for CI (a few hundred
//! steps on small batches); the full-size comparison is the reproduction's (docs/results.md).

use offcomm_envs::{make_source, run_episode, EnvConfig};
use offcomm_learner::{CommMethod, HeadCounts, LearnerConfig, Policy, Trainer};
use offcomm_wire::{Batch, Episode};
use rand::{Rng, SeedableRng};

fn room() -> EnvConfig {
    toml::from_str("name = \"room\"\nagents = 4\nheight = 4\ncomm_dim = 3\nepisode_limit = 12").unwrap()
}

fn dataset(env: &EnvConfig, per_source: u64) -> Vec<Episode> {
    let mut e = env.build().unwrap();
    let mut out = Vec::new();
    for (s, name) in ["expert1", "expert2"].iter().enumerate() {
        let mut src = make_source(name, env).unwrap();
        for k in 0..per_source {
            out.push(run_episode(e.as_mut(), src.as_mut(), 1000 * s as u64 + k, s as u32, k));
        }
    }
    out
}

fn batch(eps: &[Episode], b: usize, rng: &mut rand_chacha::ChaCha8Rng) -> Batch {
    let spec = &eps[0].spec;
    let chosen: Vec<(u16, &Episode)> = (0..b)
        .map(|_| {
            let e = &eps[rng.gen_range(0..eps.len())];
            ((e.source != "expert1") as u16, e)
        })
        .collect();
    Batch::from_episodes(spec, vec!["expert1".into(), "expert2".into()], &chosen).unwrap()
}

/// Mean return and success rate of `policy` over `n` held-out seeds.
fn score(env: &EnvConfig, policy: &mut Policy, n: u64) -> (f64, f64) {
    let mut e = env.build().unwrap();
    let spec = e.spec();
    let (mut total, mut wins) = (0.0, 0);
    let mut obs = vec![0.0; (spec.n_agents * spec.obs_dim) as usize];
    let mut avail = vec![0u8; (spec.n_agents * spec.n_actions) as usize];
    for k in 0..n {
        e.reset(1 << 40 | k);
        policy.reset();
        policy.reseed(k);
        loop {
            e.obs(&mut obs);
            e.avail(&mut avail);
            let (_, actions) = policy.act(&obs, &avail).unwrap();
            let out = e.step(&actions);
            total += out.reward as f64;
            if out.terminated || out.truncated {
                wins += e.success().unwrap() as u32;
                break;
            }
        }
    }
    (total / n as f64, wins as f64 / n as f64)
}

fn train(method: CommMethod, eps: &[Episode], steps: usize) -> Trainer {
    let spec = &eps[0].spec;
    let cfg = LearnerConfig { method, batch_size: 16, ..Default::default() };
    let mut t = Trainer::new(spec, &cfg, 7).unwrap();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    for _ in 0..steps {
        t.step(&batch(eps, 16, &mut rng)).unwrap();
    }
    t
}

#[test]
fn mhci_separates_the_protocols_and_beats_pure_imitation_on_room_expert_expert() {
    let steps: usize = std::env::var("OFFCOMM_ROOM_STEPS").ok().and_then(|s| s.parse().ok()).unwrap_or(400);
    let env = room();
    let eps = dataset(&env, 100);
    let mhci = train(CommMethod::Mhci, &eps, steps);
    let imitation = train(CommMethod::Imitation, &eps, steps);

    let mut table = HeadCounts::default();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(99);
    for _ in 0..8 {
        table.add(&mhci.head_assignment(&batch(&eps, 16, &mut rng)).unwrap());
    }
    let shares = table.shares();
    let best = |s: &str| shares[s].iter().cloned().enumerate().max_by(|a, b| a.1.total_cmp(&b.1)).unwrap();
    let (h1, s1) = best("expert1");
    let (h2, s2) = best("expert2");
    let (m, mw) = score(&env, &mut mhci.policy(0).unwrap(), 100);
    let (i, iw) = score(&env, &mut imitation.policy(0).unwrap(), 100);
    eprintln!(
        "heads {shares:?}; mhci return {m:.3} success {mw:.2}; imitation return {i:.3} success {iw:.2}"
    );
    assert!(h1 != h2 && s1 >= 0.9 && s2 >= 0.9, "{shares:?}");
    assert!(m > i + 0.1 * i.abs().max(0.5), "MHCI {m:.3} is not clearly above imitation {i:.3}");
}
