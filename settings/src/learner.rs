//! The `[learner]` section: the algorithm (MHCI or a baseline, with ICQ) and the learner
//! process (steps, batches, how often it publishes weights and checkpoints), and `[eval]`.
//!
//! Every algorithm default is the one `shared/design/algorithms.md` gives (ICQ's public code for
//! the downstream learner, the paper's Table 3 for MHCI). `validate` checks the values against
//! the environment once, before any network is built.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use offcomm_wire::{EnvSpec, SourceWeights};

/// A bad `[learner]` value: the key and why.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("learner.{key}: {why}")]
pub struct LearnerKeyError {
    pub key: String,
    pub why: String,
}

/// Which sources a batch draws from: `"proportional"` (to the stored counts), or relative
/// weights per source label, e.g. `{ expert1 = 1, expert2 = 1, medium = 1 }`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum BatchSources {
    Named(String),
    Weights(BTreeMap<String, f64>),
}

impl Default for BatchSources {
    fn default() -> Self {
        BatchSources::Named("proportional".into())
    }
}

impl BatchSources {
    /// What the dataset server is asked for.
    pub fn to_wire(&self) -> Result<SourceWeights, LearnerKeyError> {
        let bad = |why: String| LearnerKeyError { key: "sources".into(), why };
        match self {
            BatchSources::Named(s) if s == "proportional" => Ok(SourceWeights::Proportional),
            BatchSources::Named(s) => {
                Err(bad(format!("\"{s}\": expected \"proportional\" or a table of weights")))
            }
            BatchSources::Weights(w) => {
                if w.is_empty()
                    || w.values().any(|v| !(v.is_finite() && *v >= 0.0))
                    || w.values().all(|&v| v == 0.0)
                {
                    return Err(bad("weights must be finite, not negative, and not all zero".into()));
                }
                Ok(SourceWeights::Fixed(w.iter().map(|(k, v)| (k.clone(), *v)).collect()))
            }
        }
    }
}

/// How the communication is learned (paper sections 5.2, 6.3 and table 5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CommMethod {
    /// Multi-head communication imitation: k heads, the attention-like classifier weighting
    /// each head's imitation error (Eq. 11), then `fusion`.
    Mhci,
    /// One head trained end to end by the actor's loss; no imitation.
    Scratch,
    /// One head trained by MSE to the dataset's messages, no classifier; its output is sent.
    Imitation,
    /// k heads; each dataset message trains only the head whose output is closest to it
    /// (argmin of the squared distance); then `fusion`.
    Closest,
}

/// How the k heads' messages become the one message sent (paper Eq. 12, 13, tables 2 and 6).
/// Applies to `mhci` and `closest`; `scratch` and `imitation` send their one head's output.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Fusion {
    /// `A * concat(m^(1..k), C_{k+1}(o))`, A (p x (k+1)p) and the extra head learned by the
    /// actor's loss (MHCI).
    Learned,
    /// A fixed random p x kp matrix on the k heads, no extra head (table 6, "random matrix").
    Random,
    /// A learned p x kp matrix on the k heads, no extra head (table 6, "learned matrix").
    LearnedNoExtra,
    /// A p x kp matrix whose rows are the top p principal directions of the concatenated head
    /// outputs, recomputed after every training step from that step's batch (table 2).
    Pca,
    /// The shared trunk's hidden vector is the message, the same to every receiver
    /// (`comm_hidden` floats per message instead of p; table 2, "hidden").
    Hidden,
}

/// How often ICQ's critic and mixer are stepped per batch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CriticUpdates {
    /// One RMSprop step on the loss over all of the batch's real steps.
    #[default]
    Batch,
    /// One RMSprop step per time step of the batch, on that time step's rows, as the public ICQ
    /// code does: a batch of T time steps moves the critic T times and counts T critic steps
    /// towards `target_interval`.
    TimeStep,
}

