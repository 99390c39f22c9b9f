//! The unit simulator: game loops of 1/16 game second, orders, weapons, healing, explosions,
//! shields, separation and the scripted enemy AI. Knows nothing of observations or rewards.

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::map::{Map, Place, PointSpec, Region, UnitType, MAP_SIZE};

/// Game loops per game second at "normal" speed.
pub const LOOPS_PER_SECOND: f32 = 16.0;
/// Game loops per environment step (SMAC's step_mul): 0.5 game seconds.
pub const LOOPS_PER_STEP: u32 = 8;
/// Loops without damage before shields regenerate (10 s), and their rate per second.
const SHIELD_DELAY: u32 = 160;
const SHIELD_REGEN: f32 = 2.0;
const DT: f32 = 1.0 / LOOPS_PER_SECOND;

/// What a unit is doing; agents' actions and the enemy AI set it once per step.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Order {
    Hold,
    /// Walk towards the point; hold once there.
    Move(f32, f32),
    /// Walk into range of the unit (an index into the world's units) and fire when ready.
    Attack(usize),
    /// Walk into heal range of the unit and heal it.
    Heal(usize),
}

#[derive(Debug, Clone)]
pub struct Unit {
    /// Index into the map's types.
    pub ty: usize,
    pub ally: bool,
    pub x: f32,
    pub y: f32,
    pub hp: f32,
    pub shield: f32,
    pub energy: f32,
    /// Seconds until the weapon is ready.
    pub cooldown: f32,
    /// Loops since it last took damage.
    pub since_damage: u32,
    pub order: Order,
    /// Enemies: where the scripted AI sends it when it sees no target.
    pub dest: (f32, f32),
    pub alive: bool,
    /// Sight, centre to centre (the map's sight or the unit's, see the map docs).
    pub sight: f32,
}

impl Unit {
    pub fn dist(&self, o: &Unit) -> f32 {
        ((self.x - o.x).powi(2) + (self.y - o.y).powi(2)).sqrt()
    }
}

/// One hit list entry of a loop; applied after every unit has acted, so units that act in the
/// same loop do so simultaneously (a baneling shot in the loop it explodes still explodes).
#[derive(Debug, Clone, Copy)]
struct Hit {
    target: usize,
    damage: f32,
    attacks: u32,
}

/// All units: agents first (in agent order), then enemies (in enemy order).
pub struct World {
    pub types: Vec<UnitType>,
    pub units: Vec<Unit>,
    pub n_allies: usize,
    hits: Vec<Hit>,
    exploded: Vec<usize>,
}

fn uniform(rng: &mut ChaCha8Rng, r: &Region) -> (f32, f32) {
    let u = |rng: &mut ChaCha8Rng, [a, b]: [f32; 2]| if b > a { rng.gen_range(a..b) } else { a };
    (u(rng, r[0]), u(rng, r[1]))
}

fn in_regions(rng: &mut ChaCha8Rng, rs: &[Region]) -> (f32, f32) {
    let k = rng.gen_range(0..rs.len());
    uniform(rng, &rs[k])
}

