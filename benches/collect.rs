//! Collection throughput of the whole pipeline: `offcomm collect` (this package's release
//! binary: launcher, dataset server, actors over iceoryx2) with 1 and 2 actor processes, and the
//! scaling between them.
//!
//!   cargo bench --bench collect
//!
//! Each point is the median of `OFFCOMM_BENCH_REPS` (3) runs of `OFFCOMM_BENCH_EPISODES` (20000)
//! episodes, minus the median of as many 200-episode runs: start-up (server ready, actors
//! spawned) and shutdown are subtracted, so the rates are those of steady collection. Env steps
//! are the transitions stored. Knobs, all optional:
//! - `OFFCOMM_BENCH_CONFIG`: the config (default `config/room-expert-expert.toml`);
//! - `OFFCOMM_BENCH_ACTORS`: actor counts, e.g. `"1 2 4"` (default `"1 2"`);
//! - `OFFCOMM_BENCH_SET`: extra `--set` overrides separated by spaces, e.g.
//!   `"actors.in_flight=64"`;
//! - `OFFCOMM_BENCH_TMP`: where run folders go (default the system temp dir; `/dev/shm` takes
//!   the disk out of the measurement).

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use offcomm_dataset::store::Dataset;

const SMALL: u64 = 200;

fn var(name: &str, default: &str) -> String {
    std::env::var(name).unwrap_or_else(|_| default.to_string())
}

/// One `offcomm collect` run: wall seconds, CPU seconds of every process of it, transitions.
struct Sample {
    wall: f64,
    cpu: f64,
    steps: u64,
}

/// CPU seconds (user + system) of every reaped descendant so far.
fn children_cpu() -> f64 {
    // SAFETY: getrusage fills the struct we pass.
    let mut ru: libc::rusage = unsafe { std::mem::zeroed() };
    unsafe { libc::getrusage(libc::RUSAGE_CHILDREN, &mut ru) };
    let secs = |t: libc::timeval| t.tv_sec as f64 + t.tv_usec as f64 * 1e-6;
    secs(ru.ru_utime) + secs(ru.ru_stime)
}

fn collect(config: &Path, tmp: &Path, episodes: u64, actors: usize, sets: &[String]) -> Sample {
    let dir = tempfile::Builder::new().prefix("offcomm-bench-").tempdir_in(tmp).unwrap();
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_offcomm"));
    cmd.arg("collect").arg(config).arg("--out").arg(dir.path());
    for s in [format!("collect.episodes={episodes}"), format!("actors.count={actors}")].iter().chain(sets) {
        cmd.arg("--set").arg(s);
    }
    let cpu0 = children_cpu();
    let t0 = Instant::now();
    let out = cmd.output().expect("starting offcomm");
    let wall = t0.elapsed().as_secs_f64();
    let cpu = children_cpu() - cpu0;
    assert!(
        out.status.success(),
        "offcomm collect failed: {}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    let ds = Dataset::open(&dir.path().join("dataset")).unwrap();
    assert_eq!(ds.len() as u64, episodes);
    let steps = (0..ds.len()).map(|i| ds.meta(i).unwrap().steps as u64).sum();
    Sample { wall, cpu, steps }
}

fn median(mut xs: Vec<f64>) -> f64 {
    xs.sort_by(f64::total_cmp);
    xs[xs.len() / 2]
}

fn main() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let config = root.join(var("OFFCOMM_BENCH_CONFIG", "config/room-expert-expert.toml"));
    let episodes: u64 = var("OFFCOMM_BENCH_EPISODES", "20000").parse().expect("OFFCOMM_BENCH_EPISODES");
    let reps: usize = var("OFFCOMM_BENCH_REPS", "3").parse().expect("OFFCOMM_BENCH_REPS");
    let actor_counts: Vec<usize> = var("OFFCOMM_BENCH_ACTORS", "1 2")
        .split_whitespace()
        .map(|s| s.parse().expect("OFFCOMM_BENCH_ACTORS"))
        .collect();
    let sets: Vec<String> = var("OFFCOMM_BENCH_SET", "").split_whitespace().map(String::from).collect();
    let tmp = PathBuf::from(var("OFFCOMM_BENCH_TMP", &std::env::temp_dir().to_string_lossy()));
    let cores = std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1);
    println!(
        "collect {} x {episodes} episodes (median of {reps}, {SMALL}-episode start-up subtracted), {cores} cores, runs in {}{}",
        config.file_name().unwrap().to_string_lossy(),
        tmp.display(),
        if sets.is_empty() { String::new() } else { format!(", --set {}", sets.join(" ")) },
    );
    println!("actors   wall s   episodes/s   env steps/s   cpu s (all processes)");
    let mut first_rate = None;
    for &actors in &actor_counts {
        let small: Vec<Sample> = (0..reps).map(|_| collect(&config, &tmp, SMALL, actors, &sets)).collect();
        let big: Vec<Sample> = (0..reps).map(|_| collect(&config, &tmp, episodes, actors, &sets)).collect();
        let t_small = median(small.iter().map(|s| s.wall).collect());
        let t_big = median(big.iter().map(|s| s.wall).collect());
        let cpu = median(big.iter().map(|s| s.cpu).collect());
        let steps_per_episode = big[0].steps as f64 / episodes as f64;
        let rate = (episodes - SMALL) as f64 / (t_big - t_small);
        let base = *first_rate.get_or_insert(rate);
        println!(
            "{actors:>6} {t_big:>8.2} {rate:>12.0} {:>13.0} {cpu:>7.2}   {:.2}x of {} actor{}",
            rate * steps_per_episode,
            rate / base,
            actor_counts[0],
            if actor_counts[0] == 1 { "" } else { "s" },
        );
    }
}
