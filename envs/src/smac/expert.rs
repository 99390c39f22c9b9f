//! The `expert` source of the StarCraft-like maps: one scripted strategy per map (the map
//! file's `expert` key) with a hand-designed protocol. Decentralised: agent j acts on its
//! observation, the messages it received this step and its own memory, plus what anyone knows
//! from the map file (unit stats, fixed spawn points, the corners a unit may start at).
//!
//! Messages use the first 3 floats and are broadcast (the environment drops what is out of
//! range). Protocols:
//! - `strike_together` (3b_vs_1h1m): each baneling walks to a staging point 2.75 from the
//!   hydralisk's (fixed) spawn on its own side, outside the hydralisk's sight, and sends
//!   `[1, 0, 0]` while on its way and `[2, 0, 0]` once there. When every living baneling says 2
//!   (all see the same flags, so all decide in the same step) they all step in and explode.
//! - `overseer_ring` (1o10b_vs_1r): the overseer sends the roach's position `[3, x/32, y/32]`;
//!   the banelings take slots on an arc 4.9 from it (outside its sight 4), send `[1|2, 0, 0]`
//!   as above, and attack together when all are in place.
//! - `overseer_spot` (1o2r_vs_4r): the overseer sends the reapers' centre `[3, x/32, y/32]`;
//!   the roaches walk there and shoot from beyond the reapers' sight, each sending its target
//!   `[2, j + 1, 0]` so that both shoot the same reaper (the lowest proposed index).
//! - `zealot_rally` (5z_vs_1ul): a zealot that sees the ultralisk sends `[1, x/32, y/32]`;
//!   the others run to it and all attack.
//! - `focus_fire` (MMM): a unit that sees enemies proposes the weakest one it sees as
//!   `[j + 1 + h/2, x/32, y/32]` (h its health fraction); everyone attacks the weakest
//!   proposal it can reach, else the nearest enemy it sees, else walks to the proposal; the
//!   medivac heals the most injured ally it sees.
//! - `relay` (6o1b_vs_1r): an observer that sees the roach, or hears of it, sends its side
//!   `[1, -1 | +1, 0]`; with the range, that reaches the next observer up the chain, one step
//!   per hop, and finally the baneling, which then rolls to that corner.
//!
//! Without the messages (zeroed) every strategy waits where the protocol would have told it
//! what to do: the tests use that to show that the maps need communication.

use offcomm_wire::EnvSpec;

use super::map::{Map, Place, PointSpec, MAP_SIZE};
use super::{Layout, SmacConfig, DEFAULT_SIGHT, N_NO_ATTACK};
use crate::{EnvError, Source};

const STOP: u16 = 1;
/// Move actions and their directions.
const MOVES: [(u16, f32, f32); 4] = [(2, 0.0, 1.0), (3, 0.0, -1.0), (4, 1.0, 0.0), (5, -1.0, 0.0)];

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Strategy {
    StrikeTogether,
    OverseerRing,
    OverseerSpot,
    ZealotRally,
    FocusFire,
    Relay,
}

/// Names a map file's `expert` key may take.
pub const STRATEGIES: [&str; 6] =
    ["strike_together", "overseer_ring", "overseer_spot", "zealot_rally", "focus_fire", "relay"];

/// A unit another agent sees, decoded; positions are absolute.
#[derive(Debug, Clone, Copy)]
struct Seen {
    idx: usize,
    x: f32,
    y: f32,
    dist: f32,
    health: f32,
    attackable: bool,
}

/// One agent's observation, decoded.
#[derive(Debug, Clone, Default)]
struct View {
    alive: bool,
    health: f32,
    shield: f32,
    x: f32,
    y: f32,
    enemies: Vec<Seen>,
    allies: Vec<Seen>,
}

/// What one agent remembers.
#[derive(Debug, Clone, Copy, Default)]
struct Mem {
    /// A point the protocol told it or it saw: the enemy, or a staging point.
    goal: Option<(f32, f32)>,
    stage: Option<(f32, f32)>,
    ready: bool,
    go: bool,
    /// relay: -1 left, +1 right, 0 unknown.
    side: f32,
    /// overseer_ring: the goal `stage` was computed for.
    stage_for: Option<(f32, f32)>,
    /// overseer_spot: the enemy a roach shoots, proposed to the other.
    target: Option<usize>,
}

