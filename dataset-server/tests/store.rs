//! The episode store as the server and the tools use it: durability, recovery, dedup, reading.

use std::fs::{self, OpenOptions};
use std::path::{Path, PathBuf};

use offcomm_dataset::store::{
    Appended, DamageKind, Dataset, Recovery, Store, StoreError, StoreOptions, RECORD_HEADER_BYTES,
};
use offcomm_dataset::tools;
use offcomm_wire::{EnvSpec, Episode, EpisodeBuilder, Step};

fn spec() -> EnvSpec {
    EnvSpec {
        name: "room".into(),
        n_agents: 2,
        obs_dim: 4,
        state_dim: 3,
        n_actions: 5,
        comm_dim: 3,
        episode_limit: 10,
    }
}

/// Deterministic numbers in [0, 1) from a seed (xorshift), so episodes differ but tests repeat.
struct Noise(u64);

impl Noise {
    fn next(&mut self) -> f32 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        (self.0 >> 40) as f32 / (1u64 << 24) as f32
    }
    fn below(&mut self, n: u64) -> u64 {
        (self.next() as f64 * n as f64) as u64
    }
}

fn episode_of(spec: &EnvSpec, source: &str, actor_id: u32, seq: u64) -> Episode {
    let mut noise = Noise(0x9e37_79b9_7f4a_7c15 ^ ((actor_id as u64) << 32) ^ seq.wrapping_mul(0x2545_f491));
    let n = spec.n_agents as usize;
    let steps = 1 + noise.below(spec.episode_limit as u64) as usize;
    let mut b = EpisodeBuilder::new(spec.clone(), source, actor_id, seq, seq * 7 + 1);
    let observe = |b: &mut EpisodeBuilder, noise: &mut Noise| {
        let obs: Vec<f32> = (0..n * spec.obs_dim as usize).map(|_| noise.next()).collect();
        let state: Vec<f32> = (0..spec.state_dim as usize).map(|_| noise.next()).collect();
        b.observe(&obs, &state, &vec![1u8; n * spec.n_actions as usize]);
    };
    observe(&mut b, &mut noise);
    for t in 0..steps {
        let actions: Vec<u16> = (0..n).map(|_| noise.below(spec.n_actions as u64) as u16).collect();
        let messages: Vec<f32> = (0..n * n * spec.comm_dim as usize).map(|_| noise.next()).collect();
        let reward = noise.next();
        b.step(Step { actions: &actions, messages: &messages, reward, terminated: t + 1 == steps });
        observe(&mut b, &mut noise);
    }
    b.finish().expect("a valid episode")
}

fn episode(source: &str, actor_id: u32, seq: u64) -> Episode {
    episode_of(&spec(), source, actor_id, seq)
}

/// `count` episodes from three sources and four actors.
fn episodes(count: u64) -> Vec<Episode> {
    let sources = ["expert1", "medium", "random"];
    (0..count).map(|i| episode(sources[(i % 3) as usize], (i % 4) as u32, i / 4)).collect()
}

fn open(dir: &Path) -> (Store, Recovery) {
    Store::open(dir, StoreOptions::new(spec())).expect("store opens")
}

/// A closed store in a fresh directory holding `eps`, all synced.
fn store_with(eps: &[Episode], opts: StoreOptions) -> (tempfile::TempDir, PathBuf) {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("store");
    let (mut store, rec) = Store::open(&dir, opts).unwrap();
    assert!(rec.created);
    for ep in eps {
        assert_eq!(store.append_episode(ep).unwrap(), Appended::Stored);
    }
    store.close().unwrap();
    (tmp, dir)
}

/// Every episode of the store, read back through a reopened `Store` and through `Dataset`.
fn read_all(dir: &Path) -> (Vec<Episode>, Recovery) {
    let ds = Dataset::open(dir).unwrap();
    let from_ds: Vec<Episode> = (0..ds.len()).map(|i| ds.episode(i).unwrap()).collect();
    drop(ds);
    let (store, rec) = open(dir);
    let from_store: Vec<Episode> = (0..store.len()).map(|i| store.episode(i).unwrap()).collect();
    assert_eq!(from_store, from_ds, "store and dataset disagree");
    assert_eq!(store.durable_count(), store.len());
    (from_store, rec)
}

