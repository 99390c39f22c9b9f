//! The dataset server as the pipeline uses it, over iceoryx2:
//! - durable ingest: `run_server` in a thread, two publishers (each its own `Transport`, as two
//!   actor processes) sending Room episodes (8 agents, expert1 and expert2) with 16 in flight
//!   each; timed from the first send to the last durable ack;
//! - batch serving: B = 16 and 32 from those episodes, in process (sample, read, pad, encode)
//!   and through the `batches` service to a `BatchClient` with prefetch (decode included);
//! - the disk's sequential write speed in the same run (256 MiB in 1 MiB writes, one
//!   fdatasync), the limit ingest is compared with.
//!
//! `cargo bench -p offcomm-dataset --bench serve`; `BENCH_DIR=/some/disk` picks the disk
//! (default: the system temporary directory), `BENCH_EPISODES` the ingest size (default 20000).

use std::collections::{BTreeMap, BTreeSet};
use std::fs::File;
use std::io::Write;
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU64};
use std::sync::Arc;
use std::time::{Duration, Instant};

use offcomm_dataset::batches::{
    serve_batches, BatchClient, BatchClientOptions, BatchService, Sampler, Served,
};
use offcomm_dataset::server::run_server;
use offcomm_dataset::store::Dataset;
use offcomm_envs::{make_source, run_episode};
use offcomm_settings::{topics, Config};
use offcomm_transport::Transport;
use offcomm_wire::{AckStatus, Acks, BatchRequest, Message, SourceWeights};

const MIB: f64 = (1 << 20) as f64;
const IN_FLIGHT: usize = 16;

fn disk(dir: &Path) -> f64 {
    let path = dir.join("disk-test");
    let chunk = vec![0x5au8; 1 << 20];
    let mut f = File::create(&path).unwrap();
    let start = Instant::now();
    for _ in 0..256 {
        f.write_all(&chunk).unwrap();
    }
    f.sync_data().unwrap();
    let took = start.elapsed();
    drop(f);
    std::fs::remove_file(&path).unwrap();
    256.0 / took.as_secs_f64()
}

fn median(mut xs: Vec<f64>) -> f64 {
    xs.sort_by(f64::total_cmp);
    xs[xs.len() / 2]
}

/// One actor's share: send with `IN_FLIGHT` unacknowledged at most, until every frame is acked.
fn publish(cfg: &Config, id: u32, frames: &[Vec<u8>]) {
    let transport = Transport::new(cfg.transport.clone());
    let mut acks = transport.subscriber(&topics::acks(id), topics::ack_opts(IN_FLIGHT)).unwrap();
    let mut out = transport.publisher(topics::EPISODES, topics::episode_opts(IN_FLIGHT)).unwrap();
    assert!(out.wait_for_subscriber(Duration::from_secs(30)).unwrap());
    let mut waiting: BTreeSet<u64> = BTreeSet::new();
    let mut next = 0;
    let mut done = 0;
    while done < frames.len() {
        while next < frames.len() && waiting.len() < IN_FLIGHT {
            out.send(&frames[next]).unwrap();
            waiting.insert(next as u64);
            next += 1;
        }
        acks.recv(Duration::from_secs(10), &mut |b| {
            for ack in Acks::decode(b).unwrap().entries().unwrap() {
                assert_eq!(ack.status, AckStatus::Stored);
                if waiting.remove(&ack.seq) {
                    done += 1;
                }
            }
        })
        .unwrap();
    }
}

