//! The hand-written Room expert: its policy and its two protocols (benchmark.md, "2. Room").
//!
//! Messages are a function of the current observation alone: while agent i sees goal j != i
//! (in its own cell or the cell above), `m_ij = [s * (1 + x_goal) * 10, 0, ...]` with `s = +1`
//! for protocol 1 and `s = -1` for protocol 2; every other entry is zero.
//!
//! Policy of agent j, from its observation, its inbox and one remembered number (its goal's
//! column, once known):
//! 1. It learns the column by seeing its own goal, or from any nonzero first entry of a message
//!    to it, decoded with its own protocol (`x = s * v / 10 - 1`, rounded); messages that do not
//!    decode to a column of the grid are ignored.
//! 2. Reached its goal: stay.
//! 3. Column known: walk to it along its current row, then up to the goal. Walking along row
//!    `H - 2` passes under other goals, so others learn theirs on the way.
//! 4. Column unknown: walk up. Messages sent in a step arrive in that step, so an agent in row
//!    `H - 2` that is still uninformed steps up into the top row; one step after reaching row
//!    `H - 2`, still uninformed, it walks along the top row: first towards its nearer wall
//!    (left on a tie), turning at the wall, until it sees its goal or is told where it is.
//!    With W = n every column holds a goal, every agent sees one from row `H - 2`, and nobody
//!    searches.

use offcomm_wire::EnvSpec;

use crate::room::{LEFT, RIGHT, STAY, UP};
use crate::{RoomLayout, Source, ROOM_ACTIONS};

/// Sign of the expert's messages.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Protocol {
    /// `m_ij = [(1 + x_goal) * 10, 0, ...]`; source label `expert1`.
    One,
    /// `m_ij = [-(1 + x_goal) * 10, 0, ...]`; source label `expert2`.
    Two,
}

impl Protocol {
    fn sign(self) -> f32 {
        match self {
            Protocol::One => 1.0,
            Protocol::Two => -1.0,
        }
    }
}

/// What one agent remembers.
#[derive(Debug, Clone, Copy, Default)]
struct Memory {
    goal_x: Option<usize>,
    /// Search direction along the top row, once searching: -1 left, +1 right.
    search: i8,
}

/// The Room expert for all n agents, decentralised: each agent acts on its own observation,
/// inbox and memory (the column of its goal, once known, and a search direction).
pub struct RoomExpert {
    layout: RoomLayout,
    protocol: Protocol,
    comm_dim: usize,
    memory: Vec<Memory>,
}

impl RoomExpert {
    pub fn new(layout: RoomLayout, protocol: Protocol) -> RoomExpert {
        RoomExpert { layout, protocol, comm_dim: 0, memory: vec![Memory::default(); layout.agents] }
    }

    /// The value of the first message entry that tells a goal's column.
    pub fn encode(&self, goal_x: usize) -> f32 {
        self.protocol.sign() * (1 + goal_x) as f32 * 10.0
    }

    fn decode(&self, v: f32) -> Option<usize> {
        let x = (self.protocol.sign() * v / 10.0 - 1.0).round();
        (x >= 0.0 && (x as usize) < self.layout.width).then_some(x as usize)
    }

    fn choose(&mut self, j: usize, obs: &[f32], received: &[f32]) -> u16 {
        let RoomLayout { agents: n, width: w, height: h } = self.layout;
        let view = self.layout.decode(obs);
        let c = self.comm_dim;
        if view.goal_owner == Some(j) {
            self.memory[j].goal_x = Some(view.x);
        }
        for i in 0..n {
            let v = received[(i * n + j) * c];
            if v != 0.0 {
                if let Some(x) = self.decode(v) {
                    self.memory[j].goal_x = Some(x);
                }
            }
        }
        let mem = &mut self.memory[j];
        if view.reached {
            return STAY;
        }
        if let Some(gx) = mem.goal_x {
            return if view.x < gx {
                RIGHT
            } else if view.x > gx {
                LEFT
            } else if view.y < h - 1 {
                UP
            } else {
                STAY
            };
        }
        if view.y < h - 1 {
            return UP;
        }
        if w == 1 {
            return STAY;
        }
        if mem.search == 0 {
            mem.search = if view.x <= w - 1 - view.x { -1 } else { 1 };
        }
        if (mem.search < 0 && view.x == 0) || (mem.search > 0 && view.x == w - 1) {
            mem.search = -mem.search;
        }
        if mem.search < 0 {
            LEFT
        } else {
            RIGHT
        }
    }
}

impl Source for RoomExpert {
    fn name(&self) -> &str {
        match self.protocol {
            Protocol::One => "expert1",
            Protocol::Two => "expert2",
        }
    }

    fn begin(&mut self, spec: &EnvSpec, _seed: u64) {
        assert_eq!(spec.n_agents as usize, self.layout.agents, "expert made for another Room");
        assert_eq!(spec.obs_dim as usize, self.layout.obs_dim(), "expert made for another Room");
        assert_eq!(spec.n_actions as usize, ROOM_ACTIONS, "expert made for another Room");
        self.comm_dim = spec.comm_dim as usize;
        self.memory.fill(Memory::default());
    }

    fn communicate(&mut self, obs: &[f32], sent: &mut [f32]) {
        let n = self.layout.agents;
        let c = self.comm_dim;
        sent.fill(0.0);
        for (i, row) in obs.chunks_exact(self.layout.obs_dim()).enumerate() {
            let view = self.layout.decode(row);
            if let Some(j) = view.goal_owner.filter(|&j| j != i) {
                // The goal seen is in the agent's own column.
                sent[(i * n + j) * c] = self.encode(view.x);
            }
        }
    }

    fn act(&mut self, obs: &[f32], received: &[f32], avail: &[u8], actions: &mut [u16]) {
        let d = self.layout.obs_dim();
        for (j, row) in obs.chunks_exact(d).enumerate() {
            let mut a = self.choose(j, row, received);
            let ok = &avail[j * ROOM_ACTIONS..(j + 1) * ROOM_ACTIONS];
            if ok[a as usize] == 0 {
                // Room makes every action available; keep the contract for maps that do not.
                a = ok.iter().position(|&f| f != 0).unwrap_or(0) as u16;
            }
            actions[j] = a;
        }
    }
}
