//! Durable ingest through the store: episodes appended, a `sync` (one fdatasync) every `group`
//! episodes, timed until the last sync returns. Printed beside the disk's own limit, measured in
//! the same run: 256 MiB written in 1 MiB chunks, then one fdatasync.
//!
//! `cargo bench -p offcomm-dataset --bench ingest`; `BENCH_DIR=/some/disk` picks the disk
//! (default: the system temporary directory).

use std::fs::File;
use std::io::Write;
use std::path::Path;
use std::time::{Duration, Instant};

use offcomm_dataset::store::{Appended, Store, StoreOptions};
use offcomm_wire::{EnvSpec, Episode, EpisodeBuilder, FrameMeta, Step};

const MIB: f64 = (1 << 20) as f64;

/// Room's default task: 8 agents on an 8 x 4 grid, 20 steps (21 observation rows).
fn room() -> EnvSpec {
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

/// 8 agents with 1560-float observations: about 1 MiB an episode.
fn big() -> EnvSpec {
    EnvSpec { name: "big".into(), obs_dim: 1560, ..room() }
}

fn frame(spec: &EnvSpec, actor_id: u32, seq: u64) -> (Vec<u8>, FrameMeta) {
    let n = spec.n_agents as usize;
    let mut x = 0x2545_f491_4f6c_dd1d_u64 ^ seq ^ ((actor_id as u64) << 40);
    let mut next = move || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        (x >> 40) as f32 / (1u64 << 24) as f32
    };
    let mut b = EpisodeBuilder::new(spec.clone(), "medium", actor_id, seq, seq);
    let avail = vec![1u8; n * spec.n_actions as usize];
    let observe = |b: &mut EpisodeBuilder, next: &mut dyn FnMut() -> f32| {
        let obs: Vec<f32> = (0..n * spec.obs_dim as usize).map(|_| next()).collect();
        let state: Vec<f32> = (0..spec.state_dim as usize).map(|_| next()).collect();
        b.observe(&obs, &state, &avail);
    };
    observe(&mut b, &mut next);
    for t in 0..spec.episode_limit {
        let actions: Vec<u16> = (0..n).map(|i| ((t as usize + i) % 5) as u16).collect();
        let messages: Vec<f32> = (0..n * n * spec.comm_dim as usize).map(|_| next()).collect();
        b.step(Step { actions: &actions, messages: &messages, reward: next(), terminated: false });
        observe(&mut b, &mut next);
    }
    let ep: Episode = b.finish().unwrap();
    let bytes = ep.encode();
    let meta = Episode::check_frame(&bytes).unwrap();
    (bytes, meta)
}

struct Run {
    episodes: usize,
    bytes: usize,
    took: Duration,
}

impl Run {
    fn mb_per_s(&self) -> f64 {
        self.bytes as f64 / MIB / self.took.as_secs_f64()
    }
}

/// Runs `f` `REPEATS` times; prints the median rate and the range of MB/s.
fn report(what: &str, mut f: impl FnMut() -> Run) {
    let mut runs: Vec<Run> = (0..REPEATS).map(|_| f()).collect();
    runs.sort_by(|a, b| a.mb_per_s().total_cmp(&b.mb_per_s()));
    let mid = &runs[runs.len() / 2];
    let eps = if mid.episodes == 0 {
        "-".to_string()
    } else {
        format!("{:.0}", mid.episodes as f64 / mid.took.as_secs_f64())
    };
    println!(
        "{what:<46} {eps:>9} ep/s {:>7.0} MB/s   (MB/s {:.0}..{:.0})",
        mid.mb_per_s(),
        runs[0].mb_per_s(),
        runs[runs.len() - 1].mb_per_s()
    );
}

const REPEATS: usize = 5;

/// Appends every frame, syncing each `group` and at the end; returns the time until durable.
fn ingest(dir: &Path, opts: StoreOptions, frames: &[(Vec<u8>, FrameMeta)], group: usize) -> Run {
    let (mut store, _) = Store::open(dir, opts).unwrap();
    let start = Instant::now();
    for (i, (bytes, meta)) in frames.iter().enumerate() {
        assert_eq!(store.append(bytes, meta).unwrap(), Appended::Stored);
        if (i + 1) % group == 0 {
            store.sync().unwrap();
        }
    }
    store.sync().unwrap();
    let took = start.elapsed();
    assert_eq!(store.durable_count(), frames.len());
    store.close().unwrap();
    Run { episodes: frames.len(), bytes: frames.iter().map(|(b, _)| b.len()).sum(), took }
}

