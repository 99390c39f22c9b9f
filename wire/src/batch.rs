//! Mixed-source batches: what the learner asks the dataset server for, and what it gets back.
//!
//! A [`Batch`] is B episodes padded to the longest one (T transitions), in PyMARL's layout:
//! `(B, T + 1, n, obs_dim)` observations, `(B, T, n)` actions, and `filled[b][t] = 1` where
//! episode b has a real transition t. Padded rows are zero, except `avail`, which is all ones
//! there so that a masked softmax over padded steps stays finite.

use serde::{Deserialize, Serialize};

use crate::episode::{finite, flags, Cursor};
use crate::{read_prefix, write_prefix, EnvSpec, Episode, Kind, Message, WireError, PREFIX};

/// How the sources of a batch are weighted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SourceWeights {
    /// In proportion to the episodes stored per source (uniform over episodes).
    Proportional,
    /// Relative weights per source label, e.g. expert1 : expert2 : medium = 1 : 1 : 1.
    Fixed(Vec<(String, f64)>),
}

/// Learner to dataset server: one batch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BatchRequest {
    /// Episodes in the batch (B).
    pub batch_size: u32,
    pub weights: SourceWeights,
    /// With `index`, fixes the batch: the same (seed, index) gives the same episodes.
    pub seed: u64,
    /// Number of this batch in the learner's sequence.
    pub index: u64,
}

impl Message for BatchRequest {
    const KIND: Kind = Kind::BatchRequest;
}

/// The JSON part of a batch frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Header {
    spec: EnvSpec,
    batch_size: u32,
    max_steps: u32,
    sources: Vec<String>,
    /// Per episode: index into `sources`, actor id, sequence number.
    episodes: Vec<(u16, u32, u64)>,
}

/// B episodes padded to T transitions. Arrays are flat, row-major in the shapes given.
#[derive(Debug, Clone, PartialEq)]
pub struct Batch {
    pub spec: EnvSpec,
    /// B.
    pub batch_size: u32,
    /// T: the longest episode's transitions.
    pub max_steps: u32,
    /// Source labels; `source[b]` indexes this list.
    pub sources: Vec<String>,
    /// (B): which source each episode came from.
    pub source: Vec<u16>,
    /// (B): the episode's actor id and sequence number, its key in the dataset.
    pub ids: Vec<(u32, u64)>,
    /// (B, T + 1, n, obs_dim).
    pub obs: Vec<f32>,
    /// (B, T + 1, state_dim).
    pub state: Vec<f32>,
    /// (B, T + 1, n, n_actions); all ones on padded rows.
    pub avail: Vec<u8>,
    /// (B, T, n).
    pub actions: Vec<u16>,
    /// (B, T, n, n, comm_dim): `messages[b][t][i][j]` was sent by i to j.
    pub messages: Vec<f32>,
    /// (B, T).
    pub reward: Vec<f32>,
    /// (B, T).
    pub terminated: Vec<u8>,
    /// (B, T): 1 where the transition is real, 0 on padding.
    pub filled: Vec<u8>,
}

/// Per-episode widths of each array, from the spec.
struct Widths {
    obs: usize,
    state: usize,
    avail: usize,
    actions: usize,
    messages: usize,
}

impl Widths {
    fn new(s: &EnvSpec) -> Widths {
        let n = s.n_agents as usize;
        Widths {
            obs: n * s.obs_dim as usize,
            state: s.state_dim as usize,
            avail: n * s.n_actions as usize,
            actions: n,
            messages: n * n * s.comm_dim as usize,
        }
    }
}

impl Batch {
    /// Pads `episodes` (all of `spec`) into one batch; `source[b]` indexes `sources`.
    pub fn from_episodes(
        spec: &EnvSpec,
        sources: Vec<String>,
        episodes: &[(u16, &Episode)],
    ) -> Result<Batch, WireError> {
        let b = episodes.len();
        let t = episodes.iter().map(|(_, e)| e.steps as usize).max().unwrap_or(0);
        let w = Widths::new(spec);
        let rows = t + 1;
        let mut batch = Batch {
            spec: spec.clone(),
            batch_size: b as u32,
            max_steps: t as u32,
            sources,
            source: Vec::with_capacity(b),
            ids: Vec::with_capacity(b),
            obs: vec![0.0; b * rows * w.obs],
            state: vec![0.0; b * rows * w.state],
            avail: vec![1; b * rows * w.avail],
            actions: vec![0; b * t * w.actions],
            messages: vec![0.0; b * t * w.messages],
            reward: vec![0.0; b * t],
            terminated: vec![0; b * t],
            filled: vec![0; b * t],
        };
        for (i, (src, ep)) in episodes.iter().enumerate() {
            if ep.spec != *spec {
                return Err(WireError::Header(format!(
                    "episode {} of actor {} has spec {:?}, the batch {:?}",
                    ep.seq, ep.actor_id, ep.spec, spec
                )));
            }
            if *src as usize >= batch.sources.len() {
                return Err(WireError::OutOfRange {
                    field: "source",
                    index: i,
                    why: format!("source {src} of {}", batch.sources.len()),
                });
            }
            let s = ep.steps as usize;
            let put = |dst: &mut [f32], src: &[f32], width: usize, rows: usize| {
                dst[i * rows * width..][..src.len()].copy_from_slice(src)
            };
            put(&mut batch.obs, &ep.obs, w.obs, rows);
            put(&mut batch.state, &ep.state, w.state, rows);
            put(&mut batch.messages, &ep.messages, w.messages, t);
            put(&mut batch.reward, &ep.reward, 1, t);
            batch.avail[i * rows * w.avail..][..ep.avail.len()].copy_from_slice(&ep.avail);
            batch.actions[i * t * w.actions..][..ep.actions.len()].copy_from_slice(&ep.actions);
            batch.terminated[i * t..][..s].copy_from_slice(&ep.terminated);
            batch.filled[i * t..][..s].fill(1);
            batch.source.push(*src);
            batch.ids.push((ep.actor_id, ep.seq));
        }
        Ok(batch)
    }

