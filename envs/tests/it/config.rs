//! EnvConfig: defaults, validation, errors naming the key.

use offcomm_envs::{EnvConfig, EnvError, RoomConfig};

fn parse(toml_text: &str) -> Result<EnvConfig, String> {
    toml::from_str(toml_text).map_err(|e| e.to_string())
}

#[test]
fn defaults() {
    assert_eq!(parse("name = \"room\"").unwrap(), EnvConfig::Room(RoomConfig::default()));
    let spec = parse("name = \"room\"").unwrap().build().unwrap().spec();
    assert_eq!((spec.n_agents, spec.comm_dim, spec.episode_limit, spec.obs_dim), (8, 3, 20, 21));
    let cfg = parse("name = \"room\"\nagents = 3\nheight = 5\ncomm_dim = 2\nepisode_limit = 30").unwrap();
    let spec = cfg.build().unwrap().spec();
    assert_eq!(
        (spec.name.as_str(), spec.n_agents, spec.obs_dim, spec.comm_dim),
        ("room-3x5", 3, 3 + 5 + 3 + 1, 2)
    );
    // a config survives a round trip through TOML
    let text = toml::to_string(&cfg).unwrap();
    assert_eq!(parse(&text).unwrap(), cfg);
}

/// Building the env from `toml_text` fails on `key`, and the message names it.
#[track_caller]
fn check_invalid(toml_text: &str, key: &str) {
    let cfg = parse(toml_text).unwrap();
    let err = cfg.build().err().unwrap();
    match &err {
        EnvError::Invalid { key: k, .. } => assert_eq!(*k, key, "{toml_text}"),
        other => panic!("{toml_text}: {other}"),
    }
    assert!(err.to_string().contains(&format!("`{key}`")), "{err}");
}

#[test]
fn invalid_values_name_the_key() {
    check_invalid("name = \"room\"\nwidth = 7", "width");
    check_invalid("name = \"room\"\nagents = 4\nwidth = 3", "width");
    check_invalid("name = \"room\"\nheight = 2", "height");
    check_invalid("name = \"room\"\ncomm_dim = 0", "comm_dim");
    check_invalid("name = \"room\"\nagents = 0", "agents");
    check_invalid("name = \"room\"\nepisode_limit = 0", "episode_limit");
    check_invalid("name = \"room\"\nagents = 5000", "agents");
    check_invalid("name = \"room\"\nheight = 100000", "height");
}

/// Parsing `toml_text` fails with a message that mentions `word`.
#[track_caller]
fn check_unparsable(toml_text: &str, word: &str) {
    let err = parse(toml_text).err().unwrap();
    assert!(err.contains(word), "{toml_text}: {err}");
}

#[test]
fn unknown_keys_and_names_are_refused() {
    check_unparsable("name = \"room\"\nwidht = 8", "widht");
    check_unparsable("name = \"rooms\"", "rooms");
    check_unparsable("agents = 8", "name");
    check_unparsable("name = \"room\"\nagents = -1", "`agents`");
    check_unparsable("name = \"room\"\nwidth = 2.5", "`width`");
    check_unparsable("name = \"room\"\nheight = \"4\"", "`height`");
    check_unparsable("name = \"room\"\ncomm_dim = true", "`comm_dim`");
    check_unparsable("name = \"room\"\nepisode_limit = -20", "`episode_limit`");
}

#[test]
fn error_message() {
    let err = parse("name = \"room\"\nwidth = 7").unwrap().build().err().unwrap();
    assert_eq!(
        err.to_string(),
        "env key `width` is 7 but must be in agents..=4096 (agents = 8); raise it or leave it out"
    );
}
