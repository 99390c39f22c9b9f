//! Experiment configs: a TOML file plus `--set key=value` overrides, validated once and resolved
//! into the runtime [`Config`] that every process of a run reads. The resolved config is written
//! beside the run's outputs (`<out>/config.toml`) so any result can be reproduced from its folder.
//!
//! Sections are named after the parts of the pipeline: `[env]`, `[collect]`, `[actors]`,
//! `[transport]`, `[dataset]`, `[learner]`, `[eval]`. Unknown keys are errors that name the key
//! and the file.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

pub mod learner;
pub mod topics;

pub use learner::{BatchSources, CommMethod, CriticUpdates, EvalConfig, Fusion, LearnerConfig};

pub use offcomm_envs::EnvConfig;
pub use offcomm_transport::{TransportConfig, TransportKind};

#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The io error is the source, not part of the message, so a printed chain names it once.
    #[error("cannot read config {path}")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: not valid TOML: {why}")]
    Syntax { path: PathBuf, why: String },
    #[error("{path}: key `{key}`: {why}")]
    Key { path: PathBuf, key: String, why: String },
    #[error("--set {arg}: {why} (expected key=value, e.g. --set collect.episodes=100)")]
    Override { arg: String, why: String },
}

/// The whole experiment, as every process reads it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    /// The environment; `name` picks it (`room`), the other keys are its parameters.
    pub env: EnvConfig,
    #[serde(default)]
    pub collect: CollectConfig,
    #[serde(default)]
    pub actors: ActorsConfig,
    #[serde(default)]
    pub transport: TransportConfig,
    #[serde(default)]
    pub dataset: DatasetConfig,
    /// The learner: algorithm and process (see [`LearnerConfig`]).
    #[serde(default)]
    pub learner: LearnerConfig,
    /// How actors evaluate the learner's weights.
    #[serde(default)]
    pub eval: EvalConfig,
    /// Where the run writes its outputs; set by `--out` or defaulting to `runs/<config name>`.
    #[serde(default)]
    pub out: Option<PathBuf>,
}

/// What to collect.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CollectConfig {
    /// Episodes to collect in all.
    #[serde(default = "default_episodes")]
    pub episodes: u64,
    /// Behaviour sources; episode k is collected by `sources[k % len]`, so a list of two
    /// sources gives an even split (`expert1`, `expert2`, `random`).
    #[serde(default = "default_sources")]
    pub sources: Vec<String>,
    /// Base seed of collection; episode k resets the environment with a seed derived from this
    /// and k, so the dataset is the same whatever the actor count.
    #[serde(default)]
    pub seed: u64,
    /// The policy file (`<run>/learner/policy.bin`) the `medium` source acts with.
    #[serde(default)]
    pub policy: Option<PathBuf>,
    /// How the `random` source draws its networks' weights (see [`RandomWeights`]).
    #[serde(default)]
    pub random_weights: RandomWeights,
}

/// Whether the `random` source's networks are new in every episode or one for the collection.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RandomWeights {
    /// Every episode draws its own networks from its episode seed, so across episodes the
    /// random messages of an observation average to zero.
    #[default]
    Episode,
    /// One set of networks for every episode of the collection, drawn from `collect.seed`: one
    /// randomly initialised policy collects them all, as the paper describes its random
    /// datasets (appendix D.2). Actions are still sampled from each episode's seed.
    Collection,
}

fn default_episodes() -> u64 {
    100
}
fn default_sources() -> Vec<String> {
    vec!["expert1".into()]
}

impl Default for CollectConfig {
    fn default() -> Self {
        CollectConfig {
            episodes: default_episodes(),
            sources: default_sources(),
            seed: 0,
            policy: None,
            random_weights: RandomWeights::default(),
        }
    }
}

/// Actor processes.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActorsConfig {
    /// Number of actor processes, or `"auto"` for one per core.
    #[serde(default)]
    pub count: ActorCount,
    /// Episodes an actor may have sent but not yet seen acknowledged.
    #[serde(default = "default_in_flight")]
    pub in_flight: usize,
    /// Milliseconds before an unacknowledged episode is sent again.
    #[serde(default = "default_resend_ms")]
    pub resend_ms: u64,
    /// Times the launcher restarts one actor that died before it gives up on the run.
    #[serde(default = "default_restarts")]
    pub max_restarts: u32,
}

fn default_in_flight() -> usize {
    16
}
fn default_resend_ms() -> u64 {
    1000
}
fn default_restarts() -> u32 {
    3
}

