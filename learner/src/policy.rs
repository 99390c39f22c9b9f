//! What acts: the communication module and the recurrent agent together ([`PolicyNets`]), run
//! over a whole batch for training and one step at a time by the [`Policy`] runner that actors
//! use for evaluation and collection.
//!
//! At every step each sender computes its messages from its observation (and, with
//! `comm_uses_hidden`, its previous recurrent state); they are delivered in the same step, and
//! each agent acts on its observation, previous action, id and the n messages it received.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::{nn, Device, Kind, Tensor};

use offcomm_wire::EnvSpec;

use crate::agent::{self, agent_input, Agent};
use crate::comm::{self, Comm};
use crate::config::LearnerConfig;
use crate::inputs::Inputs;
use crate::layers::Vb;
use crate::{init_torch, LearnerError};

/// The agent and the communication module, with the sizes that tie them together.
#[derive(Debug)]
pub struct PolicyNets {
    pub agent: Agent,
    pub comm: Comm,
    pub n: i64,
    pub n_actions: i64,
    pub rnn_hidden: i64,
    pub comm_uses_hidden: bool,
}

/// A batch run through the communication module and the agent.
#[derive(Debug)]
pub struct Rollout {
    /// (T, B, n, A).
    pub logits: Tensor,
    /// The senders' communication inputs (T, B, n, in).
    pub comm_x: Tensor,
    /// Every head's messages (T, B, n_sender, n_receiver, k, p).
    pub heads: Tensor,
}

impl PolicyNets {
    pub fn new(spec: &EnvSpec, cfg: &LearnerConfig, vb: &Vb) -> PolicyNets {
        let n = spec.n_agents as usize;
        let comm_cfg = comm::Config {
            in_dim: spec.obs_dim as usize + n + if cfg.comm_uses_hidden { cfg.rnn_hidden } else { 0 },
            n_agents: n,
            width: cfg.message_width(spec),
            hidden: cfg.comm_hidden,
            heads: cfg.head_count(),
            key_dim: cfg.key_dim,
            method: cfg.method,
            fusion: cfg.fusion,
        };
        let agent_cfg = agent::Config {
            obs_dim: spec.obs_dim as usize,
            n_agents: n,
            n_actions: spec.n_actions as usize,
            received_width: cfg.received_width(spec),
            hidden: cfg.rnn_hidden,
        };
        PolicyNets {
            agent: Agent::new(&agent_cfg, &(vb / "agent")),
            comm: Comm::new(&comm_cfg, &(vb / "comm")),
            n: n as i64,
            n_actions: spec.n_actions as i64,
            rnn_hidden: cfg.rnn_hidden as i64,
            comm_uses_hidden: cfg.comm_uses_hidden,
        }
    }

    /// A sender's communication input: observation, id one-hot and, if configured, its
    /// previous recurrent state (detached: imitation does not train the agent).
    fn comm_input(&self, obs: &Tensor, ids: &Tensor, h: &Tensor) -> Tensor {
        if self.comm_uses_hidden {
            Tensor::cat(&[obs, ids, &h.detach()], -1)
        } else {
            Tensor::cat(&[obs, ids], -1)
        }
    }

