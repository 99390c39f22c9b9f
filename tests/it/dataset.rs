//! The dataset server as a process: SIGKILLed again and again during a collection, fed crafted
//! bad frames and bad batch requests over the real transport, and the dataset commands
//! (`verify`'s exit code, a torn tail cut at restart, `mix`, `mask`, `export`) through the CLI.

use std::collections::BTreeSet;
use std::path::Path;
use std::time::{Duration, Instant};

use offcomm_dataset::store::Dataset;
use offcomm_envs::{make_source, run_episode, Env};
use offcomm_settings::{topics, Config};
use offcomm_transport::{Client, Transport};
use offcomm_wire::{
    peek_kind, AckStatus, Acks, Batch, BatchError, BatchRequest, Kind, Message, ServerStatus, SourceWeights,
    StatusRequest,
};

use crate::support::*;

const LIMIT: Duration = Duration::from_secs(120);

fn room(episodes: u64, extra: &str) -> String {
    format!(
        "[env]\nname = \"room\"\nagents = 4\n\n[collect]\nepisodes = {episodes}\nsources = [\"expert1\", \"expert2\"]\nseed = 5\n\n{extra}"
    )
}

/// The resolved config of a run, as its processes see it (same namespace).
fn config(run: &Run) -> Config {
    Config::load(&run.config, &[], Some(&run.out())).unwrap()
}

fn query(status: &mut dyn Client) -> Option<ServerStatus> {
    let reply = status.request(&StatusRequest {}.encode(), Duration::from_millis(500)).ok()?;
    ServerStatus::decode(&reply).ok()
}

fn cmdline(pid: u32) -> String {
    std::fs::read(format!("/proc/{pid}/cmdline"))
        .map(|b| String::from_utf8_lossy(&b).replace('\0', " "))
        .unwrap_or_default()
}

fn server_pid(run: &Run) -> Option<u32> {
    processes_mentioning(run.dir.path()).into_iter().find(|&pid| cmdline(pid).contains(" server "))
}

/// `offcomm dataset ARGS...`, bounded.
fn dataset_cmd(args: &[&str]) -> std::process::Output {
    let child = std::process::Command::new(BIN)
        .arg("dataset")
        .args(args)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    wait_output(child, LIMIT)
}

/// The dataset holds episodes 0..n once each, with no repeated record, and verifies clean.
fn check_complete(dir: &Path, n: u64) {
    let ds = Dataset::open(dir).unwrap();
    assert_eq!(ds.duplicates(), 0, "repeated records in the segments");
    assert!(ds.damaged().is_empty(), "damage: {:?}", ds.damaged());
    let seqs: BTreeSet<u64> = (0..ds.len()).map(|i| ds.meta(i).unwrap().seq).collect();
    assert_eq!(ds.len() as u64, n, "episode count");
    assert_eq!(seqs, (0..n).collect::<BTreeSet<_>>(), "every episode exactly once");
    let verify = dataset_cmd(&["verify", dir.to_str().unwrap()]);
    assert_success(&verify);
    assert!(String::from_utf8_lossy(&verify.stdout).contains(": ok:"), "{verify:?}");
}

/// xorshift64: random moments that a failure can name (the seed is printed).
struct Rand(u64);
impl Rand {
    fn below(&mut self, n: u64) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0 % n
    }
}

