//! StarCraft-like micromanagement maps (paper section 6, appendix D.2) on a small 2-D unit
//! simulator that follows SMAC v1's conventions as `shared/design/benchmark.md`, section "3.
//! StarCraft-like maps", fixes them. The maps are data (`maps/*.toml`, see [`map`]); this
//! file is the environment: actions, observations, state, reward and the end of an episode.
//!
//! Units and time:
//! - Distances in SC2 map units on a 32 x 32 map, `x` to the east, `y` to the north; time in
//!   game loops of 1/16 game second ("normal" speed), 8 loops per step (0.5 s). Everything is
//!   computed in loops, so an episode depends on its seed alone, never on the machine.
//! - Sight, shoot range (action availability) and communication range are centre to centre,
//!   as SMAC measures them; weapon, heal and splash ranges are edge to edge, as SC2 does.
//!
//! The choices `benchmark.md` leaves open, fixed here:
//! - Orders last a step. `stop` holds still and does not fire (no auto-acquire: agents act
//!   only through their actions); a move walks towards the point 2 away for the whole step
//!   (`speed * 0.5` per step, so never the full 2); `attack j` walks into weapon range of
//!   enemy j and fires whenever the cooldown allows; the medivac's `6 + j` walks into heal
//!   range of ally j and heals it while it is injured and energy lasts. A move is available
//!   when the cell half a move ahead is inside the map (SMAC's `can_move`); a unit that
//!   cannot move (speed 0) has no moves. An attack needs a living target within shoot range
//!   that the weapon can hit (banelings, zealots, roaches, marauders, ultralisks and reapers
//!   hit only ground units; marines and hydralisks both); a heal a living biological ally in
//!   shoot range other than itself.
//! - Banelings detonate as soon as their target's edge is inside the splash radius (2.2); the
//!   splash hits enemy ground units only (SC2 banelings spare their own side) and the baneling
//!   dies.
//! - Everything a unit does in a loop happens simultaneously: hits are applied after all units
//!   have acted, so a baneling shot in the loop it explodes still explodes.
//! - Separation: after every loop, each pair of living units of the same layer (ground or
//!   flying) that overlap (centre distance below the sum of their radii) is pushed apart by
//!   half the overlap each; a unit that cannot move is never pushed. Units stay inside the map.
//! - The scripted enemy AI issues its orders once per step, like the agents, from what its
//!   units see then (see [`sim::World::enemy_ai`]): a fighting unit attacks the nearest agent
//!   unit in its sight that it can hit, else walks to its attack-move point (or back to its
//!   spawn when the map gives none); a medivac heals the most injured friend in sight, else
//!   follows the nearest fighting friend.
//! - Sight: a map's `sight_range` applies to every unit on both sides; without one, agents see
//!   9 (SMAC) and enemies their SC2 sight; a map's edit of a unit's sight wins over both.
//! - Targets: the enemies that can fight (have a weapon or explode). Win: every target dead
//!   (3b_vs_1h1m: only the medivac left), also when the last agents died in the same step
//!   (banelings die by exploding). Loss: no living agent can fight (SMAC's "only the medivac
//!   left", generalised: an overseer or observers alone cannot win). Terminal win or loss sets
//!   `terminated`; reaching the limit first is a draw (`truncated`).
//! - Reward (positive only): every point of a target's health and shield lost below the lowest
//!   it has been this episode (so healing and shield regeneration never pay twice), +10 per
//!   target killed, +200 for a win, all times `20 / max_reward` with `max_reward = 10 *
//!   targets + 200 + their max health and shield`: a perfect episode sums to exactly 20.
//!   Damage to enemies that cannot fight (a medivac) is not rewarded.
//!
//! Observation of agent i (`obs_dim` floats; all zeros for a dead agent), SMAC v1's layout:
//! 4 move flags; per enemy `[attackable, dist/sr, dx/sr, dy/sr, health, shield?, type]`; per
//! other ally `[visible, dist/sr, dx/sr, dy/sr, health, shield?, type]`; own `[health,
//! shield?, type]`, then `[x/32, y/32]` when `obs_own_pos` (the one addition, on by default: a
//! protocol that sends positions needs a shared frame, and SMAC v1 gives agents none; SMACv2
//! adds the same feature). `sr` is the agent's sight; units outside it or dead are zeros;
//! health and shield are fractions of the maximum; `shield` is present for the enemies when
//! an enemy type has shields and for the allies when an ally type has; `type` is a one-hot
//! over the map's unit types, absent when the map has one type.
//!
//! State (`state_dim` floats): per ally `[health, cooldown or energy, (x - 16)/32, (y -
//! 16)/32, shield?, type]` (cooldown as a fraction of the weapon's, a medivac's energy as a
//! fraction of its maximum, 0 for units with neither), then per enemy `[health, (x - 16)/32,
//! (y - 16)/32, shield?, type]`; dead units are zeros. Positions can be read back from it
//! (`x = 16 + 32 * s`), which is what [`render`] does.
//!
//! Actions: 0 no-op (dead agents only), 1 stop, 2-5 move north, south, east, west, `6 + j`
//! attack enemy j (a medivac: heal ally j); `n_actions = 6 + max(enemies, allies if an ally
//! heals)`. Messages: delivered unchanged, except where the map has a `comm_range`:
//! `m_ij` reaches j only while agents i and j are within it (i = j always).

