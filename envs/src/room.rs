//! Room (paper section 6.1, appendix D.2): n agents on a W x H grid must each reach their own
//! goal in the top row; an agent learns where its goal is only by seeing it or by being told.
//!
//! Every mechanic follows `shared/design/benchmark.md`, section "2. Room". The choices that file
//! leaves open, fixed here:
//!
//! - Coordinates: `x` is the column `0..W`, `y` the row `0..H`; `y = 0` is the bottom row where
//!   agents start, `y = H - 1` the top row that holds the goals. "Up" is `y + 1`.
//! - Reset draws, from `ChaCha8Rng::seed_from_u64(seed)`, first the goal columns and then the
//!   agent columns, each a uniform ordered choice of n distinct columns (partial Fisher-Yates).
//!   Goal j is at `(goal_x[j], H - 1)`, agent i starts at `(start_x[i], 0)`.
//! - Actions, in this order: 0 stay, 1 up, 2 down, 3 left (`x - 1`), 4 right (`x + 1`). A move
//!   off the grid is a stay, so every action is always available (`avail` is all ones). Agents
//!   may share cells and pass through each other and through goals.
//! - Observation of agent i, `obs_dim = W + H + n + 1` floats: one-hot x (W), one-hot y (H),
//!   one-hot owner of the goal in the agent's own cell or in the cell directly above it (n; all
//!   zeros if neither holds a goal), then 1.0 if agent i has reached its goal, else 0.0. Goals
//!   exist only in the top row, so the two cells never both hold a goal: an agent in row `H - 2`
//!   sees the goal above it, an agent in row `H - 1` the goal in its own cell, and nothing is
//!   seen from lower rows. (Were a variant to place goals in two rows, the own cell would win.)
//!   No agent id: the learner appends it, as in PyMARL.
//! - State, `state_dim = 4n` floats, agent-major: for each agent i
//!   `[x_i / (W - 1), y_i / (H - 1), goal_x_i / (W - 1), reached_i]` (the x terms are 0 when
//!   W = 1). Goal rows are always `H - 1` and are left out. No time feature.
//! - Reward, shared: the number of agents that stand on their own goal after this step for the
//!   first time (each agent counts once per episode; it may leave its goal afterwards).
//! - End: `terminated` once every agent has reached its goal (at any step, not necessarily all
//!   standing on them together); otherwise `truncated` when the step count reaches
//!   `episode_limit`. Terminal wins when both happen on the same step.
//! - Messages: delivered to every agent unchanged, in the step they are sent.
//! - Spec name: `room-{W}x{H}` (n, comm_dim and the limit are fields of the spec already), so
//!   two grids with equal widths never pass as one task.
//!
//! Per step the environment allocates nothing and writes into caller buffers.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use offcomm_wire::EnvSpec;

use crate::{Env, EnvError, StepOutcome};

/// Number of actions: stay, up, down, left, right.
pub const ROOM_ACTIONS: usize = 5;
pub const STAY: u16 = 0;
pub const UP: u16 = 1;
pub const DOWN: u16 = 2;
pub const LEFT: u16 = 3;
pub const RIGHT: u16 = 4;

/// Largest grid side and agent count [`RoomConfig`] accepts; keeps every width inside what the
/// wire decoder accepts.
const MAX_SIDE: u32 = 4096;
const MAX_AGENTS: u32 = 1024;
const MAX_COMM: u32 = 256;
const MAX_LIMIT: u32 = 1 << 20;

/// The `[env]` table of a Room run (`name = "room"`).
#[derive(Deserialize, Serialize, Debug, Clone, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct RoomConfig {
    /// Number of agents n, and of goals (one each).
    #[serde(default = "default_agents", deserialize_with = "de_agents")]
    pub agents: u32,
    /// Grid width W in cells, at least `agents`; left out, it is `agents`.
    #[serde(default, deserialize_with = "de_width")]
    pub width: Option<u32>,
    /// Grid height H in cells, at least 3 (start row, at least one row between, goal row).
    #[serde(default = "default_height", deserialize_with = "de_height")]
    pub height: u32,
    /// Width of one message m_ij in floats, at least 1.
    #[serde(default = "default_comm_dim", deserialize_with = "de_comm_dim")]
    pub comm_dim: u32,
    /// Most steps of an episode; reaching it without every goal reached is a truncation.
    #[serde(default = "default_episode_limit", deserialize_with = "de_episode_limit")]
    pub episode_limit: u32,
}

