use super::*;

fn write(dir: &Path, text: &str) -> PathBuf {
    let p = dir.join("exp.toml");
    std::fs::write(&p, text).unwrap();
    p
}

/// Loading `text` with `sets` fails with a message containing every one of `needles`.
fn check_err(text: &str, sets: &[&str], needles: &[&str]) {
    let dir = tempfile::tempdir().unwrap();
    let p = write(dir.path(), text);
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    let err = Config::load(&p, &sets, Some(dir.path())).unwrap_err().to_string();
    for n in needles {
        assert!(err.contains(n), "error `{err}` does not mention `{n}`");
    }
}

fn load(text: &str, sets: &[&str]) -> Config {
    let dir = tempfile::tempdir().unwrap();
    let p = write(dir.path(), text);
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    Config::load(&p, &sets, Some(&dir.path().join("out"))).unwrap()
}

const ROOM: &str = "[env]\nname = \"room\"\n";

#[test]
fn a_missing_config_names_the_file_and_the_reason_once() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("missing.toml");
    let err = Config::load(&path, &[], None).unwrap_err();
    let why = std::error::Error::source(&err).expect("the io error is the source").to_string();
    // What the launcher prints: the whole chain.
    let chain = format!("{:#}", anyhow::Error::from(err));
    assert!(chain.contains("missing.toml"), "{chain}");
    assert_eq!(chain.matches(&why).count(), 1, "{chain}");
}

#[test]
fn unknown_and_bad_keys_name_the_key_and_the_file() {
    check_err("[env]\nname = \"room\"\n[collect]\nepisods = 3\n", &[], &["collect", "episods", "exp.toml"]);
    check_err("[env]\nname = \"room\"\nagentz = 3\n", &[], &["agentz", "exp.toml"]);
    check_err(ROOM, &["actors.count=\"many\""], &["actors.count", "auto"]);
    check_err(ROOM, &["actors.count=0"], &["actors.count"]);
    check_err(ROOM, &["collect.sources=[\"oracle\"]"], &["collect.sources", "oracle"]);
    check_err(ROOM, &["collect.random_weights=\"batch\""], &["random_weights", "batch"]);
    check_err(ROOM, &["learner.rl_sources=[\"expert1\", \"expert1\"]"], &["rl_sources", "distinct"]);
    check_err("[env]\nname = \"chess\"\n", &[], &["env", "chess"]);
    check_err("[env\n", &[], &["exp.toml", "TOML"]);
    check_err(ROOM, &["collect.episodes"], &["--set collect.episodes", "="]);
    check_err(ROOM, &["env.name.x=1"], &["env.name", "not a section"]);
}

#[test]
fn overrides_take_toml_values_and_bare_strings() {
    let c = load(
        ROOM,
        &["collect.episodes=7", "collect.sources=[\"expert1\", \"expert2\"]", "transport.kind=zenoh"],
    );
    assert_eq!(c.collect.episodes, 7);
    assert_eq!(c.collect.sources, vec!["expert1", "expert2"]);
    assert_eq!(c.transport.kind, TransportKind::Zenoh);
}

#[test]
fn auto_actor_count_resolves_to_the_cores() {
    let c = load(ROOM, &["actors.count=\"auto\""]);
    assert_eq!(c.actors.count, ActorCount::Fixed(ActorCount::Auto.resolve()));
    assert_eq!(load(ROOM, &["actors.count=3"]).actor_count(), 3);
}

#[test]
fn resolved_config_reloads_to_itself() {
    let c = load(ROOM, &["collect.episodes=11"]);
    let path = c.write_resolved().unwrap();
    let again = Config::load(&path, &[], None).unwrap();
    assert_eq!(again, c);
    assert!(c.dataset.dir.starts_with(c.out_dir()));
}

#[test]
fn configs_without_places_differ_only_in_what_trains_differently() {
    let a = load(ROOM, &["dataset.dir=\"/a/served\""]);
    let b = load(ROOM, &["dataset.dir=\"/b/served\""]);
    assert_ne!(a.out_dir(), b.out_dir());
    assert_ne!((&a.transport.namespace, &a.dataset.dir), (&b.transport.namespace, &b.dataset.dir));
    assert_eq!(a.without_places(), b.without_places());
    let c = load(ROOM, &["dataset.dir=\"/a/served\"", "learner.seed=2"]);
    assert_ne!(a.without_places(), c.without_places());
}