pub mod expert;
pub mod map;
pub mod render;
pub mod sim;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use offcomm_wire::EnvSpec;

use crate::{Env, EnvError, StepOutcome};
pub use expert::SmacExpert;
pub use map::{map_names, Map, MAPS, MAP_SIZE};
use sim::{Order, World, LOOPS_PER_STEP};

/// SMAC's move amount per step, and the agents' default sight and shoot range.
pub const MOVE_AMOUNT: f32 = 2.0;
pub const DEFAULT_SIGHT: f32 = 9.0;
/// Actions before the attack actions: no-op, stop, 4 moves.
pub const N_NO_ATTACK: usize = 6;
/// Reward of a perfect episode.
pub const REWARD_SCALE: f32 = 20.0;

/// The `[env]` table of a StarCraft-like map (`name = "smac"`). Keys other than `map` override
/// the map file's values.
#[derive(Deserialize, Serialize, Debug, Clone, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SmacConfig {
    /// Which map: one of [`MAPS`] (`3b_vs_1h1m`, `1o10b_vs_1r`, `5z_vs_1ul`, `MMM`,
    /// `1o2r_vs_4r`, `6o1b_vs_1r`).
    pub map: String,
    /// Width of one message m_ij in floats, at least 1 (the experts use 3).
    #[serde(default = "default_comm_dim")]
    pub comm_dim: u32,
    /// Most steps of an episode (0.5 game seconds each); left out, the map's.
    #[serde(default)]
    pub episode_limit: Option<u32>,
    /// Every unit's sight, distance units; left out, the map's.
    #[serde(default)]
    pub sight_range: Option<f32>,
    /// Reach of attack and heal actions for availability, distance units; left out, the map's.
    #[serde(default)]
    pub shoot_range: Option<f32>,
    /// Messages reach only agents within this distance; left out, the map's (most maps: none).
    #[serde(default)]
    pub comm_range: Option<f32>,
    /// Append the agent's own position `[x/32, y/32]` to its observation (see the module docs).
    #[serde(default = "yes")]
    pub obs_own_pos: bool,
}

fn default_comm_dim() -> u32 {
    3
}
fn yes() -> bool {
    true
}

impl SmacConfig {
    /// The map with its defaults.
    pub fn new(map: &str) -> SmacConfig {
        SmacConfig {
            map: map.to_string(),
            comm_dim: default_comm_dim(),
            episode_limit: None,
            sight_range: None,
            shoot_range: None,
            comm_range: None,
            obs_own_pos: true,
        }
    }

