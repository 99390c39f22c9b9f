//! The StarCraft-like maps: one `check` helper per engine rule on hand-made scenes (maps written
//! inline), then per shipped map: sizes, determinism, the expert's and random win rates, and
//! the expert without its messages. `OFFCOMM_SLOW=1` runs 200 seeds per map instead of 10
//! (`cargo test --release -p offcomm-envs --test it smac::win_rates -- --nocapture` prints them).

use offcomm_envs::smac::map::Map;
use offcomm_envs::smac::{map_names, render::Painter, Smac};
use offcomm_envs::{
    make_source, run_episode, Env, EnvConfig, EnvError, EnvSpec, Episode, SmacConfig, Source,
};

/// A scene: `units` is TOML of `[[allies]]`/`[[enemies]]` groups, `extra` top-level keys.
fn scene(extra: &str, units: &str) -> Smac {
    let text = format!("episode_limit = 20\n{extra}\n{units}");
    Smac::with_map(Map::parse("scene", &text).unwrap(), 3, true)
}

/// Steps `env` with `actions` for every step (`None`: stop for the living, no-op for the dead).
fn run(env: &mut Smac, steps: usize, actions: Option<&[u16]>) -> (f32, Option<offcomm_envs::StepOutcome>) {
    let n = env.layout().n_agents;
    let na = env.layout().n_actions;
    let mut total = 0.0;
    let mut last = None;
    for _ in 0..steps {
        let mut avail = vec![0u8; n * na];
        env.avail(&mut avail);
        let a: Vec<u16> = match actions {
            Some(a) => a.to_vec(),
            None => (0..n).map(|i| if avail[i * na + 1] == 1 { 1 } else { 0 }).collect(),
        };
        let out = env.step(&a);
        total += out.reward;
        last = Some(out);
        if out.terminated || out.truncated {
            break;
        }
    }
    (total, last)
}

fn unit(env: &Smac, k: usize) -> (f32, f32, f32, f32, bool) {
    let u = &env.world().units[k];
    (u.x, u.y, u.hp, u.shield, u.alive)
}

const DUMMY: &str = "[edits.roach]\nsight = 0.1\n";
/// A blind roach that two marine shots kill.
const WEAK: &str = "[edits.roach]\nsight = 0.1\nhp = 10.0\n";

/// `attacker` (an ally at (10, 10)) attacks `target` (an enemy at `dx` east, blind, holding)
/// for `steps` steps: the target ends with `hp` and `shield`.
#[track_caller]
fn check_attack(attacker: &str, target: &str, dx: f32, steps: usize, hp: f32, shield: f32) {
    let edits = format!("[edits.{target}]\nsight = 0.1\n");
    let units = format!(
        "[[allies]]\nunit = \"{attacker}\"\nspawn = {{ at = [10.0, 10.0] }}\n\
         [[enemies]]\nunit = \"{target}\"\nspawn = {{ at = [{}, 10.0] }}\n\
         [[enemies]]\nunit = \"roach\"\nspawn = {{ at = [30.0, 30.0] }}\n",
        10.0 + dx
    );
    let extra = if target == "roach" { edits } else { format!("{edits}{DUMMY}") };
    let mut env = scene(&extra, &units);
    let t = if target == "roach" { 1 } else { (1..3).find(|&k| env.world().ty(k).name == target).unwrap() };
    run(&mut env, steps, Some(&[6 + (t - 1) as u16]));
    let (_, _, got_hp, got_shield, _) = unit(&env, t);
    assert!(
        (got_hp - hp).abs() < 1e-3 && (got_shield - shield).abs() < 1e-3,
        "{attacker} on {target} for {steps} steps: hp {got_hp} shield {got_shield}, expected {hp} {shield}"
    );
}

