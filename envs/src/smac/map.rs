//! Maps and unit data as data: `maps/units.toml` (the unit table) and one TOML file per map,
//! embedded at build time. Adding a map is a new file in `maps/` and one line in [`MAPS`]; the
//! engine does not change.
//!
//! A map file says: `episode_limit`; optional `sight_range` (every unit's sight; left out,
//! agents see 9 as in SMAC and enemies see their SC2 sight), `shoot_range` (how far an attack
//! or heal action reaches for availability, centre to centre, default 6) and `comm_range`
//! (messages reach only agents within it); `expert` (the scripted strategy of the `expert`
//! source); `[edits.<unit>]` stat edits for both sides; `[points.<name>]` random points drawn
//! at reset (`choose` one of a list, `uniform` in a region, or uniform in one of `regions`),
//! shared by every unit spawned there; and `[[allies]]`/`[[enemies]]` groups of `count` units
//! of one type with a `spawn` (`at` a point, at a named `point`, uniform in a `region`, or
//! each unit in one of `regions`) and, for enemies, an `attack_to` place. A region is
//! `[[x0, x1], [y0, y1]]`.

use std::collections::BTreeMap;

use serde::Deserialize;

use crate::EnvError;

/// Every map this crate ships: its name and its file.
pub const MAPS: [(&str, &str); 6] = [
    ("3b_vs_1h1m", include_str!("maps/3b_vs_1h1m.toml")),
    ("1o10b_vs_1r", include_str!("maps/1o10b_vs_1r.toml")),
    ("5z_vs_1ul", include_str!("maps/5z_vs_1ul.toml")),
    ("MMM", include_str!("maps/MMM.toml")),
    ("1o2r_vs_4r", include_str!("maps/1o2r_vs_4r.toml")),
    ("6o1b_vs_1r", include_str!("maps/6o1b_vs_1r.toml")),
];

/// The names of [`MAPS`].
pub fn map_names() -> Vec<&'static str> {
    MAPS.iter().map(|(n, _)| *n).collect()
}

const UNITS: &str = include_str!("maps/units.toml");

/// Side of the square map, in distance units (SMAC's maps are 32 x 32).
pub const MAP_SIZE: f32 = 32.0;

#[derive(Deserialize, Debug, Clone, Copy, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Weapon {
    /// Damage of one attack, before bonuses and armor.
    pub damage: f32,
    /// Attacks per shot (the zealot's 2).
    #[serde(default = "one")]
    pub attacks: u32,
    /// Range, edge to edge.
    pub range: f32,
    /// Seconds between shots.
    pub cooldown: f32,
    #[serde(default)]
    pub bonus_armored: f32,
    #[serde(default)]
    pub bonus_light: f32,
    /// Can hit flying units.
    #[serde(default)]
    pub air: bool,
    /// Can hit ground units.
    #[serde(default = "yes")]
    pub ground: bool,
}

#[derive(Deserialize, Debug, Clone, Copy, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Heal {
    /// Health per second.
    pub rate: f32,
    pub energy_per_hp: f32,
    pub energy_max: f32,
    pub energy_start: f32,
    /// Energy per second.
    pub energy_regen: f32,
    /// Edge to edge.
    pub range: f32,
}

#[derive(Deserialize, Debug, Clone, Copy, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Explode {
    pub damage: f32,
    #[serde(default)]
    pub bonus_light: f32,
    /// Splash radius from the baneling's centre to a target's edge.
    pub radius: f32,
}

/// One unit type, with the map's edits applied.
#[derive(Deserialize, Debug, Clone, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct UnitType {
    pub name: String,
    pub hp: f32,
    #[serde(default)]
    pub shield: f32,
    pub armor: f32,
    /// Distance per game second.
    pub speed: f32,
    pub sight: f32,
    pub radius: f32,
    #[serde(default)]
    pub flying: bool,
    #[serde(default)]
    pub light: bool,
    #[serde(default)]
    pub armored: bool,
    #[serde(default)]
    pub biological: bool,
    #[serde(default)]
    pub weapon: Option<Weapon>,
    #[serde(default)]
    pub heal: Option<Heal>,
    #[serde(default)]
    pub explode: Option<Explode>,
}

impl UnitType {
    /// Can damage something: what an enemy must have to count as one to kill, and an agent to
    /// keep the episode going.
    pub fn fights(&self) -> bool {
        self.weapon.is_some() || self.explode.is_some()
    }