    /// The map with this config's overrides applied, checked.
    pub fn resolve(&self) -> Result<Map, EnvError> {
        let mut map = Map::named(&self.map)?;
        let bad = |why: &str| Err(EnvError::Map { map: self.map.clone(), why: why.to_string() });
        if self.comm_dim == 0 || self.comm_dim > 256 {
            return Err(EnvError::Invalid {
                key: "comm_dim",
                got: self.comm_dim as u64,
                why: "must be in 1..=256".into(),
            });
        }
        if let Some(l) = self.episode_limit {
            if l == 0 || l > 1 << 20 {
                return Err(EnvError::Invalid {
                    key: "episode_limit",
                    got: l as u64,
                    why: "must be in 1..=1048576".into(),
                });
            }
            map.episode_limit = l;
        }
        for (key, v) in [
            ("sight_range", self.sight_range),
            ("shoot_range", self.shoot_range),
            ("comm_range", self.comm_range),
        ] {
            if v.is_some_and(|v| !(v.is_finite() && v > 0.0)) {
                return bad(&format!("env key `{key}` must be a positive number"));
            }
        }
        map.sight_range = self.sight_range.or(map.sight_range);
        map.shoot_range = self.shoot_range.unwrap_or(map.shoot_range);
        map.comm_range = self.comm_range.or(map.comm_range);
        Ok(map)
    }
}

/// Sizes and offsets of the observation and state of a map.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Layout {
    pub n_agents: usize,
    pub n_enemies: usize,
    /// Width of the type one-hot (0 when the map has one type).
    pub type_bits: usize,
    pub ally_shield: bool,
    pub enemy_shield: bool,
    pub own_pos: bool,
    pub n_actions: usize,
}

impl Layout {
    pub fn new(map: &Map, own_pos: bool) -> Layout {
        let n = map.allies.len();
        let m = map.enemies.len();
        let heals = map.allies.iter().any(|s| map.types[s.ty].heal.is_some());
        Layout {
            n_agents: n,
            n_enemies: m,
            type_bits: if map.types.len() > 1 { map.types.len() } else { 0 },
            ally_shield: map.allies.iter().any(|s| map.types[s.ty].shield > 0.0),
            enemy_shield: map.enemies.iter().any(|s| map.types[s.ty].shield > 0.0),
            own_pos,
            n_actions: N_NO_ATTACK + if heals { m.max(n) } else { m },
        }
    }
    pub fn enemy_feats(&self) -> usize {
        5 + self.enemy_shield as usize + self.type_bits
    }
    pub fn ally_feats(&self) -> usize {
        5 + self.ally_shield as usize + self.type_bits
    }
    pub fn own_feats(&self) -> usize {
        1 + self.ally_shield as usize + self.type_bits + 2 * self.own_pos as usize
    }
    /// Offsets of the enemy, ally and own blocks in an observation row.
    pub fn enemies_at(&self) -> usize {
        4
    }
    pub fn allies_at(&self) -> usize {
        4 + self.n_enemies * self.enemy_feats()
    }
    pub fn own_at(&self) -> usize {
        self.allies_at() + (self.n_agents - 1) * self.ally_feats()
    }
    pub fn obs_dim(&self) -> usize {
        self.own_at() + self.own_feats()
    }
    pub fn ally_state(&self) -> usize {
        4 + self.ally_shield as usize + self.type_bits
    }
    pub fn enemy_state(&self) -> usize {
        3 + self.enemy_shield as usize + self.type_bits
    }
    pub fn state_dim(&self) -> usize {
        self.n_agents * self.ally_state() + self.n_enemies * self.enemy_state()
    }
}

/// A StarCraft-like map as an [`Env`]; see the module documentation for every rule.
pub struct Smac {
    map: Map,
    layout: Layout,
    comm_dim: u32,
    name: String,
    world: World,
    /// Per enemy: counts for the win and the reward.
    target: Vec<bool>,
    /// Per enemy: lowest health + shield so far this episode.
    low: Vec<f32>,
    was_alive: Vec<bool>,
    max_reward: f32,
    t: u32,
    done: bool,
    /// Scratch: per agent, availability row.
    avail: Vec<u8>,
}

impl Smac {
    /// The map of `cfg`, reset with seed 0.
    pub fn new(cfg: &SmacConfig) -> Result<Smac, EnvError> {
        Ok(Smac::with_map(cfg.resolve()?, cfg.comm_dim, cfg.obs_own_pos))
    }