#[test]
fn damage_armor_shields_and_cooldowns() {
    // marine 6 vs roach armor 1: 5 per shot; cooldown 0.861 s: shots at loops 0, 14, 28
    check_attack("marine", "roach", 2.0, 1, 140.0, 0.0);
    check_attack("marine", "roach", 2.0, 2, 135.0, 0.0);
    check_attack("marine", "roach", 2.0, 4, 130.0, 0.0);
    // zealot 8 x 2: shields absorb first and ignore armor
    check_attack("marine", "zealot", 2.0, 1, 100.0, 44.0);
    check_attack("zealot", "roach", 1.0, 1, 131.0, 0.0);
    // marauder 10 + 10 vs armored, minus armor 1
    check_attack("marauder", "roach", 2.0, 1, 126.0, 0.0);
    check_attack("marauder", "zealot", 2.0, 1, 100.0, 40.0);
    // ultralisk 35 on a zealot: 35 to shields; the second hit 15 to shields, 20 - 1 to health
    check_attack("ultralisk", "zealot", 1.5, 1, 100.0, 15.0);
    check_attack("ultralisk", "zealot", 1.5, 2, 81.0, 0.0);
    // out of weapon range the attacker walks in first: the zealot 5 away reaches melee range
    // (0.1 + radii 1.0) after 28 loops and strikes at loop 29
    check_attack("zealot", "roach", 5.0, 3, 145.0, 0.0);
    check_attack("zealot", "roach", 5.0, 4, 131.0, 0.0);
}

#[test]
fn shields_regenerate_after_ten_seconds() {
    let mut env = scene(
        DUMMY,
        "[[allies]]\nunit = \"roach\"\nspawn = { at = [2.0, 2.0] }\n\
         [[enemies]]\nunit = \"zealot\"\nspawn = { at = [20.0, 20.0] }\n\
         [[enemies]]\nunit = \"roach\"\nspawn = { at = [30.0, 30.0] }\n[edits.zealot]\nsight = 0.1\n",
    );
    let z = 1;
    env.world_mut().damage(z, 30.0, 1);
    env.rescore();
    run(&mut env, 19, None); // 9.5 s: nothing yet
    assert_eq!(unit(&env, z).3, 20.0);
    run(&mut env, 1, None); // 10 s
    assert!(unit(&env, z).3 > 20.0 && unit(&env, z).3 < 20.2, "{}", unit(&env, z).3);
}

/// A medivac with `energy` heals a marine missing `missing` hp for `steps`: the marine ends
/// with `hp` (give or take `tol`), the medivac with `energy_after` plus its regeneration.
#[track_caller]
fn check_heal(energy: f32, missing: f32, steps: usize, hp: f32, energy_after: f32, tol: f32) {
    let mut env = scene(
        DUMMY,
        "[[allies]]\nunit = \"marine\"\nspawn = { at = [10.0, 10.0] }\n\
         [[allies]]\nunit = \"medivac\"\nspawn = { at = [12.0, 10.0] }\n\
         [[enemies]]\nunit = \"roach\"\nspawn = { at = [30.0, 30.0] }\n",
    );
    env.world_mut().units[0].hp -= missing;
    env.world_mut().units[1].energy = energy;
    env.rescore();
    run(&mut env, steps, Some(&[1, 6]));
    let (m, e) = (env.world().units[0].hp, env.world().units[1].energy);
    let regen = 0.5625 * 0.5 * steps as f32;
    assert!(
        (m - hp).abs() <= tol + 1e-3 && (e - energy_after - regen).abs() < 0.05 + tol,
        "energy {energy}, missing {missing}: marine {m}, energy {e}"
    );
}

#[test]
fn medivac_heals_for_energy() {
    check_heal(50.0, 20.0, 1, 29.5, 48.5, 0.0); // 9 hp/s for 1 energy per 3 hp
    check_heal(50.0, 20.0, 4, 43.0, 44.0, 0.0);
    check_heal(50.0, 2.0, 2, 45.0, 49.333, 0.0); // stops at full health
                                                 // energy runs out: 3 hp for the 1 energy, and a little more for what regenerates meanwhile
    check_heal(1.0, 20.0, 1, 28.4, -0.28, 0.4);
}

