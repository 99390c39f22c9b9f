//! Win, draw and return of the smac sources per map:
//! `cargo run --release -p offcomm-envs --example winrates -- [SEEDS] [MAP]`; `LIMIT=100` overrides
//! the episode limit.
use offcomm_envs::{make_source, run_episode, smac::map_names, EnvConfig, SmacConfig};

fn main() {
    let seeds: u64 = std::env::args().nth(1).map_or(200, |s| s.parse().unwrap());
    let only = std::env::args().nth(2);
    for map in map_names() {
        if only.as_deref().is_some_and(|o| o != map) {
            continue;
        }
        let mut sc = SmacConfig::new(map);
        sc.episode_limit = std::env::var("LIMIT").ok().map(|v| v.parse().unwrap());
        let cfg = EnvConfig::Smac(sc);
        let mut env = cfg.build().unwrap();
        for name in ["expert", "random"] {
            let mut src = make_source(name, &cfg).unwrap();
            let (mut wins, mut ret, mut len, mut draws) = (0, 0.0, 0, 0);
            for s in 0..seeds {
                let ep = run_episode(&mut *env, &mut *src, s, 0, s);
                // only a win sums to the maximum, 20
                let won = ep.ret() > 19.99;
                wins += won as u32;
                draws += (ep.terminated.last() == Some(&0)) as u32;
                ret += ep.ret();
                len += ep.steps;
            }
            println!(
                "{map:12} {name:7} win {:5.1}% draw {:5.1}%  mean return {:6.2}  mean length {:5.1}",
                100.0 * wins as f64 / seeds as f64,
                100.0 * draws as f64 / seeds as f64,
                ret / seeds as f32,
                len as f64 / seeds as f64
            );
        }
    }
}