impl World {
    /// Places every unit of `map` from `rng` (points first, in name order, then allies and
    /// enemies in file order), sorts each side by unit type then `x` then `y` (as SMAC), and
    /// separates units that overlap.
    pub fn spawn(map: &Map, agent_sight: f32, rng: &mut ChaCha8Rng) -> World {
        let points: Vec<(f32, f32)> = map
            .points
            .iter()
            .map(|(_, p)| match p {
                PointSpec::Choose(ps) => {
                    let [x, y] = ps[rng.gen_range(0..ps.len())];
                    (x, y)
                }
                PointSpec::Uniform(r) => uniform(rng, r),
                PointSpec::Regions(rs) => in_regions(rng, rs),
            })
            .collect();
        let place = |p: &Place, rng: &mut ChaCha8Rng| match p {
            Place::At([x, y]) => (*x, *y),
            Place::Point(n) => points[map.points.iter().position(|(m, _)| m == n).expect("checked")],
            Place::Region(r) => uniform(rng, r),
            Place::Regions(rs) => in_regions(rng, rs),
        };
        let mut units = Vec::new();
        for (side, spawns) in [(true, &map.allies), (false, &map.enemies)] {
            let mut group: Vec<Unit> = spawns
                .iter()
                .map(|s| {
                    let t = &map.types[s.ty];
                    let (x, y) = place(&s.place, rng);
                    let dest = s.attack_to.as_ref().map(|p| place(p, rng)).unwrap_or((x, y));
                    let default_sight = if side { agent_sight } else { t.sight };
                    Unit {
                        ty: s.ty,
                        ally: side,
                        x,
                        y,
                        hp: t.hp,
                        shield: t.shield,
                        energy: t.heal.as_ref().map_or(0.0, |h| h.energy_start),
                        cooldown: 0.0,
                        since_damage: SHIELD_DELAY,
                        order: Order::Hold,
                        dest,
                        alive: true,
                        sight: if map.sight_edited[s.ty] {
                            t.sight
                        } else {
                            map.sight_range.unwrap_or(default_sight)
                        },
                    }
                })
                .collect();
            group.sort_by(|a, b| a.ty.cmp(&b.ty).then(a.x.total_cmp(&b.x)).then(a.y.total_cmp(&b.y)));
            units.extend(group);
        }
        let mut w = World {
            types: map.types.clone(),
            units,
            n_allies: map.allies.len(),
            hits: Vec::new(),
            exploded: Vec::new(),
        };
        for _ in 0..32 {
            w.separate();
        }
        w
    }

    pub fn ty(&self, u: usize) -> &UnitType {
        &self.types[self.units[u].ty]
    }

    /// Centre distance below which `u` fires at (or explodes on, or heals) `t`.
    pub fn reach(&self, u: usize, t: usize) -> f32 {
        let (a, b) = (self.ty(u), self.ty(t));
        if let Some(e) = &a.explode {
            return e.radius + b.radius;
        }
        let r = a.weapon.as_ref().map(|w| w.range).or(a.heal.as_ref().map(|h| h.range)).unwrap_or(0.0);
        r + a.radius + b.radius
    }

    /// The scripted AI's orders for every living enemy, from what it sees now: a healer heals
    /// the most injured biological friend in sight, else follows the nearest friend that
    /// fights; a unit that fights attacks the nearest agent unit in sight that it can hit, else
    /// walks to its destination (its attack-move point, or its spawn).
    pub fn enemy_ai(&mut self) {
        for e in self.n_allies..self.units.len() {
            if !self.units[e].alive {
                continue;
            }
            let t = self.ty(e);
            let u = &self.units[e];
            let order = if t.heal.is_some() {
                let injured = (self.n_allies..self.units.len())
                    .filter(|&k| k != e && self.can_heal(e, k) && u.dist(&self.units[k]) < u.sight)
                    .min_by(|&a, &b| self.health_frac(a).total_cmp(&self.health_frac(b)));
                match injured {
                    Some(k) => Order::Heal(k),
                    None => {
                        let friend = (self.n_allies..self.units.len())
                            .filter(|&k| k != e && self.units[k].alive && self.ty(k).fights())
                            .min_by(|&a, &b| u.dist(&self.units[a]).total_cmp(&u.dist(&self.units[b])));
                        match friend {
                            Some(k) if u.dist(&self.units[k]) > 1.0 => {
                                Order::Move(self.units[k].x, self.units[k].y)
                            }
                            _ => Order::Hold,
                        }
                    }
                }
            } else {
                let target = if t.fights() {
                    (0..self.n_allies)
                        .filter(|&k| {
                            let o = &self.units[k];
                            o.alive && t.hits(self.ty(k)) && u.dist(o) < u.sight
                        })
                        .min_by(|&a, &b| u.dist(&self.units[a]).total_cmp(&u.dist(&self.units[b])))
                } else {
                    None
                };
                match target {
                    Some(k) => Order::Attack(k),
                    None => {
                        let (dx, dy) = u.dest;
                        if ((u.x - dx).powi(2) + (u.y - dy).powi(2)).sqrt() > 0.5 {
                            Order::Move(dx, dy)
                        } else {
                            Order::Hold
                        }
                    }
                }
            };
            self.units[e].order = order;
        }
    }