#[test]
fn baneling_explosion_splash() {
    // the baneling at (10, 10) attacks the marine 1 east: splash 2.2 to each edge
    let mut env = scene(
        "",
        "[[allies]]\nunit = \"baneling\"\nspawn = { at = [10.0, 10.0] }\n\
         [[allies]]\nunit = \"marine\"\nspawn = { at = [9.0, 10.0] }\n\
         [[enemies]]\nunit = \"marine\"\nspawn = { at = [11.0, 10.0] }\n\
         [[enemies]]\nunit = \"marine\"\nspawn = { at = [10.0, 12.5] }\n\
         [[enemies]]\nunit = \"roach\"\nspawn = { at = [8.0, 8.5] }\n\
         [[enemies]]\nunit = \"marine\"\nspawn = { at = [13.0, 10.0] }\n\
         [[enemies]]\nunit = \"medivac\"\nspawn = { at = [10.0, 10.0] }\n\
         [edits.marine]\nsight = 0.1\n[edits.roach]\nsight = 0.1\n",
    );
    let w = env.world();
    let find = |x: f32, y: f32| (0..w.units.len()).find(|&k| w.units[k].x == x && w.units[k].y == y).unwrap();
    let (e_near, e_up, roach, e_far) = (find(11.0, 10.0), find(10.0, 12.5), find(8.0, 8.5), find(13.0, 10.0));
    let medivac = (0..w.units.len()).find(|&k| w.ty(k).name == "medivac").unwrap();
    let (ally, bane) = (find(9.0, 10.0), find(10.0, 10.0));
    assert_eq!((ally, bane), (0, 1), "agents sorted by unit type: the marine first");
    run(&mut env, 1, Some(&[1, 6 + (e_near - 2) as u16]));
    let hp = |k| unit(&env, k).2;
    assert!(!unit(&env, bane).4, "the baneling dies");
    assert_eq!(hp(e_near), 10.0, "light: 16 + 19");
    assert_eq!(hp(e_up), 10.0, "2.5 away: edge 2.125 inside the splash");
    assert_eq!(hp(roach), 130.0, "armored: 16 - 1");
    assert_eq!(hp(e_far), 45.0, "3 away: edge 2.625 outside");
    assert_eq!(hp(medivac), 150.0, "flying units are not hit");
    assert_eq!(hp(ally), 45.0, "allies are not hit");
}

/// An agent at (10, 10) with an enemy roach at `dx` east: whether it sees it, and whether it
/// may attack it.
#[track_caller]
fn check_ranges(extra: &str, dx: f32, sees: bool, attackable: bool) {
    let mut env = scene(
        &format!("{extra}\n{DUMMY}"),
        &format!(
            "[[allies]]\nunit = \"marine\"\nspawn = {{ at = [10.0, 10.0] }}\n\
             [[enemies]]\nunit = \"roach\"\nspawn = {{ at = [{}, 10.0] }}\n",
            10.0 + dx
        ),
    );
    env.rescore();
    let l = env.layout();
    let mut obs = vec![0.0; l.obs_dim()];
    env.obs(&mut obs);
    let mut avail = vec![0; l.n_actions];
    env.avail(&mut avail);
    let f = &obs[l.enemies_at()..l.enemies_at() + l.enemy_feats()];
    assert_eq!((f[1] > 0.0, avail[6] == 1), (sees, attackable), "{extra} dx {dx}: {f:?}");
    assert_eq!(f[0] == 1.0, sees && attackable);
}

#[test]
fn sight_and_shoot_ranges() {
    check_ranges("", 5.9, true, true);
    check_ranges("", 6.1, true, false);
    check_ranges("", 8.9, true, false);
    check_ranges("", 9.1, false, false);
    check_ranges("sight_range = 3.0", 2.9, true, true);
    check_ranges("sight_range = 3.0", 3.1, false, true); // attack reaches beyond sight
    check_ranges("shoot_range = 2.0", 2.1, true, false);
    check_ranges("[edits.marine]\nsight = 4.0", 4.1, false, true);
}

/// An ally of `kind` at `at` takes `action` for `steps`: it ends at `to`.
#[track_caller]
fn check_move(kind: &str, at: (f32, f32), action: u16, steps: usize, to: (f32, f32)) {
    let mut env = scene(
        DUMMY,
        &format!(
            "[[allies]]\nunit = \"{kind}\"\nspawn = {{ at = [{}, {}] }}\n\
             [[enemies]]\nunit = \"roach\"\nspawn = {{ at = [30.0, 30.0] }}\n",
            at.0, at.1
        ),
    );
    for _ in 0..steps {
        let mut avail = vec![0; env.layout().n_actions];
        env.avail(&mut avail);
        let a = if avail[action as usize] == 1 { action } else { 1 };
        run(&mut env, 1, Some(&[a]));
    }
    let (x, y, ..) = unit(&env, 0);
    assert!(
        (x - to.0).abs() < 1e-3 && (y - to.1).abs() < 1e-3,
        "{kind} {action}: at ({x}, {y}), expected {to:?}"
    );
}

