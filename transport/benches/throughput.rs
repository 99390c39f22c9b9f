//! Throughput of one `Queue` topic: N publisher threads (each opens its own endpoint) to one
//! subscriber thread, for 1 KiB and 1 MiB frames, over iceoryx2 and over zenoh
//! (tcp/127.0.0.1, two sessions), with this machine's memcpy bandwidth as the yardstick.
//! Publishers write every byte of each frame (`fill`); the subscriber copies every byte out
//! (as decoding an episode will). Prints a markdown table.
//!
//! `cargo bench -p offcomm-transport`; `OFFCOMM_BENCH_SECS` sets the seconds per case
//! (default 2).

use std::hint::black_box;
use std::net::TcpListener;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc, Barrier};
use std::thread;
use std::time::{Duration, Instant};

use offcomm_transport::{Delivery, TopicOpts, Transport, TransportConfig, TransportKind};

const KIB: usize = 1 << 10;
const MIB: usize = 1 << 20;
const DEPTH: usize = 16;
const WAIT: Duration = Duration::from_secs(20);

struct Row {
    what: String,
    publishers: String,
    frame: String,
    frames_per_s: f64,
    bytes_per_s: f64,
}

fn transports(kind: TransportKind, case: usize) -> (Transport, Transport) {
    let ns = format!("bench{}x{case}", std::process::id());
    let port = TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
    let ep = vec![format!("tcp/127.0.0.1:{port}")];
    let cfg = |listen: Vec<String>, connect: Vec<String>| TransportConfig {
        kind,
        namespace: ns.clone(),
        listen,
        connect,
        ..TransportConfig::default()
    };
    (Transport::new(cfg(ep.clone(), vec![])), Transport::new(cfg(vec![], ep)))
}

/// Runs one case for `secs`; returns (frames per second, bytes per second) at the subscriber.
fn run(kind: TransportKind, publishers: usize, frame: usize, secs: f64, case: usize) -> (f64, f64) {
    let (sub_side, pub_side) = transports(kind, case);
    let opts = TopicOpts { delivery: Delivery::Queue { depth: DEPTH }, initial_max_len: frame };
    let (ready_tx, ready_rx) = mpsc::channel::<()>();
    let (total_tx, total_rx) = mpsc::channel::<u64>();
    let start = Arc::new(Barrier::new(publishers + 2));
    let stop = Arc::new(AtomicBool::new(false));

    let receiver = {
        let start = Arc::clone(&start);
        thread::spawn(move || {
            let mut sub = sub_side.subscriber("bench", opts).unwrap();
            ready_tx.send(()).unwrap();
            let mut out = vec![0u8; frame];
            let (mut frames, mut bytes, mut check) = (0u64, 0u64, 0u64);
            start.wait();
            let t0 = Instant::now();
            let (mut total, mut last) = (None, t0);
            while total != Some(frames) {
                if total.is_none() {
                    total = total_rx.try_recv().ok();
                }
                let got = sub
                    .recv(Duration::from_millis(50), &mut |f| {
                        out[..f.len()].copy_from_slice(f);
                        check = check.wrapping_add(out[f.len() - 1] as u64);
                        bytes += f.len() as u64;
                    })
                    .unwrap();
                if got {
                    frames += 1;
                    last = Instant::now();
                } else {
                    assert!(last.elapsed() < WAIT, "{kind:?}: frames stopped coming after {frames}");
                }
            }
            let dt = (last - t0).as_secs_f64();
            black_box(check);
            (frames as f64 / dt, bytes as f64 / dt)
        })
    };
    ready_rx.recv_timeout(WAIT).unwrap();

    let finish = Arc::new(Barrier::new(publishers + 1));
    let (sent_tx, sent_rx) = mpsc::channel::<u64>();
    let senders: Vec<_> = (0..publishers)
        .map(|p| {
            let (pub_side, start, stop) = (pub_side.clone(), Arc::clone(&start), Arc::clone(&stop));
            let (finish, sent_tx) = (Arc::clone(&finish), sent_tx.clone());
            thread::spawn(move || {
                let mut publisher = pub_side.publisher("bench", opts).unwrap();
                assert!(publisher.wait_for_subscriber(WAIT).unwrap(), "{kind:?}: no subscriber");
                start.wait();
                let mut sent = 0u64;
                while !stop.load(Ordering::Relaxed) {
                    let byte = (sent as u8).wrapping_add(p as u8);
                    publisher.send_with(frame, &mut |out| out.fill(byte)).unwrap();
                    sent += 1;
                }
                sent_tx.send(sent).unwrap();
                // the publisher stays open until the subscriber has everything
                finish.wait();
            })
        })
        .collect();
    start.wait();
    thread::sleep(Duration::from_secs_f64(secs));
    stop.store(true, Ordering::Relaxed);
    let total: u64 = (0..publishers).map(|_| sent_rx.recv_timeout(WAIT).unwrap()).sum();
    total_tx.send(total).unwrap();
    let rate = receiver.join().unwrap();
    finish.wait();
    senders.into_iter().for_each(|s| s.join().unwrap());
    drop(pub_side);
    rate
}