fn flip_byte(path: &Path, at: u64) {
    let mut bytes = fs::read(path).unwrap();
    bytes[at as usize] ^= 0x40;
    fs::write(path, bytes).unwrap();
}

fn truncate(path: &Path, len: u64) {
    OpenOptions::new().write(true).open(path).unwrap().set_len(len).unwrap();
}

fn file_len(path: &Path) -> u64 {
    fs::metadata(path).unwrap().len()
}

fn seg(dir: &Path, n: u32) -> PathBuf {
    dir.join(format!("seg-{n:06}.ocs"))
}

#[test]
fn append_sync_reopen_keeps_everything() {
    let eps = episodes(30);
    let (_tmp, dir) = store_with(&eps, StoreOptions::new(spec()));
    let (back, rec) = read_all(&dir);
    assert_eq!(back, eps);
    assert!(rec.is_clean() && !rec.manifest_rebuilt && !rec.created, "{rec}");
    assert_eq!((rec.episodes, rec.manifest_episodes), (30, Some(30)));

    let (store, _) = open(&dir);
    for (i, ep) in eps.iter().enumerate() {
        let m = store.meta(i).unwrap();
        assert_eq!(
            (m.source, m.actor_id, m.seq, m.steps, m.ret),
            (&*ep.source, ep.actor_id, ep.seq, ep.steps, ep.ret())
        );
        assert_eq!(m.len as usize, ep.encoded_len());
        assert_eq!(*store.frame(i).unwrap(), ep.encode()[..]);
    }
    for s in store.sources() {
        let mine: Vec<&Episode> = eps.iter().filter(|e| e.source == s.name).collect();
        assert_eq!(s.episodes, mine.len() as u64);
        let mean = mine.iter().map(|e| e.ret() as f64).sum::<f64>() / mine.len() as f64;
        assert!((s.mean_return() - mean).abs() < 1e-9);
        let listed: Vec<u64> =
            store.episodes_of(s.name).iter().map(|&i| store.meta(i as usize).unwrap().seq).collect();
        assert_eq!(listed, mine.iter().map(|e| e.seq).collect::<Vec<_>>());
    }
    assert!(store.episodes_of("nobody").is_empty());
    assert!(matches!(store.episode(30), Err(StoreError::OutOfRange { index: 30, len: 30 })));
}

#[test]
fn reads_work_before_sync_and_across_segments() {
    let tmp = tempfile::tempdir().unwrap();
    let opts = StoreOptions { segment_bytes: 4096, ..StoreOptions::new(spec()) };
    let (mut store, _) = Store::open(tmp.path(), opts).unwrap();
    let eps = episodes(40);
    for (i, ep) in eps.iter().enumerate() {
        store.append_episode(ep).unwrap();
        assert_eq!(store.episode(i).unwrap(), *ep, "read back right after append");
        if i % 7 == 0 {
            store.sync().unwrap();
        }
    }
    assert_eq!(store.durable_count(), 36);
    for (i, ep) in eps.iter().enumerate() {
        assert_eq!(store.episode(i).unwrap(), *ep);
    }
    store.sync().unwrap();
    assert_eq!(store.durable_count(), 40);
}

#[test]
fn duplicates_are_dropped_within_and_across_reopen() {
    // Appends `(actor, seq)` in order, reopening the store after the index `reopen_at`.
    let check = |appends: &[(u32, u64)], reopen_at: usize, expected: &[Appended]| {
        let tmp = tempfile::tempdir().unwrap();
        let (mut store, _) = open(tmp.path());
        let mut got = Vec::new();
        for (i, &(actor, seq)) in appends.iter().enumerate() {
            got.push(store.append_episode(&episode("medium", actor, seq)).unwrap());
            if i == reopen_at {
                store.sync().unwrap();
                drop(store);
                store = open(tmp.path()).0;
            }
        }
        assert_eq!(got, expected, "appends {appends:?}, reopened after {reopen_at}");
        let stored = expected.iter().filter(|&&a| a == Appended::Stored).count();
        assert_eq!(store.len(), stored);
        store.close().unwrap();
        let (_, rec) = open(tmp.path());
        assert_eq!((rec.episodes, rec.duplicates), (stored, 0));
    };
    use Appended::{Duplicate as D, Stored as S};
    check(&[(0, 0), (0, 1), (0, 0), (1, 0)], 9, &[S, S, D, S]);
    check(&[(0, 0), (0, 1), (0, 0), (0, 1)], 1, &[S, S, D, D]);
    check(&[(3, 5), (3, 2), (3, 5), (3, 3), (3, 2), (3, 4)], 2, &[S, S, D, S, D, S]);
    check(&[(1, 9), (2, 9), (1, 9), (2, 0), (2, 9)], 0, &[S, S, D, S, D]);
}

