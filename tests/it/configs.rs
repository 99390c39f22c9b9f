//! The configs in `config/`: each loads and resolves, each named dataset has its size and
//! sources, the game's datasets collect, and a collection does not depend on the actor count.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;

use offcomm_dataset::store::Dataset;
use offcomm_settings::Config;
use offcomm_wire::Episode;

use crate::support::*;

const LIMIT: Duration = Duration::from_secs(120);

fn config_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("config")
}

/// Every `config/*.toml`, sorted.
fn configs() -> Vec<PathBuf> {
    let mut all: Vec<PathBuf> = std::fs::read_dir(config_dir())
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    all.sort();
    all
}

#[test]
fn every_config_loads_resolves_and_reloads_to_itself() {
    let out = tempfile::tempdir().unwrap();
    let all = configs();
    assert!(all.len() >= 5, "configs found: {all:?}");
    for path in all {
        let stem = path.file_stem().unwrap().to_string_lossy().into_owned();
        let cfg = Config::load(&path, &[], Some(&out.path().join(&stem)))
            .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        cfg.env.build().unwrap_or_else(|e| panic!("{stem}: {e}"));
        let resolved = out.path().join(format!("{stem}.toml"));
        std::fs::write(&resolved, cfg.to_toml()).unwrap();
        assert_eq!(Config::load(&resolved, &[], None).unwrap(), cfg, "{stem}: the resolved config reloads");
    }
}

/// `config/<name>.toml` collects `episodes` episodes of `sources` (evenly, `k % len`) in the
/// environment called `env`.
#[track_caller]
fn check_named(name: &str, env: &str, episodes: u64, sources: &[&str]) {
    let path = config_dir().join(format!("{name}.toml"));
    let out = tempfile::tempdir().unwrap();
    let cfg = Config::load(&path, &[], Some(out.path())).unwrap_or_else(|e| panic!("{name}: {e}"));
    let spec = cfg.env.build().unwrap().spec();
    assert!(spec.name.starts_with(&format!("{env}-")), "{name}: environment {}", spec.name);
    assert_eq!(cfg.collect.episodes, episodes, "{name}");
    assert_eq!(cfg.collect.sources, sources, "{name}");
}

#[test]
fn named_datasets_have_their_sizes() {
    check_named("room-expert", "room", 500, &["expert1"]);
    check_named("room-expert-expert", "room", 500, &["expert1", "expert2"]);
    check_named("room-medium", "room", 500, &["medium"]);
    check_named("room-medium-random", "room", 500, &["medium", "random"]);
    check_named("room-expert-expert-medium", "room", 750, &["expert1", "expert2", "medium"]);
    check_named("room-medium-train", "room", 2000, &["expert1"]);
    check_named("game-1000", "game", 1000, &["dataset"]);
    check_named("game-10000", "game", 10000, &["dataset"]);
}

/// The stored episodes of a dataset, by sequence number.
fn by_seq(dir: &Path) -> BTreeMap<u64, Episode> {
    let ds = Dataset::open(dir).unwrap();
    let mut all = BTreeMap::new();
    for i in 0..ds.len() {
        let ep = ds.episode(i).unwrap();
        let seq = ep.seq;
        assert!(all.insert(seq, ep).is_none(), "episode {seq} stored twice");
    }
    all
}

#[test]
fn a_small_game_dataset_collects_through_the_launcher() {
    let text = std::fs::read_to_string(config_dir().join("game-1000.toml")).unwrap();
    let run = Run::new(&text);
    let sets = ["collect.episodes=90", "collect.sources=[\"dataset\", \"random\"]", "actors.count=2"];
    let args: Vec<&str> = sets.iter().flat_map(|s| ["--set", s]).collect();
    let out = run.run("collect", &args, LIMIT);
    assert_success(&out);
    let episodes = by_seq(&run.dataset());
    assert_eq!(episodes.keys().copied().collect::<Vec<_>>(), (0..90).collect::<Vec<_>>());
    let mut random_return = 0.0;
    for (seq, ep) in &episodes {
        ep.validate().unwrap();
        assert_eq!((ep.steps, ep.spec.n_agents, ep.spec.obs_dim), (1, 4, 2), "episode {seq}");
        if seq % 2 == 0 {
            assert_eq!(ep.source, "dataset");
            assert_eq!(ep.ret(), 4.0, "the dataset source acts optimally (episode {seq})");
        } else {
            assert_eq!(ep.source, "random");
            random_return += ep.ret();
        }
    }
    assert!(random_return / 45.0 < 3.5, "random mean return {}", random_return / 45.0);
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(table.contains("dataset") && table.contains("random"), "summary table:\n{table}");
    assert_no_leftovers(run.dir.path());
}

#[test]
fn the_dataset_does_not_depend_on_the_actor_count() {
    let text = "[env]\nname = \"room\"\nagents = 8\n\n[collect]\nepisodes = 40\nsources = [\"expert1\", \"random\"]\nseed = 5\n";
    let collect = |actors: usize| {
        let run = Run::new(text);
        let out = run.run("collect", &["--set", &format!("actors.count={actors}")], LIMIT);
        assert_success(&out);
        let episodes = by_seq(&run.dataset());
        assert_no_leftovers(run.dir.path());
        episodes
    };
    let one = collect(1);
    let two = collect(2);
    assert_eq!(one.len(), 40);
    assert_eq!(one.keys().collect::<Vec<_>>(), two.keys().collect::<Vec<_>>());
    assert!(one.values().all(|e| e.actor_id == 0));
    assert!(two.iter().all(|(seq, e)| e.actor_id as u64 == seq % 2), "actor a of 2 collects a, a + 2, ...");
    for (seq, a) in &one {
        // the same episode, whoever collected it
        let b = Episode { actor_id: a.actor_id, ..two[seq].clone() };
        assert_eq!(*a, b, "episode {seq}");
    }
}