/// Hyperparameters of MHCI, its baselines and ICQ.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LearnerConfig {
    /// How the communication is learned: `mhci`, `scratch`, `imitation` or `closest`.
    pub method: CommMethod,
    /// How `mhci` and `closest` fuse their heads: `learned`, `random`, `learned_no_extra`,
    /// `pca` or `hidden`. Ignored by `scratch` and `imitation`.
    pub fusion: Fusion,
    /// Imitation heads k of `mhci` and `closest` (paper: 3); `scratch` and `imitation` use one.
    pub heads: usize,
    /// Width p of a learned message, floats. Unset: the dataset's `comm_dim`; the methods that
    /// imitate the dataset need exactly that.
    pub comm_dim: Option<u32>,
    /// Width of the communication trunk and of each head's hidden layer, units.
    pub comm_hidden: usize,
    /// Width of the classifier's query and key vectors, units.
    pub key_dim: usize,
    /// Whether a sender's communication input includes its recurrent state from the previous
    /// step (a relay, 6o1b_vs_1r, can then forward what it received). Costs a sequential
    /// communication pass.
    pub comm_uses_hidden: bool,
    /// Whether a dataset message whose p values are all zero counts as not held: no imitation
    /// loss and no head-table entry (appendix G's masked senders). Off: zeros are imitated.
    pub skip_zero_messages: bool,
    /// Width of the agent's recurrent state (GRUCell), units.
    pub rnn_hidden: usize,
    /// Width of the critic's two hidden layers, units.
    pub critic_hidden: usize,
    /// Width of the mixer's state embedding (`k = |W1(s)| @ |Wf(s)|`), units.
    pub mixer_embed: usize,
    /// Episodes per batch the learner asks for (paper: 16 for MHCI; ICQ: 32).
    pub batch_size: usize,
    /// RMSprop learning rate of the agent, the fusion matrix and the extra head (and of the
    /// whole communication module for `scratch`), per step.
    pub actor_lr: f64,
    /// RMSprop learning rate of the imitation heads, trunk and classifier, per step.
    pub comm_lr: f64,
    /// RMSprop learning rate of the critic and the mixer, per step.
    pub critic_lr: f64,
    /// RMSprop smoothing constant of the squared-gradient average.
    pub rms_alpha: f64,
    /// RMSprop term added to the root of the squared-gradient average.
    pub rms_eps: f64,
    /// Largest gradient L2 norm of each parameter group (actor, communication, critic); a larger
    /// one is scaled down to it.
    pub grad_clip: f64,
    /// Temperature of the actor's advantage weights, `softmax_batch(adv / beta)`, in return units.
    pub beta: f64,
    /// Temperature of the critic target's weights, `softmax_batch(Qtot / beta_q)`, in return units.
    pub beta_q: f64,
    /// Discount per step.
    pub gamma: f64,
    /// TD(lambda) trace parameter of the critic target.
    pub td_lambda: f64,
    /// Critic steps between copies of the critic and mixer into their target networks.
    pub target_interval: u64,
    /// `batch` (one critic step per batch) or `time_step` (one per time step, the public ICQ
    /// code's schedule).
    pub critic_updates: CriticUpdates,
    /// Epsilon floor of the policy in training: `pi = (1 - eps) softmax + eps / available`.
    pub epsilon: f64,
    /// libtorch threads of the process.
    pub threads: usize,
    /// `cpu`, `cuda` or `cuda:N`.
    pub device: String,

    // The learner process.
    /// Training steps of a run (one batch each).
    pub steps: u64,
    /// Seed of the networks' initialisation and of the batches' sampling.
    pub seed: u64,
    /// Which sources batches draw from (see [`BatchSources`]).
    pub sources: BatchSources,
    /// Source labels whose episodes train the critic and the actor (ICQ); the other sources'
    /// episodes only train the imitation heads, on their messages. Empty (the default, and the
    /// paper): every episode trains everything. A diagnostic, e.g. `["expert1", "expert2"]`
    /// on Room-expert-expert-medium learns messages from all three sources and the policy from
    /// the experts' episodes only.
    pub rl_sources: Vec<String>,
    /// Steps between weight publications; actors evaluate each published version.
    pub eval_every: u64,
    /// Steps between checkpoints (a killed learner resumes from the last one).
    pub checkpoint_every: u64,
    /// Steps between lines of the training log (`train.csv`).
    pub log_every: u64,
    /// Batches kept ready ahead of the learner.
    pub prefetch: usize,
}