#[test]
fn torn_tail_is_cut_and_reported() {
    let eps = episodes(6);
    let (_tmp, dir) = store_with(&eps, StoreOptions::new(spec()));
    let (store, _) = open(&dir);
    let last = store.meta(5).unwrap().offset;
    drop(store);
    let end = file_len(&seg(&dir, 0));
    // Every cut inside the header, and cuts spread over the body.
    let mut noise = Noise(7);
    let mut cuts: Vec<u64> = (1..RECORD_HEADER_BYTES).map(|k| last + k).collect();
    cuts.extend((0..12).map(|_| last + RECORD_HEADER_BYTES + noise.below(end - last - RECORD_HEADER_BYTES)));
    cuts.push(end - 1);
    for cut in cuts {
        let tmp = tempfile::tempdir().unwrap();
        let copy = tmp.path().join("copy");
        fs::create_dir(&copy).unwrap();
        for f in ["seg-000000.ocs", "manifest.json"] {
            fs::copy(dir.join(f), copy.join(f)).unwrap();
        }
        truncate(&seg(&copy, 0), cut);
        let (back, rec) = read_all(&copy);
        let tail = rec.torn_tail.as_ref().unwrap_or_else(|| panic!("cut at {cut}: no torn tail in {rec}"));
        assert_eq!(
            (tail.file.as_path(), tail.offset, tail.bytes),
            (seg(&copy, 0).as_path(), last, cut - last)
        );
        assert_eq!(tail.kind, DamageKind::Incomplete);
        assert_eq!(back, eps[..5], "cut at {cut}");
        assert!(rec.damaged.is_empty() && rec.manifest_rebuilt);
        assert_eq!(file_len(&seg(&copy, 0)), last);
        // The store goes on, and the next open is clean.
        let (mut store, rec) = open(&copy);
        assert!(rec.is_clean(), "{rec}");
        store.append_episode(&eps[5]).unwrap();
        store.close().unwrap();
        assert_eq!(read_all(&copy).0, eps);
    }
}

#[test]
fn garbage_after_the_last_record_is_cut() {
    // A crash can leave a grown file whose new blocks hold zeros or stale bytes.
    let check = |garbage: Vec<u8>, kind: DamageKind| {
        let eps = episodes(3);
        let (_tmp, dir) = store_with(&eps, StoreOptions::new(spec()));
        let end = file_len(&seg(&dir, 0));
        let mut bytes = fs::read(seg(&dir, 0)).unwrap();
        bytes.extend_from_slice(&garbage);
        fs::write(seg(&dir, 0), bytes).unwrap();
        let (back, rec) = read_all(&dir);
        let tail = rec.torn_tail.unwrap();
        assert_eq!((tail.offset, tail.bytes, tail.kind), (end, garbage.len() as u64, kind));
        assert_eq!(back, eps);
    };
    check(vec![0; 5000], DamageKind::BadMagic);
    check(vec![0; 3], DamageKind::BadMagic);
    check(b"OCR".to_vec(), DamageKind::Incomplete);
    let mut noise = Noise(3);
    check((0..777).map(|_| noise.below(256) as u8).collect(), DamageKind::BadMagic);
}

#[test]
fn bad_crc_at_the_tail_is_cut() {
    let eps = episodes(4);
    let (_tmp, dir) = store_with(&eps, StoreOptions::new(spec()));
    let last = open(&dir).0.meta(3).unwrap().offset;
    flip_byte(&seg(&dir, 0), last + RECORD_HEADER_BYTES + 30);
    let (back, rec) = read_all(&dir);
    let tail = rec.torn_tail.unwrap();
    assert_eq!((tail.offset, tail.kind), (last, DamageKind::BadBodyCrc));
    assert_eq!(back, eps[..3]);
}