#[test]
fn movement() {
    check_move("marine", (10.0, 10.0), 2, 1, (10.0, 11.125)); // north, 2.25 * 0.5
    check_move("marine", (10.0, 10.0), 3, 2, (10.0, 7.75)); // south
    check_move("baneling", (10.0, 10.0), 4, 1, (11.25, 10.0)); // east, 2.5 * 0.5
    check_move("marine", (10.0, 10.0), 5, 1, (8.875, 10.0)); // west
    check_move("marine", (10.0, 10.0), 1, 3, (10.0, 10.0)); // stop
                                                            // near the wall: a move is available while the cell 1 ahead is in the map, and the unit
                                                            // stops at its radius from the edge
    check_move("marine", (10.0, 30.5), 2, 3, (10.0, 31.625));
    check_move("marine", (0.9, 10.0), 5, 3, (0.9, 10.0));
}

#[test]
fn separation() {
    let env = scene(
        "[edits.observer]\nspeed = 0.0\n[edits.roach]\nsight = 0.1\n",
        "[[allies]]\nunit = \"zealot\"\ncount = 4\nspawn = { at = [10.0, 10.0] }\n\
         [[allies]]\nunit = \"medivac\"\nspawn = { at = [10.0, 10.0] }\n\
         [[allies]]\nunit = \"observer\"\nspawn = { at = [20.0, 20.0] }\n\
         [[allies]]\nunit = \"overseer\"\nspawn = { at = [20.0, 20.0] }\n\
         [[allies]]\nunit = \"marine\"\nspawn = { at = [0.0, 31.9] }\n\
         [[enemies]]\nunit = \"roach\"\nspawn = { at = [10.0, 10.0] }\n",
    );
    let w = env.world();
    let ground: Vec<usize> = (0..w.units.len()).filter(|&k| !w.ty(k).flying).collect();
    for &a in &ground {
        for &b in &ground {
            if a < b {
                let min = w.ty(a).radius + w.ty(b).radius;
                let d = w.units[a].dist(&w.units[b]);
                assert!(d >= min - 1e-3, "{a} and {b} overlap: {d} < {min}");
            }
        }
    }
    let find = |name: &str| (0..w.units.len()).find(|&k| w.ty(k).name == name).unwrap();
    let (medivac, observer, overseer, marine) =
        (find("medivac"), find("observer"), find("overseer"), find("marine"));
    assert_eq!((w.units[medivac].x, w.units[medivac].y), (10.0, 10.0), "flying over ground units");
    assert_eq!((w.units[observer].x, w.units[observer].y), (20.0, 20.0), "an immobile unit is not pushed");
    assert!(w.units[overseer].dist(&w.units[observer]) >= 1.5 - 1e-3, "the overseer moved aside");
    assert_eq!((w.units[marine].x, w.units[marine].y), (0.375, 31.625), "kept inside the map");
}

/// A scene with one agent (a marine at (10, 10)) and `enemies` (TOML groups) run with the agent
/// attacking the first roach every step it can, else stopping: the episode's return and its end.
#[track_caller]
fn check_end(extra: &str, enemies: &str, ret: f32, terminated: bool, truncated: bool) {
    let mut env =
        scene(extra, &format!("[[allies]]\nunit = \"marine\"\nspawn = {{ at = [10.0, 10.0] }}\n{enemies}"));
    let na = env.spec().n_actions as usize;
    let roach = (1..env.world().units.len()).find(|&k| env.world().ty(k).name == "roach").unwrap();
    let attack = 6 + roach - 1;
    let mut total = 0.0;
    let o = loop {
        let mut avail = vec![0; na];
        env.avail(&mut avail);
        let a = if avail[attack] == 1 {
            attack
        } else if avail[1] == 1 {
            1
        } else {
            0
        };
        let o = env.step(&[a as u16]);
        total += o.reward;
        if o.terminated || o.truncated {
            break o;
        }
    };
    assert!((total - ret).abs() < 1e-3, "return {total}, expected {ret}, after {} steps", env.steps());
    assert_eq!((o.terminated, o.truncated), (terminated, truncated));
}