    /// Can attack a unit of type `t`.
    pub fn hits(&self, t: &UnitType) -> bool {
        match (&self.weapon, &self.explode) {
            (Some(w), _) => (t.flying && w.air) || (!t.flying && w.ground),
            (None, Some(_)) => !t.flying,
            (None, None) => false,
        }
    }
}

fn one() -> u32 {
    1
}
fn yes() -> bool {
    true
}
fn six() -> f32 {
    6.0
}

#[derive(Deserialize)]
struct UnitFile {
    unit: Vec<UnitType>,
}

/// A map's stat edit of one unit type; every field optional.
#[derive(Deserialize, Debug, Clone, Default, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct Edit {
    pub hp: Option<f32>,
    pub shield: Option<f32>,
    pub armor: Option<f32>,
    pub speed: Option<f32>,
    pub sight: Option<f32>,
    pub radius: Option<f32>,
    /// Weapon damage per attack.
    pub damage: Option<f32>,
    /// Weapon range.
    pub range: Option<f32>,
    /// Weapon cooldown (attack period), seconds.
    pub cooldown: Option<f32>,
    /// Medivac heal rate, hp per second.
    pub heal_rate: Option<f32>,
}

/// `[[x0, x1], [y0, y1]]`.
pub type Region = [[f32; 2]; 2];

/// Where units spawn, or where an enemy attack-moves to.
#[derive(Deserialize, Debug, Clone, PartialEq)]
#[serde(rename_all = "lowercase", deny_unknown_fields)]
pub enum Place {
    At([f32; 2]),
    /// A named `[points.<name>]`.
    Point(String),
    /// Uniform in the region, drawn per unit.
    Region(Region),
    /// Per unit: one region chosen uniformly, then uniform in it.
    Regions(Vec<Region>),
}

/// A random point drawn once per episode.
#[derive(Deserialize, Debug, Clone, PartialEq)]
#[serde(rename_all = "lowercase", deny_unknown_fields)]
pub enum PointSpec {
    Choose(Vec<[f32; 2]>),
    Uniform(Region),
    Regions(Vec<Region>),
}

#[derive(Deserialize, Debug, Clone)]
#[serde(deny_unknown_fields)]
struct Group {
    unit: String,
    #[serde(default = "one")]
    count: u32,
    spawn: Place,
    #[serde(default)]
    attack_to: Option<Place>,
}

#[derive(Deserialize, Debug, Clone)]
#[serde(deny_unknown_fields)]
struct MapFile {
    episode_limit: u32,
    #[serde(default)]
    sight_range: Option<f32>,
    #[serde(default = "six")]
    shoot_range: f32,
    #[serde(default)]
    comm_range: Option<f32>,
    #[serde(default)]
    expert: Option<String>,
    #[serde(default)]
    edits: BTreeMap<String, Edit>,
    #[serde(default)]
    points: BTreeMap<String, PointSpec>,
    allies: Vec<Group>,
    #[serde(default)]
    enemies: Vec<Group>,
}

/// One unit a map spawns, before sorting.
#[derive(Debug, Clone, PartialEq)]
pub struct Spawn {
    /// Index into [`Map::types`].
    pub ty: usize,
    pub place: Place,
    /// Enemies: where the scripted AI attack-moves; `None` holds the spawn point.
    pub attack_to: Option<Place>,
}

/// A map, resolved: types with edits applied, one [`Spawn`] per unit.
#[derive(Debug, Clone, PartialEq)]
pub struct Map {
    pub name: String,
    pub episode_limit: u32,
    /// The map's `sight_range`, if it sets one.
    pub sight_range: Option<f32>,
    pub shoot_range: f32,
    pub comm_range: Option<f32>,
    pub expert: Option<String>,
    /// The distinct unit types of the map, in the canonical order of `units.toml`.
    pub types: Vec<UnitType>,
    /// Per type: the map edits its sight (which then wins over `sight_range`).
    pub sight_edited: Vec<bool>,
    pub points: Vec<(String, PointSpec)>,
    pub allies: Vec<Spawn>,
    pub enemies: Vec<Spawn>,
}

fn bad(map: &str, why: String) -> EnvError {
    EnvError::Map { map: map.to_string(), why }
}

/// The unit table of `units.toml`, in its order.
pub fn unit_table() -> Vec<UnitType> {
    toml::from_str::<UnitFile>(UNITS).expect("units.toml is valid").unit
}

