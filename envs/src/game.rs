//! The imaginary communication game (paper section 4, equations 2-5, and appendix C): n agents,
//! one step, each needing 2q bits of a random state of which it sees only q; the other q must
//! come from the agents that see them.
//!
//! Every rule follows `shared/design/benchmark.md`, section "1. The imaginary communication
//! game". The choices that file leaves open, fixed here:
//!
//! - State `s` in `{-1, 1}^p`, drawn at reset from `ChaCha8Rng::seed_from_u64(seed)`: dimension
//!   d is +1 if bit `d % 64` of the `(d / 64)`-th `next_u64` is set, else -1. `state_dim = p`,
//!   the values as floats.
//! - Index assignment (the game instance), drawn from `ChaCha8Rng::seed_from_u64(game_seed)`:
//!   a uniform permutation `pi` of `0..p` (Fisher-Yates), then agent i *observes*
//!   `pi[(i q + k) mod p]` for `k = 0..q`: consecutive windows of the permutation, wrapping
//!   around, so with `n q >= p` the observations together cover every dimension, and with
//!   `q < p` an agent's q indices are distinct. Its q *unobserved* relevant indices are a uniform
//!   ordered choice of q distinct indices among the `p - q` it does not observe (partial
//!   Fisher-Yates over them in increasing order). Agent i's 2q relevant indices are its observed
//!   ones, in that order, then its unobserved ones. Every unobserved index is observed by some
//!   other agent (coverage). A new `game_seed` is a new game ("re-drawing the game each run").
//! - Observation of agent i, `obs_dim = q`: `o_i[k] = s[observed_i[k]]`. No agent id.
//! - Actions (2): 0 and 1, always available. Optimal action `a_i* = 1` iff the product of agent
//!   i's 2q relevant values is positive. Reward `r = sum_i [a_i == a_i*]` (so at most n;
//!   accuracy is `r / n`). Every episode is one transition and ends `terminated` (horizon 1 is
//!   the game's true end, not a time-out); `episode_limit = 1`.
//! - Messages: delivered unchanged, in the step they are sent. `comm_dim` is at least q; left
//!   out, it is q.
//! - Spec name: `game-p{p}-q{q}-{h}` with `h` the FNV-1a hash (16 hex digits) of the index
//!   assignment, so datasets of two different games never pass as one task while two seeds that
//!   draw the same assignment do.
//!
//! The dataset communication ([`GameDataset`], source label `dataset`): for every unobserved
//! relevant index `u = unobserved_j[k]` of receiver j, the lowest-numbered agent i that observes
//! u sends its value in entry k of `m_ij`; every other entry is 0 (entries `k >= q`, messages to
//! oneself, and every sender that is not the lowest observer). The slot is the receiver's own
//! position k, not a count of what this sender already sends, so `sum_i m_ij[k] = s[u_j,k]`: the
//! receiver's inbox, summed over senders, is exactly the q values it lacks, in its own order.
//! Each `m_ij` is a fixed selection of sender i's observation, which the communication module
//! can fit by MSE.
//!
//! The dataset's actions: the paper trains the policy by BCE on the dataset as a classification
//! problem, so the labels are the optimal actions. The `dataset` source acts optimally given its
//! observation and the messages it received: `a_j = 1` iff
//! `prod_k o_j[k] * prod_k (sum_i m_ij[k]) > 0`. With the dataset communication that is `a_j*`,
//! every episode scores n, and the stored actions are the BCE targets.

use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use offcomm_wire::EnvSpec;

use crate::{Env, EnvError, Source, StepOutcome};

/// Number of actions: 0 and 1.
pub const GAME_ACTIONS: usize = 2;

/// Largest values [`GameConfig`] accepts; keep every width inside what the wire accepts.
const MAX_AGENTS: u32 = 1024;
const MAX_P: u32 = 1 << 16;
const MAX_COMM: u32 = 256;