#[test]
fn flipped_bytes_mid_segment_are_found_with_file_and_offset() {
    let eps = episodes(5);
    // Flips the byte at `at(record 2's offset)` and expects damage at `expect_at` of that kind.
    let check = |at: fn(u64) -> u64, kind: DamageKind, expect_at: fn(u64) -> u64, lost: &[usize]| {
        let (_tmp, dir) = store_with(&eps, StoreOptions::new(spec()));
        let (store, _) = open(&dir);
        let (two, three) = (store.meta(2).unwrap().offset, store.meta(3).unwrap().offset);
        drop(store);
        flip_byte(&seg(&dir, 0), at(two));

        let report = tools::verify(&dir).unwrap();
        assert!(!report.is_ok());
        assert_eq!(report.damaged.len(), 1, "{report}");
        let d = &report.damaged[0];
        assert_eq!((d.file.as_path(), d.offset, &d.kind), (seg(&dir, 0).as_path(), expect_at(two), &kind));
        if d.offset == two {
            assert_eq!(d.bytes, three - two);
        }
        assert!(report.to_string().contains(&format!("seg-000000.ocs at byte {}", d.offset)), "{report}");

        let (back, rec) = read_all(&dir);
        assert_eq!(rec.damaged, report.damaged);
        assert!(rec.torn_tail.is_none());
        let kept: Vec<Episode> = (0..5).filter(|i| !lost.contains(i)).map(|i| eps[i].clone()).collect();
        assert_eq!(back, kept);
    };
    check(|o| o + RECORD_HEADER_BYTES + 40, DamageKind::BadBodyCrc, |o| o, &[2]);
    check(|o| o + 5, DamageKind::BadHeaderCrc, |o| o, &[2]);
    check(|o| o, DamageKind::BadMagic, |o| o, &[2]);
    check(|o| o + 9, DamageKind::BadHeaderCrc, |o| o, &[2]);
    check(|_| 9, DamageKind::BadSegmentHeader { why: "bad crc".into() }, |_| 0, &[]);
}

#[test]
fn segments_roll_at_the_configured_size() {
    let eps = episodes(60);
    let segment_bytes = 4096;
    let (_tmp, dir) = store_with(&eps, StoreOptions { segment_bytes, ..StoreOptions::new(spec()) });
    let files: Vec<u64> =
        (0..).map(|n| seg(&dir, n)).take_while(|p| p.exists()).map(|p| file_len(&p)).collect();
    assert!(files.len() > 3, "only {} segments", files.len());
    assert!(files.iter().all(|&len| len <= segment_bytes), "{files:?}");
    let (back, rec) = read_all(&dir);
    assert_eq!(back, eps);
    assert!(rec.is_clean() && !rec.manifest_rebuilt, "{rec}");
    assert_eq!(rec.segments, files.len());
    let info = tools::info(&dir).unwrap();
    assert!(info.from_manifest);
    assert_eq!((info.segments, info.episodes, info.bytes), (files.len(), 60, files.iter().sum::<u64>()));

    // Damage at the end of an earlier segment is reported, not cut.
    let (store, _) = open(&dir);
    let in_first: Vec<usize> = (0..60).filter(|&i| store.meta(i).unwrap().file == seg(&dir, 0)).collect();
    let last_of_first = *in_first.last().unwrap();
    let at = store.meta(last_of_first).unwrap().offset;
    drop(store);
    flip_byte(&seg(&dir, 0), at + RECORD_HEADER_BYTES + 3);
    let (back, rec) = read_all(&dir);
    assert!(rec.torn_tail.is_none(), "{rec}");
    assert_eq!(rec.damaged.len(), 1);
    let d = &rec.damaged[0];
    assert_eq!(
        (d.file.as_path(), d.offset, d.bytes, &d.kind),
        (seg(&dir, 0).as_path(), at, files[0] - at, &DamageKind::BadBodyCrc)
    );
    assert_eq!(file_len(&seg(&dir, 0)), files[0]);
    let kept: Vec<Episode> =
        eps.iter().enumerate().filter(|&(i, _)| i != last_of_first).map(|(_, e)| e.clone()).collect();
    assert_eq!(back, kept);

    // A record larger than a segment gets one of its own.
    let tmp = tempfile::tempdir().unwrap();
    let (mut store, _) =
        Store::open(tmp.path(), StoreOptions { segment_bytes: 64, ..StoreOptions::new(spec()) }).unwrap();
    for ep in &eps[..3] {
        store.append_episode(ep).unwrap();
    }
    store.close().unwrap();
    assert!(seg(tmp.path(), 2).exists() && !seg(tmp.path(), 3).exists());
    assert_eq!(read_all(tmp.path()).0, eps[..3]);
}