/// The disk's limit: 256 MiB in 1 MiB writes, with an fdatasync every `sync_every` MiB and at
/// the end.
fn disk(dir: &Path, sync_every: usize) -> Run {
    let path = dir.join("disk-test");
    let chunk = vec![0x5au8; 1 << 20];
    let mut f = File::create(&path).unwrap();
    let start = Instant::now();
    for i in 0..256 {
        f.write_all(&chunk).unwrap();
        if (i + 1) % sync_every == 0 {
            f.sync_data().unwrap();
        }
    }
    f.sync_data().unwrap();
    let took = start.elapsed();
    drop(f);
    std::fs::remove_file(&path).unwrap();
    Run { episodes: 0, bytes: 256 << 20, took }
}

/// Mean time of a 4 KiB append plus fdatasync: the floor under one group commit.
fn fsync_latency(dir: &Path) -> Duration {
    let path = dir.join("fsync-test");
    let mut f = File::create(&path).unwrap();
    let block = vec![1u8; 4096];
    let n = 100;
    let start = Instant::now();
    for _ in 0..n {
        f.write_all(&block).unwrap();
        f.sync_data().unwrap();
    }
    let took = start.elapsed() / n;
    drop(f);
    std::fs::remove_file(&path).unwrap();
    took
}

fn main() {
    let base = std::env::var_os("BENCH_DIR").map_or_else(std::env::temp_dir, Into::into);
    let tmp = tempfile::tempdir_in(&base).unwrap();
    let root = tmp.path();
    println!("store in {}", root.display());

    let rooms: Vec<_> = (0..8192u64).map(|i| frame(&room(), (i % 16) as u32, i / 16)).collect();
    let bigs: Vec<_> = (0..256u64).map(|i| frame(&big(), (i % 4) as u32, i / 4)).collect();
    println!(
        "room episode: {} bytes; big episode: {:.2} MiB",
        rooms[0].0.len(),
        bigs[0].0.len() as f64 / MIB
    );

    println!("each line: median of {REPEATS} runs, and the range");
    report("disk: 256 x 1 MiB writes + 1 fdatasync", || disk(root, 256));
    report("disk: the same, fdatasync every 2 MiB", || disk(root, 2));
    println!("disk: 4 KiB write + fdatasync: {:.2} ms", fsync_latency(root).as_secs_f64() * 1e3);

    let mut n = 0;
    let mut run = |name: &str, opts: &StoreOptions, frames: &[(Vec<u8>, FrameMeta)], group: usize| {
        report(name, || {
            n += 1;
            let dir = root.join(format!("s{n}"));
            let r = ingest(&dir, opts.clone(), frames, group);
            std::fs::remove_dir_all(&dir).unwrap();
            r
        })
    };
    let every_sync = StoreOptions::new(room());
    let lazy = StoreOptions { manifest_interval: Duration::from_secs(1), ..StoreOptions::new(room()) };
    run("room, sync every 64, manifest every sync", &every_sync, &rooms, 64);
    run("room, sync every 64, manifest at most 1/s", &lazy, &rooms, 64);
    run("room, sync every episode, manifest 1/s", &lazy, &rooms[..1024], 1);
    let big_every = StoreOptions::new(big());
    let big_lazy = StoreOptions { manifest_interval: Duration::from_secs(1), ..StoreOptions::new(big()) };
    run("1 MiB, sync every 64, manifest every sync", &big_every, &bigs, 64);
    run("1 MiB, sync every 64, manifest at most 1/s", &big_lazy, &bigs, 64);
    run("1 MiB, sync every episode, manifest 1/s", &big_lazy, &bigs, 1);

    // Reopening scans and validates every record.
    let dir = root.join("reopen");
    ingest(&dir, every_sync.clone(), &rooms, 64);
    report("reopen of the room store (scan, crc, validate)", || {
        let start = Instant::now();
        let (store, _) = Store::open(&dir, every_sync.clone()).unwrap();
        let took = start.elapsed();
        Run { episodes: store.len(), bytes: rooms.iter().map(|(b, _)| b.len()).sum(), took }
    });

    report("disk again: 256 x 1 MiB writes + 1 fdatasync", || disk(root, 256));
    report("disk again: fdatasync every 2 MiB", || disk(root, 2));
}