    /// The batch's T steps from a zero recurrent state.
    pub fn rollout(&self, inp: &Inputs) -> Rollout {
        let (t, b, n) = (inp.t, inp.b, self.n);
        let obs = inp.obs.narrow(0, 0, t);
        let ids = inp.ids(n);
        let h0 = Tensor::zeros([b, n, self.rnn_hidden], (Kind::Float, inp.obs.device()));
        let mut hs = Vec::with_capacity(t as usize);
        let (comm_x, heads) = if !self.comm_uses_hidden {
            // Messages do not depend on the recurrence: the whole batch at once.
            let x = self.comm_input(&obs, &ids, &h0);
            let out = self.comm.forward(&x);
            let sent = self.comm.sent(&out);
            let projected = self.agent.project(&agent_input(&obs, &inp.last_actions, &ids, &sent));
            let mut h = h0;
            for step in projected.unbind(0) {
                h = self.agent.recur(&step, &h);
                hs.push(h.shallow_clone());
            }
            (x, out.heads)
        } else {
            let (mut xs, mut heads) = (Vec::new(), Vec::new());
            let mut h = h0;
            for i in 0..t {
                let (o, id) = (obs.get(i), ids.get(i));
                let x = self.comm_input(&o, &id, &h);
                let out = self.comm.forward(&x);
                let sent = self.comm.sent(&out);
                let projected = self.agent.project(&agent_input(&o, &inp.last_actions.get(i), &id, &sent));
                h = self.agent.recur(&projected, &h);
                hs.push(h.shallow_clone());
                xs.push(x);
                heads.push(out.heads);
            }
            (Tensor::stack(&xs, 0), Tensor::stack(&heads, 0))
        };
        Rollout { logits: self.agent.logits(&Tensor::stack(&hs, 0)), comm_x, heads }
    }
}

/// Pure inference for actors: fused messages and actions for all agents, step by step, with the
/// recurrent state and the previous actions carried across steps. Actions are sampled from the
/// policy (softmax over the available actions, without the training floor, as ICQ's test mode)
/// unless greedy.
#[derive(Debug)]
pub struct Policy {
    vs: nn::VarStore,
    nets: PolicyNets,
    spec: EnvSpec,
    h: Tensor,
    last_action: Tensor,
    rng: ChaCha8Rng,
    greedy: bool,
    device: Device,
    width: usize,
}

impl Policy {
    /// A policy of `cfg` on `spec` with the weights from [`crate::Trainer::export_weights`];
    /// `seed` drives the sampling of actions.
    pub fn new(
        spec: &EnvSpec,
        cfg: &LearnerConfig,
        weights: &[u8],
        seed: u64,
    ) -> Result<Policy, LearnerError> {
        cfg.validate(spec)?;
        let device = init_torch(cfg.threads, &cfg.device)?;
        let mut vs = nn::VarStore::new(device);
        let nets = PolicyNets::new(spec, cfg, &Vb::new(vs.root(), 0));
        load_weights(&mut vs, weights)?;
        let mut p = Policy {
            vs,
            nets,
            spec: spec.clone(),
            h: Tensor::new(),
            last_action: Tensor::new(),
            rng: ChaCha8Rng::seed_from_u64(seed),
            greedy: false,
            device,
            width: cfg.received_width(spec),
        };
        p.reset();
        Ok(p)
    }

    /// Act greedily (argmax) instead of sampling.
    pub fn set_greedy(&mut self, greedy: bool) {
        self.greedy = greedy;
    }

    /// Replaces the weights (a newer export of the same learner); the episode state is kept.
    pub fn load_weights(&mut self, weights: &[u8]) -> Result<(), LearnerError> {
        load_weights(&mut self.vs, weights)
    }

    /// Starts a new episode: zero recurrent state, no previous action.
    pub fn reset(&mut self) {
        let n = self.nets.n;
        self.h = Tensor::zeros([n, self.nets.rnn_hidden], (Kind::Float, self.device));
        self.last_action = Tensor::zeros([n, self.nets.n_actions], (Kind::Float, self.device));
    }