#[test]
fn a_store_keeps_one_spec() {
    let tmp = tempfile::tempdir().unwrap();
    let (mut store, _) = open(tmp.path());
    store.append_episode(&episode("medium", 0, 0)).unwrap();
    let other = EnvSpec { n_agents: 3, ..spec() };
    match store.append_episode(&episode_of(&other, "medium", 0, 1)) {
        Err(StoreError::SpecMismatch { expected, got }) => {
            assert_eq!((*expected, *got), (spec(), other.clone()))
        }
        r => panic!("appended an episode of another spec: {r:?}"),
    }
    assert_eq!(store.len(), 1);
    store.close().unwrap();

    let refused = Store::open(tmp.path(), StoreOptions::new(other.clone()));
    match refused {
        Err(StoreError::SpecMismatch { expected, got }) => {
            assert_eq!((*expected, *got), (spec(), other.clone()))
        }
        Err(e) => panic!("wrong error {e}"),
        Ok(_) => panic!("opened a store with another spec"),
    }
    // Without the manifest, the records' spec still decides.
    fs::remove_file(tmp.path().join("manifest.json")).unwrap();
    assert!(matches!(
        Store::open(tmp.path(), StoreOptions::new(other)),
        Err(StoreError::SpecMismatch { .. })
    ));
    let (_, rec) = open(tmp.path());
    assert!(rec.manifest_rebuilt && rec.episodes == 1, "{rec}");
}

#[test]
fn a_crash_keeps_every_synced_episode() {
    let eps = episodes(80);
    let mut noise = Noise(11);
    for trial in 0..8 {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path();
        let (mut store, _) = open(dir);
        for ep in &eps[..30] {
            store.append_episode(ep).unwrap();
        }
        store.sync().unwrap();
        let synced = file_len(&seg(dir, 0));
        for ep in &eps[30..] {
            store.append_episode(ep).unwrap();
        }
        drop(store); // no sync: the process dies; its writes may reach the file or not
        let full = file_len(&seg(dir, 0));
        // What the disk kept of the unsynced writes: none, or any prefix.
        let kept = if trial == 0 { synced } else { synced + noise.below(full - synced + 1) };
        truncate(&seg(dir, 0), kept);

        let (back, rec) = read_all(dir);
        assert!(back.len() >= 30, "trial {trial}: lost synced episodes: {rec}");
        assert_eq!(back, eps[..back.len()], "trial {trial}");
        assert!(rec.damaged.is_empty(), "{rec}");
        // The actors resend what was not acknowledged; what survived is a duplicate.
        let (mut store, _) = open(dir);
        for (i, ep) in eps.iter().enumerate().skip(30) {
            let expect = if i < back.len() { Appended::Duplicate } else { Appended::Stored };
            assert_eq!(store.append_episode(ep).unwrap(), expect);
        }
        store.close().unwrap();
        assert_eq!(read_all(dir).0, eps);
    }
}