#[test]
fn reward_win_loss_draw() {
    // a perfect episode: the one target killed, 20 in all
    check_end(WEAK, "[[enemies]]\nunit = \"roach\"\nspawn = { at = [13.0, 10.0] }\n", 20.0, true, false);
    // a medivac that cannot fight is no target: killing the roach wins with the medivac alive
    check_end(
        WEAK,
        "[[enemies]]\nunit = \"roach\"\nspawn = { at = [13.0, 10.0] }\n\
         [[enemies]]\nunit = \"medivac\"\nspawn = { at = [30.0, 30.0] }\n",
        20.0,
        true,
        false,
    );
    // loss: the marine dies to a roach it barely scratches; reward 5 per shot it landed
    let (max, hit) = (200.0 + 10.0 + 145.0, 5.0);
    // the roach's third hit, at loop 65, kills the marine, which fired at loops 1, 15, .., 57
    let shots = 5.0;
    check_end(
        "[edits.roach]\ndamage = 15.0",
        "[[enemies]]\nunit = \"roach\"\nspawn = { at = [13.0, 10.0] }\n",
        shots * hit * 20.0 / max,
        true,
        false,
    );
    // draw: a target out of reach and blind; the limit truncates
    check_end(DUMMY, "[[enemies]]\nunit = \"roach\"\nspawn = { at = [30.0, 30.0] }\n", 0.0, false, true);
}

#[test]
fn messages_stop_at_the_comm_range() {
    let mut env = scene(
        &format!("comm_range = 5.0\n{DUMMY}"),
        "[[allies]]\nunit = \"marine\"\nspawn = { at = [10.0, 10.0] }\n\
         [[allies]]\nunit = \"marine\"\nspawn = { at = [14.0, 10.0] }\n\
         [[allies]]\nunit = \"marine\"\nspawn = { at = [20.0, 10.0] }\n\
         [[enemies]]\nunit = \"roach\"\nspawn = { at = [30.0, 30.0] }\n",
    );
    env.rescore();
    let sent = vec![1.0; 3 * 3 * 3];
    let mut got = vec![0.0; sent.len()];
    env.deliver(&sent, &mut got);
    let arrived: Vec<bool> = (0..9).map(|k| got[k * 3] == 1.0).collect();
    #[rustfmt::skip]
    assert_eq!(arrived, [true, true, false, true, true, false, false, false, true]);
}

// ---- the shipped maps ----

fn cfg(map: &str) -> EnvConfig {
    EnvConfig::Smac(SmacConfig::new(map))
}

fn seeds() -> u64 {
    if std::env::var_os("OFFCOMM_SLOW").is_some() {
        200
    } else {
        10
    }
}

/// Only a win reaches the maximum return, 20.
fn won(ep: &Episode) -> bool {
    ep.ret() > 20.0 - 1e-3
}

fn win_rate(map: &str, source: &mut dyn Source, seeds: u64) -> f64 {
    let mut env = cfg(map).build().unwrap();
    let wins = (0..seeds).filter(|&s| won(&run_episode(&mut *env, source, s, 0, s))).count();
    wins as f64 / seeds as f64
}

/// A source whose messages are all zero: the protocol without its channel.
struct Muted(Box<dyn Source>);

impl Source for Muted {
    fn name(&self) -> &str {
        self.0.name()
    }
    fn begin(&mut self, spec: &EnvSpec, seed: u64) {
        self.0.begin(spec, seed)
    }
    fn communicate(&mut self, obs: &[f32], sent: &mut [f32]) {
        self.0.communicate(obs, sent);
        sent.fill(0.0);
    }
    fn act(&mut self, obs: &[f32], received: &[f32], avail: &[u8], actions: &mut [u16]) {
        let zeros = vec![0.0; received.len()];
        self.0.act(obs, &zeros, avail, actions)
    }
}

