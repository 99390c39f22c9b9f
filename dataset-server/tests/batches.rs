//! Mixed-source batches: proportions, padding masks, determinism, refusals, and the service and
//! prefetching client over the real transport.

mod common;

use std::collections::HashMap;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use common::*;
use offcomm_dataset::batches::{
    apportion, serve_batches, BatchClient, BatchClientError, BatchClientOptions, BatchService, Sampler,
    Served,
};
use offcomm_dataset::store::Dataset;
use offcomm_transport::{Transport, TransportConfig};
use offcomm_wire::{Batch, BatchRequest, SourceWeights};

const SOURCES: [&str; 3] = ["expert1", "expert2", "medium"];

/// 300 : 100 : 50 episodes of the three sources.
fn sampler() -> (tempfile::TempDir, Sampler) {
    let (tmp, dir) = store_with(&episodes(&SOURCES, &[300, 100, 50]));
    (tmp, Sampler::new(Dataset::open(&dir).unwrap(), None, 256))
}

fn fixed(w: &[(&str, f64)]) -> SourceWeights {
    SourceWeights::Fixed(w.iter().map(|(s, x)| (s.to_string(), *x)).collect())
}

fn request(batch_size: u32, weights: SourceWeights, seed: u64, index: u64) -> BatchRequest {
    BatchRequest { batch_size, weights, seed, index }
}

/// Episodes per source over `batches` batches of `b`; each batch's count of each source is its
/// quota rounded down or up.
fn counts(s: &Sampler, b: u32, weights: SourceWeights, quotas: &[f64], batches: u64) -> Vec<u64> {
    let mut total = vec![0u64; s.sources().len()];
    for index in 0..batches {
        let chosen = s.choose(&request(b, weights.clone(), 9, index)).unwrap();
        assert_eq!(chosen.len(), b as usize);
        let mut per = vec![0u64; total.len()];
        for &i in &chosen {
            let src = s.dataset().meta(i).unwrap().source;
            per[s.sources().iter().position(|n| n == src).unwrap()] += 1;
        }
        for (k, (&got, &q)) in per.iter().zip(quotas).enumerate() {
            assert!(
                got == q.floor() as u64 || got == q.ceil() as u64,
                "batch {index}: source {k} got {got}, quota {q}"
            );
            total[k] += got;
        }
    }
    total
}

#[test]
fn source_proportions_follow_the_weights() {
    let (_tmp, s) = sampler();
    assert_eq!(s.sources(), SOURCES);
    // 1 : 1 : 1 with B = 32: quotas of 10.67 each, right on average.
    let third = 32.0 / 3.0;
    let got = counts(&s, 32, fixed(&[("expert1", 1.0), ("expert2", 1.0), ("medium", 1.0)]), &[third; 3], 300);
    for g in got {
        assert!((g as f64 / 9600.0 - 1.0 / 3.0).abs() < 0.01, "{g} of 9600");
    }
    // Proportional to the stored counts 300 : 100 : 50.
    let quotas = [32.0 * 300.0 / 450.0, 32.0 * 100.0 / 450.0, 32.0 * 50.0 / 450.0];
    let got = counts(&s, 32, SourceWeights::Proportional, &quotas, 300);
    for (g, q) in got.iter().zip(quotas) {
        assert!((*g as f64 / 300.0 - q).abs() < 0.05 * q, "{g} over 300 batches, quota {q}");
    }
    // A zero weight, or a source left out, never appears.
    let got =
        counts(&s, 16, fixed(&[("expert1", 0.0), ("medium", 3.0), ("expert2", 1.0)]), &[0.0, 4.0, 12.0], 50);
    assert_eq!(got, [0, 200, 600]);
}

#[test]
fn episodes_repeat_in_a_batch_only_when_a_source_has_too_few() {
    let (_tmp, s) = sampler();
    let unique = |chosen: &[usize]| {
        let mut c = chosen.to_vec();
        c.sort();
        c.dedup();
        c.len()
    };
    let chosen = s.choose(&request(200, SourceWeights::Proportional, 1, 0)).unwrap();
    assert_eq!(unique(&chosen), 200);
    // 100 of medium, which holds 50.
    let chosen = s.choose(&request(100, fixed(&[("medium", 1.0)]), 1, 0)).unwrap();
    assert!(unique(&chosen) <= 50);
    assert!(chosen.iter().all(|&i| s.dataset().meta(i).unwrap().source == "medium"));
}

