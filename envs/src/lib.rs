//! Benchmark environments and behaviour sources; no IO, no transport, no threads.
//!
//! - [`Env`]: a Dec-POMDP with communication, stepped with caller-owned buffers. [`Room`] is the
//!   first, [`Game`] the imaginary communication game; [`EnvConfig`] names and validates the
//!   ones a config can pick.
//! - [`Source`]: who acts and speaks in an episode (`expert1`, `expert2`, `random` in Room;
//!   `dataset`, `random` in the game), made by [`make_source`]. Sources see only observations,
//!   received messages and their own memory.
//! - [`run_episode`]: one episode of a source in an environment, as the wire's [`Episode`].
//!
//! Buffer layouts (all flat, row-major): observations `n * obs_dim`, state `state_dim`,
//! available actions `n * n_actions` (0/1), actions `n`, messages `n * n * comm_dim` with
//! `m[i][j][k]` (agent i to agent j) at `(i * n + j) * comm_dim + k`.

mod episode;
mod expert;
mod game;
mod random;
mod room;
pub mod smac;
mod source;

pub use episode::{run_episode, try_run_episode};
pub use expert::{Protocol, RoomExpert};
pub use game::{Game, GameConfig, GameDataset, GameLayout, GAME_ACTIONS};
pub use random::RandomSource;
pub use room::{Room, RoomConfig, RoomLayout, RoomView, DOWN, LEFT, RIGHT, ROOM_ACTIONS, STAY, UP};
pub use smac::{Smac, SmacConfig, SmacExpert};
pub use source::{make_source, source_names, Source, SOURCE_NAMES};

pub use offcomm_wire::{EnvSpec, Episode};
use serde::{Deserialize, Serialize};

/// A cooperative multi-agent environment with communication. Object safe; every method writes
/// into caller buffers and allocates nothing, except [`Env::spec`].
pub trait Env: Send {
    /// Sizes and name; constant for the environment's lifetime.
    fn spec(&self) -> EnvSpec;
    /// Starts an episode; the same seed gives the same episode.
    fn reset(&mut self, seed: u64);
    /// Observations of every agent, `n * obs_dim` floats.
    fn obs(&self, out: &mut [f32]);
    /// Global state, `state_dim` floats (for centralised training only).
    fn state(&self, out: &mut [f32]);
    /// Available actions, `n * n_actions` flags, 1 where available.
    fn avail(&self, out: &mut [u8]);
    /// What reaches the receivers of the messages `sent` (both `n * n * comm_dim`). An
    /// environment with a communication range zeroes the messages that do not arrive.
    fn deliver(&self, sent: &[f32], received: &mut [f32]);
    /// Applies one action per agent. Stepping after the episode ended is a bug and panics.
    fn step(&mut self, actions: &[u16]) -> StepOutcome;
    /// Whether the episode so far is a success in the environment's own terms (Room: every
    /// goal reached; the StarCraft-like maps: won), for evaluation; `None` where the
    /// environment has no such notion (the imaginary game scores by its return alone).
    fn success(&self) -> Option<bool> {
        None
    }
}

/// What one step did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutcome {
    /// Shared reward of this step.
    pub reward: f32,
    /// A true terminal state was reached.
    pub terminated: bool,
    /// The episode limit was reached without a terminal state.
    pub truncated: bool,
}

/// The `[env]` table of a config: which environment, with its parameters. New environments
/// (the imaginary game, the StarCraft-like maps) are new variants.
#[derive(Deserialize, Serialize, Debug, Clone, PartialEq)]
#[serde(tag = "name", rename_all = "lowercase")]
pub enum EnvConfig {
    /// `name = "room"`.
    Room(RoomConfig),
    /// `name = "game"`: the imaginary communication game.
    Game(GameConfig),
    /// `name = "smac"`: a StarCraft-like map, `map = "MMM"` and optional overrides.
    Smac(SmacConfig),
}

impl EnvConfig {
    /// Validates the parameters and builds the environment.
    pub fn build(&self) -> Result<Box<dyn Env>, EnvError> {
        match self {
            EnvConfig::Room(cfg) => Ok(Box::new(Room::new(cfg)?)),
            EnvConfig::Game(cfg) => Ok(Box::new(Game::new(cfg)?)),
            EnvConfig::Smac(cfg) => Ok(Box::new(Smac::new(cfg)?)),
        }
    }
}

/// Why an environment or a source could not be made, or an episode was refused.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum EnvError {
    #[error("env key `{key}` is {got} but {why}")]
    Invalid { key: &'static str, got: u64, why: String },
    #[error("unknown source `{name}`: the valid names are {}", valid.join(", "))]
    UnknownSource { name: String, valid: Vec<&'static str> },
    #[error("source `{name}` does not run in env `{env}`: its sources are {}", valid.join(", "))]
    WrongEnv { name: String, env: &'static str, valid: Vec<&'static str> },
    #[error("unknown smac map `{name}`: the maps are {}", valid.join(", "))]
    UnknownMap { name: String, valid: Vec<&'static str> },
    #[error("smac map `{map}`: {why}")]
    Map { map: String, why: String },
    #[error("source `{source_name}` produced an invalid episode: {error}")]
    Episode { source_name: String, error: offcomm_wire::WireError },
}