impl Default for LearnerConfig {
    fn default() -> Self {
        LearnerConfig {
            method: CommMethod::Mhci,
            fusion: Fusion::Learned,
            heads: 3,
            comm_dim: None,
            comm_hidden: 64,
            key_dim: 16,
            comm_uses_hidden: false,
            skip_zero_messages: false,
            rnn_hidden: 64,
            critic_hidden: 256,
            mixer_embed: 32,
            batch_size: 16,
            actor_lr: 5e-4,
            comm_lr: 5e-4,
            critic_lr: 1e-4,
            rms_alpha: 0.99,
            rms_eps: 1e-5,
            grad_clip: 20.0,
            beta: 0.1,
            beta_q: 1000.0,
            gamma: 0.99,
            td_lambda: 0.75,
            target_interval: 600,
            critic_updates: CriticUpdates::Batch,
            epsilon: 0.01,
            threads: 1,
            device: "cpu".into(),
            steps: 2000,
            seed: 0,
            sources: BatchSources::default(),
            rl_sources: Vec::new(),
            eval_every: 250,
            checkpoint_every: 500,
            log_every: 10,
            prefetch: 4,
        }
    }
}

impl LearnerConfig {
    /// Checks the values against the environment; the error names the key.
    pub fn validate(&self, spec: &EnvSpec) -> Result<(), LearnerKeyError> {
        let bad = |key: &str, why: String| Err(LearnerKeyError { key: key.into(), why });
        let imitates = matches!(self.method, CommMethod::Mhci | CommMethod::Imitation | CommMethod::Closest);
        if let Some(p) = self.comm_dim {
            if p == 0 {
                return bad("comm_dim", "must be at least 1".into());
            }
            if imitates && p != spec.comm_dim {
                return bad(
                    "comm_dim",
                    format!(
                        "{p}, but {:?} imitates the dataset's messages of width {}; leave it unset",
                        self.method, spec.comm_dim
                    ),
                );
            }
        } else if spec.comm_dim == 0 {
            return bad("comm_dim", format!("the environment `{}` has no messages; set it", spec.name));
        }
        for (key, v) in [
            ("heads", self.heads),
            ("comm_hidden", self.comm_hidden),
            ("key_dim", self.key_dim),
            ("rnn_hidden", self.rnn_hidden),
            ("critic_hidden", self.critic_hidden),
            ("mixer_embed", self.mixer_embed),
            ("batch_size", self.batch_size),
            ("threads", self.threads),
            ("prefetch", self.prefetch),
        ] {
            if v == 0 {
                return bad(key, "must be at least 1".into());
            }
        }
        for (key, v) in [
            ("actor_lr", self.actor_lr),
            ("comm_lr", self.comm_lr),
            ("critic_lr", self.critic_lr),
            ("rms_eps", self.rms_eps),
            ("grad_clip", self.grad_clip),
            ("beta", self.beta),
            ("beta_q", self.beta_q),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return bad(key, format!("{v}: must be a positive number"));
            }
        }
        for (key, v) in [("rms_alpha", self.rms_alpha), ("gamma", self.gamma), ("td_lambda", self.td_lambda)]
        {
            if !(0.0..=1.0).contains(&v) {
                return bad(key, format!("{v}: must lie in [0, 1]"));
            }
        }
        if !(0.0..1.0).contains(&self.epsilon) {
            return bad("epsilon", format!("{}: must lie in [0, 1)", self.epsilon));
        }
        for (key, v) in [
            ("target_interval", self.target_interval),
            ("eval_every", self.eval_every),
            ("checkpoint_every", self.checkpoint_every),
            ("log_every", self.log_every),
        ] {
            if v == 0 {
                return bad(key, "must be at least 1".into());
            }
        }
        self.sources.to_wire()?;
        for (i, label) in self.rl_sources.iter().enumerate() {
            if label.is_empty() || self.rl_sources[..i].contains(label) {
                return bad(
                    "rl_sources",
                    format!("{:?}: labels must be non-empty and distinct", self.rl_sources),
                );
            }
        }
        Ok(())
    }

    /// Width p of a learned message.
    pub fn message_width(&self, spec: &EnvSpec) -> usize {
        self.comm_dim.unwrap_or(spec.comm_dim) as usize
    }

    /// Floats per message the policy receives from each sender: p, or `comm_hidden` for the
    /// `hidden` fusion.
    pub fn received_width(&self, spec: &EnvSpec) -> usize {
        if self.fused() && self.fusion == Fusion::Hidden {
            self.comm_hidden
        } else {
            self.message_width(spec)
        }
    }

    /// Imitation heads actually built: k for `mhci` and `closest`, one otherwise.
    pub fn head_count(&self) -> usize {
        if self.fused() {
            self.heads
        } else {
            1
        }
    }

    /// Whether the method fuses several heads (`mhci`, `closest`).
    pub fn fused(&self) -> bool {
        matches!(self.method, CommMethod::Mhci | CommMethod::Closest)
    }

    /// Whether an imitation loss trains the heads (every method but `scratch`).
    pub fn imitates(&self) -> bool {
        self.method != CommMethod::Scratch
    }
}

