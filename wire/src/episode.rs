//! The episode: the unit of collection, storage and delivery.

use serde::{Deserialize, Serialize};

use crate::{read_prefix, write_prefix, Kind, WireError, PREFIX};

#[cfg(not(target_endian = "little"))]
compile_error!("the bulk layout is little endian; this target is not");

/// Largest agent count, per-agent width and episode length a decoder accepts.
const MAX_AGENTS: u32 = 1024;
const MAX_WIDTH: u32 = 1 << 20;
const MAX_STEPS: u32 = 1 << 20;
const MAX_NAME: usize = 256;

/// Sizes of an environment; travels with every episode so a dataset can check that it mixes
/// only episodes of one task.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct EnvSpec {
    /// Environment name with its parameters, e.g. `room` or `game`.
    pub name: String,
    /// Number of agents n.
    pub n_agents: u32,
    /// Observation width per agent.
    pub obs_dim: u32,
    /// Global state width.
    pub state_dim: u32,
    /// Number of discrete actions per agent.
    pub n_actions: u32,
    /// Width p of one message m_ij.
    pub comm_dim: u32,
    /// Most transitions an episode can have.
    pub episode_limit: u32,
}

impl EnvSpec {
    pub(crate) fn check(&self) -> Result<(), WireError> {
        let bad = |why: String| Err(WireError::Header(why));
        if self.name.is_empty() || self.name.len() > MAX_NAME {
            return bad(format!("environment name of {} bytes", self.name.len()));
        }
        if self.n_agents == 0 || self.n_agents > MAX_AGENTS {
            return bad(format!("n_agents {} not in 1..={MAX_AGENTS}", self.n_agents));
        }
        for (field, v) in [
            ("obs_dim", self.obs_dim),
            ("state_dim", self.state_dim),
            ("n_actions", self.n_actions),
            ("comm_dim", self.comm_dim),
        ] {
            if v > MAX_WIDTH {
                return bad(format!("{field} {v} over the limit {MAX_WIDTH}"));
            }
        }
        if self.n_actions == 0 || self.n_actions > u16::MAX as u32 {
            return bad(format!("n_actions {} not in 1..=65535", self.n_actions));
        }
        if self.episode_limit == 0 || self.episode_limit > MAX_STEPS {
            return bad(format!("episode_limit {} not in 1..={MAX_STEPS}", self.episode_limit));
        }
        Ok(())
    }
}

/// One whole episode of T transitions.
///
/// Per-step arrays are flat, time-major, row-major: `obs[t][i][k]` is at
/// `(t * n + i) * obs_dim + k`. Observations, state and available actions have T + 1 rows (the
/// last is the observation after the final transition, as in PyMARL); actions, messages, reward
/// and terminated have T rows. `messages[t][i][j]` is the `comm_dim`-vector that agent i sent to
/// agent j at step t.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    pub spec: EnvSpec,
    /// Behaviour source label (`expert1`, `expert2`, `medium`, `random`, ...).
    pub source: String,
    /// Which actor produced it; with `seq`, the key that drops duplicates.
    pub actor_id: u32,
    /// The actor's sequence number for this episode, from 0.
    pub seq: u64,
    /// Seed the environment was reset with.
    pub seed: u64,
    /// Number of transitions T.
    pub steps: u32,
    pub obs: Vec<f32>,
    pub state: Vec<f32>,
    /// 1 where the action is available, else 0.
    pub avail: Vec<u8>,
    pub actions: Vec<u16>,
    pub messages: Vec<f32>,
    pub reward: Vec<f32>,
    /// 1 at a true terminal step (not at a time-out), else 0.
    pub terminated: Vec<u8>,
}

/// The JSON part of an episode frame.
#[derive(Serialize, Deserialize)]
struct Header {
    spec: EnvSpec,
    source: String,
    actor_id: u32,
    seq: u64,
    seed: u64,
    steps: u32,
}

/// Expected lengths of every array, from the spec and T, with overflow checked.
struct Lens {
    obs: usize,
    state: usize,
    avail: usize,
    actions: usize,
    messages: usize,
    steps: usize,
}

impl Lens {
    fn new(spec: &EnvSpec, steps: u32) -> Result<Lens, WireError> {
        let over = || WireError::TooLarge { got: usize::MAX, limit: crate::MAX_FRAME_BYTES };
        let t = steps as usize;
        let n = spec.n_agents as usize;
        let rows = t + 1;
        let mul = |a: usize, b: usize| a.checked_mul(b).ok_or_else(over);
        Ok(Lens {
            obs: mul(mul(rows, n)?, spec.obs_dim as usize)?,
            state: mul(rows, spec.state_dim as usize)?,
            avail: mul(mul(rows, n)?, spec.n_actions as usize)?,
            actions: mul(t, n)?,
            messages: mul(mul(mul(t, n)?, n)?, spec.comm_dim as usize)?,
            steps: t,
        })
    }

