//! The dataset tools: mix (in place and copied), mask and the numpy export.

mod common;

use std::collections::HashMap;
use std::fs;
use std::io::Read;
use std::path::Path;

use common::*;
use offcomm_dataset::store::{Dataset, Store, StoreError, StoreOptions, MIXTURE};
use offcomm_dataset::tools::{self, MaskGroup, MixOptions, ToolError};
use offcomm_wire::{EnvSpec, Episode};

fn all(ds: &Dataset) -> Vec<Episode> {
    (0..ds.len()).map(|i| ds.episode(i).unwrap()).collect()
}

fn opts(name: &str, copy: bool, take: Option<u64>) -> MixOptions {
    MixOptions { name: name.into(), copy, take }
}

/// Two collections that number their episodes alike: expert1 + expert2, and medium.
fn two_stores(root: &Path) -> (Vec<Episode>, Vec<Episode>) {
    let a = episodes(&["expert1", "expert2"], &[10, 10]);
    let b = episodes(&["medium"], &[8]);
    store_at(&root.join("ee"), &a);
    store_at(&root.join("m"), &b);
    (a, b)
}

#[test]
fn a_mixture_reads_its_members_in_place() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    let (a, b) = two_stores(root);
    let out = root.join("mixes/Room-expert-expert-medium");
    let info =
        tools::mix(&[root.join("ee"), root.join("m")], &out, &opts("Room-expert-expert-medium", false, None))
            .unwrap();
    assert_eq!(info.episodes, 28);
    assert_eq!(info.mixture, Some(("Room-expert-expert-medium".to_string(), 2)));
    let names: Vec<(&str, u64)> = info.sources.iter().map(|s| (s.name.as_str(), s.episodes)).collect();
    assert_eq!(names, [("expert1", 10), ("expert2", 10), ("medium", 8)]);
    assert!(info.to_string().contains("mixture `Room-expert-expert-medium` of 2 stores"), "{info}");
    // Nothing copied: the folder holds the manifest alone, with relative member paths.
    let files: Vec<_> = fs::read_dir(&out).unwrap().map(|e| e.unwrap().file_name()).collect();
    assert_eq!(files, [MIXTURE]);
    let text = fs::read_to_string(out.join(MIXTURE)).unwrap();
    assert!(text.contains("\"../../ee\"") && text.contains("\"../../m\""), "{text}");

    let ds = Dataset::open(&out).unwrap();
    let expected: Vec<Episode> = a.iter().chain(&b).cloned().collect();
    assert_eq!(all(&ds), expected);
    assert_eq!((ds.member_of(0), ds.member_of(19), ds.member_of(20), ds.member_of(27)), (0, 0, 1, 1));
    assert!(tools::verify(&out).unwrap().is_ok());

    // The tree moves as a whole.
    let moved = tmp.path().with_extension("moved");
    fs::rename(root, &moved).unwrap();
    let ds = Dataset::open(&moved.join("mixes/Room-expert-expert-medium")).unwrap();
    assert_eq!(ds.len(), 28);
    fs::rename(&moved, root).unwrap();

    // Read-only.
    assert!(matches!(Store::open(&out, StoreOptions::new(spec())), Err(StoreError::Mixture { .. })));
}

#[test]
fn take_and_refusals() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    let (a, b) = two_stores(root);
    let dirs = [root.join("ee"), root.join("m")];
    let out = root.join("half");
    tools::mix(&dirs, &out, &opts("half", false, Some(4))).unwrap();
    let expected: Vec<Episode> = a[..4].iter().chain(&b[..4]).cloned().collect();
    assert_eq!(all(&Dataset::open(&out).unwrap()), expected);

    let refused = |dirs: &[std::path::PathBuf], out: &Path, o: MixOptions, needle: &str| {
        let err = tools::mix(dirs, out, &o).unwrap_err().to_string();
        assert!(err.contains(needle), "`{err}` does not say `{needle}`");
    };
    refused(&dirs, &out, opts("x", false, None), "already exists");
    refused(&dirs, &root.join("x"), opts("x", false, Some(9)), "holds only 8 episodes");
    refused(std::slice::from_ref(&out), &root.join("y"), opts("y", false, None), "is a mixture");
    refused(&[], &root.join("y"), opts("y", false, None), "at least one");
    let other = EnvSpec { n_agents: 2, ..spec() };
    let (mut s, _) = Store::open(&root.join("other"), StoreOptions::new(other)).unwrap();
    let mut ep = episode("random", 0, 0);
    ep.spec.n_agents = 2;
    let n = 2;
    let steps = ep.steps as usize;
    ep.obs.truncate((steps + 1) * n * 4);
    ep.avail.truncate((steps + 1) * n * 5);
    ep.actions.truncate(steps * n);
    ep.messages.truncate(steps * n * n * 2);
    s.append_episode(&ep).unwrap();
    s.close().unwrap();
    refused(&[dirs[0].clone(), root.join("other")], &root.join("z"), opts("z", false, None), "one task");

    // A member that lost episodes since: the mixture refuses to open.
    fs::remove_dir_all(&dirs[1]).unwrap();
    store_at(&dirs[1], &b[..2]);
    match Dataset::open(&out) {
        Err(StoreError::Mixture { why, .. }) => assert!(why.contains("holds 2 episodes"), "{why}"),
        other => panic!("opened a mixture whose member shrank: {:?}", other.map(|d| d.len())),
    }
}