/// memcpy of 1 MiB buffers: the same pair again and again (cache-hot), and a pool of 1 MiB
/// buffers larger than the caches (as frames in a shared-memory pool are).
fn memcpy(secs: f64) -> [(String, f64); 2] {
    let measure = |pool: usize| {
        let src: Vec<Vec<u8>> = (0..pool).map(|i| vec![i as u8; MIB]).collect();
        let mut dst: Vec<Vec<u8>> = (0..pool).map(|_| vec![0u8; MIB]).collect();
        let (mut n, t0) = (0usize, Instant::now());
        while t0.elapsed().as_secs_f64() < secs {
            for (d, s) in dst.iter_mut().zip(&src) {
                d.copy_from_slice(s);
                black_box(&d[MIB - 1]);
                n += 1;
            }
        }
        (n * MIB) as f64 / t0.elapsed().as_secs_f64()
    };
    [
        ("memcpy, one 1 MiB buffer (cache-hot)".to_owned(), measure(1)),
        ("memcpy, 1 MiB buffers over 256 MiB".to_owned(), measure(256)),
    ]
}

fn main() {
    // `cargo bench` passes `--bench`; this harness takes no other arguments
    let secs: f64 = std::env::var("OFFCOMM_BENCH_SECS").ok().and_then(|s| s.parse().ok()).unwrap_or(2.0);
    let mut rows = Vec::new();
    let mut case = 0;
    for frame in [KIB, MIB] {
        for kind in [TransportKind::Iceoryx2, TransportKind::Zenoh] {
            for publishers in [1, 2] {
                case += 1;
                let (frames_per_s, bytes_per_s) = run(kind, publishers, frame, secs, case);
                rows.push(Row {
                    what: format!("{kind:?}").to_lowercase(),
                    publishers: publishers.to_string(),
                    frame: if frame == KIB { "1 KiB".into() } else { "1 MiB".into() },
                    frames_per_s,
                    bytes_per_s,
                });
            }
        }
    }
    for (what, bytes_per_s) in memcpy(secs) {
        rows.push(Row {
            what,
            publishers: "-".into(),
            frame: "1 MiB".into(),
            frames_per_s: bytes_per_s / MIB as f64,
            bytes_per_s,
        });
    }

    let cores = thread::available_parallelism().map(|n| n.get()).unwrap_or(0);
    println!("\n{secs} s per case, {cores} cores, queue depth {DEPTH}; MB = 10^6 bytes\n");
    println!("| transport | publishers | frame | frames/s | MB/s |");
    println!("|---|---:|---:|---:|---:|");
    for r in rows {
        println!(
            "| {} | {} | {} | {:.0} | {:.0} |",
            r.what,
            r.publishers,
            r.frame,
            r.frames_per_s,
            r.bytes_per_s / 1e6
        );
    }
}