    /// A map of one's own (from [`Map::parse`]), reset with seed 0; `comm_dim` at least 1.
    pub fn with_map(map: Map, comm_dim: u32, obs_own_pos: bool) -> Smac {
        assert!(comm_dim >= 1, "comm_dim must be at least 1");
        let layout = Layout::new(&map, obs_own_pos);
        let world = World::spawn(&map, DEFAULT_SIGHT, &mut ChaCha8Rng::seed_from_u64(0));
        let target: Vec<bool> =
            world.units[layout.n_agents..].iter().map(|u| map.types[u.ty].fights()).collect();
        let mut env = Smac {
            name: format!("smac-{}", map.name),
            comm_dim,
            layout,
            world,
            low: vec![0.0; layout.n_enemies],
            was_alive: vec![true; layout.n_enemies],
            max_reward: 0.0,
            target,
            t: 0,
            done: false,
            avail: vec![0; layout.n_agents * layout.n_actions],
            map,
        };
        env.reset(0);
        env
    }

    pub fn layout(&self) -> Layout {
        self.layout
    }

    pub fn map(&self) -> &Map {
        &self.map
    }

    /// The simulator (hidden state: for tests, tools and rendering, never for a policy).
    pub fn world(&self) -> &World {
        &self.world
    }

    /// Mutable access to the simulator, to set up a scene by hand in tests; call
    /// [`Smac::rescore`] after changing health so the reward starts from the new values.
    pub fn world_mut(&mut self) -> &mut World {
        &mut self.world
    }

    /// Restarts the reward's bookkeeping from the current health and shields.
    pub fn rescore(&mut self) {
        let n = self.layout.n_agents;
        for (e, u) in self.world.units[n..].iter().enumerate() {
            self.low[e] = if u.alive { u.hp + u.shield } else { 0.0 };
            self.was_alive[e] = u.alive;
        }
        self.done = false;
        self.fill_avail();
    }

    /// Steps taken this episode.
    pub fn steps(&self) -> u32 {
        self.t
    }

    /// The step's availability, into `self.avail`.
    fn fill_avail(&mut self) {
        let mut avail = std::mem::take(&mut self.avail);
        self.write_avail(&mut avail);
        self.avail = avail;
    }

    fn write_avail(&self, out: &mut [u8]) {
        let Layout { n_agents: n, n_actions: na, .. } = self.layout;
        out.fill(0);
        let w = &self.world;
        let shoot = self.map.shoot_range;
        for (i, row) in out.chunks_exact_mut(na).enumerate() {
            let u = &w.units[i];
            if !u.alive {
                row[0] = 1;
                continue;
            }
            row[1] = 1;
            let t = w.ty(i);
            if t.speed > 0.0 {
                let m = MOVE_AMOUNT / 2.0;
                let inside = |x: f32, y: f32| (0.0..MAP_SIZE).contains(&x) && (0.0..MAP_SIZE).contains(&y);
                row[2] = inside(u.x, u.y + m) as u8;
                row[3] = inside(u.x, u.y - m) as u8;
                row[4] = inside(u.x + m, u.y) as u8;
                row[5] = inside(u.x - m, u.y) as u8;
            }
            if t.heal.is_some() {
                for j in 0..n {
                    let o = &w.units[j];
                    if j != i && o.alive && w.ty(j).biological && u.dist(o) <= shoot {
                        row[N_NO_ATTACK + j] = 1;
                    }
                }
            } else if t.fights() {
                for e in 0..self.layout.n_enemies {
                    let o = &w.units[n + e];
                    if o.alive && t.hits(w.ty(n + e)) && u.dist(o) <= shoot {
                        row[N_NO_ATTACK + e] = 1;
                    }
                }
            }
        }
    }

    fn type_hot(&self, out: &mut [f32], ty: usize) {
        if self.layout.type_bits > 0 {
            out[ty] = 1.0;
        }
    }
}

impl Env for Smac {
    fn spec(&self) -> EnvSpec {
        EnvSpec {
            name: self.name.clone(),
            n_agents: self.layout.n_agents as u32,
            obs_dim: self.layout.obs_dim() as u32,
            state_dim: self.layout.state_dim() as u32,
            n_actions: self.layout.n_actions as u32,
            comm_dim: self.comm_dim,
            episode_limit: self.map.episode_limit,
        }
    }

