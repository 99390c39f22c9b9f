//! Episodes from actors to the dataset server, delivered and validated: episodes per second
//! and MB/s for small (1 KiB) and large (1 MiB) episodes, over iceoryx2 and zenoh side by side,
//! with this machine's memcpy bandwidth measured in the same run as the limit.
//!
//! Each publisher thread plays an actor: it holds an encoded episode and copies it into the
//! transport (`send`), as `offcomm-actors` does. The subscriber plays the server: on each frame
//! it runs `Episode::check_frame` (the server's in-place validation: header, every length,
//! every float finite, every action available) or `Episode::decode` (a full copy out into an
//! `Episode`). Storage is left out (`cargo bench -p offcomm-dataset` measures it).
//!
//! `cargo bench --bench pipeline`; `OFFCOMM_BENCH_SECS` sets seconds per case (default 2).

use std::hint::black_box;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc, Barrier};
use std::thread;
use std::time::{Duration, Instant};

use offcomm_transport::{Delivery, TopicOpts, Transport, TransportConfig, TransportKind};
use offcomm_wire::{EnvSpec, Episode, EpisodeBuilder, Step};

const DEPTH: usize = 16;
const WAIT: Duration = Duration::from_secs(30);

/// A valid episode of about `bytes` encoded bytes (2 agents, 10 steps, wide observations).
fn episode(bytes: usize) -> Episode {
    let make = |obs_dim: u32| {
        let spec = EnvSpec {
            name: "bench".into(),
            n_agents: 2,
            obs_dim,
            state_dim: 8,
            n_actions: 5,
            comm_dim: 3,
            episode_limit: 10,
        };
        let mut b = EpisodeBuilder::new(spec, "expert1", 0, 0, 0);
        let obs: Vec<f32> = (0..2 * obs_dim).map(|i| i as f32 * 0.5).collect();
        let avail = [1u8; 10];
        b.observe(&obs, &[0.25; 8], &avail);
        for t in 0..10 {
            b.step(Step { actions: &[1, 2], messages: &[0.5; 12], reward: 1.0, terminated: t == 9 });
            b.observe(&obs, &[0.25; 8], &avail);
        }
        b.finish().unwrap()
    };
    let base = make(1).encoded_len();
    // Each extra observation column adds 11 rows x 2 agents x 4 bytes.
    let obs_dim = 1 + bytes.saturating_sub(base) / (11 * 2 * 4);
    make(obs_dim as u32)
}

#[derive(Clone, Copy, Debug)]
enum Check {
    /// `Episode::check_frame`: what the dataset server does before storing the bytes.
    InPlace,
    /// `Episode::decode`: copy every array out into an `Episode`.
    Decode,
}

fn transports(kind: TransportKind, case: usize) -> (Transport, Transport) {
    let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let ep = vec![format!("tcp/127.0.0.1:{port}")];
    let cfg = TransportConfig {
        kind,
        namespace: format!("pipebench{}x{case}", std::process::id()),
        listen: ep.clone(),
        connect: ep,
        ..TransportConfig::default()
    };
    (Transport::new(cfg.clone()), Transport::new(cfg.as_peer()))
}