impl Map {
    /// The shipped map called `name`.
    pub fn named(name: &str) -> Result<Map, EnvError> {
        let text = MAPS
            .iter()
            .find(|(n, _)| *n == name)
            .map(|(_, t)| *t)
            .ok_or_else(|| EnvError::UnknownMap { name: name.to_string(), valid: map_names() })?;
        Map::parse(name, text)
    }

    /// A map from TOML text (the format of `maps/*.toml`).
    pub fn parse(name: &str, text: &str) -> Result<Map, EnvError> {
        let file: MapFile = toml::from_str(text).map_err(|e| bad(name, e.to_string()))?;
        let table = unit_table();
        let find = |u: &str| {
            table.iter().position(|t| t.name == u).ok_or_else(|| {
                let names: Vec<_> = table.iter().map(|t| t.name.as_str()).collect();
                bad(name, format!("unknown unit `{u}`: the units are {}", names.join(", ")))
            })
        };
        // Distinct types in canonical order, then edits.
        let mut used = vec![false; table.len()];
        for g in file.allies.iter().chain(&file.enemies) {
            used[find(&g.unit)?] = true;
        }
        for u in file.edits.keys() {
            find(u)?;
        }
        let mut types = Vec::new();
        let mut sight_edited = Vec::new();
        let mut index = vec![usize::MAX; table.len()];
        for (k, t) in table.iter().enumerate().filter(|(k, _)| used[*k]) {
            index[k] = types.len();
            let mut t = t.clone();
            let edit = file.edits.get(&t.name);
            if let Some(e) = edit {
                apply(&mut t, e).map_err(|why| bad(name, why))?;
            }
            sight_edited.push(edit.is_some_and(|e| e.sight.is_some()));
            types.push(t);
        }
        let points: Vec<(String, PointSpec)> = file.points.into_iter().collect();
        let check_place = |p: &Place| match p {
            Place::Point(n) if !points.iter().any(|(m, _)| m == n) => {
                Err(bad(name, format!("place names point `{n}` but the map has no [points.{n}]")))
            }
            Place::Regions(r) if r.is_empty() => Err(bad(name, "empty `regions`".into())),
            _ => Ok(()),
        };
        let spawns = |groups: &[Group], enemy: bool| -> Result<Vec<Spawn>, EnvError> {
            let mut out = Vec::new();
            for g in groups {
                check_place(&g.spawn)?;
                if let Some(p) = &g.attack_to {
                    if !enemy {
                        return Err(bad(name, format!("ally `{}` has an attack_to", g.unit)));
                    }
                    check_place(p)?;
                }
                let ty = index[find(&g.unit)?];
                for _ in 0..g.count {
                    out.push(Spawn { ty, place: g.spawn.clone(), attack_to: g.attack_to.clone() });
                }
            }
            Ok(out)
        };
        let allies = spawns(&file.allies, false)?;
        let enemies = spawns(&file.enemies, true)?;
        if allies.is_empty() || allies.len() > 64 || enemies.len() > 64 {
            return Err(bad(name, "a map needs 1..=64 allies and at most 64 enemies".into()));
        }
        if !enemies.iter().any(|s| types[s.ty].fights()) {
            return Err(bad(name, "no enemy can fight: the map could never be won".into()));
        }
        if file.episode_limit == 0 {
            return Err(bad(name, "episode_limit must be at least 1".into()));
        }
        Ok(Map {
            name: name.to_string(),
            episode_limit: file.episode_limit,
            sight_range: file.sight_range,
            shoot_range: file.shoot_range,
            comm_range: file.comm_range,
            expert: file.expert,
            types,
            sight_edited,
            points,
            allies,
            enemies,
        })
    }
}

fn apply(t: &mut UnitType, e: &Edit) -> Result<(), String> {
    let set = |v: &mut f32, e: Option<f32>| {
        if let Some(e) = e {
            *v = e;
        }
    };
    set(&mut t.hp, e.hp);
    set(&mut t.shield, e.shield);
    set(&mut t.armor, e.armor);
    set(&mut t.speed, e.speed);
    set(&mut t.sight, e.sight);
    set(&mut t.radius, e.radius);
    if e.damage.is_some() || e.range.is_some() || e.cooldown.is_some() {
        let w = t.weapon.as_mut().ok_or(format!("`{}` has no weapon to edit", t.name))?;
        set(&mut w.damage, e.damage);
        set(&mut w.range, e.range);
        set(&mut w.cooldown, e.cooldown);
    }
    if let Some(r) = e.heal_rate {
        t.heal.as_mut().ok_or(format!("`{}` does not heal", t.name))?.rate = r;
    }
    Ok(())
}