#[test]
fn the_server_killed_at_random_moments_loses_no_acknowledged_episode() {
    const KILLS: u32 = 6;
    let n = 2500;
    let run = Run::new(&room(
        n,
        "[actors]\ncount = 2\nin_flight = 1\nresend_ms = 200\n\n[dataset]\nmax_restarts = 10\n",
    ));
    let cfg = config(&run);
    let transport = Transport::new(cfg.transport.as_peer());
    let seed =
        std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_nanos() as u64 | 1;
    let mut rand = Rand(seed);
    let child = run.spawn("collect", &[]);
    let deadline = Instant::now() + LIMIT;
    // Episodes the server had acknowledged (its status counts durable episodes only) when it
    // was last seen: no later status, of this server or the next, may show fewer.
    let mut acked = 0u64;
    let look = |status: &mut dyn Client, acked: &mut u64| -> Option<u64> {
        assert!(Instant::now() < deadline, "seed {seed}: stuck at {acked} episodes");
        let s = query(status)?;
        assert!(s.episodes >= *acked, "seed {seed}: {acked} were acknowledged, now {}", s.episodes);
        *acked = s.episodes;
        Some(s.episodes)
    };
    let mut killed = None;
    for kill_no in 1..=KILLS {
        // A new server process: the launcher has cleaned up after the last one, so a client
        // opened now cannot be bound to the dead one.
        wait_until(LIMIT, "a new dataset server", || server_pid(&run).is_some_and(|p| Some(p) != killed));
        let mut status = transport.client(topics::STATUS, 1 << 20).unwrap();
        // It stores again: it is ready.
        let before = acked;
        while look(status.as_mut(), &mut acked).is_none_or(|e| e <= before) {}
        // A random moment: after a random number of further episodes, at most a share of
        // those left, so that every kill comes before the end however many episodes each
        // restart lets through (more when the machine is loaded).
        let share = (n - acked) / (2 * u64::from(KILLS - kill_no + 1));
        let at = acked + rand.below(share.clamp(1, 300));
        while look(status.as_mut(), &mut acked).is_none_or(|e| e < at) {
            std::thread::sleep(Duration::from_millis(2));
        }
        assert!(
            acked < n,
            "seed {seed}: the collection ended after {} kills; collect more episodes",
            kill_no - 1
        );
        let pid = server_pid(&run).expect("the dataset server is running");
        eprintln!("seed {seed}: kill {kill_no} of the server (pid {pid}) with {acked} episodes acknowledged");
        kill(pid, 9);
        killed = Some(pid);
    }
    let out = wait_output(child, LIMIT);
    assert_success(&out);
    let log = String::from_utf8_lossy(&out.stderr);
    assert_eq!(
        log.matches("dataset server died (killed by signal 9").count(),
        KILLS as usize,
        "seed {seed}: launcher log:\n{log}"
    );
    check_complete(&run.dataset(), n);
    drop(transport); // this test's own node, so only the run's would be left
    assert_no_leftovers(run.dir.path());
}

/// Good and crafted episodes of the run's environment, as actor 7 would send them.
struct Frames {
    env: Box<dyn Env>,
    source: Box<dyn offcomm_envs::Source>,
}

impl Frames {
    fn new(cfg: &Config) -> Frames {
        Frames { env: cfg.env.build().unwrap(), source: make_source("expert1", &cfg.env).unwrap() }
    }
    fn episode(&mut self, seq: u64) -> offcomm_wire::Episode {
        run_episode(self.env.as_mut(), self.source.as_mut(), 100 + seq, 7, seq)
    }
}

