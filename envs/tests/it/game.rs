//! The imaginary communication game: config, optimal action, coverage, reward, the dataset
//! communication, determinism, and which sources run in it.

use offcomm_envs::{
    make_source, run_episode, source_names, Env, EnvConfig, EnvError, Episode, Game, GameConfig, GameDataset,
    GameLayout, RoomConfig, Source,
};

fn parse(toml_text: &str) -> Result<EnvConfig, String> {
    toml::from_str(toml_text).map_err(|e| e.to_string())
}

fn game_config(agents: u32, p: u32, q: u32, game_seed: u64) -> GameConfig {
    GameConfig { agents, p, q, comm_dim: None, game_seed }
}

/// Three agents, p = 5, q = 2. Relevant sets leave out dimension 4, 1 and 2 respectively;
/// dimension 0 is observed by agents 0 and 2.
fn hand_layout() -> GameLayout {
    GameLayout::from_relevant(5, 2, &[vec![0, 1, 2, 3], vec![2, 3, 4, 0], vec![4, 0, 1, 3]])
}

/// The hand-made game with messages of width 3 (one entry beyond q), in `state`.
fn hand_game(state: [f32; 5]) -> Game {
    let mut game = Game::with_layout(hand_layout(), 3);
    game.reset_to(&state);
    game
}

#[test]
fn config_defaults_and_round_trip() {
    let cfg = parse("name = \"game\"").unwrap();
    assert_eq!(cfg, EnvConfig::Game(GameConfig::default()));
    let spec = cfg.build().unwrap().spec();
    assert_eq!(
        (spec.n_agents, spec.obs_dim, spec.state_dim, spec.n_actions, spec.comm_dim, spec.episode_limit),
        (4, 2, 8, 2, 2, 1)
    );
    assert!(spec.name.starts_with("game-p8-q2-"), "{}", spec.name);
    let cfg = parse("name = \"game\"\nagents = 6\np = 10\nq = 3\ncomm_dim = 5\ngame_seed = 9").unwrap();
    assert_eq!(cfg, EnvConfig::Game(GameConfig { agents: 6, p: 10, q: 3, comm_dim: Some(5), game_seed: 9 }));
    let spec = cfg.build().unwrap().spec();
    assert_eq!((spec.n_agents, spec.obs_dim, spec.state_dim, spec.comm_dim), (6, 3, 10, 5));
    let text = toml::to_string(&cfg).unwrap();
    assert_eq!(parse(&text).unwrap(), cfg);
}

/// Building the game from `toml_text` fails on `key`, and the message names it.
#[track_caller]
fn check_invalid(toml_text: &str, key: &str) {
    let text = format!("name = \"game\"\n{toml_text}");
    let err = parse(&text).unwrap().build().err().unwrap();
    match &err {
        EnvError::Invalid { key: k, .. } => assert_eq!(*k, key, "{toml_text}"),
        other => panic!("{toml_text}: {other}"),
    }
    assert!(err.to_string().contains(&format!("`{key}`")), "{err}");
}

#[test]
fn invalid_values_name_the_key() {
    check_invalid("agents = 0", "agents");
    check_invalid("agents = 5000", "agents");
    check_invalid("p = 1\nq = 1", "p");
    check_invalid("q = 0", "q");
    check_invalid("q = 5", "q"); // 2q > p = 8
    check_invalid("p = 9", "p"); // agents * q = 8 < p
    check_invalid("agents = 2\np = 6\nq = 2", "p");
    check_invalid("comm_dim = 1", "comm_dim"); // below q = 2
    check_invalid("comm_dim = 1000", "comm_dim");
    let err = parse("name = \"game\"\np = 9").unwrap().build().err().unwrap();
    assert_eq!(
        err.to_string(),
        "env key `p` is 9 but must be at most agents * q = 8 so the observations cover the state; raise agents or q"
    );
    // the bounds themselves are fine
    for ok in ["agents = 4\np = 8\nq = 4", "agents = 8\np = 8\nq = 1", "agents = 2\np = 4\nq = 2"] {
        parse(&format!("name = \"game\"\n{ok}")).unwrap().build().unwrap();
    }
}

#[test]
fn unknown_keys_and_bad_types_name_the_key() {
    for (text, word) in [
        ("qq = 2", "qq"),
        ("p = -1", "`p`"),
        ("q = 1.5", "`q`"),
        ("comm_dim = \"2\"", "`comm_dim`"),
        ("game_seed = \"x\"", "`game_seed`"),
        ("agents = true", "`agents`"),
    ] {
        let err = parse(&format!("name = \"game\"\n{text}")).err().unwrap();
        assert!(err.contains(word), "{text}: {err}");
    }
}