#[test]
fn the_same_seed_and_index_give_the_same_batch() {
    let (tmp, s) = sampler();
    let w = fixed(&[("expert1", 1.0), ("expert2", 2.0), ("medium", 1.0)]);
    let a = s.batch(&request(16, w.clone(), 5, 7)).unwrap();
    assert_eq!(a, s.batch(&request(16, w.clone(), 5, 7)).unwrap());
    // ... from a dataset opened anew, too.
    let again = Sampler::new(Dataset::open(&tmp.path().join("store")).unwrap(), None, 256);
    assert_eq!(a.encode(), again.batch(&request(16, w.clone(), 5, 7)).unwrap().encode());
    assert_ne!(a.ids, s.batch(&request(16, w.clone(), 5, 8)).unwrap().ids);
    assert_ne!(a.ids, s.batch(&request(16, w, 6, 7)).unwrap().ids);
}

#[test]
fn batches_do_not_depend_on_the_order_episodes_arrived_in() {
    let eps = episodes(&SOURCES, &[30, 20, 10]);
    let (_a, in_order) = store_with(&eps);
    let mut shuffled = eps.clone();
    shuffled.reverse();
    shuffled.swap(3, 40);
    let (_b, reversed) = store_with(&shuffled);
    let (a, b) = (
        Sampler::new(Dataset::open(&in_order).unwrap(), None, 256),
        Sampler::new(Dataset::open(&reversed).unwrap(), None, 256),
    );
    for w in [SourceWeights::Proportional, fixed(&[("expert1", 1.0), ("medium", 3.0)])] {
        for index in 0..5 {
            let (x, y) = (
                a.batch(&request(16, w.clone(), 9, index)).unwrap(),
                b.batch(&request(16, w.clone(), 9, index)).unwrap(),
            );
            assert_eq!(x.encode(), y.encode(), "batch {index}");
        }
    }
}

#[test]
fn batches_are_padded_with_correct_masks() {
    let (_tmp, s) = sampler();
    let batch = s.batch(&request(24, SourceWeights::Proportional, 3, 0)).unwrap();
    let spec = spec();
    let (n, obs, na, comm) =
        (spec.n_agents as usize, spec.obs_dim as usize, spec.n_actions as usize, spec.comm_dim as usize);
    let t = batch.max_steps as usize;
    let ds = s.dataset();
    let by_key: HashMap<(u32, u64), usize> = (0..ds.len())
        .map(|i| {
            let m = ds.meta(i).unwrap();
            ((m.actor_id, m.seq), i)
        })
        .collect();
    let eps: Vec<_> = batch.ids.iter().map(|k| ds.episode(by_key[k]).unwrap()).collect();
    assert_eq!(t, eps.iter().map(|e| e.steps as usize).max().unwrap());
    assert!(eps.iter().any(|e| (e.steps as usize) < t), "some episode is padded");
    for (b, ep) in eps.iter().enumerate() {
        let steps = ep.steps as usize;
        assert_eq!(batch.sources[batch.source[b] as usize], ep.source);
        let filled = &batch.filled[b * t..(b + 1) * t];
        assert!(filled.iter().enumerate().all(|(k, &f)| f == (k < steps) as u8), "filled of {b}");
        let o = &batch.obs[b * (t + 1) * n * obs..(b + 1) * (t + 1) * n * obs];
        assert_eq!(&o[..ep.obs.len()], &ep.obs[..]);
        assert!(o[ep.obs.len()..].iter().all(|&x| x == 0.0));
        let m = &batch.messages[b * t * n * n * comm..(b + 1) * t * n * n * comm];
        assert_eq!(&m[..ep.messages.len()], &ep.messages[..]);
        assert!(m[ep.messages.len()..].iter().all(|&x| x == 0.0));
        let a = &batch.avail[b * (t + 1) * n * na..(b + 1) * (t + 1) * n * na];
        assert!(a[ep.avail.len()..].iter().all(|&x| x == 1), "padded avail rows are ones");
        assert_eq!(&batch.reward[b * t..b * t + steps], &ep.reward[..]);
        assert_eq!(&batch.terminated[b * t..b * t + steps], &ep.terminated[..]);
    }
    assert_eq!(Batch::decode(&batch.encode()).unwrap(), batch);
}