    fn header(&self) -> Vec<u8> {
        let h = Header {
            spec: self.spec.clone(),
            batch_size: self.batch_size,
            max_steps: self.max_steps,
            sources: self.sources.clone(),
            episodes: self.source.iter().zip(&self.ids).map(|(&s, &(a, q))| (s, a, q)).collect(),
        };
        let mut json = serde_json::to_vec(&h).expect("header serializes");
        while !(PREFIX + json.len()).is_multiple_of(4) {
            json.push(b' ');
        }
        json
    }

    pub fn encode(&self) -> Vec<u8> {
        let header = self.header();
        let mut out = Vec::with_capacity(
            PREFIX
                + header.len()
                + 4 * (self.obs.len() + self.state.len() + self.messages.len() + self.reward.len())
                + 2 * self.actions.len()
                + self.avail.len()
                + self.terminated.len()
                + self.filled.len(),
        );
        write_prefix(&mut out, Kind::Batch, header.len());
        out.extend_from_slice(&header);
        for a in [&self.obs, &self.state, &self.messages, &self.reward] {
            out.extend_from_slice(bytemuck::cast_slice(a));
        }
        out.extend_from_slice(bytemuck::cast_slice(&self.actions));
        for a in [&self.avail, &self.terminated, &self.filled] {
            out.extend_from_slice(a);
        }
        out
    }

    /// Decodes and validates: shapes from the header, finiteness, flags, source indices.
    pub fn decode(bytes: &[u8]) -> Result<Batch, WireError> {
        let (kind, header, bulk) = read_prefix(bytes)?;
        if kind != Kind::Batch as u16 {
            return Err(WireError::WrongKind { expected: Kind::Batch, got: kind });
        }
        let h: Header = serde_json::from_slice(header).map_err(|e| WireError::Header(e.to_string()))?;
        h.spec.check()?;
        if h.episodes.len() != h.batch_size as usize {
            return Err(WireError::Shape {
                field: "episodes",
                expected: h.batch_size as usize,
                got: h.episodes.len(),
            });
        }
        if h.max_steps > h.spec.episode_limit {
            return Err(WireError::OutOfRange {
                field: "max_steps",
                index: 0,
                why: format!("{} over the episode limit {}", h.max_steps, h.spec.episode_limit),
            });
        }
        let w = Widths::new(&h.spec);
        let (b, t) = (h.batch_size as usize, h.max_steps as usize);
        let over = || WireError::TooLarge { got: usize::MAX, limit: crate::MAX_FRAME_BYTES };
        let len = |rows: usize, width: usize| b.checked_mul(rows)?.checked_mul(width);
        let obs = len(t + 1, w.obs).ok_or_else(over)?;
        let state = len(t + 1, w.state).ok_or_else(over)?;
        let avail = len(t + 1, w.avail).ok_or_else(over)?;
        let actions = len(t, w.actions).ok_or_else(over)?;
        let messages = len(t, w.messages).ok_or_else(over)?;
        let steps = b * t;
        let need = (|| {
            (obs + state)
                .checked_add(messages)?
                .checked_add(steps)?
                .checked_mul(4)?
                .checked_add(2 * actions)?
                .checked_add(avail)?
                .checked_add(2 * steps)
        })()
        .ok_or_else(over)?;
        if bulk.len() != need {
            return Err(if bulk.len() < need {
                WireError::Truncated { need: bytes.len() - bulk.len() + need, got: bytes.len() }
            } else {
                WireError::Trailing { extra: bulk.len() - need }
            });
        }
        let mut cur = Cursor::new(bulk);
        let batch = Batch {
            obs: cur.f32s(obs),
            state: cur.f32s(state),
            messages: cur.f32s(messages),
            reward: cur.f32s(steps),
            actions: cur.u16s(actions),
            avail: cur.u8s(avail),
            terminated: cur.u8s(steps),
            filled: cur.u8s(steps),
            source: h.episodes.iter().map(|e| e.0).collect(),
            ids: h.episodes.iter().map(|e| (e.1, e.2)).collect(),
            spec: h.spec,
            batch_size: h.batch_size,
            max_steps: h.max_steps,
            sources: h.sources,
        };
        finite("obs", &batch.obs)?;
        finite("state", &batch.state)?;
        finite("messages", &batch.messages)?;
        finite("reward", &batch.reward)?;
        flags("avail", &batch.avail)?;
        flags("terminated", &batch.terminated)?;
        flags("filled", &batch.filled)?;
        let na = batch.spec.n_actions as u16;
        if let Some(index) = batch.actions.iter().position(|&a| a >= na) {
            return Err(WireError::OutOfRange { field: "actions", index, why: format!("{} actions", na) });
        }
        if let Some(index) = batch.source.iter().position(|&s| s as usize >= batch.sources.len()) {
            return Err(WireError::OutOfRange {
                field: "source",
                index,
                why: format!("{} sources", batch.sources.len()),
            });
        }
        Ok(batch)
    }
}