/// In the hand-made game in `state`, the optimal actions are `expected`, and the agents
/// observe the first q of their relevant values.
#[track_caller]
fn check_optimal(state: [f32; 5], expected: [u16; 3]) {
    let game = hand_game(state);
    let got: Vec<u16> = (0..3).map(|i| game.optimal_action(i)).collect();
    assert_eq!(got, expected, "state {state:?}");
    let mut obs = vec![0.0; 6];
    game.obs(&mut obs);
    assert_eq!(obs, [state[0], state[1], state[2], state[3], state[4], state[0]]);
}

#[test]
fn optimal_action_is_the_sign_of_the_relevant_product() {
    check_optimal([1., 1., 1., 1., 1.], [1, 1, 1]);
    check_optimal([1., 1., 1., 1., -1.], [1, 0, 0]); // only agent 0 ignores dimension 4
    check_optimal([1., -1., 1., 1., 1.], [0, 1, 0]); // only agent 1 ignores dimension 1
    check_optimal([1., 1., -1., 1., 1.], [0, 0, 1]); // only agent 2 ignores dimension 2
    check_optimal([-1., 1., 1., 1., 1.], [0, 0, 0]); // everyone needs dimension 0
    check_optimal([-1., -1., 1., 1., 1.], [1, 0, 1]); // two negatives cancel
    check_optimal([-1., -1., -1., -1., -1.], [1, 1, 1]); // four of five relevant: even
    check_optimal([-1., -1., -1., 1., 1.], [0, 1, 1]);
}

/// A drawn game with n agents, p dimensions and q observed obeys the assignment rules: 2q
/// distinct relevant indices each, the first q observed, the observations covering every
/// dimension, and `first_observer` the lowest agent that observes a dimension.
#[track_caller]
fn check_coverage(n: u32, p: u32, q: u32, game_seed: u64) {
    let what = format!("n {n}, p {p}, q {q}, game seed {game_seed}");
    let layout = game_config(n, p, q, game_seed).layout().unwrap_or_else(|e| panic!("{what}: {e}"));
    let (n, p, q) = (n as usize, p as usize, q as usize);
    assert_eq!((layout.agents(), layout.p(), layout.q()), (n, p, q));
    let mut covered = vec![false; p];
    for i in 0..n {
        let rel = layout.relevant(i);
        assert_eq!(rel.len(), 2 * q, "{what}");
        let mut sorted = rel.to_vec();
        sorted.sort();
        sorted.dedup();
        assert_eq!(sorted.len(), 2 * q, "{what}: agent {i} repeats an index: {rel:?}");
        assert!(rel.iter().all(|&d| (d as usize) < p), "{what}: {rel:?}");
        assert_eq!(layout.observed(i), &rel[..q]);
        assert_eq!(layout.unobserved(i), &rel[q..]);
        layout.observed(i).iter().for_each(|&d| covered[d as usize] = true);
    }
    assert!(covered.iter().all(|&c| c), "{what}: a dimension nobody observes");
    for d in 0..p {
        let lowest = (0..n).find(|&i| layout.observed(i).contains(&(d as u32))).unwrap();
        let pos = layout.observed(lowest).iter().position(|&x| x as usize == d).unwrap();
        assert_eq!(layout.first_observer(d), (lowest, pos), "{what}: dimension {d}");
    }
}

#[test]
fn observations_cover_the_state_for_many_games() {
    for n in 2..=10 {
        for p in 2..=20 {
            for q in 1..=p / 2 {
                if n * q >= p {
                    for game_seed in 0..3 {
                        check_coverage(n, p, q, game_seed);
                    }
                }
            }
        }
    }
    check_coverage(64, 130, 3, 0); // a state wider than one 64-bit draw
    check_coverage(3, 64, 32, 1);
    check_coverage(100, 100, 1, 5); // q = 1: a permutation, each dimension seen once
}

#[test]
fn the_assignment_is_drawn_not_fixed() {
    // Over game seeds, agent 0's first unobserved index takes every value it can.
    let mut seen = [false; 8];
    for game_seed in 0..200 {
        let layout = game_config(4, 8, 2, game_seed).layout().unwrap();
        seen[layout.unobserved(0)[0] as usize] = true;
    }
    assert!(seen.iter().all(|&s| s), "{seen:?}");
}

/// In the hand-made game in state [1, -1, 1, -1, 1], agents in `wrong` take the other action
/// than their optimal one, everyone else the optimal one; the reward is `expected`.
#[track_caller]
fn check_reward(wrong: &[usize], expected: f32) {
    let mut game = hand_game([1., -1., 1., -1., 1.]);
    let actions: Vec<u16> = (0..3).map(|i| game.optimal_action(i) ^ wrong.contains(&i) as u16).collect();
    let out = game.step(&actions);
    assert_eq!(out.reward, expected, "wrong {wrong:?}");
    assert!(out.terminated && !out.truncated, "horizon 1: every episode ends terminated");
}