fn default_agents() -> u32 {
    8
}
fn default_height() -> u32 {
    4
}
fn default_comm_dim() -> u32 {
    3
}
fn default_episode_limit() -> u32 {
    20
}

/// Field deserializers that name their key in a type error: inside the internally tagged
/// [`crate::EnvConfig`] serde buffers the table, and the format's own error loses the key.
macro_rules! keyed {
    ($($f:ident: $t:ty = $key:literal;)*) => {$(
        fn $f<'de, D: serde::Deserializer<'de>>(d: D) -> Result<$t, D::Error> {
            <$t>::deserialize(d).map_err(|e| serde::de::Error::custom(format!("env key `{}`: {e}", $key)))
        }
    )*};
}
keyed! {
    de_agents: u32 = "agents";
    de_width: Option<u32> = "width";
    de_height: u32 = "height";
    de_comm_dim: u32 = "comm_dim";
    de_episode_limit: u32 = "episode_limit";
}

impl Default for RoomConfig {
    /// The benchmark's defaults, the same as an empty `[env]` table with `name = "room"`.
    fn default() -> Self {
        RoomConfig {
            agents: default_agents(),
            width: None,
            height: default_height(),
            comm_dim: default_comm_dim(),
            episode_limit: default_episode_limit(),
        }
    }
}

impl RoomConfig {
    /// Checks every key and returns the grid it describes.
    pub fn layout(&self) -> Result<RoomLayout, EnvError> {
        let n = self.agents;
        let w = self.width.unwrap_or(n);
        let invalid = |key, got: u32, why: String| Err(EnvError::Invalid { key, got: got as u64, why });
        if n == 0 || n > MAX_AGENTS {
            return invalid("agents", n, format!("must be in 1..={MAX_AGENTS}"));
        }
        if w < n || w > MAX_SIDE {
            return invalid(
                "width",
                w,
                format!("must be in agents..={MAX_SIDE} (agents = {n}); raise it or leave it out"),
            );
        }
        if self.height < 3 || self.height > MAX_SIDE {
            return invalid("height", self.height, format!("must be in 3..={MAX_SIDE}"));
        }
        if self.comm_dim == 0 || self.comm_dim > MAX_COMM {
            return invalid("comm_dim", self.comm_dim, format!("must be in 1..={MAX_COMM}"));
        }
        if self.episode_limit == 0 || self.episode_limit > MAX_LIMIT {
            return invalid("episode_limit", self.episode_limit, format!("must be in 1..={MAX_LIMIT}"));
        }
        Ok(RoomLayout { agents: n as usize, width: w as usize, height: self.height as usize })
    }
}

/// The grid of a Room and its observation layout; what a decentralised policy may know about the
/// environment without seeing its hidden state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RoomLayout {
    pub agents: usize,
    pub width: usize,
    pub height: usize,
}

/// One agent's observation, decoded.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RoomView {
    pub x: usize,
    pub y: usize,
    /// Owner of the goal in the agent's cell or the cell above it.
    pub goal_owner: Option<usize>,
    /// Whether the agent has reached its own goal.
    pub reached: bool,
}

impl RoomLayout {
    pub fn obs_dim(&self) -> usize {
        self.width + self.height + self.agents + 1
    }

    pub fn state_dim(&self) -> usize {
        4 * self.agents
    }

    /// Decodes one agent's observation row (`obs_dim` floats).
    pub fn decode(&self, row: &[f32]) -> RoomView {
        let (w, h, n) = (self.width, self.height, self.agents);
        debug_assert_eq!(row.len(), self.obs_dim());
        let hot = |xs: &[f32]| xs.iter().position(|&v| v > 0.5);
        RoomView {
            x: hot(&row[..w]).unwrap_or(0),
            y: hot(&row[w..w + h]).unwrap_or(0),
            goal_owner: hot(&row[w + h..w + h + n]),
            reached: row[w + h + n] > 0.5,
        }
    }
}