impl Default for ActorsConfig {
    fn default() -> Self {
        ActorsConfig {
            count: ActorCount::default(),
            in_flight: default_in_flight(),
            resend_ms: default_resend_ms(),
            max_restarts: default_restarts(),
        }
    }
}

/// `count = 4` or `count = "auto"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ActorCount {
    #[default]
    Auto,
    Fixed(usize),
}

impl ActorCount {
    /// The number of processes: `auto` is one per core.
    pub fn resolve(self) -> usize {
        match self {
            ActorCount::Fixed(n) => n,
            ActorCount::Auto => std::thread::available_parallelism().map(|n| n.get()).unwrap_or(1),
        }
    }
}

impl Serialize for ActorCount {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            ActorCount::Auto => s.serialize_str("auto"),
            ActorCount::Fixed(n) => s.serialize_u64(*n as u64),
        }
    }
}

impl<'de> Deserialize<'de> for ActorCount {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Raw {
            N(u64),
            S(String),
        }
        match Raw::deserialize(d)? {
            Raw::N(0) => Err(serde::de::Error::custom("count must be at least 1")),
            Raw::N(n) => Ok(ActorCount::Fixed(n as usize)),
            Raw::S(s) if s == "auto" => Ok(ActorCount::Auto),
            Raw::S(s) => Err(serde::de::Error::custom(format!("expected a number or \"auto\", got \"{s}\""))),
        }
    }
}

/// The dataset server's store.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DatasetConfig {
    /// Folder of the store; relative paths are under the run's output folder.
    #[serde(default = "default_dataset_dir")]
    pub dir: PathBuf,
    /// Largest episode frame the server accepts, in bytes.
    #[serde(default = "default_max_episode_bytes")]
    pub max_episode_bytes: usize,
    /// Size at which a segment file is closed and a new one started, in bytes.
    #[serde(default = "default_segment_bytes")]
    pub segment_bytes: u64,
    /// Most episodes in one batch a learner may ask for; a larger request is refused.
    #[serde(default = "default_max_batch_size")]
    pub max_batch_size: u32,
    /// Times the launcher restarts a dataset server that died before it gives up on the run.
    #[serde(default = "default_restarts")]
    pub max_restarts: u32,
}

fn default_dataset_dir() -> PathBuf {
    "dataset".into()
}
fn default_max_episode_bytes() -> usize {
    64 << 20
}
fn default_segment_bytes() -> u64 {
    64 << 20
}
fn default_max_batch_size() -> u32 {
    1024
}

impl Default for DatasetConfig {
    fn default() -> Self {
        DatasetConfig {
            dir: default_dataset_dir(),
            max_episode_bytes: default_max_episode_bytes(),
            segment_bytes: default_segment_bytes(),
            max_batch_size: default_max_batch_size(),
            max_restarts: default_restarts(),
        }
    }
}