/// The scripted expert of a map; label `expert`.
pub struct SmacExpert {
    map: Map,
    layout: Layout,
    strategy: Strategy,
    /// Unit type (index into the map's types) of each agent and each enemy, in env order.
    ally_ty: Vec<usize>,
    enemy_ty: Vec<usize>,
    sight: Vec<f32>,
    comm_dim: usize,
    mem: Vec<Mem>,
    views: Vec<View>,
    inbox: Vec<[f32; 3]>,
}

fn dist(a: (f32, f32), b: (f32, f32)) -> f32 {
    ((a.0 - b.0).powi(2) + (a.1 - b.1).powi(2)).sqrt()
}

impl SmacExpert {
    pub fn new(cfg: &SmacConfig) -> Result<SmacExpert, EnvError> {
        let map = cfg.resolve()?;
        let bad = |why: String| Err(EnvError::Map { map: map.name.clone(), why });
        let strategy = match map.expert.as_deref() {
            Some("strike_together") => Strategy::StrikeTogether,
            Some("overseer_ring") => Strategy::OverseerRing,
            Some("overseer_spot") => Strategy::OverseerSpot,
            Some("zealot_rally") => Strategy::ZealotRally,
            Some("focus_fire") => Strategy::FocusFire,
            Some("relay") => Strategy::Relay,
            Some(s) => {
                return bad(format!("unknown expert `{s}`: the experts are {}", STRATEGIES.join(", ")))
            }
            None => return bad("the map names no `expert` strategy".into()),
        };
        if !cfg.obs_own_pos {
            return bad("the expert needs its own position: set obs_own_pos = true".into());
        }
        if cfg.comm_dim < 3 {
            return bad(format!("the expert sends 3 floats but comm_dim is {}", cfg.comm_dim));
        }
        let sorted = |s: &[super::map::Spawn]| {
            let mut t: Vec<usize> = s.iter().map(|s| s.ty).collect();
            t.sort();
            t
        };
        let ally_ty = sorted(&map.allies);
        let enemy_ty = sorted(&map.enemies);
        let sight = ally_ty
            .iter()
            .map(|&t| {
                if map.sight_edited[t] {
                    map.types[t].sight
                } else {
                    map.sight_range.unwrap_or(DEFAULT_SIGHT)
                }
            })
            .collect();
        if strategy == Strategy::StrikeTogether && fixed_target(&map, &enemy_ty).is_none() {
            return bad("strike_together needs an enemy that fights spawned `at` a fixed point".into());
        }
        if strategy == Strategy::Relay && corners(&map).is_empty() {
            return bad("relay needs `[points.corner] choose = [...]`".into());
        }
        let layout = Layout::new(&map, true);
        let n = layout.n_agents;
        Ok(SmacExpert {
            map,
            layout,
            strategy,
            ally_ty,
            enemy_ty,
            sight,
            comm_dim: cfg.comm_dim as usize,
            mem: vec![Mem::default(); n],
            views: vec![View::default(); n],
            inbox: Vec::with_capacity(n),
        })
    }

    fn decode(&self, j: usize, row: &[f32]) -> View {
        let l = self.layout;
        let own = &row[l.own_at()..];
        let health = own[0];
        let k = 1 + l.ally_shield as usize + l.type_bits;
        let (x, y) = (own[k] * MAP_SIZE, own[k + 1] * MAP_SIZE);
        let sr = self.sight[j];
        let shield = if l.ally_shield { own[1] } else { 0.0 };
        let mut v =
            View { alive: health > 0.0, health, shield, x, y, enemies: Vec::new(), allies: Vec::new() };
        for e in 0..l.n_enemies {
            let f = &row[l.enemies_at() + e * l.enemy_feats()..];
            if f[1] > 0.0 || f[4] > 0.0 {
                v.enemies.push(Seen {
                    idx: e,
                    x: x + f[2] * sr,
                    y: y + f[3] * sr,
                    dist: f[1] * sr,
                    health: f[4],
                    attackable: f[0] > 0.5,
                });
            }
        }
        for s in 0..l.n_agents - 1 {
            let f = &row[l.allies_at() + s * l.ally_feats()..];
            if f[0] > 0.5 {
                let idx = if s < j { s } else { s + 1 };
                v.allies.push(Seen {
                    idx,
                    x: x + f[2] * sr,
                    y: y + f[3] * sr,
                    dist: f[1] * sr,
                    health: f[4],
                    attackable: false,
                });
            }
        }
        v
    }