/// The Room environment; see the module documentation for every rule.
pub struct Room {
    layout: RoomLayout,
    comm_dim: u32,
    limit: u32,
    name: String,
    /// Scratch for drawing distinct columns, `0..W` permuted.
    cols: Vec<u16>,
    ax: Vec<u16>,
    ay: Vec<u16>,
    goal_x: Vec<u16>,
    /// Per column of the top row: owner of the goal there, or `NONE`.
    owner: Vec<u16>,
    reached: Vec<bool>,
    n_reached: usize,
    t: u32,
    done: bool,
}

const NONE: u16 = u16::MAX;

impl Room {
    /// A Room reset with seed 0.
    pub fn new(cfg: &RoomConfig) -> Result<Room, EnvError> {
        let layout = cfg.layout()?;
        let (n, w) = (layout.agents, layout.width);
        let mut room = Room {
            layout,
            comm_dim: cfg.comm_dim,
            limit: cfg.episode_limit,
            name: format!("room-{}x{}", layout.width, layout.height),
            cols: (0..w as u16).collect(),
            ax: vec![0; n],
            ay: vec![0; n],
            goal_x: vec![0; n],
            owner: vec![NONE; w],
            reached: vec![false; n],
            n_reached: 0,
            t: 0,
            done: false,
        };
        room.reset(0);
        Ok(room)
    }

    pub fn layout(&self) -> RoomLayout {
        self.layout
    }

    /// Goal columns, by owner (hidden state: for tests and tools, never for a policy).
    pub fn goal_columns(&self) -> &[u16] {
        &self.goal_x
    }

    /// Agent cells `(x, y)`, by agent (hidden state: for tests and tools, never for a policy).
    pub fn agent_cells(&self) -> impl Iterator<Item = (usize, usize)> + '_ {
        self.ax.iter().zip(&self.ay).map(|(&x, &y)| (x as usize, y as usize))
    }

    /// Starts an episode from a hand-made layout: goal j in column `goals[j]` of the top row,
    /// agent i at cell `agents[i]`. Nobody has reached a goal yet, so an agent placed on its own
    /// goal collects its reward after the first step. Panics on a layout that breaks the rules
    /// (wrong counts, cells off the grid, two goals in a column).
    pub fn reset_to(&mut self, goals: &[usize], agents: &[(usize, usize)]) {
        let RoomLayout { agents: n, width: w, height: h } = self.layout;
        assert_eq!(goals.len(), n, "one goal per agent");
        assert_eq!(agents.len(), n, "one cell per agent");
        self.owner.fill(NONE);
        for (j, &g) in goals.iter().enumerate() {
            assert!(g < w, "goal column {g} off a grid of width {w}");
            assert_eq!(self.owner[g], NONE, "two goals in column {g}");
            self.owner[g] = j as u16;
            self.goal_x[j] = g as u16;
        }
        for (i, &(x, y)) in agents.iter().enumerate() {
            assert!(x < w && y < h, "agent cell ({x}, {y}) off a {w}x{h} grid");
            self.ax[i] = x as u16;
            self.ay[i] = y as u16;
        }
        self.reached.fill(false);
        self.n_reached = 0;
        self.t = 0;
        self.done = false;
    }

    /// Draws n distinct columns into `self.cols[..n]` (partial Fisher-Yates).
    fn draw_columns(&mut self, rng: &mut ChaCha8Rng) {
        let w = self.layout.width;
        for i in 0..self.layout.agents {
            let j = rng.gen_range(i..w);
            self.cols.swap(i, j);
        }
    }
}

impl Env for Room {
    fn spec(&self) -> EnvSpec {
        EnvSpec {
            name: self.name.clone(),
            n_agents: self.layout.agents as u32,
            obs_dim: self.layout.obs_dim() as u32,
            state_dim: self.layout.state_dim() as u32,
            n_actions: ROOM_ACTIONS as u32,
            comm_dim: self.comm_dim,
            episode_limit: self.limit,
        }
    }

