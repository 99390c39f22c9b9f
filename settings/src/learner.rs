//! The learner's configuration: the future `[learner]` section of an experiment config.
//!
//! Every default is the one `shared/design/algorithms.md` gives (ICQ's public code for the
//! downstream learner, the paper's Table 3 for MHCI). `validate` checks the values against the
//! environment once, before any network is built.

use serde::{Deserialize, Serialize};

use offcomm_wire::EnvSpec;

use crate::LearnerError;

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
    /// Epsilon floor of the policy in training: `pi = (1 - eps) softmax + eps / available`.
    pub epsilon: f64,
    /// libtorch threads of the process.
    pub threads: usize,
    /// `cpu`, `cuda` or `cuda:N`.
    pub device: String,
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
            epsilon: 0.01,
            threads: 1,
            device: "cpu".into(),
        }
    }
}

impl LearnerConfig {
    /// Checks the values against the environment; the error names the key.
    pub fn validate(&self, spec: &EnvSpec) -> Result<(), LearnerError> {
        let bad = |key: &str, why: String| Err(LearnerError::Config { key: key.into(), why });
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
        if self.target_interval == 0 {
            return bad("target_interval", "must be at least 1".into());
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
        let scratch = LearnerConfig { method: CommMethod::Scratch, comm_dim: Some(4), ..Default::default() };
        scratch.validate(&room()).unwrap();
        assert_eq!(scratch.message_width(&room()), 4);
    }
}