#[test]
fn a_copied_mixture_rekeys_the_members() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    let (a, b) = two_stores(root);
    let out = root.join("copy");
    let info = tools::mix(&[root.join("ee"), root.join("m")], &out, &opts("copy", true, None)).unwrap();
    assert!(info.mixture.is_none() && info.from_manifest && info.episodes == 28, "{info}");
    let back = all(&Dataset::open(&out).unwrap());
    for (got, (m, want)) in back.iter().zip(a.iter().map(|e| (0, e)).chain(b.iter().map(|e| (1, e)))) {
        let mut want = want.clone();
        want.actor_id |= m << 16;
        assert_eq!(*got, want);
    }
    assert!(out.join("origin.json").exists());
    assert!(!root.join("copy.partial").exists() && !root.join("copy.mixing").exists());
}

#[test]
fn mask_zeroes_the_chosen_senders_in_their_share() {
    let (tmp, dir) = store_with(&episodes(&["expert1", "expert2"], &[20, 21]));
    let out = tmp.path().join("masked");
    let groups =
        [MaskGroup { senders: vec![0, 1], share: Some(0.5) }, MaskGroup { senders: vec![2], share: None }];
    let report = tools::mask(&dir, &out, &groups, 3).unwrap();
    assert_eq!(report.episodes, 41);
    // Half of each source, rounded: 10 of 20, 11 of 21.
    assert_eq!(report.groups.iter().map(|g| g.episodes).collect::<Vec<_>>(), [21, 20]);
    assert!(report.to_string().contains("0 episodes unchanged"), "{report}");

    let before = all(&Dataset::open(&dir).unwrap());
    let after = all(&Dataset::open(&out).unwrap());
    let (n, p) = (3usize, 2usize);
    let mut per_source: HashMap<(String, usize), usize> = HashMap::new();
    for (x, y) in before.iter().zip(&after) {
        // Only messages change, and only whole senders.
        assert_eq!((&x.obs, &x.actions, &x.source, x.seq), (&y.obs, &y.actions, &y.source, y.seq));
        let zeroed = |i: usize| {
            (0..x.steps as usize)
                .all(|t| y.messages[(t * n + i) * n * p..][..n * p].iter().all(|&m| m == 0.0))
        };
        let kept = |i: usize| {
            (0..x.steps as usize).all(|t| {
                let at = (t * n + i) * n * p;
                y.messages[at..at + n * p] == x.messages[at..at + n * p]
            })
        };
        let group = if zeroed(0) && zeroed(1) && kept(2) {
            0
        } else if kept(0) && kept(1) && zeroed(2) {
            1
        } else {
            panic!("episode {} is masked in no group", x.seq)
        };
        *per_source.entry((x.source.clone(), group)).or_default() += 1;
    }
    let count = |source: &str, group| per_source[&(source.to_string(), group)];
    assert_eq!(
        [count("expert1", 0), count("expert1", 1), count("expert2", 0), count("expert2", 1)],
        [10, 10, 11, 10]
    );

    // The same seed chooses the same episodes.
    let again = tmp.path().join("again");
    tools::mask(&dir, &again, &groups, 3).unwrap();
    assert_eq!(all(&Dataset::open(&again).unwrap()), after);

    let refused = |groups: &[MaskGroup], needle: &str| {
        let err = tools::mask(&dir, &tmp.path().join("no"), groups, 0).unwrap_err();
        assert!(matches!(err, ToolError::Invalid(_)) && err.to_string().contains(needle), "{err}");
    };
    refused(&[MaskGroup { senders: vec![3], share: None }], "agents are 0..3");
    refused(&[MaskGroup { senders: vec![0], share: Some(1.5) }], "not in [0, 1]");
    refused(
        &[MaskGroup { senders: vec![0], share: None }, MaskGroup { senders: vec![1], share: Some(0.5) }],
        "only the last group",
    );
    refused(
        &[MaskGroup { senders: vec![0], share: Some(0.7) }, MaskGroup { senders: vec![1], share: Some(0.7) }],
        "more than 1",
    );
    assert_eq!(tools::parse_senders("0-3").unwrap(), [0, 1, 2, 3]);
    assert_eq!(tools::parse_senders("5, 0-1,1").unwrap(), [0, 1, 5]);
    assert!(tools::parse_senders("3-1").is_err() && tools::parse_senders("a").is_err());
}