    fn reset(&mut self, seed: u64) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        // Start from the identity each time so the draw depends on the seed alone.
        for (c, v) in self.cols.iter_mut().enumerate() {
            *v = c as u16;
        }
        self.draw_columns(&mut rng);
        self.owner.fill(NONE);
        for j in 0..self.layout.agents {
            let g = self.cols[j];
            self.goal_x[j] = g;
            self.owner[g as usize] = j as u16;
        }
        self.draw_columns(&mut rng);
        self.ax.copy_from_slice(&self.cols[..self.layout.agents]);
        self.ay.fill(0);
        self.reached.fill(false);
        self.n_reached = 0;
        self.t = 0;
        self.done = false;
    }

    fn obs(&self, out: &mut [f32]) {
        let RoomLayout { agents: n, width: w, height: h } = self.layout;
        let d = self.layout.obs_dim();
        assert_eq!(out.len(), n * d, "obs buffer must hold n * obs_dim floats");
        out.fill(0.0);
        for (i, row) in out.chunks_exact_mut(d).enumerate() {
            let (x, y) = (self.ax[i] as usize, self.ay[i] as usize);
            row[x] = 1.0;
            row[w + y] = 1.0;
            // Goals are in the top row only: seen from the top row (own cell) or the row below.
            if y + 2 >= h {
                let o = self.owner[x];
                if o != NONE {
                    row[w + h + o as usize] = 1.0;
                }
            }
            row[w + h + n] = self.reached[i] as u8 as f32;
        }
    }

    fn state(&self, out: &mut [f32]) {
        let RoomLayout { agents: n, width: w, height: h } = self.layout;
        assert_eq!(out.len(), 4 * n, "state buffer must hold state_dim floats");
        let sx = if w > 1 { 1.0 / (w - 1) as f32 } else { 0.0 };
        let sy = 1.0 / (h - 1) as f32;
        for (i, s) in out.chunks_exact_mut(4).enumerate() {
            s[0] = self.ax[i] as f32 * sx;
            s[1] = self.ay[i] as f32 * sy;
            s[2] = self.goal_x[i] as f32 * sx;
            s[3] = self.reached[i] as u8 as f32;
        }
    }

    fn avail(&self, out: &mut [u8]) {
        assert_eq!(
            out.len(),
            self.layout.agents * ROOM_ACTIONS,
            "avail buffer must hold n * n_actions flags"
        );
        out.fill(1);
    }

    fn deliver(&self, sent: &[f32], received: &mut [f32]) {
        received.copy_from_slice(sent);
    }

    fn success(&self) -> Option<bool> {
        Some(self.n_reached == self.reached.len())
    }

    fn step(&mut self, actions: &[u16]) -> StepOutcome {
        assert!(!self.done, "step after the episode ended: reset first");
        let RoomLayout { agents: n, width: w, height: h } = self.layout;
        assert_eq!(actions.len(), n, "one action per agent");
        let (top, right) = ((h - 1) as u16, (w - 1) as u16);
        let mut reward = 0.0;
        for (i, &a) in actions.iter().enumerate() {
            let (x, y) = (&mut self.ax[i], &mut self.ay[i]);
            match a {
                STAY => {}
                UP => *y += (*y < top) as u16,
                DOWN => *y -= (*y > 0) as u16,
                LEFT => *x -= (*x > 0) as u16,
                RIGHT => *x += (*x < right) as u16,
                _ => panic!("action {a} of agent {i}: Room has {ROOM_ACTIONS} actions"),
            }
            if !self.reached[i] && *y == top && *x == self.goal_x[i] {
                self.reached[i] = true;
                self.n_reached += 1;
                reward += 1.0;
            }
        }
        self.t += 1;
        let terminated = self.n_reached == n;
        let truncated = !terminated && self.t >= self.limit;
        self.done = terminated || truncated;
        StepOutcome { reward, terminated, truncated }
    }
}