    /// Bytes of the bulk part: f32 arrays, then u16 actions, then u8 arrays.
    fn bulk_bytes(&self) -> Option<usize> {
        let floats = self.obs.checked_add(self.state)?.checked_add(self.messages)?;
        let floats = floats.checked_add(self.steps)?.checked_mul(4)?;
        floats.checked_add(self.actions.checked_mul(2)?)?.checked_add(self.avail)?.checked_add(self.steps)
    }
}

impl Episode {
    /// Sum of rewards.
    pub fn ret(&self) -> f32 {
        self.reward.iter().sum()
    }

    fn header(&self) -> Vec<u8> {
        let h = Header {
            spec: self.spec.clone(),
            source: self.source.clone(),
            actor_id: self.actor_id,
            seq: self.seq,
            seed: self.seed,
            steps: self.steps,
        };
        let mut json = serde_json::to_vec(&h).expect("header serializes");
        // Pad with spaces (valid JSON whitespace) so the bulk part starts 4-byte aligned.
        while !(PREFIX + json.len()).is_multiple_of(4) {
            json.push(b' ');
        }
        json
    }

    /// Exact size of [`Episode::encode`]'s output, so a transport can loan that much memory.
    pub fn encoded_len(&self) -> usize {
        PREFIX + self.header().len() + self.bulk_len()
    }

    fn bulk_len(&self) -> usize {
        4 * (self.obs.len() + self.state.len() + self.messages.len() + self.reward.len())
            + 2 * self.actions.len()
            + self.avail.len()
            + self.terminated.len()
    }

    /// Encodes into a fresh buffer.
    pub fn encode(&self) -> Vec<u8> {
        let mut out = vec![0u8; self.encoded_len()];
        self.encode_into(&mut out);
        out
    }

    /// Encodes into `out`, which must be exactly [`Episode::encoded_len`] bytes; returns the
    /// bytes written. Used to write straight into shared memory.
    pub fn encode_into(&self, out: &mut [u8]) -> usize {
        let header = self.header();
        let mut prefix = Vec::with_capacity(PREFIX);
        write_prefix(&mut prefix, Kind::Episode, header.len());
        let mut at = 0;
        let mut put = |src: &[u8]| {
            out[at..at + src.len()].copy_from_slice(src);
            at += src.len();
        };
        put(&prefix);
        put(&header);
        put(bytemuck::cast_slice(&self.obs));
        put(bytemuck::cast_slice(&self.state));
        put(bytemuck::cast_slice(&self.messages));
        put(bytemuck::cast_slice(&self.reward));
        put(bytemuck::cast_slice(&self.actions));
        put(&self.avail);
        put(&self.terminated);
        at
    }

    /// Decodes and validates a frame: lengths, shapes, ranges and finiteness.
    pub fn decode(bytes: &[u8]) -> Result<Episode, WireError> {
        let (kind, header, bulk) = read_prefix(bytes)?;
        if kind != Kind::Episode as u16 {
            return Err(WireError::WrongKind { expected: Kind::Episode, got: kind });
        }
        let h: Header = serde_json::from_slice(header).map_err(|e| WireError::Header(e.to_string()))?;
        let lens = check_header(&h)?;
        let need = lens
            .bulk_bytes()
            .ok_or(WireError::TooLarge { got: usize::MAX, limit: crate::MAX_FRAME_BYTES })?;
        if bulk.len() < need {
            return Err(WireError::Truncated { need: bytes.len() - bulk.len() + need, got: bytes.len() });
        }
        if bulk.len() > need {
            return Err(WireError::Trailing { extra: bulk.len() - need });
        }
        let mut cur = Cursor { bytes: bulk };
        let ep = Episode {
            obs: cur.f32s(lens.obs),
            state: cur.f32s(lens.state),
            messages: cur.f32s(lens.messages),
            reward: cur.f32s(lens.steps),
            actions: cur.u16s(lens.actions),
            avail: cur.u8s(lens.avail),
            terminated: cur.u8s(lens.steps),
            spec: h.spec,
            source: h.source,
            actor_id: h.actor_id,
            seq: h.seq,
            seed: h.seed,
            steps: h.steps,
        };
        ep.validate()?;
        Ok(ep)
    }