/// One `.npy` entry: dtype, shape, data.
struct Npy {
    descr: String,
    shape: Vec<usize>,
    data: Vec<u8>,
}

/// Parses a version 1.0 `.npy` file as numpy writes and reads it.
fn parse_npy(bytes: &[u8]) -> Npy {
    assert_eq!(&bytes[..8], b"\x93NUMPY\x01\x00");
    let len = u16::from_le_bytes([bytes[8], bytes[9]]) as usize;
    assert_eq!((10 + len) % 64, 0, "header padded to 64 bytes");
    let header = std::str::from_utf8(&bytes[10..10 + len]).unwrap();
    assert!(header.ends_with('\n') && header.contains("'fortran_order': False"), "{header}");
    let field = |key: &str| {
        let at = header.find(key).unwrap() + key.len();
        header[at..].trim_start().to_string()
    };
    let descr = field("'descr':");
    let descr = descr[1..].split('\'').next().unwrap().to_string();
    let shape = field("'shape':");
    let shape = &shape[1..shape.find(')').unwrap()];
    let shape: Vec<usize> =
        shape.split(',').map(str::trim).filter(|s| !s.is_empty()).map(|s| s.parse().unwrap()).collect();
    Npy { descr, shape, data: bytes[10 + len..].to_vec() }
}

fn read_npz(path: &Path) -> HashMap<String, Npy> {
    let mut zip = zip::ZipArchive::new(fs::File::open(path).unwrap()).unwrap();
    let mut out = HashMap::new();
    for i in 0..zip.len() {
        let mut f = zip.by_index(i).unwrap();
        let name = f.name().strip_suffix(".npy").unwrap().to_string();
        let mut bytes = Vec::new();
        f.read_to_end(&mut bytes).unwrap();
        out.insert(name, parse_npy(&bytes));
    }
    out
}

fn f32s(b: &[u8]) -> Vec<f32> {
    b.chunks(4).map(|c| f32::from_le_bytes(c.try_into().unwrap())).collect()
}
fn i64s(b: &[u8]) -> Vec<i64> {
    b.chunks(8).map(|c| i64::from_le_bytes(c.try_into().unwrap())).collect()
}

#[test]
fn export_writes_padded_arrays_that_numpy_loads() {
    let eps = episodes(&["expert1", "medium"], &[5, 4]);
    let (tmp, dir) = store_with(&eps);
    let out = tmp.path().join("room.npz");
    let report = tools::export(&dir, &out).unwrap();
    let t = eps.iter().map(|e| e.steps as usize).max().unwrap();
    assert_eq!((report.episodes, report.max_steps), (9, t));
    let npz = read_npz(&out);
    let (e, n, obs, state, na, p) = (9, 3, 4, 3, 5, 2);
    let check = |name: &str, descr: &str, shape: &[usize], item: usize| {
        let a = &npz[name];
        assert_eq!((a.descr.as_str(), a.shape.as_slice()), (descr, shape), "{name}");
        assert_eq!(a.data.len(), shape.iter().product::<usize>() * item, "{name}");
    };
    check("obs", "<f4", &[e, t + 1, n, obs], 4);
    check("state", "<f4", &[e, t + 1, state], 4);
    check("avail_actions", "|u1", &[e, t + 1, n, na], 1);
    check("actions", "<i8", &[e, t, n], 8);
    check("messages", "<f4", &[e, t, n, n, p], 4);
    check("reward", "<f4", &[e, t], 4);
    check("terminated", "|u1", &[e, t], 1);
    check("filled", "|u1", &[e, t], 1);
    check("source", "<i8", &[e], 8);
    check("source_names", "<U7", &[2], 28);
    check("actor_id", "<u4", &[e], 4);
    check("seq", "<u8", &[e], 8);
    check("seed", "<u8", &[e], 8);
    check("steps", "<i8", &[e], 8);
    assert!(npz["spec"].descr.starts_with("<U") && npz["spec"].shape.is_empty());

    let messages = f32s(&npz["messages"].data);
    let obs_all = f32s(&npz["obs"].data);
    let actions = i64s(&npz["actions"].data);
    let source = i64s(&npz["source"].data);
    for (k, ep) in eps.iter().enumerate() {
        let s = ep.steps as usize;
        let m = &messages[k * t * n * n * p..][..t * n * n * p];
        assert_eq!(&m[..ep.messages.len()], &ep.messages[..]);
        assert!(m[ep.messages.len()..].iter().all(|&x| x == 0.0));
        assert_eq!(&obs_all[k * (t + 1) * n * obs..][..ep.obs.len()], &ep.obs[..]);
        let a: Vec<i64> = ep.actions.iter().map(|&x| x as i64).collect();
        assert_eq!(&actions[k * t * n..][..a.len()], &a[..]);
        let filled = &npz["filled"].data[k * t..(k + 1) * t];
        assert!(filled.iter().enumerate().all(|(i, &f)| f == (i < s) as u8));
        assert_eq!(source[k], if ep.source == "expert1" { 0 } else { 1 });
    }
    numpy_check(&out, &eps, t);
}