    fn health_frac(&self, k: usize) -> f32 {
        self.units[k].hp / self.ty(k).hp
    }

    /// `h` could heal `k` now: alive, biological, injured, not itself.
    pub fn can_heal(&self, h: usize, k: usize) -> bool {
        let o = &self.units[k];
        h != k && o.alive && self.ty(k).biological && o.hp < self.ty(k).hp
    }

    /// Runs one game loop.
    pub fn tick(&mut self) {
        self.hits.clear();
        self.exploded.clear();
        for u in 0..self.units.len() {
            if self.units[u].alive {
                self.act(u);
            }
        }
        for h in std::mem::take(&mut self.hits) {
            self.damage(h.target, h.damage, h.attacks);
        }
        for &u in &self.exploded {
            self.units[u].alive = false;
            self.units[u].hp = 0.0;
        }
        for u in self.units.iter_mut() {
            if u.alive && u.hp <= 0.0 {
                u.alive = false;
                u.hp = 0.0;
                u.shield = 0.0;
            }
        }
        self.separate();
        for k in 0..self.units.len() {
            let t = &self.types[self.units[k].ty];
            let (max_shield, heal) = (t.shield, t.heal.as_ref().map(|h| (h.energy_regen, h.energy_max)));
            let u = &mut self.units[k];
            if !u.alive {
                continue;
            }
            u.cooldown = (u.cooldown - DT).max(0.0);
            u.since_damage = u.since_damage.saturating_add(1);
            if u.since_damage >= SHIELD_DELAY && u.shield < max_shield {
                u.shield = (u.shield + SHIELD_REGEN * DT).min(max_shield);
            }
            if let Some((regen, max)) = heal {
                u.energy = (u.energy + regen * DT).min(max);
            }
        }
    }

    /// Unit `u` carries out its order for one loop.
    fn act(&mut self, u: usize) {
        match self.units[u].order {
            Order::Hold => {}
            Order::Move(x, y) => {
                if self.walk(u, x, y, 0.0) {
                    self.units[u].order = Order::Hold;
                }
            }
            Order::Attack(t) => {
                if !self.units[t].alive {
                    self.units[u].order = Order::Hold;
                    return;
                }
                let reach = self.reach(u, t);
                let d = self.units[u].dist(&self.units[t]);
                if d > reach {
                    let (x, y) = (self.units[t].x, self.units[t].y);
                    self.walk(u, x, y, reach * 0.98);
                    return;
                }
                let (explode, weapon) = (self.ty(u).explode, self.ty(u).weapon);
                if let Some(e) = explode {
                    let me = &self.units[u];
                    for k in 0..self.units.len() {
                        let o = &self.units[k];
                        let kt = &self.types[o.ty];
                        if o.alive && o.ally != me.ally && !kt.flying && me.dist(o) <= e.radius + kt.radius {
                            let damage = e.damage + if kt.light { e.bonus_light } else { 0.0 };
                            self.hits.push(Hit { target: k, damage, attacks: 1 });
                        }
                    }
                    self.exploded.push(u);
                } else if let Some(w) = weapon {
                    if self.units[u].cooldown <= 0.0 {
                        let tt = self.ty(t);
                        let damage = w.damage
                            + if tt.armored { w.bonus_armored } else { 0.0 }
                            + if tt.light { w.bonus_light } else { 0.0 };
                        self.hits.push(Hit { target: t, damage, attacks: w.attacks });
                        self.units[u].cooldown = w.cooldown;
                    }
                }
            }
            Order::Heal(t) => {
                let Some(h) = self.ty(u).heal else { return };
                if !self.units[t].alive {
                    self.units[u].order = Order::Hold;
                    return;
                }
                let reach = self.reach(u, t);
                if self.units[u].dist(&self.units[t]) > reach {
                    let (x, y) = (self.units[t].x, self.units[t].y);
                    self.walk(u, x, y, reach * 0.98);
                    return;
                }
                if !self.can_heal(u, t) {
                    return;
                }
                let missing = self.ty(t).hp - self.units[t].hp;
                let amount = (h.rate * DT).min(missing).min(self.units[u].energy / h.energy_per_hp);
                if amount > 0.0 {
                    self.units[t].hp += amount;
                    self.units[u].energy -= amount * h.energy_per_hp;
                }
            }
        }
    }