#[test]
fn bad_frames_and_bad_requests_are_counted_and_never_stop_the_server() {
    let run = Run::new(&room(
        100,
        "[actors]\ncount = 1\n\n[dataset]\nmax_episode_bytes = 100000\nmax_batch_size = 64\n",
    ));
    let cfg = config(&run);
    let mut server = run.spawn("server", &[]);
    let transport = Transport::new(cfg.transport.as_peer());
    let mut status = transport.client(topics::STATUS, 1 << 20).unwrap();
    wait_until(LIMIT, "the server's status", || query(status.as_mut()).is_some());
    let mut acks = transport.subscriber(&topics::acks(7), topics::ack_opts(cfg.actors.in_flight)).unwrap();
    let mut episodes =
        transport.publisher(topics::EPISODES, topics::episode_opts(cfg.actors.in_flight)).unwrap();
    assert!(episodes.wait_for_subscriber(LIMIT).unwrap());

    let mut frames = Frames::new(&cfg);
    let mut other_spec = frames.episode(100);
    other_spec.spec.name = "room-other".into();
    let mut bad_shape = frames.episode(101);
    bad_shape.obs.push(0.5);
    let mut nan = frames.episode(102);
    nan.obs[3] = f32::NAN;
    let mut unknown = frames.episode(103);
    unknown.source = "expert9".into();
    let crafted: Vec<(Vec<u8>, &str)> = vec![
        (other_spec.encode(), "spec mismatch"),
        (bad_shape.encode(), "bad shape"),
        (nan.encode(), "non-finite value"),
        (unknown.encode(), "unknown source"),
        (vec![0x4f; 150_000], "oversized"),
        ((0..64u8).map(|b| b.wrapping_mul(37)).collect(), "not an episode"),
        (b"OCM".to_vec(), "truncated"),
    ];
    // Bad frames between good ones.
    for (seq, (bad, _)) in crafted.iter().enumerate() {
        episodes.send(&frames.episode(seq as u64).encode()).unwrap();
        episodes.send(bad).unwrap();
    }
    let good = crafted.len() as u64;
    let mut stored = BTreeSet::new();
    let mut refused = Vec::new();
    let deadline = Instant::now() + LIMIT;
    while stored.len() < good as usize || refused.len() < 2 {
        assert!(Instant::now() < deadline, "acks so far: {stored:?}, {refused:?}");
        acks.recv(Duration::from_millis(100), &mut |b| {
            for ack in Acks::decode(b).unwrap().entries().unwrap() {
                match ack.status {
                    AckStatus::Stored => {
                        stored.insert(ack.seq);
                    }
                    AckStatus::Rejected(why) => refused.push((ack.seq, why)),
                    other => panic!("unexpected ack {other:?}"),
                }
            }
        })
        .unwrap();
    }
    assert_eq!(stored, (0..good).collect());
    refused.sort();
    assert!(refused[0].0 == 100 && refused[0].1.starts_with("spec mismatch"), "{refused:?}");
    assert!(refused[1].0 == 103 && refused[1].1.starts_with("unknown source"), "{refused:?}");

    // A refused frame has no ack to wait for: wait for the count.
    let mut s = query(status.as_mut()).unwrap();
    let deadline = Instant::now() + LIMIT;
    while s.rejected.iter().map(|(_, n)| n).sum::<u64>() < crafted.len() as u64 && Instant::now() < deadline {
        s = query(status.as_mut()).unwrap();
    }
    assert_eq!(s.episodes, good);
    let mut expected: Vec<(String, u64)> = crafted.iter().map(|(_, why)| (why.to_string(), 1)).collect();
    expected.sort();
    assert_eq!(s.rejected, expected);

    // Batch requests: refused with a reason and counted, then a good one served.
    let mut batches = transport.client(topics::BATCHES, topics::BATCH_MAX_LEN).unwrap();
    let mut ask = |batch_size: u32, weights: SourceWeights| -> Vec<u8> {
        let req = BatchRequest { batch_size, weights, seed: 1, index: 0 };
        batches.request(&req.encode(), LIMIT).unwrap()
    };
    let mut raw = transport.client(topics::BATCHES, topics::BATCH_MAX_LEN).unwrap();
    let fixed =
        |w: &[(&str, f64)]| SourceWeights::Fixed(w.iter().map(|(s, x)| (s.to_string(), *x)).collect());
    for (reply, reason) in [
        (ask(0, SourceWeights::Proportional), "zero batch size"),
        (ask(65, SourceWeights::Proportional), "batch too large"),
        (ask(4, fixed(&[("expert2", 1.0)])), "unknown source"),
        (ask(4, fixed(&[("expert1", 0.0)])), "zero weights"),
    ] {
        assert_eq!(peek_kind(&reply).unwrap(), Kind::BatchError);
        assert_eq!(BatchError::decode(&reply).unwrap().reason, reason);
    }
    let garbage = raw.request(b"not a request", LIMIT).unwrap();
    assert_eq!(BatchError::decode(&garbage).unwrap().reason, "bad request");
    let batch = Batch::decode(&ask(16, fixed(&[("expert1", 1.0)]))).unwrap();
    assert_eq!(batch.batch_size, 16);
    assert!(batch.ids.iter().all(|&(actor, seq)| actor == 7 && seq < good));
    let s = query(status.as_mut()).unwrap();
    assert_eq!(s.batches, 1);
    let mut batch_errors: Vec<(String, u64)> =
        ["zero batch size", "batch too large", "unknown source", "zero weights", "bad request"]
            .iter()
            .map(|r| (r.to_string(), 1))
            .collect();
    batch_errors.sort();
    assert_eq!(s.batch_errors, batch_errors);

    assert!(server.try_wait().unwrap().is_none(), "the server is still alive");
    kill(server.id(), libc::SIGTERM);
    let out = wait_output(server, LIMIT);
    assert_success(&out);
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(log.contains(&format!("{good} episodes stored, 0 duplicates dropped, 7 rejected")), "{log}");
    check_complete_of(&run.dataset(), good);
    assert_no_leftovers(run.dir.path());
}

fn check_complete_of(dir: &Path, n: u64) {
    let ds = Dataset::open(dir).unwrap();
    assert_eq!(ds.len() as u64, n);
    assert!(ds.damaged().is_empty() && ds.duplicates() == 0);
}

#[test]
fn verify_exits_non_zero_on_a_flipped_byte_and_a_restart_cuts_a_torn_tail() {
    let n = 60;
    let run = Run::new(&room(n, "[actors]\ncount = 2\n"));
    assert_success(&run.run("collect", &[], LIMIT));
    let dir = run.dataset();
    let seg = dir.join("seg-000000.ocs");
    let (mid, last) = {
        let ds = Dataset::open(&dir).unwrap();
        (ds.meta(n as usize / 2).unwrap().offset, ds.meta(n as usize - 1).unwrap().offset)
    };
    let original = std::fs::read(&seg).unwrap();

    let mut flipped = original.clone();
    flipped[mid as usize + 40] ^= 0x10;
    std::fs::write(&seg, &flipped).unwrap();
    let out = dataset_cmd(&["verify", dir.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2), "{out:?}");
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("DAMAGED"), "{text}");
    assert!(text.contains(&format!("seg-000000.ocs at byte {mid}: bad record body crc")), "{text}");

    // A torn tail is no damage (it holds no acknowledged episode) ...
    std::fs::write(&seg, &original[..last as usize + 30]).unwrap();
    let out = dataset_cmd(&["verify", dir.to_str().unwrap()]);
    assert_success(&out);
    assert!(
        String::from_utf8_lossy(&out.stdout).contains(&format!("torn tail of 30 bytes at byte {last}")),
        "{out:?}"
    );
    // ... and the next run cuts it, says so, and collects the episode again.
    let out = run.run("collect", &[], LIMIT);
    assert_success(&out);
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(log.contains(&format!("cut torn tail of 30 bytes at byte {last}")), "{log}");
    check_complete(&dir, n);
    assert_no_leftovers(run.dir.path());
}