#[test]
fn reward_counts_the_agents_that_act_optimally() {
    check_reward(&[], 3.0);
    check_reward(&[0], 2.0);
    check_reward(&[2], 2.0);
    check_reward(&[0, 1], 1.0);
    check_reward(&[0, 1, 2], 0.0);
}

#[test]
#[should_panic(expected = "step after the episode ended")]
fn stepping_twice_panics() {
    let mut game = hand_game([1.; 5]);
    game.step(&[0, 0, 0]);
    game.step(&[0, 0, 0]);
}

#[test]
#[should_panic(expected = "the game has 2 actions")]
fn an_action_beyond_1_panics() {
    hand_game([1.; 5]).step(&[0, 2, 0]);
}

/// The dataset communication of the hand-made game in `state`: exactly the entries `expected`
/// (sender, receiver, entry, value) are nonzero.
#[track_caller]
fn check_messages(state: [f32; 5], expected: &[(usize, usize, usize, f32)]) {
    let game = hand_game(state);
    let spec = game.spec();
    let mut source = GameDataset::new(hand_layout());
    source.begin(&spec, 0);
    let mut obs = vec![0.0; 6];
    game.obs(&mut obs);
    let mut sent = vec![f32::NAN; 3 * 3 * 3];
    source.communicate(&obs, &mut sent);
    let mut want = vec![0.0; 27];
    for &(i, j, k, v) in expected {
        want[(i * 3 + j) * 3 + k] = v;
    }
    assert_eq!(sent, want, "state {state:?}");
}

#[test]
fn dataset_communication_the_lowest_observer_sends_each_missing_value() {
    // Receiver 0 lacks [2, 3]: both from agent 1. Receiver 1 lacks [4, 0]: 4 from agent 2, 0 from
    // agent 0 (agent 2 observes it too, but is not the lowest). Receiver 2 lacks [1, 3]: 1 from
    // agent 0, 3 from agent 1. Entry k is the receiver's k-th missing value; entry 2 stays 0.
    let s = [1., -1., -1., 1., -1.];
    check_messages(
        s,
        &[(1, 0, 0, -1.), (1, 0, 1, 1.), (2, 1, 0, -1.), (0, 1, 1, 1.), (0, 2, 0, -1.), (1, 2, 1, 1.)],
    );
    let s = [-1., 1., 1., -1., 1.];
    check_messages(
        s,
        &[(1, 0, 0, 1.), (1, 0, 1, -1.), (2, 1, 0, 1.), (0, 1, 1, -1.), (0, 2, 0, 1.), (1, 2, 1, -1.)],
    );
}

/// Episodes of `source` in the game `cfg`, seeds `0..count`.
fn episodes(cfg: &GameConfig, source: &str, count: u64) -> Vec<Episode> {
    let env_cfg = EnvConfig::Game(cfg.clone());
    let mut env = env_cfg.build().unwrap();
    let mut source = make_source(source, &env_cfg).unwrap();
    (0..count).map(|seed| run_episode(&mut *env, &mut *source, seed, 0, seed)).collect()
}

/// In the drawn game (n, p, q), every dataset episode follows the message rule (each missing
/// value of each receiver arrives once, from its lowest observer, in the receiver's slot) and
/// scores n: the dataset's actions are the optimal ones.
#[track_caller]
fn check_dataset_episodes(n: u32, p: u32, q: u32, comm_dim: Option<u32>) {
    let cfg = GameConfig { comm_dim, ..game_config(n, p, q, 7) };
    let layout = cfg.layout().unwrap();
    let (n, q, c) = (n as usize, q as usize, cfg.comm_dim() as usize);
    for ep in episodes(&cfg, "dataset", 50) {
        assert_eq!((ep.steps, ep.terminated.as_slice()), (1, &[1u8][..]));
        assert_eq!(ep.ret(), n as f32, "n {n}, p {p}, q {q}, seed {}", ep.seed);
        let s = &ep.state[..p as usize];
        for j in 0..n {
            for k in 0..c {
                let senders: Vec<usize> =
                    (0..n).filter(|&i| ep.messages[(i * n + j) * c + k] != 0.0).collect();
                if k >= q {
                    assert!(senders.is_empty(), "entry {k} >= q is zero");
                    continue;
                }
                let u = layout.unobserved(j)[k] as usize;
                assert_eq!(senders, [layout.first_observer(u).0], "receiver {j}, slot {k}");
                assert_eq!(ep.messages[(senders[0] * n + j) * c + k], s[u]);
            }
        }
    }
}

