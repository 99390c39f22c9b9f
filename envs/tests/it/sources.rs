//! Behaviour sources: the expert's protocols and success, the random source, names.

use offcomm_envs::{
    make_source, run_episode, source_names, Env, EnvConfig, EnvError, Protocol, RandomSource, RoomConfig,
    RoomExpert, Source,
};

use crate::room;

/// In a 4x3 room with goals at `goals` and agents at `agents`, the expert with `protocol` sends
/// exactly the messages `expected` (sender, receiver, first entry); every other entry is zero.
#[track_caller]
fn check_messages(
    protocol: Protocol,
    goals: &[usize],
    agents: &[(usize, usize)],
    expected: &[(usize, usize, f32)],
) {
    let n = goals.len();
    let mut env = room(n as u32, 4, 3);
    env.reset_to(goals, agents);
    let spec = env.spec();
    let c = spec.comm_dim as usize;
    let mut expert = RoomExpert::new(env.layout(), protocol);
    expert.begin(&spec, 0);
    let mut obs = vec![0.0; n * spec.obs_dim as usize];
    env.obs(&mut obs);
    let mut sent = vec![f32::NAN; n * n * c];
    expert.communicate(&obs, &mut sent);
    let mut want = vec![0.0; n * n * c];
    for &(i, j, v) in expected {
        want[(i * n + j) * c] = v;
    }
    assert_eq!(sent, want, "{protocol:?}, goals {goals:?}, agents {agents:?}");
}

#[test]
fn expert_message_rules() {
    use Protocol::{One, Two};
    // agent 0 under goal 1 (column 2), agent 1 under goal 0 (column 0)
    check_messages(One, &[0, 2], &[(2, 1), (0, 1)], &[(0, 1, 30.0), (1, 0, 10.0)]);
    check_messages(Two, &[0, 2], &[(2, 1), (0, 1)], &[(0, 1, -30.0), (1, 0, -10.0)]);
    // seeing from the goal row itself
    check_messages(One, &[3, 1], &[(1, 2), (3, 2)], &[(0, 1, 20.0), (1, 0, 40.0)]);
    // seeing one's own goal sends nothing
    check_messages(One, &[0, 2], &[(0, 1), (2, 2)], &[]);
    // nothing seen from the bottom row or under an empty column
    check_messages(One, &[0, 2], &[(2, 0), (1, 1)], &[]);
    check_messages(Two, &[0, 2, 3], &[(2, 1), (3, 1), (1, 1)], &[(0, 1, -30.0), (1, 2, -40.0)]);
    // two agents see the same goal: both tell its owner
    check_messages(One, &[0, 3, 1], &[(3, 1), (0, 0), (3, 2)], &[(0, 1, 40.0), (2, 1, 40.0)]);
}

fn room_config(agents: u32, width: u32, height: u32, episode_limit: u32) -> EnvConfig {
    EnvConfig::Room(RoomConfig { agents, width: Some(width), height, episode_limit, ..RoomConfig::default() })
}

/// Return and length of each episode `source` plays, one per seed.
fn play(cfg: &EnvConfig, source: &mut dyn Source, seeds: std::ops::Range<u64>) -> Vec<(f32, f32)> {
    let mut env = cfg.build().unwrap();
    seeds.map(|s| run_episode(&mut *env, source, s, 0, s)).map(|ep| (ep.ret(), ep.steps as f32)).collect()
}

fn mean(xs: impl ExactSizeIterator<Item = f32>) -> f32 {
    let n = xs.len() as f32;
    xs.sum::<f32>() / n
}

/// Mean return of the source named `source` over `seeds`, and the smallest.
fn returns(cfg: &EnvConfig, source: &str, seeds: std::ops::Range<u64>) -> (f32, f32) {
    let played = play(cfg, &mut *make_source(source, cfg).unwrap(), seeds);
    (mean(played.iter().map(|p| p.0)), played.iter().map(|p| p.0).fold(f32::INFINITY, f32::min))
}

#[test]
fn expert_reaches_every_goal_with_the_defaults() {
    let cfg = EnvConfig::Room(RoomConfig::default());
    let mut env = cfg.build().unwrap();
    for name in ["expert1", "expert2"] {
        let mut source = make_source(name, &cfg).unwrap();
        for seed in 0..1000 {
            let ep = run_episode(&mut *env, &mut *source, seed, 0, seed);
            assert_eq!(ep.ret(), 8.0, "{name}, seed {seed}");
            assert_eq!(ep.terminated.last(), Some(&1), "{name}, seed {seed}");
        }
    }
}

/// The expert's return is exactly n on every seed of a room.
#[track_caller]
fn check_expert_solves(agents: u32, width: u32, height: u32, limit: u32) {
    let cfg = room_config(agents, width, height, limit);
    for name in ["expert1", "expert2"] {
        let (_, min) = returns(&cfg, name, 0..300);
        assert_eq!(min, agents as f32, "{name} on n={agents} {width}x{height} limit {limit}");
    }
}

#[test]
fn expert_solves_other_rooms() {
    check_expert_solves(8, 8, 3, 20);
    check_expert_solves(4, 4, 10, 20);
    check_expert_solves(1, 1, 3, 5);
    check_expert_solves(16, 16, 4, 40);
    // W > n: the top-row search finds goals in unclimbed columns given time
    check_expert_solves(3, 12, 4, 4 + 2 * 12);
    check_expert_solves(1, 9, 3, 3 + 2 * 9);
    check_expert_solves(6, 10, 5, 5 + 2 * 10);
}