    fn name_of(&self, j: usize) -> &str {
        &self.map.types[self.ally_ty[j]].name
    }

    /// Distance agent j walks in one step.
    fn step_len(&self, j: usize) -> f32 {
        self.map.types[self.ally_ty[j]].speed * 0.5
    }

    /// The action (stop or a move) whose end point is nearest `goal`, keeping out of the
    /// circle `avoid` where possible; stop wins ties.
    fn steer(
        &self,
        j: usize,
        v: &View,
        goal: (f32, f32),
        avoid: Option<((f32, f32), f32)>,
        av: &[u8],
    ) -> u16 {
        let s = self.step_len(j);
        let r = self.map.types[self.ally_ty[j]].radius;
        let cost = |p: (f32, f32)| {
            let mut c = dist(p, goal);
            if let Some((centre, rad)) = avoid {
                let d = dist(p, centre);
                if d < rad {
                    c += 100.0 + (rad - d) * 10.0;
                }
            }
            c
        };
        let mut best = (STOP, cost((v.x, v.y)));
        for (a, dx, dy) in MOVES {
            if av[a as usize] == 0 {
                continue;
            }
            let p = ((v.x + dx * s).clamp(r, MAP_SIZE - r), (v.y + dy * s).clamp(r, MAP_SIZE - r));
            let c = cost(p);
            if c < best.1 - 1e-4 {
                best = (a, c);
            }
        }
        best.0
    }

    /// The message agent i sends to everyone this step.
    fn message(&self, i: usize, v: &View) -> [f32; 3] {
        let mem = &self.mem[i];
        let flag = if mem.ready { 2.0 } else { 1.0 };
        let pos = |x: f32, y: f32| [3.0, x / MAP_SIZE, y / MAP_SIZE];
        match self.strategy {
            Strategy::StrikeTogether => [flag, 0.0, 0.0],
            Strategy::OverseerRing | Strategy::OverseerSpot if self.name_of(i) == "overseer" => {
                let seen: Vec<&Seen> = v.enemies.iter().filter(|e| self.fights(e.idx)).collect();
                if seen.is_empty() {
                    return [0.0; 3];
                }
                let k = seen.len() as f32;
                pos(seen.iter().map(|e| e.x).sum::<f32>() / k, seen.iter().map(|e| e.y).sum::<f32>() / k)
            }
            Strategy::OverseerRing => [flag, 0.0, 0.0],
            Strategy::OverseerSpot => match mem.target {
                Some(e) => [2.0, e as f32 + 1.0, 0.0],
                None => [0.0; 3],
            },
            Strategy::ZealotRally => match v.enemies.first() {
                Some(e) => [1.0, e.x / MAP_SIZE, e.y / MAP_SIZE],
                None => [0.0; 3],
            },
            Strategy::FocusFire => {
                let weakest = v
                    .enemies
                    .iter()
                    .filter(|e| self.fights(e.idx))
                    .min_by(|a, b| a.health.total_cmp(&b.health).then(a.idx.cmp(&b.idx)));
                match weakest {
                    Some(e) => {
                        [e.idx as f32 + 1.0 + 0.5 * e.health.min(0.999), e.x / MAP_SIZE, e.y / MAP_SIZE]
                    }
                    None => [0.0; 3],
                }
            }
            Strategy::Relay => {
                if mem.side != 0.0 {
                    [1.0, mem.side, 0.0]
                } else {
                    [0.0; 3]
                }
            }
        }
    }

    fn fights(&self, e: usize) -> bool {
        self.map.types[self.enemy_ty[e]].fights()
    }

    fn choose(&mut self, j: usize, av: &[u8]) -> u16 {
        let v = std::mem::take(&mut self.views[j]);
        let a = if v.alive { self.decide(j, &v, av) } else { 0 };
        self.views[j] = v;
        a
    }