#[test]
fn dataset_source_follows_the_rule_and_acts_optimally() {
    check_dataset_episodes(4, 8, 2, None);
    check_dataset_episodes(2, 4, 2, None);
    check_dataset_episodes(10, 12, 3, Some(5));
    check_dataset_episodes(3, 9, 3, None);
    check_dataset_episodes(16, 16, 1, Some(3));
}

#[test]
fn random_source_guesses() {
    let cfg = game_config(8, 16, 2, 0);
    let eps = episodes(&cfg, "random", 500);
    let accuracy = eps.iter().map(|e| e.ret()).sum::<f32>() / (500.0 * 8.0);
    assert!((0.4..0.6).contains(&accuracy), "random accuracy {accuracy}");
    assert!(eps.iter().all(|e| e.steps == 1 && e.source == "random"));
}

#[test]
fn same_seeds_same_game_and_episodes() {
    let a = game_config(4, 8, 2, 3);
    assert_eq!(a.layout().unwrap(), a.layout().unwrap());
    assert_ne!(a.layout().unwrap(), game_config(4, 8, 2, 4).layout().unwrap());
    let name = |cfg: &GameConfig| Game::new(cfg).unwrap().spec().name;
    assert_eq!(name(&a), name(&a.clone()));
    assert_ne!(name(&a), name(&game_config(4, 8, 2, 4)), "another game, another task name");
    for source in ["dataset", "random"] {
        assert_eq!(episodes(&a, source, 20), episodes(&a, source, 20), "{source}");
    }
    // reset depends on the seed alone
    let mut g = Game::new(&a).unwrap();
    let state = |g: &mut Game, seed| {
        g.reset(seed);
        let mut s = vec![0.0; 8];
        g.state(&mut s);
        s
    };
    let first = state(&mut g, 11);
    state(&mut g, 12);
    assert_eq!(state(&mut g, 11), first);
    let distinct: std::collections::BTreeSet<Vec<i8>> =
        (0..100).map(|seed| state(&mut g, seed).iter().map(|&v| v as i8).collect()).collect();
    assert!(distinct.len() > 80, "100 seeds gave {} states of 256", distinct.len());
}

#[test]
fn state_values_are_fair_coins() {
    let mut g = Game::new(&game_config(65, 130, 2, 0)).unwrap();
    let mut sums = vec![0.0f32; 130];
    let mut s = vec![0.0; 130];
    for seed in 0..2000 {
        g.reset(seed);
        g.state(&mut s);
        assert!(s.iter().all(|&v| v == 1.0 || v == -1.0));
        sums.iter_mut().zip(&s).for_each(|(t, v)| *t += v);
    }
    assert!(sums.iter().all(|t| t.abs() / 2000.0 < 0.1), "{sums:?}");
}

#[test]
fn room_and_game_sources_refuse_each_other() {
    let game = EnvConfig::Game(GameConfig::default());
    let room = EnvConfig::Room(RoomConfig::default());
    assert_eq!(source_names(&game), ["dataset", "random"]);
    for name in ["expert1", "expert2"] {
        let err = make_source(name, &game).err().unwrap();
        assert_eq!(
            err.to_string(),
            format!("source `{name}` does not run in env `game`: its sources are dataset, random")
        );
    }
    let err = make_source("dataset", &room).err().unwrap();
    assert_eq!(
        err.to_string(),
        "source `dataset` does not run in env `room`: its sources are expert1, expert2, random"
    );
    let err = make_source("oracle", &game).err().unwrap();
    assert_eq!(err, EnvError::UnknownSource { name: "oracle".into(), valid: vec!["dataset", "random"] });
    for &name in source_names(&game) {
        assert_eq!(make_source(name, &game).unwrap().name(), name);
    }
}

#[test]
fn episode_layout() {
    let cfg = game_config(5, 9, 2, 1);
    for source in ["dataset", "random"] {
        let ep = &episodes(&cfg, source, 3)[2];
        assert_eq!((ep.steps, ep.spec.episode_limit, ep.spec.n_actions), (1, 1, 2));
        assert_eq!(ep.obs.len(), 2 * 5 * 2);
        assert_eq!(ep.state.len(), 2 * 9);
        assert_eq!(ep.avail, vec![1; 2 * 5 * 2]);
        assert_eq!(ep.actions.len(), 5);
        assert_eq!(ep.messages.len(), 5 * 5 * 2);
        assert_eq!(ep.obs[..10], ep.obs[10..], "the last observation row repeats the first");
        assert_eq!(Episode::decode(&ep.encode()).unwrap(), *ep);
    }
}
