//! Behaviour sources: who speaks and acts while an episode is collected.

use offcomm_wire::EnvSpec;

use crate::{EnvConfig, EnvError, GameDataset, Protocol, RandomSource, RoomExpert};

/// A behaviour source: a policy and a communication protocol for all n agents.
///
/// Decentralised by contract: agent i's messages depend only on its observation and memory,
/// its action only on its observation, the messages it received and its memory. A source never
/// sees the environment's hidden state.
pub trait Source: Send {
    /// The label stored with every episode (`expert1`, `expert2`, `random`, ...).
    fn name(&self) -> &str;
    /// Starts an episode: clears memory and reseeds any randomness from `seed`.
    fn begin(&mut self, spec: &EnvSpec, seed: u64);
    /// Fills `sent` (`n * n * comm_dim`, `m[i][j]` at `(i * n + j) * comm_dim`) from the
    /// observations `obs` (`n * obs_dim`).
    fn communicate(&mut self, obs: &[f32], sent: &mut [f32]);
    /// Fills one action per agent, each available in `avail` (`n * n_actions`). `received` has
    /// the layout of `sent`: agent j's inbox is the entries `m[i][j]` for every i.
    fn act(&mut self, obs: &[f32], received: &[f32], avail: &[u8], actions: &mut [u16]);
}

/// Every name [`make_source`] knows, in any environment.
pub const SOURCE_NAMES: [&str; 5] = ["expert1", "expert2", "random", "dataset", "expert"];

/// The environment's config name and the sources that run in it.
fn sources_of(env: &EnvConfig) -> (&'static str, &'static [&'static str]) {
    match env {
        EnvConfig::Room(_) => ("room", &["expert1", "expert2", "random"]),
        EnvConfig::Game(_) => ("game", &["dataset", "random"]),
        EnvConfig::Smac(_) => ("smac", &["expert", "random"]),
    }
}

/// The names of the sources that run in `env`.
pub fn source_names(env: &EnvConfig) -> &'static [&'static str] {
    sources_of(env).1
}

/// The source called `name` for the environment `env`. A source of another environment is
/// refused ([`EnvError::WrongEnv`]); an unknown name lists the sources of `env`.
///
/// A `learned` source (the learner's communication and policy networks, loaded from published
/// weights) will be a new name here; it belongs in the crate that links tch, so it will plug in
/// as another `impl Source` passed to [`crate::run_episode`] rather than be built by this
/// function.
pub fn make_source(name: &str, env: &EnvConfig) -> Result<Box<dyn Source>, EnvError> {
    match (name, env) {
        ("expert1", EnvConfig::Room(cfg)) => Ok(Box::new(RoomExpert::new(cfg.layout()?, Protocol::One))),
        ("expert2", EnvConfig::Room(cfg)) => Ok(Box::new(RoomExpert::new(cfg.layout()?, Protocol::Two))),
        ("dataset", EnvConfig::Game(cfg)) => Ok(Box::new(GameDataset::new(cfg.layout()?))),
        ("expert", EnvConfig::Smac(cfg)) => Ok(Box::new(crate::SmacExpert::new(cfg)?)),
        ("random", _) => Ok(Box::new(RandomSource::new())),
        _ => {
            let (env_name, valid) = sources_of(env);
            let name = name.to_string();
            if SOURCE_NAMES.contains(&name.as_str()) {
                Err(EnvError::WrongEnv { name, env: env_name, valid: valid.to_vec() })
            } else {
                Err(EnvError::UnknownSource { name, valid: valid.to_vec() })
            }
        }
    }
}