/// The `[env]` table of an imaginary communication game (`name = "game"`).
#[derive(Deserialize, Serialize, Debug, Clone, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct GameConfig {
    /// Number of agents n, at least 1.
    #[serde(default = "default_agents", deserialize_with = "de_agents")]
    pub agents: u32,
    /// State dimension p: the state is uniform in `{-1, 1}^p`; `2q <= p <= agents * q`.
    #[serde(default = "default_p", deserialize_with = "de_p")]
    pub p: u32,
    /// Observation width q of every agent, at least 1; each agent has 2q relevant indices and
    /// observes the first q of them.
    #[serde(default = "default_q", deserialize_with = "de_q")]
    pub q: u32,
    /// Width of one message m_ij in floats, at least q (the dataset communication uses entries
    /// `0..q`); left out, it is q.
    #[serde(default, deserialize_with = "de_comm_dim")]
    pub comm_dim: Option<u32>,
    /// Seed of the game instance: which indices each agent observes and needs. A new value is a
    /// new game (`--set env.game_seed=7`).
    #[serde(default, deserialize_with = "de_game_seed")]
    pub game_seed: u64,
}

fn default_agents() -> u32 {
    4
}
fn default_p() -> u32 {
    8
}
fn default_q() -> u32 {
    2
}

/// Field deserializers that name their key in a type error, as in `room.rs`: inside the
/// internally tagged [`crate::EnvConfig`] the format's own error loses the key.
macro_rules! keyed {
    ($($f:ident: $t:ty = $key:literal;)*) => {$(
        fn $f<'de, D: serde::Deserializer<'de>>(d: D) -> Result<$t, D::Error> {
            <$t>::deserialize(d).map_err(|e| serde::de::Error::custom(format!("env key `{}`: {e}", $key)))
        }
    )*};
}
keyed! {
    de_agents: u32 = "agents";
    de_p: u32 = "p";
    de_q: u32 = "q";
    de_comm_dim: Option<u32> = "comm_dim";
    de_game_seed: u64 = "game_seed";
}

impl Default for GameConfig {
    /// The defaults, the same as an empty `[env]` table with `name = "game"`: n = 4, p = 8,
    /// q = 2 (the observations cover the state exactly once), comm_dim = q, game seed 0.
    fn default() -> Self {
        GameConfig { agents: default_agents(), p: default_p(), q: default_q(), comm_dim: None, game_seed: 0 }
    }
}

impl GameConfig {
    /// The message width: `comm_dim`, or q when left out.
    pub fn comm_dim(&self) -> u32 {
        self.comm_dim.unwrap_or(self.q)
    }

    /// Checks every key and draws the index assignment of the game `game_seed` names.
    pub fn layout(&self) -> Result<GameLayout, EnvError> {
        let (n, p, q) = (self.agents, self.p, self.q);
        let invalid = |key, got: u32, why: String| Err(EnvError::Invalid { key, got: got as u64, why });
        if n == 0 || n > MAX_AGENTS {
            return invalid("agents", n, format!("must be in 1..={MAX_AGENTS}"));
        }
        if !(2..=MAX_P).contains(&p) {
            return invalid("p", p, format!("must be in 2..={MAX_P}"));
        }
        if q == 0 || 2 * q > p {
            return invalid("q", q, format!("must be in 1..=p/2 = {} (2q relevant indices among p)", p / 2));
        }
        if (n as u64) * (q as u64) < p as u64 {
            return invalid(
                "p",
                p,
                format!(
                    "must be at most agents * q = {} so the observations cover the state; raise agents or q",
                    n * q
                ),
            );
        }
        let c = self.comm_dim();
        if c < q || c > MAX_COMM {
            return invalid(
                "comm_dim",
                c,
                format!("must be in q..={MAX_COMM} (q = {q}) to carry the dataset communication; raise it or leave it out"),
            );
        }
        let (n, p, q) = (n as usize, p as usize, q as usize);
        let mut rng = ChaCha8Rng::seed_from_u64(self.game_seed);
        let mut perm: Vec<u32> = (0..p as u32).collect();
        for i in 0..p {
            let j = rng.gen_range(i..p);
            perm.swap(i, j);
        }
        let mut relevant = Vec::with_capacity(n * 2 * q);
        let mut seen = vec![false; p];
        let mut rest = Vec::with_capacity(p);
        for i in 0..n {
            seen.fill(false);
            for k in 0..q {
                let d = perm[(i * q + k) % p];
                seen[d as usize] = true;
                relevant.push(d);
            }
            rest.clear();
            rest.extend((0..p as u32).filter(|&d| !seen[d as usize]));
            for k in 0..q {
                let j = rng.gen_range(k..rest.len());
                rest.swap(k, j);
            }
            relevant.extend_from_slice(&rest[..q]);
        }
        GameLayout::build(n, p, q, relevant).map_err(|why| EnvError::Invalid { key: "p", got: p as u64, why })
    }
}