#[test]
fn bad_requests_are_refused_with_their_reason() {
    let (_tmp, s) = sampler();
    let check = |req: BatchRequest, reason: &str| {
        let err = s.batch(&req).unwrap_err();
        assert_eq!(err.reason(), reason, "{req:?}: {err}");
    };
    check(request(0, SourceWeights::Proportional, 0, 0), "zero batch size");
    check(request(257, SourceWeights::Proportional, 0, 0), "batch too large");
    check(request(8, fixed(&[("nobody", 1.0)]), 0, 0), "unknown source");
    check(request(8, fixed(&[("expert1", 0.0), ("medium", 0.0)]), 0, 0), "zero weights");
    check(request(8, fixed(&[]), 0, 0), "zero weights");
    check(request(8, fixed(&[("expert1", -1.0)]), 0, 0), "bad weight");
    check(request(8, fixed(&[("expert1", f64::NAN)]), 0, 0), "bad weight");
    check(request(8, fixed(&[("medium", 1.0), ("medium", 1.0)]), 0, 0), "bad weight");
}

#[test]
fn apportion_rounds_each_quota_down_or_up() {
    let check = |b: usize, w: &[f64], u: f64, expected: &[usize]| {
        assert_eq!(apportion(b, w, u), expected, "b {b}, weights {w:?}, u {u}");
    };
    check(32, &[1.0, 1.0, 1.0], 0.0, &[11, 11, 10]);
    check(32, &[1.0, 1.0, 1.0], 0.5, &[11, 10, 11]);
    check(32, &[1.0, 1.0, 1.0], 0.99, &[10, 11, 11]);
    check(10, &[1.0, 0.0, 1.0], 0.3, &[5, 0, 5]);
    check(1, &[3.0, 1.0], 0.2, &[1, 0]);
    check(1, &[3.0, 1.0], 0.8, &[0, 1]);
    check(7, &[0.1, 0.2, 0.3, 0.4], 0.0, &[1, 2, 2, 2]);
}

#[test]
fn only_the_durable_episodes_are_served() {
    let (_tmp, dir) = store_with(&episodes(&SOURCES, &[30, 30, 30]));
    let s = Sampler::new(Dataset::open(&dir).unwrap(), Some(40), 64);
    assert_eq!(s.len(), 40);
    for index in 0..50 {
        let chosen = s.choose(&request(32, SourceWeights::Proportional, 0, index)).unwrap();
        assert!(chosen.iter().all(|&i| i < 40));
    }
}

fn transport() -> Transport {
    let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos();
    let namespace = format!("offcomm-test-batches-{}-{nanos}", std::process::id());
    Transport::new(TransportConfig { namespace, ..TransportConfig::default() })
}

fn wait_until(limit: Duration, what: &str, mut cond: impl FnMut() -> bool) {
    let deadline = Instant::now() + limit;
    while !cond() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(10));
    }
}