    fn decide(&mut self, j: usize, v: &View, av: &[u8]) -> u16 {
        let attack = |e: usize| N_NO_ATTACK as u16 + e as u16;
        let can = |e: usize| av[N_NO_ATTACK + e] == 1;
        let inbox = std::mem::take(&mut self.inbox);
        let a = match self.strategy {
            Strategy::StrikeTogether => {
                let (h, hp) = fixed_target(&self.map, &self.enemy_ty).expect("checked");
                let stage = *self.mem[j].stage.get_or_insert_with(|| {
                    let (dx, dy) = (v.x - hp.0, v.y - hp.1);
                    let d = (dx * dx + dy * dy).sqrt().max(1e-3);
                    let clamp = |c: f32| c.clamp(0.5, MAP_SIZE - 0.5);
                    (clamp(hp.0 + dx / d * 2.75), clamp(hp.1 + dy / d * 2.75))
                });
                self.together(j, v, av, &inbox, h, hp, stage, 2.1)
            }
            Strategy::OverseerRing if self.name_of(j) == "overseer" => {
                match v.enemies.iter().find(|e| self.fights(e.idx)) {
                    Some(e) => self.steer(j, v, (e.x, e.y), None, av),
                    None => STOP,
                }
            }
            Strategy::OverseerRing => {
                let target = (0..self.layout.n_enemies).find(|&e| self.fights(e)).unwrap_or(0);
                if let Some(e) = v.enemies.iter().find(|e| e.idx == target) {
                    self.mem[j].goal = Some((e.x, e.y));
                }
                if let Some(m) = inbox.iter().find(|m| m[0] == 3.0) {
                    self.mem[j].goal = Some((m[1] * MAP_SIZE, m[2] * MAP_SIZE));
                }
                match self.mem[j].goal {
                    None => STOP,
                    Some(r) => {
                        if self.mem[j].stage_for != Some(r) {
                            let bane = |t: &usize| self.map.types[*t].name == "baneling";
                            let first = self.ally_ty.iter().position(bane).unwrap_or(0);
                            let count = self.ally_ty.iter().filter(|t| bane(t)).count();
                            self.mem[j].stage = Some(ring_slot(r, 4.9, j - first, count));
                            self.mem[j].stage_for = Some(r);
                        }
                        let slot = self.mem[j].stage.expect("just set");
                        self.together(j, v, av, &inbox, target, r, slot, 4.5)
                    }
                }
            }
            Strategy::OverseerSpot if self.name_of(j) == "overseer" => {
                let seen: Vec<&Seen> = v.enemies.iter().collect();
                if seen.is_empty() {
                    STOP
                } else {
                    let k = seen.len() as f32;
                    let c = (
                        seen.iter().map(|e| e.x).sum::<f32>() / k,
                        seen.iter().map(|e| e.y).sum::<f32>() / k,
                    );
                    self.steer(j, v, c, None, av)
                }
            }
            Strategy::OverseerSpot => {
                if let Some(m) = inbox.iter().find(|m| m[0] == 3.0) {
                    self.mem[j].goal = Some((m[1] * MAP_SIZE, m[2] * MAP_SIZE));
                }
                if let Some(e) = v.enemies.first() {
                    self.mem[j].goal = Some((e.x, e.y));
                }
                let proposed =
                    inbox.iter().filter(|m| m[0] == 2.0).map(|m| m[1] as usize - 1).filter(|&e| can(e)).min();
                let target = proposed.or((0..self.layout.n_enemies).find(|&e| can(e)));
                self.mem[j].target = target;
                match (target, self.mem[j].goal) {
                    (Some(e), _) => attack(e),
                    (None, Some(g)) => self.steer(j, v, g, None, av),
                    (None, None) => STOP,
                }
            }
            Strategy::ZealotRally => {
                if let Some(m) = inbox.iter().find(|m| m[0] == 1.0) {
                    self.mem[j].goal = Some((m[1] * MAP_SIZE, m[2] * MAP_SIZE));
                }
                if let Some(e) = v.enemies.first() {
                    self.mem[j].goal = Some((e.x, e.y));
                }
                if let Some(a) = self.dodge(j, v, av) {
                    a
                } else {
                    match (0..self.layout.n_enemies).find(|&e| can(e)) {
                        Some(e) if v.enemies.iter().any(|s| s.idx == e) || self.mem[j].goal.is_some() => {
                            attack(e)
                        }
                        _ => match self.mem[j].goal {
                            Some(g) => self.steer(j, v, g, None, av),
                            None => STOP,
                        },
                    }
                }
            }
            Strategy::FocusFire if self.map.types[self.ally_ty[j]].heal.is_some() => {
                let hurt = v
                    .allies
                    .iter()
                    .filter(|a| a.health < 1.0 && av[N_NO_ATTACK + a.idx] == 1)
                    .min_by(|a, b| a.health.total_cmp(&b.health));
                match hurt {
                    Some(a) => N_NO_ATTACK as u16 + a.idx as u16,
                    None => STOP,
                }
            }
            Strategy::FocusFire => {
                let focus = inbox
                    .iter()
                    .filter(|m| m[0] >= 1.0)
                    .map(|m| (m[0].floor() as usize - 1, m[0].fract(), (m[1] * MAP_SIZE, m[2] * MAP_SIZE)))
                    .min_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
                let reachable = inbox
                    .iter()
                    .filter(|m| m[0] >= 1.0)
                    .map(|m| (m[0].floor() as usize - 1, m[0].fract()))
                    .filter(|&(e, _)| can(e))
                    .min_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
                let nearest =
                    v.enemies.iter().filter(|e| e.attackable).min_by(|a, b| a.dist.total_cmp(&b.dist));
                match (reachable, nearest, focus) {
                    (Some((e, _)), _, _) => attack(e),
                    (None, Some(e), _) => attack(e.idx),
                    (None, None, Some((_, _, p))) => self.steer(j, v, p, None, av),
                    _ => STOP,
                }
            }
            Strategy::Relay => {
                if let Some(e) = v.enemies.first() {
                    self.mem[j].side = if e.x < MAP_SIZE / 2.0 { -1.0 } else { 1.0 };
                }
                if let Some(m) = inbox.iter().find(|m| m[0] == 1.0 && m[1] != 0.0) {
                    self.mem[j].side = m[1].signum();
                }
                let mobile = self.map.types[self.ally_ty[j]].speed > 0.0;
                match v.enemies.first() {
                    Some(e) if e.attackable => attack(e.idx),
                    _ if !mobile || self.mem[j].side == 0.0 => STOP,
                    _ => {
                        let side = self.mem[j].side;
                        let corner = corners(&self.map)
                            .into_iter()
                            .find(|c| (c.0 - MAP_SIZE / 2.0).signum() == side)
                            .unwrap_or((MAP_SIZE / 2.0, 0.0));
                        self.steer(j, v, corner, None, av)
                    }
                }
            }
        };
        self.inbox = inbox;
        a
    }