/// A game instance: for every agent its 2q relevant state indices, the first q observed. What
/// the dataset communication may know (who observes what), never the state itself.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GameLayout {
    agents: usize,
    p: usize,
    q: usize,
    /// Agent-major, `2q` per agent: observed indices, then unobserved ones.
    relevant: Vec<u32>,
    /// Per dimension: the lowest agent that observes it, and where in that agent's observation.
    first_observer: Vec<(u32, u32)>,
}

impl GameLayout {
    /// A hand-made game: `relevant[i]` holds agent i's 2q relevant indices, the q it observes
    /// first. Panics on a layout that breaks the rules (wrong lengths, an index outside `0..p`,
    /// a repeated index within one agent, a dimension nobody observes).
    pub fn from_relevant(p: usize, q: usize, relevant: &[Vec<usize>]) -> GameLayout {
        let flat = relevant
            .iter()
            .flat_map(|r| {
                assert_eq!(r.len(), 2 * q, "every agent has 2q = {} relevant indices", 2 * q);
                r.iter().map(|&d| u32::try_from(d).expect("index fits u32"))
            })
            .collect();
        GameLayout::build(relevant.len(), p, q, flat).unwrap_or_else(|why| panic!("{why}"))
    }

    fn build(agents: usize, p: usize, q: usize, relevant: Vec<u32>) -> Result<GameLayout, String> {
        debug_assert_eq!(relevant.len(), agents * 2 * q);
        let mut first_observer = vec![(u32::MAX, 0); p];
        for (i, rel) in relevant.chunks_exact(2 * q).enumerate() {
            for (k, &d) in rel.iter().enumerate() {
                if d as usize >= p {
                    return Err(format!("agent {i}: relevant index {d} is outside 0..{p}"));
                }
                if rel[..k].contains(&d) {
                    return Err(format!("agent {i}: relevant index {d} appears twice"));
                }
                if k < q && first_observer[d as usize].0 == u32::MAX {
                    first_observer[d as usize] = (i as u32, k as u32);
                }
            }
        }
        if let Some(d) = first_observer.iter().position(|o| o.0 == u32::MAX) {
            return Err(format!("no agent observes dimension {d}: the observations must cover the state"));
        }
        Ok(GameLayout { agents, p, q, relevant, first_observer })
    }

    pub fn agents(&self) -> usize {
        self.agents
    }

    /// State dimension p.
    pub fn p(&self) -> usize {
        self.p
    }

    /// Observation width q.
    pub fn q(&self) -> usize {
        self.q
    }

    /// Agent i's 2q relevant indices, observed ones first.
    pub fn relevant(&self, i: usize) -> &[u32] {
        &self.relevant[i * 2 * self.q..(i + 1) * 2 * self.q]
    }