    /// Checks shapes against the spec, finiteness of every float, 0/1 flags, and that every
    /// action taken was available.
    pub fn validate(&self) -> Result<(), WireError> {
        self.spec.check()?;
        let lens = Lens::new(&self.spec, self.steps)?;
        let shape = |field, expected, got| {
            if expected == got {
                Ok(())
            } else {
                Err(WireError::Shape { field, expected, got })
            }
        };
        shape("obs", lens.obs, self.obs.len())?;
        shape("state", lens.state, self.state.len())?;
        shape("avail", lens.avail, self.avail.len())?;
        shape("actions", lens.actions, self.actions.len())?;
        shape("messages", lens.messages, self.messages.len())?;
        shape("reward", lens.steps, self.reward.len())?;
        shape("terminated", lens.steps, self.terminated.len())?;
        finite("obs", &self.obs)?;
        finite("state", &self.state)?;
        finite("messages", &self.messages)?;
        finite("reward", &self.reward)?;
        flags("avail", &self.avail)?;
        flags("terminated", &self.terminated)?;
        check_actions(&self.actions, &self.avail, self.spec.n_actions as usize)?;
        check_terminal(&self.terminated)
    }
}

/// Checks the JSON header of an episode frame and returns the array lengths it implies.
fn check_header(h: &Header) -> Result<Lens, WireError> {
    h.spec.check()?;
    if h.source.is_empty() || h.source.len() > MAX_NAME {
        return Err(WireError::Header(format!("source label of {} bytes", h.source.len())));
    }
    if h.steps > h.spec.episode_limit {
        return Err(WireError::OutOfRange {
            field: "steps",
            index: 0,
            why: format!("{} over the episode limit {}", h.steps, h.spec.episode_limit),
        });
    }
    Lens::new(&h.spec, h.steps)
}

/// Every action is in range and was available (`avail` has a row more than `actions`).
fn check_actions(actions: &[u16], avail: &[u8], na: usize) -> Result<(), WireError> {
    for (index, &a) in actions.iter().enumerate() {
        let a = a as usize;
        if a >= na {
            return Err(WireError::OutOfRange {
                field: "actions",
                index,
                why: format!("action {a} with {na} actions"),
            });
        }
        if avail[index * na + a] == 0 {
            return Err(WireError::OutOfRange {
                field: "actions",
                index,
                why: format!("action {a} was not available"),
            });
        }
    }
    Ok(())
}

/// Only the last step may be terminal.
fn check_terminal(terminated: &[u8]) -> Result<(), WireError> {
    let before_last = terminated.len().saturating_sub(1);
    match terminated[..before_last].iter().position(|&x| x != 0) {
        None => Ok(()),
        Some(index) => Err(WireError::OutOfRange {
            field: "terminated",
            index,
            why: "terminal flag before the last step".into(),
        }),
    }
}

/// Index of the first non-finite value. Checks in blocks without an early exit inside a block so
/// the loop vectorises; this runs at memory speed on large episodes.
pub(crate) fn finite(field: &'static str, xs: &[f32]) -> Result<(), WireError> {
    const BLOCK: usize = 1024;
    for (b, block) in xs.chunks(BLOCK).enumerate() {
        if !block.iter().fold(true, |ok, x| ok & x.is_finite()) {
            let i = block.iter().position(|x| !x.is_finite()).unwrap();
            return Err(WireError::NonFinite { field, index: b * BLOCK + i });
        }
    }
    Ok(())
}

pub(crate) fn flags(field: &'static str, xs: &[u8]) -> Result<(), WireError> {
    match xs.iter().position(|&x| x > 1) {
        None => Ok(()),
        Some(index) => Err(WireError::OutOfRange { field, index, why: format!("flag {}", xs[index]) }),
    }
}

pub(crate) struct Cursor<'a> {
    bytes: &'a [u8],
}

impl<'a> Cursor<'a> {
    pub(crate) fn new(bytes: &'a [u8]) -> Cursor<'a> {
        Cursor { bytes }
    }
    fn take(&mut self, n: usize) -> &'a [u8] {
        let (head, rest) = self.bytes.split_at(n);
        self.bytes = rest;
        head
    }
    /// Borrows `n` floats; the caller made sure the bytes are 4-byte aligned.
    fn f32_view(&mut self, n: usize) -> &'a [f32] {
        bytemuck::cast_slice(self.take(4 * n))
    }
    pub(crate) fn f32s(&mut self, n: usize) -> Vec<f32> {
        let mut v = vec![0f32; n];
        bytemuck::cast_slice_mut::<f32, u8>(&mut v).copy_from_slice(self.take(4 * n));
        v
    }
    pub(crate) fn u16s(&mut self, n: usize) -> Vec<u16> {
        let mut v = vec![0u16; n];
        bytemuck::cast_slice_mut::<u16, u8>(&mut v).copy_from_slice(self.take(2 * n));
        v
    }
    pub(crate) fn u8s(&mut self, n: usize) -> Vec<u8> {
        self.take(n).to_vec()
    }
}

