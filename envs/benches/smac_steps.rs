//! StarCraft-like maps on one core: environment steps per second with uniformly random available
//! actions (step + obs + state + avail, resets included), then whole episodes of the expert.
//! `cargo bench -p offcomm-envs --bench smac_steps [-- SECONDS]` (default 2 s per measurement).

use std::hint::black_box;
use std::time::{Duration, Instant};

use offcomm_envs::smac::map_names;
use offcomm_envs::{make_source, run_episode, Env, EnvConfig, SmacConfig};

fn main() {
    let secs: f64 = std::env::args().skip(1).find_map(|a| a.parse().ok()).unwrap_or(2.0);
    let budget = Duration::from_secs_f64(secs);
    println!("{:12} {:>6} {:>13} {:>13} {:>16}", "map", "units", "steps/s", "expert eps/s", "expert steps/s");
    for map in map_names() {
        let cfg = EnvConfig::Smac(SmacConfig::new(map));
        let mut env = cfg.build().unwrap();
        let spec = env.spec();
        let units = spec.n_agents as usize + env_enemies(map);
        let rate = random_steps(&mut *env, budget);
        let mut expert = make_source("expert", &cfg).unwrap();
        let (mut eps, mut steps) = (0u64, 0u64);
        let t0 = Instant::now();
        while t0.elapsed() < budget {
            steps += run_episode(&mut *env, &mut *expert, eps, 0, eps).steps as u64;
            eps += 1;
        }
        let s = t0.elapsed().as_secs_f64();
        println!("{map:12} {units:>6} {rate:>13.0} {:>13.0} {:>16.0}", eps as f64 / s, steps as f64 / s);
    }
}

fn env_enemies(map: &str) -> usize {
    offcomm_envs::smac::Map::named(map).unwrap().enemies.len()
}

/// Steps per second with a uniformly random available action per agent (xorshift, cheap next to
/// a step), writing obs, state and avail after each step as a learner's actor would.
fn random_steps(env: &mut dyn Env, budget: Duration) -> f64 {
    let spec = env.spec();
    let (n, na) = (spec.n_agents as usize, spec.n_actions as usize);
    let mut obs = vec![0.0; n * spec.obs_dim as usize];
    let mut state = vec![0.0; spec.state_dim as usize];
    let mut avail = vec![0u8; n * na];
    let mut actions = vec![0u16; n];
    let mut x = 0x9E37_79B9_7F4A_7C15u64;
    let mut seed = 0;
    env.reset(seed);
    env.avail(&mut avail);
    let (mut total, t0) = (0u64, Instant::now());
    while total % 256 != 0 || t0.elapsed() < budget {
        for (i, a) in actions.iter_mut().enumerate() {
            let row = &avail[i * na..(i + 1) * na];
            let k = row.iter().filter(|&&f| f == 1).count() as u64;
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            let pick = (x % k) as usize;
            *a = row.iter().enumerate().filter(|(_, &f)| f == 1).nth(pick).unwrap().0 as u16;
        }
        let out = env.step(&actions);
        if out.terminated || out.truncated {
            seed += 1;
            env.reset(seed);
        }
        env.obs(&mut obs);
        env.state(&mut state);
        env.avail(&mut avail);
        black_box((&obs, &state));
        total += 1;
    }
    total as f64 / t0.elapsed().as_secs_f64()
}