    /// The q indices agent i observes, in observation order.
    pub fn observed(&self, i: usize) -> &[u32] {
        &self.relevant(i)[..self.q]
    }

    /// The q relevant indices agent i does not observe, in message-slot order.
    pub fn unobserved(&self, i: usize) -> &[u32] {
        &self.relevant(i)[self.q..]
    }

    /// The lowest agent that observes dimension `d`, and the position of `d` in its observation.
    pub fn first_observer(&self, d: usize) -> (usize, usize) {
        let (i, k) = self.first_observer[d];
        (i as usize, k as usize)
    }

    /// FNV-1a of the assignment: names the game instance.
    fn hash(&self) -> u64 {
        let words = [self.agents as u32, self.p as u32, self.q as u32]
            .into_iter()
            .chain(self.relevant.iter().copied());
        words
            .flat_map(u32::to_le_bytes)
            .fold(0xcbf2_9ce4_8422_2325, |h, b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3))
    }
}

/// The imaginary communication game; see the module documentation for every rule.
pub struct Game {
    layout: GameLayout,
    comm_dim: u32,
    name: String,
    /// The state, +1.0 or -1.0 per dimension.
    s: Vec<f32>,
    done: bool,
}

impl Game {
    /// The game `cfg` describes, reset with seed 0.
    pub fn new(cfg: &GameConfig) -> Result<Game, EnvError> {
        Ok(Game::with_layout(cfg.layout()?, cfg.comm_dim()))
    }

    /// A game on a given (e.g. hand-made) layout, reset with seed 0. Panics if `comm_dim < q`.
    pub fn with_layout(layout: GameLayout, comm_dim: u32) -> Game {
        assert!(comm_dim as usize >= layout.q, "comm_dim {comm_dim} below q = {}", layout.q);
        let name = format!("game-p{}-q{}-{:016x}", layout.p, layout.q, layout.hash());
        let mut game = Game { s: vec![0.0; layout.p], layout, comm_dim, name, done: false };
        game.reset(0);
        game
    }

    pub fn layout(&self) -> &GameLayout {
        &self.layout
    }

    /// Starts an episode from a hand-made state (p values, each +1 or -1). Panics otherwise.
    pub fn reset_to(&mut self, state: &[f32]) {
        assert_eq!(state.len(), self.layout.p, "one value per state dimension");
        assert!(state.iter().all(|&v| v == 1.0 || v == -1.0), "state values are +1 or -1: {state:?}");
        self.s.copy_from_slice(state);
        self.done = false;
    }

    /// Agent i's optimal action: 1 iff the product of its 2q relevant values is positive
    /// (hidden state: for tests and tools, never for a policy).
    pub fn optimal_action(&self, i: usize) -> u16 {
        let negatives = self.layout.relevant(i).iter().filter(|&&d| self.s[d as usize] < 0.0).count();
        (negatives % 2 == 0) as u16
    }
}

impl Env for Game {
    fn spec(&self) -> EnvSpec {
        EnvSpec {
            name: self.name.clone(),
            n_agents: self.layout.agents as u32,
            obs_dim: self.layout.q as u32,
            state_dim: self.layout.p as u32,
            n_actions: GAME_ACTIONS as u32,
            comm_dim: self.comm_dim,
            episode_limit: 1,
        }
    }