fn main() {
    let base = std::env::var_os("BENCH_DIR").map_or_else(std::env::temp_dir, Into::into);
    let episodes: u64 = std::env::var("BENCH_EPISODES").ok().and_then(|s| s.parse().ok()).unwrap_or(20000);
    let tmp = tempfile::tempdir_in(&base).unwrap();
    let root = tmp.path();
    let toml = format!(
        "[env]\nname = \"room\"\nagents = 8\n\n[collect]\nepisodes = {episodes}\nsources = [\"expert1\", \"expert2\"]\n\n[actors]\ncount = 2\nin_flight = {IN_FLIGHT}\n"
    );
    std::fs::write(root.join("bench.toml"), toml).unwrap();
    let cfg = Config::load(&root.join("bench.toml"), &[], Some(&root.join("out"))).unwrap();
    println!("store in {}", cfg.dataset.dir.display());

    // Episode k of actor k % 2, as a collection would make them.
    let mut env = cfg.env.build().unwrap();
    let mut sources: Vec<_> = cfg.collect.sources.iter().map(|s| make_source(s, &cfg.env).unwrap()).collect();
    let mut frames: [Vec<Vec<u8>>; 2] = [Vec::new(), Vec::new()];
    for k in 0..episodes {
        let actor = (k % 2) as u32;
        let ep = run_episode(env.as_mut(), sources[(k % 2) as usize].as_mut(), k, actor, k / 2);
        frames[actor as usize].push(ep.encode());
    }
    let bytes: usize = frames.iter().flatten().map(Vec::len).sum();
    println!(
        "{episodes} Room episodes (8 agents), {:.1} KB on average",
        bytes as f64 / episodes as f64 / 1e3
    );

    let before = disk(root);
    println!("disk: 256 x 1 MiB writes + 1 fdatasync: {before:.0} MB/s");

    let stop = Arc::new(AtomicBool::new(false));
    let server = {
        let (cfg, stop) = (cfg.clone(), stop.clone());
        std::thread::spawn(move || run_server(&cfg, &stop).unwrap())
    };
    let start = Instant::now();
    std::thread::scope(|s| {
        for (id, f) in frames.iter().enumerate() {
            let cfg = &cfg;
            s.spawn(move || publish(cfg, id as u32, f));
        }
    });
    let took = start.elapsed().as_secs_f64();
    println!(
        "durable ingest through the server, 2 publishers x {IN_FLIGHT} in flight: {:.0} episodes/s, {:.0} MB/s ({took:.2} s)",
        episodes as f64 / took,
        bytes as f64 / MIB / took
    );
    stop.store(true, std::sync::atomic::Ordering::SeqCst);
    let summary = server.join().unwrap();
    assert_eq!(summary.status.episodes, episodes);

    let ds = Dataset::open(&cfg.dataset.dir).unwrap();
    let sampler = Sampler::new(ds, None, 1024);
    let weights = SourceWeights::Fixed(vec![("expert1".into(), 1.0), ("expert2".into(), 1.0)]);
    for b in [16u32, 32] {
        let runs: Vec<f64> = (0..5)
            .map(|r| {
                let n = 2000;
                let start = Instant::now();
                let mut bytes = 0;
                for index in 0..n {
                    let req = BatchRequest { batch_size: b, weights: weights.clone(), seed: r, index };
                    bytes += sampler.batch(&req).unwrap().encode().len();
                }
                std::hint::black_box(bytes);
                n as f64 / start.elapsed().as_secs_f64()
            })
            .collect();
        println!("batches in process, B = {b}: {:.0} batches/s (median of 5 x 2000)", median(runs));
    }

    let server_side = Transport::new(cfg.transport.clone());
    let mut service =
        BatchService::new(&cfg.dataset.dir, 1024, Served::Durable(Arc::new(AtomicU64::new(episodes))));
    let stop = Arc::new(AtomicBool::new(false));
    let server = {
        let stop = stop.clone();
        std::thread::spawn(move || serve_batches(&server_side, &mut service, &stop))
    };
    let learner = Transport::new(cfg.transport.as_peer());
    let mut sizes = BTreeMap::new();
    for b in [16u32, 32] {
        for prefetch in [1usize, 4] {
            let runs: Vec<f64> = (0..5)
                .map(|r| {
                    let opts = BatchClientOptions {
                        batch_size: b,
                        weights: weights.clone(),
                        seed: r,
                        first_index: 0,
                        prefetch,
                        timeout: Duration::from_secs(30),
                    };
                    let mut client = BatchClient::start(&learner, opts);
                    sizes.insert(b, client.next_batch().unwrap().encode().len()); // connected
                    let n = 2000;
                    let start = Instant::now();
                    for _ in 0..n {
                        std::hint::black_box(client.next_batch().unwrap());
                    }
                    n as f64 / start.elapsed().as_secs_f64()
                })
                .collect();
            println!(
                "batches over iceoryx2 to a BatchClient, B = {b}, prefetch {prefetch}: {:.0} batches/s ({:.0} KB a batch)",
                median(runs),
                sizes[&b] as f64 / 1e3
            );
        }
    }
    stop.store(true, std::sync::atomic::Ordering::SeqCst);
    server.join().unwrap();

    let after = disk(root);
    println!("disk again: {after:.0} MB/s");
}