/// Loads the export with numpy itself, where python3 has numpy (scripts/lib.sh installs it for
/// the test suite); says so and returns otherwise.
fn numpy_check(path: &Path, eps: &[Episode], t: usize) {
    let python = std::env::var("PYTHON").unwrap_or_else(|_| "python3".into());
    let has_numpy = std::process::Command::new(&python)
        .args(["-c", "import numpy"])
        .output()
        .is_ok_and(|o| o.status.success());
    if !has_numpy {
        eprintln!("numpy_check: {python} has no numpy; checked the npz layout in Rust only");
        return;
    }
    let steps: Vec<u32> = eps.iter().map(|e| e.steps).collect();
    let msg_sums: Vec<f64> = eps.iter().map(|e| e.messages.iter().map(|&x| x as f64).sum()).collect();
    let sources: Vec<&str> = eps.iter().map(|e| e.source.as_str()).collect();
    let script = format!(
        r#"
import json, numpy as np
d = np.load({path:?})
steps, msg_sums, sources, T = {steps:?}, {msg_sums:?}, {sources:?}, {t}
E = len(steps)
assert d["obs"].shape == (E, T + 1, 3, 4) and d["obs"].dtype == np.float32
assert d["messages"].shape == (E, T, 3, 3, 2)
assert d["filled"].shape == (E, T) and d["filled"].dtype == np.uint8
assert (d["filled"].sum(axis=1) == np.array(steps)).all()
assert (d["steps"] == np.array(steps)).all()
assert np.allclose(d["messages"].sum(axis=(1, 2, 3, 4)), msg_sums, rtol=1e-5)
assert list(d["source_names"][d["source"]]) == sources
assert json.loads(str(d["spec"]))["n_agents"] == 3
mask = d["filled"].astype(bool)
assert (d["reward"][~mask] == 0).all() and (d["avail_actions"][:, 1:][~mask] == 1).all()
print("numpy ok")
"#,
        path = path.to_str().unwrap(),
        msg_sums = msg_sums,
    );
    let out = std::process::Command::new(&python).args(["-c", &script]).output().unwrap();
    assert!(
        out.status.success() && String::from_utf8_lossy(&out.stdout).contains("numpy ok"),
        "numpy refused the export:\n{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
}

#[test]
fn two_collections_of_the_same_episodes_are_the_same_dataset_whatever_their_order() {
    let tmp = tempfile::tempdir().unwrap();
    let root = tmp.path();
    let eps = episodes(&["expert1", "medium"], &[12, 6]);
    let mut arrived = eps.clone();
    arrived.reverse();
    arrived.swap(2, 9);
    store_at(&root.join("a"), &eps);
    store_at(&root.join("b"), &arrived);
    assert_eq!(tools::difference(&root.join("a"), &root.join("b")).unwrap(), None);
    // A mixture over a store reads the same episodes as the store.
    tools::mix(&[root.join("b")], &root.join("mix"), &opts("M", false, None)).unwrap();
    assert_eq!(tools::difference(&root.join("a"), &root.join("mix")).unwrap(), None);

    // One value of one episode changed, one episode fewer, another source: all told apart.
    let mut changed = eps.clone();
    changed[13].reward[0] += 1.0;
    store_at(&root.join("changed"), &changed);
    let why = tools::difference(&root.join("a"), &root.join("changed")).unwrap().unwrap();
    assert!(why.contains(&format!("episode {} of `{}`", changed[13].seq, changed[13].source)), "{why}");
    store_at(&root.join("fewer"), &eps[1..]);
    let why = tools::difference(&root.join("a"), &root.join("fewer")).unwrap().unwrap();
    assert!(why.contains("episode counts differ"), "{why}");
    let mut renamed = eps.clone();
    renamed[0].source = "expert2".into();
    store_at(&root.join("renamed"), &renamed);
    assert!(tools::difference(&root.join("a"), &root.join("renamed")).unwrap().is_some());
    // A folder that is no dataset is an error, not a difference.
    assert!(tools::difference(&root.join("a"), &root.join("nothing")).is_err());
}