#[test]
fn the_client_prefetches_a_bounded_number_of_batches_over_the_transport() {
    let (_tmp, dir) = store_with(&episodes(&SOURCES, &[40, 40, 20]));
    let server_side = transport();
    // The learner is its own process: a second `Transport` plays it.
    let client_side = Transport::new(server_side.config().clone());
    let durable = Arc::new(AtomicU64::new(100));
    let mut service = BatchService::new(&dir, 64, Served::Durable(durable));
    let stats = service.stats();
    let stop = Arc::new(AtomicBool::new(false));
    let server = {
        let stop = stop.clone();
        std::thread::spawn(move || serve_batches(&server_side, &mut service, &stop))
    };

    let weights = fixed(&[("expert1", 1.0), ("expert2", 1.0), ("medium", 1.0)]);
    let opts = BatchClientOptions {
        batch_size: 12,
        weights: weights.clone(),
        seed: 4,
        first_index: 10,
        prefetch: 2,
        timeout: Duration::from_secs(20),
    };
    let mut client = BatchClient::start(&client_side, opts);
    // Nobody takes batches: the thread stops asking once two wait and a third is in hand.
    wait_until(Duration::from_secs(20), "the prefetched batches", || stats.lock().unwrap().served >= 3);
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(stats.lock().unwrap().served, 3, "the server was asked for more than the bound");
    assert_eq!(client.ready(), 2);

    let local = Sampler::new(Dataset::open(&dir).unwrap(), None, 64);
    for index in 10..16 {
        let got = client.next_batch().unwrap();
        assert_eq!(got, local.batch(&request(12, weights.clone(), 4, index)).unwrap(), "batch {index}");
    }
    drop(client);

    // A refusal reaches the learner with its reason, and is counted; the server goes on.
    let opts = BatchClientOptions {
        batch_size: 8,
        weights: fixed(&[("nobody", 1.0)]),
        seed: 0,
        first_index: 0,
        prefetch: 1,
        timeout: Duration::from_secs(20),
    };
    let mut bad = BatchClient::start(&client_side, opts);
    match bad.next_batch() {
        Err(BatchClientError::Refused(e)) => assert_eq!(e.reason, "unknown source", "{}", e.message),
        other => panic!("expected a refusal, got {other:?}"),
    }
    assert!(matches!(bad.next_batch(), Err(BatchClientError::Stopped)));
    drop(bad);
    assert_eq!(stats.lock().unwrap().refused.get("unknown source"), Some(&1));

    let mut ok = BatchClient::start(
        &client_side,
        BatchClientOptions {
            batch_size: 4,
            weights: SourceWeights::Proportional,
            seed: 0,
            first_index: 0,
            prefetch: 1,
            timeout: Duration::from_secs(20),
        },
    );
    assert_eq!(ok.next_batch().unwrap().batch_size, 4);
    drop(ok);
    stop.store(true, Ordering::SeqCst);
    server.join().unwrap();
}

/// A batch service that cannot open its port at first (here: every server slot of the topic is
/// taken, as by servers killed a moment ago whose ports are not cleaned up yet) keeps trying,
/// and answers once a slot is free, instead of ending while the process runs on.
#[test]
fn the_service_opens_its_port_once_it_can() {
    let (_tmp, dir) = store_with(&episodes(&SOURCES, &[20, 20, 20]));
    let server_side = transport();
    let client_side = Transport::new(server_side.config().clone());
    let topic = offcomm_settings::topics::BATCHES;
    let mut taken = Vec::new();
    while let Ok(port) = server_side.server(topic, 64) {
        taken.push(port);
        assert!(taken.len() < 64, "the transport has no limit on servers to fill");
    }
    let mut service = BatchService::new(&dir, 64, Served::All);
    let stats = service.stats();
    let stop = Arc::new(AtomicBool::new(false));
    let server = {
        let stop = stop.clone();
        std::thread::spawn(move || serve_batches(&server_side, &mut service, &stop))
    };
    std::thread::sleep(Duration::from_millis(500));
    assert!(!server.is_finished(), "the service gave up on its port");
    drop(taken);
    let opts = BatchClientOptions {
        batch_size: 4,
        weights: fixed(&[("expert1", 1.0), ("expert2", 1.0), ("medium", 1.0)]),
        seed: 1,
        first_index: 0,
        prefetch: 1,
        timeout: Duration::from_secs(20),
    };
    let mut client = BatchClient::start(&client_side, opts);
    assert_eq!(client.next_batch().unwrap().batch_size, 4);
    assert!(stats.lock().unwrap().served >= 1);
    drop(client); // before the service stops, so that no prefetch waits for its timeout
    stop.store(true, Ordering::SeqCst);
    server.join().unwrap();
}