impl Config {
    /// Reads `path`, applies `overrides` (`key=value`, dotted keys, TOML values; a bare word is
    /// taken as a string) and `out`, and resolves defaults. Idempotent: loading a resolved
    /// config gives the same config.
    pub fn load(path: &Path, overrides: &[String], out: Option<&Path>) -> Result<Config, ConfigError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| ConfigError::Read { path: path.to_path_buf(), source })?;
        let mut table: toml::Table = text.parse().map_err(|e: toml::de::Error| ConfigError::Syntax {
            path: path.into(),
            why: e.message().into(),
        })?;
        for arg in overrides {
            apply_override(&mut table, arg)?;
        }
        let mut cfg: Config =
            serde_path_to_error::deserialize(toml::Value::Table(table)).map_err(|e| ConfigError::Key {
                path: path.into(),
                key: e.path().to_string(),
                why: e.inner().message().to_string(),
            })?;
        cfg.resolve(path, out)?;
        Ok(cfg)
    }

    fn resolve(&mut self, path: &Path, out: Option<&Path>) -> Result<(), ConfigError> {
        let key_err = |key: &str, why: String| ConfigError::Key { path: path.into(), key: key.into(), why };
        if let Some(out) = out {
            self.out = Some(out.to_path_buf());
        }
        let out = match &self.out {
            Some(o) => o.clone(),
            None => {
                let stem = path.file_stem().map(|s| s.to_string_lossy().into_owned());
                PathBuf::from("runs").join(stem.unwrap_or_else(|| "run".into()))
            }
        };
        let out = if out.is_absolute() {
            out
        } else {
            std::env::current_dir().map(|d| d.join(&out)).unwrap_or(out)
        };
        self.out = Some(out.clone());
        if self.transport.namespace == TransportConfig::default().namespace {
            // Runs in different folders never share topics unless a namespace is set by hand
            // (as processes on several machines must).
            self.transport.namespace = format!("offcomm-{:016x}", fnv1a(out.to_string_lossy().as_bytes()));
        }
        if self.dataset.dir.is_relative() {
            self.dataset.dir = out.join(&self.dataset.dir);
        }
        if self.collect.sources.is_empty() {
            return Err(key_err("collect.sources", "needs at least one source".into()));
        }
        if self.actors.in_flight == 0 {
            return Err(key_err("actors.in_flight", "must be at least 1".into()));
        }
        if self.actors.count == ActorCount::Auto {
            self.actors.count = ActorCount::Fixed(ActorCount::Auto.resolve());
        }
        let env = self.env.build().map_err(|e| match &e {
            offcomm_envs::EnvError::Invalid { key, .. } => key_err(&format!("env.{key}"), e.to_string()),
            _ => key_err("env", e.to_string()),
        })?;
        self.learner.validate(&env.spec()).map_err(|e| key_err(&format!("learner.{}", e.key), e.why))?;
        for s in &self.collect.sources {
            if s == "medium" {
                // A trained policy's episodes: its file is read (and checked against the
                // environment) when collection starts, so a config can name the file a training
                // run will write.
                let policy = self.collect.policy.as_mut().ok_or_else(|| {
                    key_err(
                        "collect.policy",
                        "the `medium` source needs the policy file a training run wrote (<run>/learner/policy.bin)"
                            .into(),
                    )
                })?;
                if policy.is_relative() {
                    *policy = std::env::current_dir().map(|d| d.join(&*policy)).unwrap_or(policy.clone());
                }
                continue;
            }
            offcomm_envs::make_source(s, &self.env).map_err(|e| key_err("collect.sources", e.to_string()))?;
        }
        Ok(())
    }

    /// This config with what only places a run cleared: its output folder, its topics'
    /// namespace and its dataset folder. Two runs whose configs are equal this way, on the same
    /// episodes (the dataset crate's `tools::difference` checks those), train the same.
    pub fn without_places(&self) -> Config {
        let mut c = self.clone();
        c.out = None;
        c.transport.namespace = String::new();
        c.dataset.dir = PathBuf::new();
        c
    }

    /// The run's output folder (always set once loaded).
    pub fn out_dir(&self) -> &Path {
        self.out.as_deref().expect("config is resolved")
    }

    /// Number of actor processes (resolved).
    pub fn actor_count(&self) -> usize {
        self.actors.count.resolve()
    }

    /// The resolved config as TOML, as written beside the outputs.
    pub fn to_toml(&self) -> String {
        toml::to_string_pretty(self).expect("config serializes")
    }

    /// Writes the resolved config to `<out>/config.toml` and returns that path.
    pub fn write_resolved(&self) -> std::io::Result<PathBuf> {
        std::fs::create_dir_all(self.out_dir())?;
        let path = self.out_dir().join("config.toml");
        let tmp = path.with_extension("toml.tmp");
        std::fs::write(&tmp, self.to_toml())?;
        std::fs::rename(&tmp, &path)?;
        Ok(path)
    }
}

/// 64-bit FNV-1a: a stable short name for a path.
fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| (h ^ b as u64).wrapping_mul(0x0100_0000_01b3))
}

/// Sets a dotted key in the raw table; the value is parsed as TOML, or taken as a string (the
/// rule of every `--set KEY=VALUE`).
pub fn apply_override(table: &mut toml::Table, arg: &str) -> Result<(), ConfigError> {
    let err = |why: &str| ConfigError::Override { arg: arg.into(), why: why.into() };
    let (key, raw) = arg.split_once('=').ok_or_else(|| err("no `=`"))?;
    let key = key.trim();
    if key.is_empty() || key.split('.').any(str::is_empty) {
        return Err(err("empty key"));
    }
    let value = parse_value(raw.trim());
    let mut parts: Vec<&str> = key.split('.').collect();
    let last = parts.pop().unwrap();
    let mut at = table;
    for (i, p) in parts.iter().enumerate() {
        let entry = at.entry(p.to_string()).or_insert_with(|| toml::Value::Table(toml::Table::new()));
        at = entry
            .as_table_mut()
            .ok_or_else(|| err(&format!("`{}` is a value, not a section", parts[..=i].join("."))))?;
    }
    at.insert(last.to_string(), value);
    Ok(())
}

fn parse_value(raw: &str) -> toml::Value {
    let doc = format!("v = {raw}");
    match doc.parse::<toml::Table>() {
        Ok(mut t) => t.remove("v").unwrap(),
        Err(_) => toml::Value::String(raw.to_string()),
    }
}

#[cfg(test)]
mod tests;