#[test]
fn sizes_per_map() {
    // (map, n, obs_dim, state_dim, n_actions), worked out from the layouts in smac/mod.rs
    let want = [
        ("3b_vs_1h1m", 3, 42, 33, 8),
        ("1o10b_vs_1r", 11, 98, 83, 7),
        ("5z_vs_1ul", 5, 49, 40, 7),
        ("MMM", 10, 162, 130, 16),
        ("1o2r_vs_4r", 3, 58, 45, 10),
        ("6o1b_vs_1r", 7, 73, 62, 7),
    ];
    assert_eq!(want.map(|w| w.0).to_vec(), map_names());
    for (map, n, obs, state, actions) in want {
        let spec = cfg(map).build().unwrap().spec();
        assert_eq!(
            (spec.name.as_str(), spec.n_agents, spec.obs_dim, spec.state_dim, spec.n_actions, spec.comm_dim),
            (format!("smac-{map}").as_str(), n, obs, state, actions, 3),
            "{map}"
        );
    }
    // without the own position the layout is SMAC v1's exactly: 2 floats fewer
    let mut c = SmacConfig::new("MMM");
    c.obs_own_pos = false;
    assert_eq!(EnvConfig::Smac(c).build().unwrap().spec().obs_dim, 160);
}

#[test]
fn same_seed_same_episode() {
    for map in map_names() {
        let c = cfg(map);
        let mut env = c.build().unwrap();
        for name in ["expert", "random"] {
            let mut s = make_source(name, &c).unwrap();
            let a = run_episode(&mut *env, &mut *s, 7, 0, 0);
            let b = run_episode(&mut *env, &mut *s, 7, 0, 0);
            assert_eq!(a, b, "{map} {name}");
            let differ = (0..8).any(|k| run_episode(&mut *env, &mut *s, k, 0, 0).obs != a.obs);
            assert!(differ, "{map} {name}: seeds 0..8 all gave the episode of seed 7");
        }
    }
}

/// Over the seeds, the expert wins at least `expert_min`, random at most 0.1, and the expert
/// with its messages zeroed at most `muted_max` (and less than with them).
#[track_caller]
fn check_win_rates(map: &str, expert_min: f64, muted_max: f64) {
    let (n, c) = (seeds(), cfg(map));
    let expert = win_rate(map, &mut *make_source("expert", &c).unwrap(), n);
    let random = win_rate(map, &mut *make_source("random", &c).unwrap(), n);
    let muted = win_rate(map, &mut Muted(make_source("expert", &c).unwrap()), n);
    println!("{map:12} over {n} seeds: expert {expert:.3}, random {random:.3}, expert muted {muted:.3}");
    assert!(expert >= expert_min, "{map}: expert wins {expert}");
    assert!(random <= 0.1, "{map}: random wins {random}");
    assert!(muted <= muted_max && muted < expert, "{map}: muted expert wins {muted}");
}

// Measured over 200 seeds (OFFCOMM_SLOW=1, release): expert / random / muted expert
// 3b_vs_1h1m 0.950 / 0 / 0; 1o10b_vs_1r 1.0 / 0 / 0; 5z_vs_1ul 0.930 / 0 / 0.295;
// MMM 1.0 / 0 / 0.070; 1o2r_vs_4r 0.575 / 0.005 / 0.100 (limited by the 50-step limit: 1.0
// with 100 steps); 6o1b_vs_1r 1.0 / 0 / 0.
#[test]
fn win_rates_3b_vs_1h1m() {
    check_win_rates("3b_vs_1h1m", 0.85, 0.05);
}
#[test]
fn win_rates_1o10b_vs_1r() {
    check_win_rates("1o10b_vs_1r", 0.9, 0.05);
}
#[test]
fn win_rates_5z_vs_1ul() {
    check_win_rates("5z_vs_1ul", 0.8, 0.5);
}
#[test]
fn win_rates_mmm() {
    check_win_rates("MMM", 0.9, 0.3);
}
#[test]
fn win_rates_1o2r_vs_4r() {
    check_win_rates("1o2r_vs_4r", 0.4, 0.3);
}
#[test]
fn win_rates_6o1b_vs_1r() {
    check_win_rates("6o1b_vs_1r", 0.95, 0.05);
}