    /// Moves `u` one loop towards `(x, y)`, stopping `stop` short; true once there.
    fn walk(&mut self, u: usize, x: f32, y: f32, stop: f32) -> bool {
        let step = self.ty(u).speed * DT;
        let r = self.ty(u).radius;
        let me = &mut self.units[u];
        let (dx, dy) = (x - me.x, y - me.y);
        let d = (dx * dx + dy * dy).sqrt();
        if d <= stop + 1e-4 {
            return true;
        }
        let s = step.min(d - stop);
        me.x = (me.x + dx / d * s).clamp(r, MAP_SIZE - r);
        me.y = (me.y + dy / d * s).clamp(r, MAP_SIZE - r);
        s >= d - stop - 1e-4
    }

    /// Applies `attacks` hits of `damage`: shields absorb first and ignore armor; what gets
    /// through to health loses the armor, per hit, never below 0.
    pub fn damage(&mut self, k: usize, damage: f32, attacks: u32) {
        let armor = self.ty(k).armor;
        let u = &mut self.units[k];
        if !u.alive {
            return;
        }
        for _ in 0..attacks {
            let absorbed = u.shield.min(damage);
            u.shield -= absorbed;
            let rest = damage - absorbed;
            if rest > 0.0 {
                u.hp -= (rest - armor).max(0.0);
            }
        }
        u.since_damage = 0;
    }

    /// Pushes apart living units of the same layer (ground or air) that overlap, each by half
    /// the overlap (a unit that cannot move stays and the other takes it all), then keeps
    /// every unit inside the map. Coincident units part along a direction fixed by their
    /// indices, so the result is deterministic.
    pub fn separate(&mut self) {
        let n = self.units.len();
        for i in 0..n {
            for j in i + 1..n {
                let (a, b) = (&self.units[i], &self.units[j]);
                let (ta, tb) = (&self.types[a.ty], &self.types[b.ty]);
                if !a.alive || !b.alive || ta.flying != tb.flying {
                    continue;
                }
                let min = ta.radius + tb.radius;
                let (mut dx, mut dy) = (a.x - b.x, a.y - b.y);
                let d2 = dx * dx + dy * dy;
                if d2 >= min * min {
                    continue;
                }
                let d = d2.sqrt();
                let over = min - d;
                let mut norm = d;
                if d < 1e-5 {
                    let angle = (i * 31 + j * 17) as f32 * 2.399_963;
                    (dx, dy, norm) = (angle.cos(), angle.sin(), 1.0);
                }
                let (ma, mb) = (ta.speed > 0.0, tb.speed > 0.0);
                let (sa, sb) = match (ma, mb) {
                    (true, true) => (0.5, 0.5),
                    (true, false) => (1.0, 0.0),
                    (false, true) => (0.0, 1.0),
                    (false, false) => continue,
                };
                let (nx, ny) = (dx / norm, dy / norm);
                let (ra, rb) = (ta.radius, tb.radius);
                let a = &mut self.units[i];
                a.x = (a.x + nx * over * sa).clamp(ra, MAP_SIZE - ra);
                a.y = (a.y + ny * over * sa).clamp(ra, MAP_SIZE - ra);
                let b = &mut self.units[j];
                b.x = (b.x - nx * over * sb).clamp(rb, MAP_SIZE - rb);
                b.y = (b.y - ny * over * sb).clamp(rb, MAP_SIZE - rb);
            }
        }
        for u in self.units.iter_mut() {
            let r = self.types[u.ty].radius;
            u.x = u.x.clamp(r, MAP_SIZE - r);
            u.y = u.y.clamp(r, MAP_SIZE - r);
        }
    }
}