#[test]
fn a_crash_after_a_roll_keeps_every_synced_episode() {
    let eps = episodes(60);
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let opts = StoreOptions { segment_bytes: 4096, ..StoreOptions::new(spec()) };
    let (mut store, _) = Store::open(dir, opts.clone()).unwrap();
    for ep in &eps[..20] {
        store.append_episode(ep).unwrap();
    }
    store.sync().unwrap();
    let segs = (0..).take_while(|&n| seg(dir, n).exists()).count() as u32;
    let synced = file_len(&seg(dir, segs - 1));
    for ep in &eps[20..] {
        store.append_episode(ep).unwrap();
    }
    drop(store);
    assert!(seg(dir, segs + 1).exists());
    // The disk kept none of the later writes: the new segments and the growth are gone.
    for n in segs.. {
        if fs::remove_file(seg(dir, n)).is_err() {
            break;
        }
    }
    truncate(&seg(dir, segs - 1), synced);
    // The directory entry of the next segment did reach the disk, its contents did not.
    fs::File::create(seg(dir, segs)).unwrap();
    let (store, rec) = Store::open(dir, opts).unwrap();
    assert_eq!(store.len(), 20, "{rec}");
    assert_eq!(file_len(&seg(dir, segs)), 16, "the empty segment gets its header");
    assert!(rec.torn_tail.is_none() && rec.damaged.is_empty() && rec.manifest_episodes == Some(20), "{rec}");
    for (i, ep) in eps[..20].iter().enumerate() {
        assert_eq!(store.episode(i).unwrap(), *ep);
    }
}

#[test]
fn one_writer_per_directory() {
    let tmp = tempfile::tempdir().unwrap();
    let (store, _) = open(tmp.path());
    assert!(matches!(Store::open(tmp.path(), StoreOptions::new(spec())), Err(StoreError::Locked { .. })));
    // Readers need no lock.
    assert_eq!(Dataset::open(tmp.path()).unwrap().len(), 0);
    drop(store);
    open(tmp.path());
}

#[test]
fn large_episodes_bypass_the_buffer() {
    let big = EnvSpec { obs_dim: 70_000, episode_limit: 10, ..spec() };
    let eps: Vec<Episode> = (0..4).map(|seq| episode_of(&big, "expert1", 0, seq)).collect();
    let tmp = tempfile::tempdir().unwrap();
    let (mut store, _) = Store::open(tmp.path(), StoreOptions::new(big.clone())).unwrap();
    store.append_episode(&episode_of(&big, "expert1", 1, 0)).unwrap(); // a small one first
    for ep in &eps {
        store.append_episode(ep).unwrap();
    }
    for (i, ep) in eps.iter().enumerate() {
        assert_eq!(store.episode(i + 1).unwrap(), *ep);
    }
    store.close().unwrap();
    let ds = Dataset::open(tmp.path()).unwrap();
    assert_eq!(ds.len(), 5);
    assert!(ds.meta(4).unwrap().len > 1 << 20, "make the episodes larger than the write buffer");
    assert_eq!(ds.episode(4).unwrap(), eps[3]);
}

#[test]
fn info_and_verify_summarise_a_store() {
    let eps = episodes(12);
    let (_tmp, dir) = store_with(&eps, StoreOptions::new(spec()));
    let info = tools::info(&dir).unwrap();
    assert!(info.from_manifest);
    assert_eq!((info.episodes, info.spec.clone()), (12, spec()));
    let names: Vec<(&str, u64)> = info.sources.iter().map(|s| (s.name.as_str(), s.episodes)).collect();
    assert_eq!(names, [("expert1", 4), ("medium", 4), ("random", 4)]);
    let text = info.to_string();
    assert!(
        text.contains("12 episodes") && text.contains("mean return") && text.contains("medium"),
        "{text}"
    );

    let report = tools::verify(&dir).unwrap();
    assert!(report.is_ok() && report.episodes == 12 && report.torn_tail.is_none(), "{report}");

    // A stale manifest: info scans instead, and gets the same numbers.
    let (mut store, _) = open(&dir);
    store.append_episode(&episode("random", 9, 0)).unwrap();
    drop(store);
    let scanned = tools::info(&dir).unwrap();
    assert!(!scanned.from_manifest);
    assert_eq!(scanned.episodes, 13);
    let random = scanned.sources.iter().find(|s| s.name == "random").unwrap();
    assert_eq!(random.episodes, 5);
}

#[test]
fn a_missing_directory_is_not_a_store() {
    let tmp = tempfile::tempdir().unwrap();
    assert!(matches!(Dataset::open(tmp.path()), Err(StoreError::NotAStore { .. })));
    assert!(matches!(tools::verify(&tmp.path().join("nope")), Err(StoreError::Io { .. })));
}