#[test]
fn expert_with_w_over_n_needs_the_search() {
    // n = 2 agents in 16 columns: mostly their goals are in columns nobody climbs, and the
    // default limit is too short for the longest searches, so some returns fall short.
    let (mean, min) = returns(&room_config(2, 16, 4, 20), "expert1", 0..300);
    assert!(min < 2.0 && mean > 1.0, "mean {mean}, min {min}");
}

#[test]
fn random_source_is_far_below_the_expert() {
    let (mean, _) = returns(&EnvConfig::Room(RoomConfig::default()), "random", 0..500);
    assert!(mean < 8.0 / 4.0, "random mean return {mean}");
}

#[test]
fn unknown_source_lists_the_valid_names() {
    let cfg = EnvConfig::Room(RoomConfig::default());
    let err = make_source("expert3", &cfg).err().unwrap();
    assert_eq!(err, EnvError::UnknownSource { name: "expert3".into(), valid: source_names(&cfg).to_vec() });
    assert_eq!(err.to_string(), "unknown source `expert3`: the valid names are expert1, expert2, random");
}

#[test]
fn source_labels() {
    let cfg = EnvConfig::Room(RoomConfig::default());
    for &name in source_names(&cfg) {
        assert_eq!(make_source(name, &cfg).unwrap().name(), name);
    }
}

/// The expert's policy with its messages dropped: every inbox is empty, so each agent finds its
/// goal by seeing it (from its column or while searching the top row).
struct Silent(RoomExpert);

impl Source for Silent {
    fn name(&self) -> &str {
        "silent"
    }
    fn begin(&mut self, spec: &offcomm_wire::EnvSpec, seed: u64) {
        self.0.begin(spec, seed);
    }
    fn communicate(&mut self, _obs: &[f32], sent: &mut [f32]) {
        sent.fill(0.0);
    }
    fn act(&mut self, obs: &[f32], received: &[f32], avail: &[u8], actions: &mut [u16]) {
        self.0.act(obs, received, avail, actions);
    }
}

/// Mean return and mean length of `source`'s episodes over seeds `0..count`.
fn return_and_length(cfg: &EnvConfig, source: &mut dyn Source, count: u64) -> (f32, f32) {
    let played = play(cfg, source, 0..count);
    (mean(played.iter().map(|p| p.0)), mean(played.iter().map(|p| p.1)))
}

/// What communication is worth to the expert in Room (docs/results.md cites these figures,
/// printed with `--nocapture`): with the default limit of 20 steps the expert without its
/// messages still reaches every goal, searching the top row, only later; with a limit of 10 the
/// messages decide the score.
#[test]
fn without_messages_the_expert_is_slower_and_misses_goals_only_under_a_short_limit() {
    for (limit, silent_share) in [(20, 1.0..=1.0), (10, 0.5..=0.9)] {
        let cfg = room_config(8, 8, 4, limit);
        let EnvConfig::Room(room) = &cfg else { unreachable!() };
        let mut silent = Silent(RoomExpert::new(room.layout().unwrap(), Protocol::One));
        let mut expert = make_source("expert1", &cfg).unwrap();
        let (silent_ret, silent_len) = return_and_length(&cfg, &mut silent, 2000);
        let (expert_ret, expert_len) = return_and_length(&cfg, &mut *expert, 2000);
        println!(
            "limit {limit}: expert {expert_ret:.3} in {expert_len:.2} steps, without messages \
             {silent_ret:.3} ({:.1}%) in {silent_len:.2} steps",
            100.0 * silent_ret / expert_ret
        );
        assert_eq!(expert_ret, 8.0, "limit {limit}: the expert reaches every goal");
        assert!(silent_len > expert_len + 1.0, "limit {limit}: searching takes longer");
        assert!(silent_share.contains(&(silent_ret / expert_ret)), "limit {limit}: {silent_ret}");
    }
}

/// The random source's messages for one observation after `begin` with each of `seeds`.
fn random_messages(source: &mut RandomSource, seeds: &[u64]) -> Vec<Vec<f32>> {
    let mut env = room(4, 4, 3);
    let spec = env.spec();
    let mut obs = vec![0.0; 4 * spec.obs_dim as usize];
    env.reset(7);
    env.obs(&mut obs);
    seeds
        .iter()
        .map(|&seed| {
            source.begin(&spec, seed);
            let mut sent = vec![f32::NAN; (4 * 4 * spec.comm_dim) as usize];
            source.communicate(&obs, &mut sent);
            sent
        })
        .collect()
}

#[test]
fn random_networks_are_new_each_episode_unless_fixed() {
    let fresh = random_messages(&mut RandomSource::new(), &[1, 2, 1]);
    assert_ne!(fresh[0], fresh[1], "two episode seeds, two networks");
    assert_eq!(fresh[0], fresh[2], "the same seed, the same network");
    let fixed = random_messages(&mut RandomSource::fixed(9), &[1, 2, 3]);
    assert!(fixed.iter().all(|m| *m == fixed[0]), "one network whatever the episode seed");
    assert!(fixed[0].iter().all(|v| v.is_finite() && *v != 0.0));
    assert_ne!(fixed[0], random_messages(&mut RandomSource::fixed(10), &[1])[0]);

    // A fixed network still samples each episode's actions from that episode's seed.
    let cfg = EnvConfig::Room(RoomConfig::default());
    let actions = |seed| {
        let mut env = cfg.build().unwrap();
        run_episode(env.as_mut(), &mut RandomSource::fixed(9), seed, 0, 0).actions
    };
    assert_ne!(actions(1), actions(2));
    assert_eq!(actions(1), actions(1));
}