    fn reset(&mut self, seed: u64) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        self.world = World::spawn(&self.map, DEFAULT_SIGHT, &mut rng);
        let n = self.layout.n_agents;
        self.max_reward = 200.0;
        for (e, u) in self.world.units[n..].iter().enumerate() {
            let t = &self.map.types[u.ty];
            self.target[e] = t.fights();
            if self.target[e] {
                self.max_reward += 10.0 + t.hp + t.shield;
            }
        }
        self.t = 0;
        self.rescore();
    }

    fn obs(&self, out: &mut [f32]) {
        let l = self.layout;
        let d = l.obs_dim();
        assert_eq!(out.len(), l.n_agents * d, "obs buffer must hold n * obs_dim floats");
        out.fill(0.0);
        let w = &self.world;
        let n = l.n_agents;
        for (i, row) in out.chunks_exact_mut(d).enumerate() {
            let u = &w.units[i];
            if !u.alive {
                continue;
            }
            let av = &self.avail[i * l.n_actions..(i + 1) * l.n_actions];
            for k in 0..4 {
                row[k] = av[2 + k] as f32;
            }
            let sr = u.sight;
            for e in 0..l.n_enemies {
                let o = &w.units[n + e];
                let dist = u.dist(o);
                if !o.alive || dist >= sr {
                    continue;
                }
                let f = &mut row[l.enemies_at() + e * l.enemy_feats()..][..l.enemy_feats()];
                let t = w.ty(n + e);
                f[0] = av[N_NO_ATTACK + e] as f32;
                f[1] = dist / sr;
                f[2] = (o.x - u.x) / sr;
                f[3] = (o.y - u.y) / sr;
                f[4] = o.hp / t.hp;
                let mut k = 5;
                if l.enemy_shield {
                    f[5] = if t.shield > 0.0 { o.shield / t.shield } else { 0.0 };
                    k = 6;
                }
                self.type_hot(&mut f[k..], o.ty);
            }
            let mut slot = 0;
            for j in 0..n {
                if j == i {
                    continue;
                }
                let o = &w.units[j];
                let dist = u.dist(o);
                if o.alive && dist < sr {
                    let f = &mut row[l.allies_at() + slot * l.ally_feats()..][..l.ally_feats()];
                    let t = w.ty(j);
                    f[0] = 1.0;
                    f[1] = dist / sr;
                    f[2] = (o.x - u.x) / sr;
                    f[3] = (o.y - u.y) / sr;
                    f[4] = o.hp / t.hp;
                    let mut k = 5;
                    if l.ally_shield {
                        f[5] = if t.shield > 0.0 { o.shield / t.shield } else { 0.0 };
                        k = 6;
                    }
                    self.type_hot(&mut f[k..], o.ty);
                }
                slot += 1;
            }
            let f = &mut row[l.own_at()..];
            let t = w.ty(i);
            f[0] = u.hp / t.hp;
            let mut k = 1;
            if l.ally_shield {
                f[1] = if t.shield > 0.0 { u.shield / t.shield } else { 0.0 };
                k = 2;
            }
            self.type_hot(&mut f[k..], u.ty);
            k += l.type_bits;
            if l.own_pos {
                f[k] = u.x / MAP_SIZE;
                f[k + 1] = u.y / MAP_SIZE;
            }
        }
    }

    fn state(&self, out: &mut [f32]) {
        let l = self.layout;
        assert_eq!(out.len(), l.state_dim(), "state buffer must hold state_dim floats");
        out.fill(0.0);
        let w = &self.world;
        let c = MAP_SIZE / 2.0;
        let (allies, enemies) = out.split_at_mut(l.n_agents * l.ally_state());
        for (i, f) in allies.chunks_exact_mut(l.ally_state()).enumerate() {
            let u = &w.units[i];
            if !u.alive {
                continue;
            }
            let t = w.ty(i);
            f[0] = u.hp / t.hp;
            f[1] = match (&t.weapon, &t.heal) {
                (Some(wp), _) => u.cooldown / wp.cooldown,
                (None, Some(h)) => u.energy / h.energy_max,
                _ => 0.0,
            };
            f[2] = (u.x - c) / MAP_SIZE;
            f[3] = (u.y - c) / MAP_SIZE;
            let mut k = 4;
            if l.ally_shield {
                f[4] = if t.shield > 0.0 { u.shield / t.shield } else { 0.0 };
                k = 5;
            }
            self.type_hot(&mut f[k..], u.ty);
        }
        for (e, f) in enemies.chunks_exact_mut(l.enemy_state()).enumerate() {
            let u = &w.units[l.n_agents + e];
            if !u.alive {
                continue;
            }
            let t = w.ty(l.n_agents + e);
            f[0] = u.hp / t.hp;
            f[1] = (u.x - c) / MAP_SIZE;
            f[2] = (u.y - c) / MAP_SIZE;
            let mut k = 3;
            if l.enemy_shield {
                f[3] = if t.shield > 0.0 { u.shield / t.shield } else { 0.0 };
                k = 4;
            }
            self.type_hot(&mut f[k..], u.ty);
        }
    }

    fn avail(&self, out: &mut [u8]) {
        assert_eq!(out.len(), self.avail.len(), "avail buffer must hold n * n_actions flags");
        out.copy_from_slice(&self.avail);
    }

    fn deliver(&self, sent: &[f32], received: &mut [f32]) {
        received.copy_from_slice(sent);
        let Some(range) = self.map.comm_range else { return };
        let n = self.layout.n_agents;
        let c = self.comm_dim as usize;
        for i in 0..n {
            for j in 0..n {
                if i != j && self.world.units[i].dist(&self.world.units[j]) > range {
                    received[(i * n + j) * c..][..c].fill(0.0);
                }
            }
        }
    }

    fn success(&self) -> Option<bool> {
        Some(self.won() == Some(true))
    }

    fn step(&mut self, actions: &[u16]) -> StepOutcome {
        assert!(!self.done, "step after the episode ended: reset first");
        let l = self.layout;
        assert_eq!(actions.len(), l.n_agents, "one action per agent");
        for (i, &a) in actions.iter().enumerate() {
            let a = a as usize;
            assert!(
                a < l.n_actions && self.avail[i * l.n_actions + a] == 1,
                "action {a} of agent {i} is not available"
            );
            let u = &self.world.units[i];
            let order = match a {
                0 | 1 => Order::Hold,
                2 => Order::Move(u.x, u.y + MOVE_AMOUNT),
                3 => Order::Move(u.x, u.y - MOVE_AMOUNT),
                4 => Order::Move(u.x + MOVE_AMOUNT, u.y),
                5 => Order::Move(u.x - MOVE_AMOUNT, u.y),
                _ if self.world.ty(i).heal.is_some() => Order::Heal(a - N_NO_ATTACK),
                _ => Order::Attack(l.n_agents + a - N_NO_ATTACK),
            };
            self.world.units[i].order = order;
        }
        self.world.enemy_ai();
        for _ in 0..LOOPS_PER_STEP {
            self.world.tick();
        }
        self.t += 1;
        self.score()
    }
}

