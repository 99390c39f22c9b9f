//! Room throughput on one core: raw env steps (with observation encoding), then whole episodes
//! of the expert and random sources; last, whole episodes of the imaginary communication game
//! (default game, dataset source). `cargo bench -p offcomm-envs`.

use std::hint::black_box;
use std::time::Instant;

use offcomm_envs::{make_source, run_episode, Env, EnvConfig, GameConfig, RoomConfig, ROOM_ACTIONS};

fn main() {
    let cfg = EnvConfig::Room(RoomConfig::default());
    let mut env = cfg.build().unwrap();
    let spec = env.spec();
    let n = spec.n_agents as usize;
    println!("room, {n} agents, obs_dim {}, state_dim {}", spec.obs_dim, spec.state_dim);

    steps(&mut *env, n, 4_000_000, false);
    steps(&mut *env, n, 4_000_000, true);
    for name in ["expert1", "random"] {
        let mut source = make_source(name, &cfg).unwrap();
        let episodes = if name == "random" { 20_000 } else { 200_000 };
        let (mut transitions, mut ret) = (0u64, 0f64);
        let t0 = Instant::now();
        for seed in 0..episodes {
            let ep = run_episode(&mut *env, &mut *source, seed, 0, seed);
            transitions += ep.steps as u64;
            ret += ep.ret() as f64;
        }
        let s = t0.elapsed().as_secs_f64();
        println!(
            "{name:8} run_episode: {:>9.0} episodes/s, {:>10.0} transitions/s, mean return {:.3}",
            episodes as f64 / s,
            transitions as f64 / s,
            ret / episodes as f64
        );
    }

    let game = EnvConfig::Game(GameConfig::default());
    let mut env = game.build().unwrap();
    let mut source = make_source("dataset", &game).unwrap();
    let episodes = 1_000_000;
    let t0 = Instant::now();
    let ret: f64 =
        (0..episodes).map(|seed| run_episode(&mut *env, &mut *source, seed, 0, seed).ret() as f64).sum();
    let s = t0.elapsed().as_secs_f64();
    println!(
        "game (n 4, p 8, q 2) dataset run_episode: {:>9.0} episodes/s, mean return {:.3}",
        episodes as f64 / s,
        ret / episodes as f64
    );
}

/// Steps with pseudo-random actions (xorshift, not counted as env work), resetting at each end.
fn steps(env: &mut dyn Env, n: usize, total: u64, all_views: bool) {
    let spec = env.spec();
    let mut obs = vec![0.0; n * spec.obs_dim as usize];
    let mut state = vec![0.0; spec.state_dim as usize];
    let mut avail = vec![0u8; n * ROOM_ACTIONS];
    let mut actions = vec![0u16; n];
    let mut x = 0x9E37_79B9_7F4A_7C15u64;
    let mut seed = 0;
    env.reset(seed);
    let t0 = Instant::now();
    for _ in 0..total {
        for a in actions.iter_mut() {
            x ^= x << 13;
            x ^= x >> 7;
            x ^= x << 17;
            *a = (x % ROOM_ACTIONS as u64) as u16;
        }
        let out = env.step(&actions);
        env.obs(&mut obs);
        if all_views {
            env.state(&mut state);
            env.avail(&mut avail);
        }
        black_box((&obs, &state, &avail));
        if out.terminated || out.truncated {
            seed += 1;
            env.reset(seed);
        }
    }
    let s = t0.elapsed().as_secs_f64();
    let what = if all_views { "step+obs+state+avail" } else { "step+obs" };
    println!("env {what:22}: {:>6.2} M steps/s ({total} steps, resets included)", total as f64 / s / 1e6);
}