    /// Reseeds the sampling of actions (an episode's own seed makes it reproducible).
    pub fn reseed(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed);
    }

    /// Floats per message this policy sends (p, or the trunk width for the `hidden` fusion).
    pub fn message_width(&self) -> usize {
        self.width
    }

    /// One step, messages delivered as sent: [`Policy::communicate`] then [`Policy::act_on`].
    pub fn act(&mut self, obs: &[f32], avail: &[u8]) -> Result<(Vec<f32>, Vec<u16>), LearnerError> {
        let messages = self.communicate(obs)?;
        let actions = self.act_on(obs, &messages, avail)?;
        Ok((messages, actions))
    }

    /// The messages every agent sends from its observation (n x obs_dim): `messages[i][j]`
    /// from i to j, n x n x [`Policy::message_width`], row-major.
    pub fn communicate(&mut self, obs: &[f32]) -> Result<Vec<f32>, LearnerError> {
        let obs = self.obs_tensor(obs)?;
        let sent = tch::no_grad(|| {
            let ids = Tensor::eye(self.nets.n, (Kind::Float, self.device));
            let x = self.nets.comm_input(&obs, &ids, &self.h);
            self.nets.comm.sent(&self.nets.comm.forward(&x))
        });
        Ok(Vec::<f32>::try_from(sent.to_device(Device::Cpu).flatten(0, -1))?)
    }

    /// One action per agent from its observation, the messages that reached it (`received`,
    /// the layout of [`Policy::communicate`]'s, zero where the environment did not deliver)
    /// and availability (n x n_actions, 1 = available); advances the recurrent state.
    pub fn act_on(&mut self, obs: &[f32], received: &[f32], avail: &[u8]) -> Result<Vec<u16>, LearnerError> {
        let (n, a) = (self.nets.n, self.nets.n_actions);
        let w = self.width as i64;
        if avail.len() as i64 != n * a || received.len() as i64 != n * n * w {
            return Err(LearnerError::Batch(format!(
                "act: {} message and {} availability values, the policy needs {} and {}",
                received.len(),
                avail.len(),
                n * n * w,
                n * a
            )));
        }
        let obs = self.obs_tensor(obs)?;
        let pi = tch::no_grad(|| {
            let received = Tensor::from_slice(received).view([n, n, w]).to_device(self.device);
            let avail: Vec<f32> = avail.iter().map(|&x| x as f32).collect();
            let avail = Tensor::from_slice(&avail).view([n, a]).to_device(self.device);
            let ids = Tensor::eye(n, (Kind::Float, self.device));
            let input = agent_input(&obs, &self.last_action, &ids, &received);
            self.h = self.nets.agent.recur(&self.nets.agent.project(&input), &self.h);
            crate::losses::policy(&self.nets.agent.logits(&self.h), &avail, 0.0)
        });
        let pi = Vec::<f32>::try_from(pi.to_device(Device::Cpu).flatten(0, -1))?;
        let actions: Vec<u16> = pi
            .chunks(a as usize)
            .map(|p| if self.greedy { argmax(p) } else { sample(p, &mut self.rng) } as u16)
            .collect();
        let act =
            Tensor::from_slice(&actions.iter().map(|&x| x as i64).collect::<Vec<_>>()).to_device(self.device);
        self.last_action = act.one_hot(a).to_kind(Kind::Float);
        Ok(actions)
    }

    fn obs_tensor(&self, obs: &[f32]) -> Result<Tensor, LearnerError> {
        let (n, o) = (self.nets.n, self.spec.obs_dim as i64);
        if obs.len() as i64 != n * o {
            return Err(LearnerError::Batch(format!(
                "act: {} observation values, the policy needs {}",
                obs.len(),
                n * o
            )));
        }
        if let Some(i) = obs.iter().position(|x| !x.is_finite()) {
            return Err(LearnerError::Batch(format!("act: observation value {i} is not finite")));
        }
        Ok(Tensor::from_slice(obs).view([n, o]).to_device(self.device))
    }
}

fn load_weights(vs: &mut nn::VarStore, weights: &[u8]) -> Result<(), LearnerError> {
    vs.load_from_stream(std::io::Cursor::new(weights))
        .map_err(|e| LearnerError::Weights(format!("cannot load the policy's weights: {e}")))
}

fn argmax(p: &[f32]) -> usize {
    let mut best = 0;
    for (i, &x) in p.iter().enumerate() {
        if x > p[best] {
            best = i;
        }
    }
    best
}

fn sample(p: &[f32], rng: &mut ChaCha8Rng) -> usize {
    let total: f32 = p.iter().sum();
    let mut u = rng.gen::<f32>() * total;
    for (i, &x) in p.iter().enumerate() {
        if u < x {
            return i;
        }
        u -= x;
    }
    // Rounding: the last action with any mass.
    p.iter().rposition(|&x| x > 0.0).unwrap_or(0)
}