    fn reset(&mut self, seed: u64) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for chunk in self.s.chunks_mut(64) {
            let bits = rng.next_u64();
            for (b, v) in chunk.iter_mut().enumerate() {
                *v = if bits >> b & 1 == 1 { 1.0 } else { -1.0 };
            }
        }
        self.done = false;
    }

    fn obs(&self, out: &mut [f32]) {
        let (n, q) = (self.layout.agents, self.layout.q);
        assert_eq!(out.len(), n * q, "obs buffer must hold n * obs_dim floats");
        for (i, row) in out.chunks_exact_mut(q).enumerate() {
            for (o, &d) in row.iter_mut().zip(self.layout.observed(i)) {
                *o = self.s[d as usize];
            }
        }
    }

    fn state(&self, out: &mut [f32]) {
        assert_eq!(out.len(), self.layout.p, "state buffer must hold state_dim floats");
        out.copy_from_slice(&self.s);
    }

    fn avail(&self, out: &mut [u8]) {
        assert_eq!(
            out.len(),
            self.layout.agents * GAME_ACTIONS,
            "avail buffer must hold n * n_actions flags"
        );
        out.fill(1);
    }

    fn deliver(&self, sent: &[f32], received: &mut [f32]) {
        received.copy_from_slice(sent);
    }

    fn step(&mut self, actions: &[u16]) -> StepOutcome {
        assert!(!self.done, "step after the episode ended: reset first");
        assert_eq!(actions.len(), self.layout.agents, "one action per agent");
        let mut reward = 0.0;
        for (i, &a) in actions.iter().enumerate() {
            assert!(
                (a as usize) < GAME_ACTIONS,
                "action {a} of agent {i}: the game has {GAME_ACTIONS} actions"
            );
            reward += (a == self.optimal_action(i)) as u8 as f32;
        }
        self.done = true;
        StepOutcome { reward, terminated: true, truncated: false }
    }
}

/// The game's dataset communication and the optimal policy given it; label `dataset`. See the
/// module documentation for the rule.
pub struct GameDataset {
    layout: GameLayout,
    comm_dim: usize,
    /// Per receiver j and slot k (`j * q + k`): the sender and the position in its observation.
    routes: Vec<(usize, usize)>,
}

impl GameDataset {
    pub fn new(layout: GameLayout) -> GameDataset {
        let routes = (0..layout.agents)
            .flat_map(|j| layout.unobserved(j).iter().map(|&u| layout.first_observer(u as usize)))
            .collect();
        GameDataset { comm_dim: layout.q, layout, routes }
    }
}

impl Source for GameDataset {
    fn name(&self) -> &str {
        "dataset"
    }

    fn begin(&mut self, spec: &EnvSpec, _seed: u64) {
        let l = &self.layout;
        assert_eq!(spec.n_agents as usize, l.agents, "dataset source made for another game");
        assert_eq!(spec.obs_dim as usize, l.q, "dataset source made for another game");
        assert_eq!(spec.state_dim as usize, l.p, "dataset source made for another game");
        assert_eq!(spec.n_actions as usize, GAME_ACTIONS, "dataset source made for another game");
        assert!(spec.comm_dim as usize >= l.q, "comm_dim {} below q = {}", spec.comm_dim, l.q);
        self.comm_dim = spec.comm_dim as usize;
    }

    fn communicate(&mut self, obs: &[f32], sent: &mut [f32]) {
        let (n, q, c) = (self.layout.agents, self.layout.q, self.comm_dim);
        sent.fill(0.0);
        for (slot, &(i, pos)) in self.routes.iter().enumerate() {
            let (j, k) = (slot / q, slot % q);
            sent[(i * n + j) * c + k] = obs[i * q + pos];
        }
    }

    fn act(&mut self, obs: &[f32], received: &[f32], avail: &[u8], actions: &mut [u16]) {
        let (n, q, c) = (self.layout.agents, self.layout.q, self.comm_dim);
        for (j, a) in actions.iter_mut().enumerate() {
            let mut prod: f32 = obs[j * q..(j + 1) * q].iter().product();
            for k in 0..q {
                prod *= (0..n).map(|i| received[(i * n + j) * c + k]).sum::<f32>();
            }
            let ok = &avail[j * GAME_ACTIONS..(j + 1) * GAME_ACTIONS];
            let mut choice = (prod > 0.0) as u16;
            if ok[choice as usize] == 0 {
                choice = ok.iter().position(|&f| f != 0).unwrap_or(0) as u16;
            }
            *a = choice;
        }
    }
}