impl Smac {
    /// Reward and end of the step just simulated.
    fn score(&mut self) -> StepOutcome {
        let n = self.layout.n_agents;
        let mut raw = 0.0;
        let mut win = true;
        for (e, u) in self.world.units[n..].iter().enumerate() {
            if !self.target[e] {
                continue;
            }
            let now = if u.alive { u.hp + u.shield } else { 0.0 };
            if now < self.low[e] {
                raw += self.low[e] - now;
                self.low[e] = now;
            }
            if self.was_alive[e] && !u.alive {
                raw += 10.0;
            }
            self.was_alive[e] = u.alive;
            win &= !u.alive;
        }
        let can_fight = (0..n).any(|i| self.world.units[i].alive && self.world.ty(i).fights());
        let loss = !win && !can_fight;
        if win {
            raw += 200.0;
        }
        let terminated = win || loss;
        let truncated = !terminated && self.t >= self.map.episode_limit;
        self.done = terminated || truncated;
        self.fill_avail();
        StepOutcome { reward: raw * REWARD_SCALE / self.max_reward, terminated, truncated }
    }

    /// The outcome so far: `Some(true)` won, `Some(false)` lost, `None` still going or a draw.
    pub fn won(&self) -> Option<bool> {
        let n = self.layout.n_agents;
        let win = self.world.units[n..].iter().zip(&self.target).all(|(u, &t)| !t || !u.alive);
        let can_fight = (0..n).any(|i| self.world.units[i].alive && self.world.ty(i).fights());
        if win {
            Some(true)
        } else if !can_fight {
            Some(false)
        } else {
            None
        }
    }
}