/// One environment step as an environment hands it to the builder.
pub struct Step<'a> {
    /// Actions taken, one per agent.
    pub actions: &'a [u16],
    /// Messages sent at this step, `n * n * comm_dim`.
    pub messages: &'a [f32],
    pub reward: f32,
    pub terminated: bool,
}

/// Builds an [`Episode`] step by step, so environments never compute flat offsets.
pub struct EpisodeBuilder {
    ep: Episode,
}

impl EpisodeBuilder {
    pub fn new(spec: EnvSpec, source: &str, actor_id: u32, seq: u64, seed: u64) -> Self {
        EpisodeBuilder {
            ep: Episode {
                spec,
                source: source.to_string(),
                actor_id,
                seq,
                seed,
                steps: 0,
                obs: Vec::new(),
                state: Vec::new(),
                avail: Vec::new(),
                actions: Vec::new(),
                messages: Vec::new(),
                reward: Vec::new(),
                terminated: Vec::new(),
            },
        }
    }

    /// Records an observation row (the first after reset, then one after each step).
    pub fn observe(&mut self, obs: &[f32], state: &[f32], avail: &[u8]) {
        self.ep.obs.extend_from_slice(obs);
        self.ep.state.extend_from_slice(state);
        self.ep.avail.extend_from_slice(avail);
    }

    /// Records a transition; call [`EpisodeBuilder::observe`] after it with the next observation.
    pub fn step(&mut self, step: Step<'_>) {
        self.ep.actions.extend_from_slice(step.actions);
        self.ep.messages.extend_from_slice(step.messages);
        self.ep.reward.push(step.reward);
        self.ep.terminated.push(step.terminated as u8);
        self.ep.steps += 1;
    }

    /// The finished episode, validated.
    pub fn finish(self) -> Result<Episode, WireError> {
        self.ep.validate()?;
        Ok(self.ep)
    }
}

/// What the server needs to know of an episode frame, read without copying its arrays.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameMeta {
    pub spec: EnvSpec,
    pub source: String,
    pub actor_id: u32,
    pub seq: u64,
    pub seed: u64,
    pub steps: u32,
    /// Sum of rewards.
    pub ret: f32,
}

impl Episode {
    /// Validates an episode frame in place, as [`Episode::decode`] does, without copying its
    /// arrays when they are 4-byte aligned (shared memory is). Returns its metadata.
    pub fn check_frame(bytes: &[u8]) -> Result<FrameMeta, WireError> {
        let aligned = (bytes.as_ptr() as usize).is_multiple_of(4);
        if !aligned {
            let ep = Episode::decode(bytes)?;
            return Ok(FrameMeta {
                ret: ep.ret(),
                spec: ep.spec,
                source: ep.source,
                actor_id: ep.actor_id,
                seq: ep.seq,
                seed: ep.seed,
                steps: ep.steps,
            });
        }
        let (kind, header, bulk) = read_prefix(bytes)?;
        if kind != Kind::Episode as u16 {
            return Err(WireError::WrongKind { expected: Kind::Episode, got: kind });
        }
        let h: Header = serde_json::from_slice(header).map_err(|e| WireError::Header(e.to_string()))?;
        let lens = check_header(&h)?;
        let need = lens
            .bulk_bytes()
            .ok_or(WireError::TooLarge { got: usize::MAX, limit: crate::MAX_FRAME_BYTES })?;
        if bulk.len() < need {
            return Err(WireError::Truncated { need: bytes.len() - bulk.len() + need, got: bytes.len() });
        }
        if bulk.len() > need {
            return Err(WireError::Trailing { extra: bulk.len() - need });
        }
        let mut cur = Cursor { bytes: bulk };
        finite("obs", cur.f32_view(lens.obs))?;
        finite("state", cur.f32_view(lens.state))?;
        finite("messages", cur.f32_view(lens.messages))?;
        let reward = cur.f32_view(lens.steps);
        finite("reward", reward)?;
        let ret = reward.iter().sum();
        let actions: &[u16] = bytemuck::cast_slice(cur.take(2 * lens.actions));
        let avail = cur.take(lens.avail);
        flags("avail", avail)?;
        check_actions(actions, avail, h.spec.n_actions as usize)?;
        let terminated = cur.take(lens.steps);
        flags("terminated", terminated)?;
        check_terminal(terminated)?;
        Ok(FrameMeta {
            spec: h.spec,
            source: h.source,
            actor_id: h.actor_id,
            seq: h.seq,
            seed: h.seed,
            steps: h.steps,
            ret,
        })
    }
}