/// `[eval]`: how actors score the learner's published weights.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvalConfig {
    /// Evaluation actor processes a run starts (0: no evaluation).
    pub actors: usize,
    /// Episodes per evaluation of one weights version, split over the evaluation actors.
    pub episodes: u64,
    /// Base seed of the evaluation episodes. Their environment seeds come from a derivation
    /// separate from collection's, so evaluation never replays a collected episode's seed.
    pub seed: u64,
    /// Greedy actions instead of sampling from the policy (ICQ evaluates by sampling).
    pub greedy: bool,
    /// Deliver no messages: every received message is zeroed, so the score says how much of
    /// the policy's return its communication earns (a diagnostic; training is unchanged).
    pub mute: bool,
}

impl Default for EvalConfig {
    fn default() -> Self {
        EvalConfig { actors: 1, episodes: 32, seed: 0, greedy: false, mute: false }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn room() -> EnvSpec {
        EnvSpec {
            name: "room-8x4".into(),
            n_agents: 8,
            obs_dim: 21,
            state_dim: 32,
            n_actions: 5,
            comm_dim: 3,
            episode_limit: 20,
        }
    }

    #[test]
    fn defaults_are_the_design_documents() {
        let c: LearnerConfig = toml::from_str("").unwrap();
        assert_eq!(c, LearnerConfig::default());
        assert_eq!((c.heads, c.batch_size, c.target_interval), (3, 16, 600));
        assert_eq!((c.actor_lr, c.critic_lr, c.comm_lr), (5e-4, 1e-4, 5e-4));
        assert_eq!((c.beta, c.beta_q, c.gamma, c.td_lambda, c.grad_clip), (0.1, 1000.0, 0.99, 0.75, 20.0));
        assert_eq!(c.message_width(&room()), 3);
        c.validate(&room()).unwrap();
    }

    #[test]
    fn keys_parse_and_unknown_keys_are_refused() {
        let c: LearnerConfig = toml::from_str("method = \"closest\"\nfusion = \"learned_no_extra\"").unwrap();
        assert_eq!((c.method, c.fusion), (CommMethod::Closest, Fusion::LearnedNoExtra));
        let e = toml::from_str::<LearnerConfig>("head = 3").unwrap_err().to_string();
        assert!(e.contains("head"), "{e}");
        let c: LearnerConfig = toml::from_str("sources = { expert1 = 1, expert2 = 2.5 }").unwrap();
        assert_eq!(
            c.sources.to_wire().unwrap(),
            SourceWeights::Fixed(vec![("expert1".into(), 1.0), ("expert2".into(), 2.5)])
        );
        assert_eq!(LearnerConfig::default().sources.to_wire().unwrap(), SourceWeights::Proportional);
        let c: LearnerConfig = toml::from_str("critic_updates = \"time_step\"").unwrap();
        assert_eq!(c.critic_updates, CriticUpdates::TimeStep);
        assert_eq!(LearnerConfig::default().critic_updates, CriticUpdates::Batch);
        let e = toml::from_str::<LearnerConfig>("critic_updates = \"episode\"").unwrap_err().to_string();
        assert!(e.contains("episode") && e.contains("time_step"), "{e}");
    }

    #[test]
    fn bad_values_name_their_key() {
        let check = |c: LearnerConfig, key: &str| {
            let e = c.validate(&room()).unwrap_err().to_string();
            assert!(e.contains(key), "{e}");
        };
        check(LearnerConfig { comm_dim: Some(4), ..Default::default() }, "comm_dim");
        check(LearnerConfig { heads: 0, ..Default::default() }, "heads");
        check(LearnerConfig { beta: 0.0, ..Default::default() }, "beta");
        check(LearnerConfig { epsilon: 1.0, ..Default::default() }, "epsilon");
        check(LearnerConfig { eval_every: 0, ..Default::default() }, "eval_every");
        check(LearnerConfig { sources: BatchSources::Named("all".into()), ..Default::default() }, "sources");
        let zero = BatchSources::Weights([("expert1".to_string(), 0.0)].into());
        check(LearnerConfig { sources: zero, ..Default::default() }, "sources");
        let scratch = LearnerConfig { method: CommMethod::Scratch, comm_dim: Some(4), ..Default::default() };
        scratch.validate(&room()).unwrap();
        assert_eq!(scratch.message_width(&room()), 4);
    }
}