    /// zealot_rally's dance: the zealot the ultralisk will pick (the nearest to it), once its
    /// shields are gone and its health is low, steps back while another zealot is close to the
    /// ultralisk, which then turns to that one; the damage is spread and more zealots live.
    fn dodge(&self, j: usize, v: &View, av: &[u8]) -> Option<u16> {
        let e = v.enemies.first()?;
        let me = e.dist;
        let close = v.allies.iter().filter(|a| dist((a.x, a.y), (e.x, e.y)) < 3.0).count();
        let nearest = v.allies.iter().all(|a| dist((a.x, a.y), (e.x, e.y)) > me - 0.05);
        if !(nearest && close >= 1 && v.shield <= 0.0 && v.health < 0.8) {
            return None;
        }
        let away = ((v.x - e.x) / me.max(1e-3), (v.y - e.y) / me.max(1e-3));
        Some(self.steer(j, v, (v.x + away.0 * 3.0, v.y + away.1 * 3.0), None, av))
    }

    /// Wait at `stage` (out of the circle `keep_out` around the target), say when there, and go
    /// for target `e` at `tp` with everyone once everyone is there.
    #[allow(clippy::too_many_arguments)]
    fn together(
        &mut self,
        j: usize,
        v: &View,
        av: &[u8],
        inbox: &[[f32; 3]],
        e: usize,
        tp: (f32, f32),
        stage: (f32, f32),
        keep_out: f32,
    ) -> u16 {
        let attack = N_NO_ATTACK as u16 + e as u16;
        let flags: Vec<f32> = inbox.iter().map(|m| m[0]).filter(|&f| f == 1.0 || f == 2.0).collect();
        if !flags.is_empty() && flags.iter().all(|&f| f == 2.0) {
            self.mem[j].go = true;
        }
        if av[attack as usize] == 1 && (self.mem[j].go || v.enemies.iter().any(|s| s.idx == e)) {
            return attack;
        }
        if self.mem[j].go {
            return self.steer(j, v, tp, None, av);
        }
        let a = self.steer(j, v, stage, Some((tp, keep_out)), av);
        if a == STOP {
            self.mem[j].ready = true;
        }
        a
    }
}