/// Episodes per second and bytes per second validated at the subscriber.
fn run(kind: TransportKind, actors: usize, ep: &Episode, check: Check, secs: f64, case: usize) -> (f64, f64) {
    let frame = Arc::new(ep.encode());
    let (server_side, actor_side) = transports(kind, case);
    let opts = TopicOpts { delivery: Delivery::Queue { depth: DEPTH }, initial_max_len: frame.len() };
    let start = Arc::new(Barrier::new(actors + 2));
    let stop = Arc::new(AtomicBool::new(false));
    let (ready_tx, ready_rx) = mpsc::channel();
    let (total_tx, total_rx) = mpsc::channel::<u64>();
    let server = {
        let start = start.clone();
        thread::spawn(move || {
            let mut sub = server_side.subscriber("episodes", opts).unwrap();
            ready_tx.send(()).unwrap();
            start.wait();
            let (t0, mut last) = (Instant::now(), Instant::now());
            let (mut n, mut bytes, mut total) = (0u64, 0u64, None);
            while total != Some(n) {
                total = total.or_else(|| total_rx.try_recv().ok());
                let got = sub
                    .recv(Duration::from_millis(50), &mut |f| {
                        match check {
                            Check::InPlace => black_box(Episode::check_frame(f).unwrap().steps),
                            Check::Decode => black_box(Episode::decode(f).unwrap().steps),
                        };
                        bytes += f.len() as u64;
                    })
                    .unwrap();
                if got {
                    n += 1;
                    last = Instant::now();
                } else {
                    assert!(last.elapsed() < WAIT, "{kind:?}: episodes stopped after {n}");
                }
            }
            let dt = (last - t0).as_secs_f64();
            (n as f64 / dt, bytes as f64 / dt)
        })
    };
    ready_rx.recv_timeout(WAIT).unwrap();
    let done = Arc::new(Barrier::new(actors + 1));
    let (sent_tx, sent_rx) = mpsc::channel::<u64>();
    let senders: Vec<_> = (0..actors)
        .map(|_| {
            let (side, start, stop, done) = (actor_side.clone(), start.clone(), stop.clone(), done.clone());
            let (frame, sent_tx) = (frame.clone(), sent_tx.clone());
            thread::spawn(move || {
                let mut publisher = side.publisher("episodes", opts).unwrap();
                assert!(publisher.wait_for_subscriber(WAIT).unwrap(), "{kind:?}: no server");
                start.wait();
                let mut sent = 0u64;
                while !stop.load(Ordering::Relaxed) {
                    publisher.send(&frame).unwrap();
                    sent += 1;
                }
                sent_tx.send(sent).unwrap();
                done.wait(); // keep the publisher open until the server has everything
            })
        })
        .collect();
    start.wait();
    thread::sleep(Duration::from_secs_f64(secs));
    stop.store(true, Ordering::Relaxed);
    let total: u64 = (0..actors).map(|_| sent_rx.recv_timeout(WAIT).unwrap()).sum();
    total_tx.send(total).unwrap();
    let rate = server.join().unwrap();
    done.wait();
    senders.into_iter().for_each(|s| s.join().unwrap());
    rate
}

/// memcpy bandwidth over a pool of 1 MiB buffers larger than the caches.
fn memcpy(secs: f64) -> f64 {
    const MIB: usize = 1 << 20;
    let src: Vec<Vec<u8>> = (0..64).map(|i| vec![i as u8; MIB]).collect();
    let mut dst: Vec<Vec<u8>> = (0..64).map(|_| vec![0u8; MIB]).collect();
    let (mut n, t0) = (0usize, Instant::now());
    while t0.elapsed().as_secs_f64() < secs {
        for (d, s) in dst.iter_mut().zip(&src) {
            d.copy_from_slice(s);
            black_box(&d[MIB - 1]);
            n += 1;
        }
    }
    (n * MIB) as f64 / t0.elapsed().as_secs_f64()
}

fn main() {
    let secs: f64 = std::env::var("OFFCOMM_BENCH_SECS").ok().and_then(|s| s.parse().ok()).unwrap_or(2.0);
    let gb = |b: f64| b / 1e9;
    println!("memcpy, 64 x 1 MiB buffers: {:.2} GB/s\n", gb(memcpy(secs)));
    println!("| transport | episode | actors | check | episodes/s | GB/s |");
    println!("|---|---|---|---|---|---|");
    let mut case = 0;
    for (label, bytes) in [("1 KiB", 1 << 10), ("1 MiB", 1 << 20)] {
        let ep = episode(bytes);
        for kind in [TransportKind::Iceoryx2, TransportKind::Zenoh] {
            for actors in [1, 2] {
                for check in [Check::InPlace, Check::Decode] {
                    case += 1;
                    let (eps, bps) = run(kind, actors, &ep, check, secs, case);
                    println!(
                        "| {kind:?} | {label} ({} B) | {actors} | {check:?} | {eps:.0} | {:.2} |",
                        ep.encoded_len(),
                        gb(bps)
                    );
                }
            }
        }
    }
}