#[test]
fn episodes_are_valid_and_perfect_wins_sum_to_20() {
    for map in map_names() {
        let c = cfg(map);
        let mut env = c.build().unwrap();
        let mut s = make_source("expert", &c).unwrap();
        let ep = (0..10).map(|k| run_episode(&mut *env, &mut *s, k, 0, k)).find(won).expect(map);
        assert!((ep.ret() - 20.0).abs() < 1e-3 && ep.terminated.last() == Some(&1), "{map}");
        ep.validate().unwrap();
        assert!(ep.reward.iter().all(|&r| r >= 0.0), "{map}: rewards are positive only");
    }
}

#[test]
fn config_and_errors() {
    let parse = |t: &str| toml::from_str::<EnvConfig>(t).map_err(|e| e.to_string());
    let c = parse("name = \"smac\"\nmap = \"MMM\"\nsight_range = 4\nepisode_limit = 60").unwrap();
    let spec = c.build().unwrap().spec();
    assert_eq!((spec.n_agents, spec.episode_limit), (10, 60));
    assert_eq!(parse(&toml::to_string(&c).unwrap()).unwrap(), c);
    assert!(parse("name = \"smac\"\nmap = \"MMM\"\nsight = 4").unwrap_err().contains("sight"));
    let err = parse("name = \"smac\"\nmap = \"8m\"").unwrap().build().err().unwrap();
    assert_eq!(err, EnvError::UnknownMap { name: "8m".into(), valid: map_names() });
    assert!(err.to_string().starts_with("unknown smac map `8m`: the maps are 3b_vs_1h1m, "));
    let err = parse("name = \"smac\"\nmap = \"MMM\"\nshoot_range = -1").unwrap().build().err().unwrap();
    assert!(err.to_string().contains("`shoot_range`"), "{err}");
    assert!(matches!(make_source("expert1", &c).err(), Some(EnvError::WrongEnv { .. })));
    let mut no_pos = SmacConfig::new("MMM");
    no_pos.obs_own_pos = false;
    let err = make_source("expert", &EnvConfig::Smac(no_pos)).err().unwrap();
    assert!(err.to_string().contains("obs_own_pos"), "{err}");
    let bad =
        Map::parse("x", "episode_limit = 5\n[[allies]]\nunit = \"zergling\"\nspawn = { at = [1.0, 1.0] }");
    assert!(bad.unwrap_err().to_string().contains("unknown unit `zergling`"));
}

#[test]
fn render_draws_every_kept_step() {
    let c = SmacConfig::new("3b_vs_1h1m");
    let mut env = Smac::new(&c).unwrap();
    let mut s = make_source("expert", &EnvConfig::Smac(c.clone())).unwrap();
    let ep = run_episode(&mut env, &mut *s, 1, 0, 0);
    let img = Painter::new(&c).unwrap().strip(&ep, 5, 4);
    let frames = (ep.steps as usize).div_ceil(5) + 1;
    let (cols, rows) = (frames.min(4) as u32, frames.div_ceil(4) as u32);
    assert_eq!((img.width, img.height), (cols * 388 + 4, rows * 388 + 4));
    assert_eq!(img.rgba.len(), (img.width * img.height * 4) as usize);
    // agents are drawn blue: some strongly blue pixels exist
    assert!(img.rgba.chunks(4).any(|p| p[2] > 200 && p[0] < 160 && p[1] < 160));
}

#[test]
fn collection_configs_name_smac_sources() {
    for map in map_names() {
        let path = format!("{}/../config/{map}-expert-random.toml", env!("CARGO_MANIFEST_DIR"));
        let text = std::fs::read_to_string(&path).unwrap();
        let doc: toml::Table = toml::from_str(&text).unwrap();
        let env: EnvConfig = doc["env"].clone().try_into().unwrap();
        assert_eq!(env, cfg(map), "{path}");
        let collect = doc["collect"].as_table().unwrap();
        assert_eq!(collect["episodes"].as_integer(), Some(100), "{path}");
        for s in collect["sources"].as_array().unwrap() {
            make_source(s.as_str().unwrap(), &env).unwrap();
        }
    }
}