/// The first enemy that fights, with its fixed spawn point.
fn fixed_target(map: &Map, enemy_ty: &[usize]) -> Option<(usize, (f32, f32))> {
    let e = enemy_ty.iter().position(|&t| map.types[t].fights())?;
    let ty = enemy_ty[e];
    map.enemies.iter().find(|s| s.ty == ty).and_then(|s| match s.place {
        Place::At([x, y]) => Some((e, (x, y))),
        _ => None,
    })
}

/// The candidates of `[points.corner]`.
fn corners(map: &Map) -> Vec<(f32, f32)> {
    map.points
        .iter()
        .find(|(n, _)| n == "corner")
        .map(|(_, p)| match p {
            PointSpec::Choose(ps) => ps.iter().map(|[x, y]| (*x, *y)).collect(),
            _ => Vec::new(),
        })
        .unwrap_or_default()
}

/// Slot `k` of `count` evenly spread over the longest arc of the circle of radius `rad` around
/// `c` that lies inside the map (with a margin of 0.6).
fn ring_slot(c: (f32, f32), rad: f32, k: usize, count: usize) -> (f32, f32) {
    const N: usize = 360;
    let at = |i: usize| {
        let a = i as f32 * std::f32::consts::TAU / N as f32;
        (c.0 + rad * a.cos(), c.1 + rad * a.sin())
    };
    let inside = |i: usize| {
        let (x, y) = at(i % N);
        (0.6..MAP_SIZE - 0.6).contains(&x) && (0.6..MAP_SIZE - 0.6).contains(&y)
    };
    // longest run of inside angles, going round the circle once
    let (mut best, mut best_len) = (0, 0);
    match (0..N).find(|&i| !inside(i)) {
        None => {
            best_len = N;
        }
        Some(start) => {
            let mut run = 0;
            for i in start..start + N {
                if inside(i) {
                    run += 1;
                    if run > best_len {
                        best_len = run;
                        best = i + 1 - run;
                    }
                } else {
                    run = 0;
                }
            }
        }
    }
    let pos = best as f32 + (k as f32 + 0.5) * best_len as f32 / count.max(1) as f32;
    at(pos.round() as usize % N)
}

impl Source for SmacExpert {
    fn name(&self) -> &str {
        "expert"
    }

    fn begin(&mut self, spec: &EnvSpec, _seed: u64) {
        assert_eq!(spec.n_agents as usize, self.layout.n_agents, "expert made for another map");
        assert_eq!(spec.obs_dim as usize, self.layout.obs_dim(), "expert made for another map");
        self.comm_dim = spec.comm_dim as usize;
        self.mem.fill(Mem::default());
    }

    fn communicate(&mut self, obs: &[f32], sent: &mut [f32]) {
        let (n, c, d) = (self.layout.n_agents, self.comm_dim, self.layout.obs_dim());
        sent.fill(0.0);
        for (i, row) in obs.chunks_exact(d).enumerate() {
            self.views[i] = self.decode(i, row);
            if !self.views[i].alive {
                continue;
            }
            let m = self.message(i, &self.views[i]);
            for j in 0..n {
                sent[(i * n + j) * c..][..3].copy_from_slice(&m);
            }
        }
    }

    fn act(&mut self, obs: &[f32], received: &[f32], avail: &[u8], actions: &mut [u16]) {
        let (n, c, d, na) =
            (self.layout.n_agents, self.comm_dim, self.layout.obs_dim(), self.layout.n_actions);
        for (j, row) in obs.chunks_exact(d).enumerate() {
            self.views[j] = self.decode(j, row);
            self.inbox.clear();
            for i in 0..n {
                let m = &received[(i * n + j) * c..][..3];
                self.inbox.push([m[0], m[1], m[2]]);
            }
            let ok = &avail[j * na..(j + 1) * na];
            let mut a = self.choose(j, ok);
            if ok[a as usize] == 0 {
                a = ok.iter().position(|&f| f != 0).unwrap_or(0) as u16;
            }
            actions[j] = a;
        }
    }
}