#[test]
fn mix_mask_and_export_through_the_cli() {
    let run = Run::new(&room(40, "[actors]\ncount = 2\n"));
    assert_success(&run.run("collect", &[], LIMIT));
    let root = run.dir.path();
    let ds = run.dataset();
    let (ds, mix, masked, npz) =
        (ds.to_str().unwrap(), root.join("mix"), root.join("masked"), root.join("room.npz"));
    let out = dataset_cmd(&[
        "mix",
        ds,
        ds,
        "--out",
        mix.to_str().unwrap(),
        "--name",
        "Room-expert-expert-twice",
        "--take",
        "30",
    ]);
    assert_success(&out);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("60 episodes") && text.contains("mixture `Room-expert-expert-twice` of 2 stores"),
        "{text}"
    );
    let out = dataset_cmd(&[
        "mask",
        mix.to_str().unwrap(),
        "--out",
        masked.to_str().unwrap(),
        "--senders",
        "0-1",
        "--share",
        "0.5",
        "--senders",
        "2-3",
    ]);
    assert_success(&out);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("senders [0, 1] zeroed in 30 episodes") && text.contains("senders [2, 3] zeroed in 30"),
        "{text}"
    );
    let out = dataset_cmd(&["export", masked.to_str().unwrap(), "--out", npz.to_str().unwrap()]);
    assert_success(&out);
    assert!(String::from_utf8_lossy(&out.stdout).contains("60 episodes padded to"), "{out:?}");
    assert!(npz.exists());
    // A bad argument is a one-line error and exit code 1.
    let out = dataset_cmd(&["mask", ds, "--out", root.join("m2").to_str().unwrap(), "--senders", "0-9"]);
    assert_eq!(out.status.code(), Some(1));
    assert!(
        String::from_utf8_lossy(&out.stderr).contains("sender 4: the dataset's agents are 0..4"),
        "{out:?}"
    );
}

#[test]
fn a_mixture_is_served_read_only() {
    let run = Run::new(&room(20, "[actors]\ncount = 2\n"));
    assert_success(&run.run("collect", &[], LIMIT));
    let mix = run.dir.path().join("mix");
    let ds = run.dataset();
    let out = dataset_cmd(&[
        "mix",
        ds.to_str().unwrap(),
        "--out",
        mix.to_str().unwrap(),
        "--name",
        "m",
        "--take",
        "12",
    ]);
    assert_success(&out);
    let dir_key = format!("dataset.dir=\"{}\"", mix.display());
    let server = run.spawn("server", &["--set", &dir_key]);
    let transport = Transport::new(config(&run).transport.as_peer());
    let mut status = transport.client(topics::STATUS, 1 << 20).unwrap();
    let deadline = Instant::now() + LIMIT;
    let s = loop {
        if let Some(s) = query(status.as_mut()) {
            break s;
        }
        assert!(Instant::now() < deadline, "the server never answered");
    };
    assert_eq!(s.episodes, 12, "the mixture's episodes: {s:?}");
    let mut batches = transport.client(topics::BATCHES, topics::BATCH_MAX_LEN).unwrap();
    let req = BatchRequest { batch_size: 8, weights: SourceWeights::Proportional, seed: 1, index: 0 };
    let batch = Batch::decode(&batches.request(&req.encode(), LIMIT).unwrap()).unwrap();
    assert_eq!(batch.batch_size, 8);
    let mixture = Dataset::open(&mix).unwrap();
    let members: BTreeSet<(u32, u64)> =
        (0..mixture.len()).map(|i| mixture.meta(i).unwrap()).map(|m| (m.actor_id, m.seq)).collect();
    assert!(batch.ids.iter().all(|id| members.contains(id)), "only the mixture's episodes: {:?}", batch.ids);
    drop((status, batches, transport));
    kill(server.id(), libc::SIGTERM);
    let out = wait_output(server, LIMIT);
    assert_success(&out);
    assert!(String::from_utf8_lossy(&out.stderr).contains("read-only"), "{out:?}");
    assert_no_leftovers(run.dir.path());
}
