//! One learner: MHCI (or a baseline) and ICQ trained together on padded batches.
//!
//! A step, in order:
//! 1. The communication module and the agent run over the batch (all steps at once unless the
//!    senders read their recurrent state); the policy acts on the fused learned messages.
//! 2. The imitation loss (Eq. 11) of the heads against the dataset's messages.
//! 3. One forward of the critic and the mixer over the batch's real steps, and the target
//!    networks' over the steps after them: the critic target `B w Qtot_target` with
//!    `w = softmax_batch(Qtot_target / beta_q)`, then TD(lambda). By default the critic is
//!    stepped once per batch over all its steps (`critic_updates = "batch"`: the same gradient
//!    direction, one step much cheaper); `"time_step"` steps it once per time step on that step's
//!    rows, as the public code does, T critic steps per batch against the same targets, each
//!    counting towards `target_interval`. There is no bootstrap past the data: the state after a
//!    truncated episode's last transition has no dataset action to evaluate, so, as after a
//!    terminal, its value is 0 (Room's limit ends the episode).
//! 4. The actor loss `-sum(k_i(s) B w log pi(a_data) mask) / sum(mask)` with
//!    `w = softmax_batch((Q_i(a_data) - sum_a pi(a) Q_i(a)) / beta)`, from the same critic
//!    forward, detached: the actor sees the critic before this batch's update, and (stepped per
//!    batch) no forward pass is computed twice.
//! 5. One backward of the sum (the three losses reach disjoint parameters; with `"time_step"`
//!    the critic's steps are taken apart, after it), gradient clipping and RMSprop per group:
//!    actor (agent, fusion matrix, extra head; all of the communication for `scratch`),
//!    communication (trunk, heads, classifier), critic (critic and mixer). Each time the critic
//!    steps reach a multiple of `target_interval` the critic and mixer are copied into their
//!    targets.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use serde::{Deserialize, Serialize};
use tch::{nn, Device, Kind, Tensor};

use offcomm_wire::{Batch, EnvSpec};

use crate::comm::Comm;
use crate::config::{CommMethod, CriticUpdates, Fusion, LearnerConfig};
use crate::critic::{self, Critic};
use crate::inputs::Inputs;
use crate::layers::Vb;
use crate::losses::{log_taken, policy, softmax_over_batch, td_lambda};
use crate::mixer::{self, Mixer};
use crate::optim::Group;
use crate::policy::{Policy, PolicyNets};
use crate::{init_torch, io_err, LearnerError};

/// What one training step did.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepStats {
    /// Steps taken so far, this one included.
    pub step: u64,
    pub critic_loss: f64,
    pub actor_loss: f64,
    /// 0 for `scratch`.
    pub imitation_loss: f64,
    /// Gradient L2 norms before clipping, per group.
    pub critic_grad_norm: f64,
    pub actor_grad_norm: f64,
    pub comm_grad_norm: f64,
    /// Mean |Q_tot - target| over the real steps.
    pub td_error_abs: f64,
    /// Mean Q_tot of the dataset actions and mean target, over the real steps.
    pub q_taken_mean: f64,
    pub target_mean: f64,
    /// Whether the target networks were copied after this step.
    pub target_updated: bool,
}

/// Per source label, how many of its messages (one sender's n p-vectors at one step) had each
/// head as the most probable (paper Table 5). Counts only messages of real steps with a nonzero
/// value: a zero message carries no protocol (every source sends it when there is nothing to say).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct HeadCounts {
    pub heads: usize,
    pub counts: BTreeMap<String, Vec<u64>>,
}

impl HeadCounts {
    /// Adds another batch's counts.
    pub fn add(&mut self, other: &HeadCounts) {
        self.heads = self.heads.max(other.heads);
        for (source, c) in &other.counts {
            let mine = self.counts.entry(source.clone()).or_insert_with(|| vec![0; other.heads]);
            mine.resize(self.heads, 0);
            for (m, x) in mine.iter_mut().zip(c) {
                *m += x;
            }
        }
    }

    /// Per source, the share of its messages per head (each row sums to 1, or is all 0).
    pub fn shares(&self) -> BTreeMap<String, Vec<f64>> {
        self.counts
            .iter()
            .map(|(s, c)| {
                let total: u64 = c.iter().sum();
                (
                    s.clone(),
                    c.iter().map(|&x| if total == 0 { 0.0 } else { x as f64 / total as f64 }).collect(),
                )
            })
            .collect()
    }
}

/// Per source label, its agent-steps in the actor's loss and the actor's weight on them: the sum
/// of `k_i(s) B w` (the factor of `log pi(a_data)` in ICQ's actor loss). A source whose share of
/// the weight is below its share of the steps has its actions imitated less than their number.
/// Beside them, what sets and what shapes `w`: the advantages `Q_i(a_data) - sum_a pi(a) Q_i(a)`
/// of the source's steps, how many of its actions are the critic's best one, how many steps its
/// weight effectively sits on, and how likely the policy already is to take its actions.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ActorWeights {
    pub by_source: BTreeMap<String, SourceWeights>,
}

/// One source's sums in [`ActorWeights`], over its agent-steps.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct SourceWeights {
    pub steps: f64,
    /// The sums of `k_i(s) B w` and of its square.
    pub weight: f64,
    pub weight_sq: f64,
    /// The sums of the advantage and of its square.
    pub advantage: f64,
    pub advantage_sq: f64,
    /// The steps whose data action has the highest `Q_i` among the available ones.
    pub critic_best: f64,
    /// The sum of the policy's probability of the data action, `pi(a_data)`.
    pub policy_prob: f64,
}

impl SourceWeights {
    fn add(&mut self, o: &SourceWeights) {
        self.steps += o.steps;
        self.weight += o.weight;
        self.weight_sq += o.weight_sq;
        self.advantage += o.advantage;
        self.advantage_sq += o.advantage_sq;
        self.critic_best += o.critic_best;
        self.policy_prob += o.policy_prob;
    }

    /// Mean and standard deviation of the advantage over the steps; 0 where there is none.
    pub fn advantage_stats(&self) -> (f64, f64) {
        if self.steps <= 0.0 {
            return (0.0, 0.0);
        }
        let mean = self.advantage / self.steps;
        (mean, (self.advantage_sq / self.steps - mean * mean).max(0.0).sqrt())
    }

    /// The effective number of the source's steps in the actor's loss, `(sum w)^2 / sum w^2`, as
    /// a share of its steps: 1 where every step has the same weight, 1/steps where one step has
    /// it all; 0 where there is no weight.
    pub fn effective_share(&self) -> f64 {
        if self.weight_sq > 0.0 && self.steps > 0.0 {
            self.weight * self.weight / self.weight_sq / self.steps
        } else {
            0.0
        }
    }

    /// The share of the steps whose action is the critic's best; 0 where there is none.
    pub fn critic_best_share(&self) -> f64 {
        self.per_step(self.critic_best)
    }

    /// The mean of `pi(a_data)` over the steps; 0 where there is none.
    pub fn mean_policy_prob(&self) -> f64 {
        self.per_step(self.policy_prob)
    }

    fn per_step(&self, sum: f64) -> f64 {
        if self.steps > 0.0 {
            sum / self.steps
        } else {
            0.0
        }
    }
}

impl ActorWeights {
    /// Adds another batch's sums.
    pub fn add(&mut self, other: &ActorWeights) {
        for (source, sums) in &other.by_source {
            self.by_source.entry(source.clone()).or_default().add(sums);
        }
    }

    /// Per source, (share of the agent-steps, share of the weight); 0 where the total is 0.
    pub fn shares(&self) -> BTreeMap<String, (f64, f64)> {
        let (steps, weight) =
            self.by_source.values().fold((0.0, 0.0), |a, x| (a.0 + x.steps, a.1 + x.weight));
        let share = |x: f64, total: f64| if total > 0.0 { x / total } else { 0.0 };
        self.by_source
            .iter()
            .map(|(l, x)| (l.clone(), (share(x.steps, steps), share(x.weight, weight))))
            .collect()
    }
}

/// What a checkpoint must match to be restored into a learner.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct Shape {
    spec: EnvSpec,
    method: CommMethod,
    fusion: Fusion,
    heads: usize,
    widths: [usize; 6],
    comm_uses_hidden: bool,
}

impl Shape {
    fn new(spec: &EnvSpec, cfg: &LearnerConfig) -> Shape {
        Shape {
            spec: spec.clone(),
            method: cfg.method,
            fusion: cfg.fusion,
            heads: cfg.head_count(),
            widths: [
                cfg.message_width(spec),
                cfg.comm_hidden,
                cfg.key_dim,
                cfg.rnn_hidden,
                cfg.critic_hidden,
                cfg.mixer_embed,
            ],
            comm_uses_hidden: cfg.comm_uses_hidden,
        }
    }
}

/// The critic and mixer, online or target.
#[derive(Debug)]
struct Value {
    critic: Critic,
    mixer: Mixer,
}

impl Value {
    fn new(spec: &EnvSpec, cfg: &LearnerConfig, critic_vb: &Vb, mixer_vb: &Vb) -> Value {
        let ccfg = critic::Config {
            state_dim: spec.state_dim as usize,
            obs_dim: spec.obs_dim as usize,
            n_agents: spec.n_agents as usize,
            n_actions: spec.n_actions as usize,
            hidden: cfg.critic_hidden,
        };
        let mcfg = mixer::Config {
            state_dim: spec.state_dim as usize,
            n_agents: spec.n_agents as usize,
            embed: cfg.mixer_embed,
        };
        Value { critic: Critic::new(&ccfg, critic_vb), mixer: Mixer::new(&mcfg, mixer_vb) }
    }

    /// For rows of (state (R, S), obs (R, n, O), actions (R, n)): every agent's Qs (R, n, A),
    /// the mixer's weights (R, n), the Qs of the taken actions (R, n) and Q_tot (R).
    fn forward(&self, state: &Tensor, obs: &Tensor, actions: &Tensor) -> (Tensor, Tensor, Tensor, Tensor) {
        let q = self.critic.forward(state, obs);
        let k = self.mixer.weights(state);
        let taken = q.gather(-1, &actions.unsqueeze(-1), false).squeeze_dim(-1);
        let total = Mixer::mix(&k, &taken);
        (q, k, taken, total)
    }
}

/// MHCI (or a baseline) with ICQ. See the module documentation for what a step does.
pub struct Trainer {
    cfg: LearnerConfig,
    spec: EnvSpec,
    device: Device,
    policy_vs: nn::VarStore,
    value_vs: nn::VarStore,
    nets: PolicyNets,
    online: Value,
    target: Value,
    /// (online, target) parameter pairs, sorted by name.
    target_pairs: Vec<(Tensor, Tensor)>,
    actor: Group,
    comm: Group,
    critic: Group,
    steps: u64,
    critic_steps: u64,
}

impl Trainer {
    /// A learner for `spec`, its networks initialised from `seed` alone.
    pub fn new(spec: &EnvSpec, cfg: &LearnerConfig, seed: u64) -> Result<Trainer, LearnerError> {
        cfg.validate(spec)?;
        let device = init_torch(cfg.threads, &cfg.device)?;
        let policy_vs = nn::VarStore::new(device);
        let value_vs = nn::VarStore::new(device);
        let vb = Vb::new(policy_vs.root(), seed);
        let nets = PolicyNets::new(spec, cfg, &vb);
        let value_root = vb.with_path(value_vs.root());
        let online = Value::new(spec, cfg, &(&value_root / "critic"), &(&value_root / "mixer"));
        let target = Value::new(spec, cfg, &(&value_root / "target_critic"), &(&value_root / "target_mixer"));

        let trainable = |vs: &nn::VarStore| -> Vec<(String, Tensor)> {
            let mut v: Vec<_> = vs.variables().into_iter().filter(|(_, t)| t.requires_grad()).collect();
            v.sort_by(|a, b| a.0.cmp(&b.0));
            v
        };
        let to_actor = |name: &str| {
            name.starts_with("agent.")
                || name.starts_with("comm.fusion.")
                || name.starts_with("comm.extra.")
                || cfg.method == CommMethod::Scratch
        };
        let (actor, comm): (Vec<_>, Vec<_>) =
            trainable(&policy_vs).into_iter().partition(|(n, _)| to_actor(n));
        let values = value_vs.variables();
        let mut critic_params = Vec::new();
        let mut target_pairs = Vec::new();
        let mut names: Vec<&String> = values.keys().collect();
        names.sort();
        for name in names {
            if let Some(rest) = name.strip_prefix("target_") {
                target_pairs.push((values[rest].shallow_clone(), values[name].shallow_clone()));
            } else {
                critic_params.push((name.clone(), values[name].shallow_clone()));
            }
        }
        let mut t = Trainer {
            actor: Group::new("actor", actor, cfg.actor_lr),
            comm: Group::new("comm", comm, cfg.comm_lr),
            critic: Group::new("critic", critic_params, cfg.critic_lr),
            cfg: cfg.clone(),
            spec: spec.clone(),
            device,
            policy_vs,
            value_vs,
            nets,
            online,
            target,
            target_pairs,
            steps: 0,
            critic_steps: 0,
        };
        t.update_targets();
        Ok(t)
    }

    pub fn config(&self) -> &LearnerConfig {
        &self.cfg
    }

    /// Training steps taken.
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// The number of parameters per group (actor, communication, critic).
    pub fn group_sizes(&self) -> [usize; 3] {
        [self.actor.len(), self.comm.len(), self.critic.len()]
    }

    fn update_targets(&mut self) {
        tch::no_grad(|| {
            for (online, target) in self.target_pairs.iter_mut() {
                target.copy_(online);
            }
        });
    }

    /// The losses of a batch without training (for tests and evaluation of the learner).
    pub fn losses(&self, batch: &Batch) -> Result<Losses, LearnerError> {
        Ok(self.compute(&self.inputs(batch)?)?.0)
    }

    /// `batch` as tensors, its episodes outside `rl_sources` (if set) kept for imitation only.
    fn inputs(&self, batch: &Batch) -> Result<Inputs, LearnerError> {
        let (spec, skip_zero, device) = (&self.spec, self.cfg.skip_zero_messages, self.device);
        let wanted = &self.cfg.rl_sources;
        if wanted.is_empty() {
            return Inputs::new(batch, spec, skip_zero, device);
        }
        if let Some(missing) = wanted.iter().find(|l| !batch.sources.contains(l)) {
            return Err(LearnerError::Config {
                key: "rl_sources".into(),
                why: format!(
                    "no source `{missing}` in the dataset (its sources: {})",
                    batch.sources.join(", ")
                ),
            });
        }
        let rl: Vec<bool> =
            batch.source.iter().map(|&s| wanted.contains(&batch.sources[s as usize])).collect();
        let inp = Inputs::rl_episodes(batch, spec, skip_zero, &rl, device)?;
        if inp.row_steps.is_empty() {
            return Err(LearnerError::Batch(format!(
                "the batch holds no episode of learner.rl_sources ({}): give those sources weight in \
                 learner.sources",
                wanted.join(", ")
            )));
        }
        Ok(inp)
    }

    /// One training step on `batch`.
    pub fn step(&mut self, batch: &Batch) -> Result<StepStats, LearnerError> {
        let inp = self.inputs(batch)?;
        let (l, heads) = self.compute(&inp)?;
        for g in [&mut self.actor, &mut self.comm, &mut self.critic] {
            g.zero_grad();
        }
        let (alpha, eps, clip) = (self.cfg.rms_alpha, self.cfg.rms_eps, self.cfg.grad_clip);
        let critic_steps_before = self.critic_steps;
        let critic_grad_norm = match self.cfg.critic_updates {
            CriticUpdates::Batch => {
                (&l.critic + &l.actor + &l.imitation).backward();
                self.critic_steps += 1;
                self.critic.clip_and_step(alpha, eps, clip)
            }
            CriticUpdates::TimeStep => {
                (&l.actor + &l.imitation).backward();
                self.critic_by_time_step(&inp, &l.critic_target)
            }
        };
        let actor_grad_norm = self.actor.clip_and_step(alpha, eps, clip);
        let comm_grad_norm = self.comm.clip_and_step(alpha, eps, clip);
        if self.cfg.fused() && self.cfg.fusion == Fusion::Pca {
            let concat = tch::no_grad(|| {
                let flat = heads.detach().flatten(-2, -1); // (T, B, n, n, k p)
                let width = *flat.size().last().expect("a 5-d tensor");
                let held = inp.held.unsqueeze(-1).expand_as(&flat.select(-1, 0)).flatten(0, -1);
                flat.view([-1, width]).index_select(0, &held.gt(0.5).nonzero().squeeze_dim(-1))
            });
            self.nets.comm.update_pca(&concat);
        }
        self.steps += 1;
        let interval = self.cfg.target_interval;
        let target_updated = self.critic_steps / interval > critic_steps_before / interval;
        if target_updated {
            self.update_targets();
        }
        Ok(StepStats {
            step: self.steps,
            critic_loss: l.critic.double_value(&[]),
            actor_loss: l.actor.double_value(&[]),
            imitation_loss: l.imitation.double_value(&[]),
            critic_grad_norm,
            actor_grad_norm,
            comm_grad_norm,
            td_error_abs: l.td_error_abs,
            q_taken_mean: l.q_taken_mean,
            target_mean: l.target_mean,
            target_updated,
        })
    }

    /// `CriticUpdates::TimeStep`: one critic step per time step of the batch, each on the loss
    /// of that time step's real rows against the targets `y` (computed once, before the first
    /// step, as the public code does). The mean of the steps' gradient norms.
    fn critic_by_time_step(&mut self, inp: &Inputs, y: &Tensor) -> f64 {
        let (state, obs, actions) = self.critic_grid(inp);
        let mut by_step: BTreeMap<usize, Vec<i64>> = BTreeMap::new();
        for (row, &(tt, _)) in inp.row_steps.iter().enumerate() {
            by_step.entry(tt).or_default().push(row as i64);
        }
        let (alpha, eps, clip) = (self.cfg.rms_alpha, self.cfg.rms_eps, self.cfg.grad_clip);
        let mut norms = 0.0;
        for rows in by_step.values() {
            // Positions in `inp.rows` (and `y`), and the grid cells they stand for.
            let pos = Tensor::from_slice(rows).to_device(self.device);
            let cells = inp.rows.index_select(0, &pos);
            let (_, _, _, q_tot) = self.online.forward(
                &state.index_select(0, &cells),
                &obs.index_select(0, &cells),
                &actions.index_select(0, &cells),
            );
            let loss = (q_tot - y.index_select(0, &pos)).square().mean(Kind::Float);
            self.critic.zero_grad();
            loss.backward();
            norms += self.critic.clip_and_step(alpha, eps, clip);
            self.critic_steps += 1;
        }
        norms / by_step.len() as f64
    }

    /// The critic's inputs as flat views of the batch's grid, one row per (step, episode) cell
    /// (`Inputs::rows` indexes them): state and observations ((T + 1) B rows), actions (T B).
    fn critic_grid(&self, inp: &Inputs) -> (Tensor, Tensor, Tensor) {
        let (t, b, n) = (inp.t, inp.b, self.nets.n);
        let (s_dim, o_dim) = (self.spec.state_dim as i64, self.spec.obs_dim as i64);
        (
            inp.state.view([(t + 1) * b, s_dim]),
            inp.obs.view([(t + 1) * b, n, o_dim]),
            inp.actions.view([t * b, n]),
        )
    }

    /// The three losses of a batch (with their graphs) and the heads' messages.
    fn compute(&self, inp: &Inputs) -> Result<(Losses, Tensor), LearnerError> {
        let (t, b, n) = (inp.t, inp.b, self.nets.n);
        let rows = &inp.rows;
        if inp.row_steps.is_empty() {
            return Err(LearnerError::Batch("the batch holds no real step".into()));
        }
        let roll = self.nets.rollout(inp);

        // Imitation (Eq. 11) over the messages the dataset holds.
        let imitation = if self.cfg.imitates() {
            let errors = Comm::errors_of(&roll.heads, &inp.messages);
            let weights = self.nets.comm.head_weights(&roll.comm_x, &inp.messages, &errors);
            Comm::imitation_loss(&weights, &errors, &inp.held)
        } else {
            Tensor::zeros([], (Kind::Float, self.device))
        };

        // Critic over the real steps.
        let (flat_state, flat_obs, flat_actions) = self.critic_grid(inp);
        let state = flat_state.index_select(0, rows);
        let obs = flat_obs.index_select(0, rows);
        let actions = flat_actions.index_select(0, rows);
        // Stepped per time step, the critic is run again on each step's rows (its loss here is
        // only logged): no graph for this forward.
        let (q, k, q_taken, q_tot) = match self.cfg.critic_updates {
            CriticUpdates::Batch => self.online.forward(&state, &obs, &actions),
            CriticUpdates::TimeStep => tch::no_grad(|| self.online.forward(&state, &obs, &actions)),
        };
        let y = tch::no_grad(|| self.targets(inp, &flat_state, &flat_obs, &flat_actions));
        let td = &q_tot - &y;
        let critic = td.square().mean(Kind::Float);

        // Actor, from the same critic forward, detached.
        let pi = policy(&roll.logits, &inp.avail, self.cfg.epsilon);
        let logp = log_taken(&pi, &inp.actions, &inp.agent_mask);
        let (coe, w, advantages) = tch::no_grad(|| {
            let a = self.spec.n_actions as i64;
            let pi_rows = pi.detach().view([t * b, n, a]).index_select(0, rows);
            let baseline = (&pi_rows * &q.detach()).sum_dim_intlist(-1, false, Kind::Float);
            let advantages = inp.grid(&(q_taken.detach() - baseline));
            let w = softmax_over_batch(&(&advantages / self.cfg.beta), &inp.agent_mask, 1);
            (inp.grid(&k.detach()), w, advantages)
        });
        let actor_weights = coe * w * &inp.agent_mask;
        let actor = -(&actor_weights * &logp).sum(Kind::Float) / inp.agent_mask.sum(Kind::Float);

        let count = inp.row_steps.len() as f64;
        let losses = Losses {
            td_error_abs: td.abs().sum(Kind::Float).double_value(&[]) / count,
            q_taken_mean: q_tot.sum(Kind::Float).double_value(&[]) / count,
            target_mean: y.sum(Kind::Float).double_value(&[]) / count,
            critic,
            actor,
            imitation,
            actor_weights,
            advantages,
            q: q.detach(),
            log_taken: logp.detach(),
            critic_target: y,
        };
        Ok((losses, roll.heads))
    }

    /// The critic's regression targets on the rows of `inp.rows`: TD(lambda) over
    /// `B w Qtot_target` of each step's state, `w = softmax_batch(Qtot_target / beta_q)`.
    fn targets(&self, inp: &Inputs, flat_state: &Tensor, flat_obs: &Tensor, flat_actions: &Tensor) -> Tensor {
        let (t, b) = (inp.t as usize, inp.b as usize);
        // The values needed are those of real steps t >= 1 (step 0's value is never a target of
        // another step, and there is none after the last).
        let next: Vec<i64> =
            inp.row_steps.iter().filter(|s| s.0 >= 1).map(|&(tt, e)| (tt * b + e) as i64).collect();
        let mut values = vec![0f32; (t + 1) * b];
        if !next.is_empty() {
            let idx = Tensor::from_slice(&next).to_device(self.device);
            let (_, _, _, q_tot) = self.target.forward(
                &flat_state.index_select(0, &idx),
                &flat_obs.index_select(0, &idx),
                &flat_actions.index_select(0, &idx),
            );
            let zeros = || Tensor::zeros([((t + 1) * b) as i64], (Kind::Float, self.device));
            let grid = zeros().index_copy(0, &idx, &q_tot).view([(t + 1) as i64, b as i64]);
            let held = zeros().index_fill(0, &idx, 1.0).view([(t + 1) as i64, b as i64]);
            let w = softmax_over_batch(&(&grid / self.cfg.beta_q), &held, 1);
            let weighted = (w * grid).to_device(Device::Cpu).flatten(0, -1);
            values = Vec::<f32>::try_from(weighted).expect("a float grid");
        }
        let column = |x: &[f32], e: usize, len: usize| (0..len).map(|tt| x[tt * b + e]).collect::<Vec<f32>>();
        let mut returns = vec![0f32; t * b];
        for e in 0..b {
            let ret = td_lambda(
                &column(&inp.reward, e, t),
                &column(&inp.terminated, e, t),
                &column(&inp.mask_host, e, t),
                &column(&values, e, t + 1),
                self.cfg.gamma,
                self.cfg.td_lambda,
            );
            for (tt, r) in ret.into_iter().enumerate() {
                returns[tt * b + e] = r;
            }
        }
        let y: Vec<f32> = inp.row_steps.iter().map(|&(tt, e)| returns[tt * b + e]).collect();
        Tensor::from_slice(&y).to_device(self.device)
    }

    /// Which head each source's messages go to in `batch` (paper Table 5).
    pub fn head_assignment(&self, batch: &Batch) -> Result<HeadCounts, LearnerError> {
        if !self.cfg.imitates() {
            return Err(LearnerError::Config {
                key: "method".into(),
                why: "scratch has no imitation heads to assign messages to".into(),
            });
        }
        let inp = Inputs::new(batch, &self.spec, false, self.device)?;
        let (choice, counted) = tch::no_grad(|| {
            let roll = self.nets.rollout(&inp);
            let errors = Comm::errors_of(&roll.heads, &inp.messages);
            let weights = self.nets.comm.head_weights(&roll.comm_x, &inp.messages, &errors);
            let choice = weights.argmax(-1, false);
            let nonzero = inp.messages.ne(0.0).flatten(-2, -1).any_dim(-1, false).to_kind(Kind::Float);
            (choice, nonzero * &inp.held)
        });
        let choice = Vec::<i64>::try_from(choice.to_device(Device::Cpu).flatten(0, -1))?;
        let counted = Vec::<f32>::try_from(counted.to_device(Device::Cpu).flatten(0, -1))?;
        let heads = self.cfg.head_count();
        let mut out = HeadCounts { heads, counts: BTreeMap::new() };
        for label in &batch.sources {
            out.counts.insert(label.clone(), vec![0; heads]);
        }
        let per_step = self.nets.n as usize;
        let b = inp.b as usize;
        for (i, (&c, &keep)) in choice.iter().zip(&counted).enumerate() {
            if keep > 0.5 {
                let episode = (i / per_step) % b;
                let label = &batch.sources[inp.source[episode] as usize];
                out.counts.get_mut(label).expect("every label listed")[c as usize] += 1;
            }
        }
        Ok(out)
    }

    /// The actor's weight on each source's steps in `batch` (see [`ActorWeights`]).
    pub fn actor_weights(&self, batch: &Batch) -> Result<ActorWeights, LearnerError> {
        let inp = self.inputs(batch)?;
        let per_episode = tch::no_grad(|| -> Result<_, LearnerError> {
            let l = self.compute(&inp)?.0;
            let (t, b, n, a) = (inp.t, inp.b, self.nets.n, self.spec.n_actions as i64);
            let avail = inp.avail.view([t * b, n, a]).index_select(0, &inp.rows);
            let actions = inp.actions.view([t * b, n]).index_select(0, &inp.rows);
            let best = l.q.masked_fill(&avail.lt(0.5), f64::NEG_INFINITY).argmax(-1, false);
            let critic_best = inp.grid(&best.eq_tensor(&actions).to_kind(Kind::Float));
            let taken_prob = l.log_taken.exp() * &inp.agent_mask;
            let (w, adv) = (&l.actor_weights, &l.advantages);
            let sums = [w, &w.square(), adv, &adv.square(), &critic_best, &taken_prob, &inp.agent_mask]
                .map(|x| x.sum_dim_intlist([0i64, 2].as_slice(), false, Kind::Double));
            Ok(Tensor::stack(&sums, 1).to_device(Device::Cpu))
        })?;
        let per_episode = Vec::<Vec<f64>>::try_from(per_episode)?;
        let mut out = ActorWeights::default();
        for label in &batch.sources {
            out.by_source.insert(label.clone(), SourceWeights::default());
        }
        for (e, x) in per_episode.iter().enumerate() {
            let sums = SourceWeights {
                weight: x[0],
                weight_sq: x[1],
                advantage: x[2],
                advantage_sq: x[3],
                critic_best: x[4],
                policy_prob: x[5],
                steps: x[6],
            };
            out.by_source
                .get_mut(&batch.sources[inp.source[e] as usize])
                .expect("every label listed")
                .add(&sums);
        }
        Ok(out)
    }

    /// The policy's weights (agent and communication module): what actors load.
    pub fn export_weights(&self) -> Result<Vec<u8>, LearnerError> {
        let mut out = Vec::new();
        self.policy_vs.save_to_stream(&mut out)?;
        Ok(out)
    }

    /// Loads policy weights written by `export_weights` (critic and optimiser state unchanged).
    pub fn import_weights(&mut self, bytes: &[u8]) -> Result<(), LearnerError> {
        self.policy_vs
            .load_from_stream(std::io::Cursor::new(bytes))
            .map_err(|e| LearnerError::Weights(format!("cannot load the policy's weights: {e}")))
    }

    /// A runner of the current policy; `seed` drives its sampling.
    pub fn policy(&self, seed: u64) -> Result<Policy, LearnerError> {
        Policy::new(&self.spec, &self.cfg, &self.export_weights()?, seed)
    }

    /// Everything needed to resume: all parameters (policy, critic, mixer and their targets,
    /// fixed and PCA fusion matrices), the RMSprop state of the three groups, the step count and
    /// the critic steps since the last target copy, and the learner's shape to check against.
    pub fn checkpoint(&self) -> Result<Vec<u8>, LearnerError> {
        let mut named: Vec<(String, Tensor)> = Vec::new();
        for (prefix, vs) in [("policy", &self.policy_vs), ("value", &self.value_vs)] {
            for (name, t) in vs.variables() {
                named.push((format!("{prefix}.{name}"), t));
            }
        }
        for g in [&self.actor, &self.comm, &self.critic] {
            named.extend(g.state());
        }
        named.push(("meta.steps".into(), Tensor::from_slice(&[self.steps as i64, self.critic_steps as i64])));
        let shape = serde_json::to_vec(&Shape::new(&self.spec, &self.cfg)).expect("shape serializes");
        named.push(("meta.shape".into(), Tensor::from_slice(&shape)));
        named.sort_by(|a, b| a.0.cmp(&b.0));
        let mut out = Vec::new();
        Tensor::save_multi_to_stream(&named, &mut out)?;
        Ok(out)
    }

    /// Restores a checkpoint written by `checkpoint` into this learner (same shape).
    pub fn restore(&mut self, bytes: &[u8]) -> Result<(), LearnerError> {
        let saved: HashMap<String, Tensor> =
            Tensor::load_multi_from_stream_with_device(std::io::Cursor::new(bytes), self.device)?
                .into_iter()
                .collect();
        let shape =
            saved.get("meta.shape").ok_or_else(|| LearnerError::Checkpoint("no `meta.shape`".into()))?;
        let shape: Vec<u8> = Vec::<u8>::try_from(shape.to_device(Device::Cpu))?;
        let shape: Shape = serde_json::from_slice(&shape)
            .map_err(|e| LearnerError::Checkpoint(format!("bad `meta.shape`: {e}")))?;
        let mine = Shape::new(&self.spec, &self.cfg);
        if shape != mine {
            return Err(LearnerError::Checkpoint(format!(
                "the checkpoint is of another learner: {shape:?}, this one is {mine:?}"
            )));
        }
        for (prefix, vs) in [("policy", &self.policy_vs), ("value", &self.value_vs)] {
            for (name, mut t) in vs.variables() {
                let key = format!("{prefix}.{name}");
                let src = saved.get(&key).ok_or_else(|| LearnerError::Checkpoint(format!("no `{key}`")))?;
                if src.size() != t.size() {
                    return Err(LearnerError::Checkpoint(format!(
                        "`{key}` has shape {:?}, the learner {:?}",
                        src.size(),
                        t.size()
                    )));
                }
                tch::no_grad(|| t.copy_(src));
            }
        }
        for g in [&mut self.actor, &mut self.comm, &mut self.critic] {
            g.load_state(&saved)?;
        }
        let steps =
            saved.get("meta.steps").ok_or_else(|| LearnerError::Checkpoint("no `meta.steps`".into()))?;
        let steps = Vec::<i64>::try_from(steps.to_device(Device::Cpu))?;
        if steps.len() != 2 {
            return Err(LearnerError::Checkpoint("bad `meta.steps`".into()));
        }
        self.steps = steps[0] as u64;
        self.critic_steps = steps[1] as u64;
        Ok(())
    }

    /// `checkpoint` written to `path` atomically (a temporary file, then a rename).
    pub fn save_checkpoint(&self, path: &Path) -> Result<(), LearnerError> {
        let bytes = self.checkpoint()?;
        let tmp = path.with_extension("partial");
        std::fs::write(&tmp, bytes).map_err(io_err("cannot write checkpoint", &tmp))?;
        std::fs::rename(&tmp, path).map_err(io_err("cannot rename the checkpoint into", path))
    }

    /// `restore` from the file at `path`.
    pub fn load_checkpoint(&mut self, path: &Path) -> Result<(), LearnerError> {
        let bytes = std::fs::read(path).map_err(io_err("cannot read checkpoint", path))?;
        self.restore(&bytes)
    }
}

/// The losses of one batch: scalars with their graphs, and statistics.
#[derive(Debug)]
pub struct Losses {
    pub critic: Tensor,
    pub actor: Tensor,
    pub imitation: Tensor,
    /// (T, B, n), detached: the factor `k_i(s) B w mask` of each `log pi(a_data)` in `actor`.
    pub actor_weights: Tensor,
    /// (T, B, n), detached, 0 on padded steps: the advantage `w` is the softmax of.
    pub advantages: Tensor,
    /// (R, n, A), detached: the critic's `Q_i` of every action on the real steps (`Inputs::rows`).
    pub q: Tensor,
    /// (T, B, n), detached, 0 on padded steps: `log pi(a_data)`.
    pub log_taken: Tensor,
    /// (R), no graph: the critic's TD(lambda) targets on the real steps.
    pub critic_target: Tensor,
    pub td_error_abs: f64,
    pub q_taken_mean: f64,
    pub target_mean: f64,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::synthetic;

    fn tiny() -> EnvSpec {
        EnvSpec {
            name: "tiny".into(),
            n_agents: 3,
            obs_dim: 8,
            state_dim: 6,
            n_actions: 4,
            comm_dim: 2,
            episode_limit: 6,
        }
    }

    fn small(method: CommMethod, fusion: Fusion) -> LearnerConfig {
        LearnerConfig {
            method,
            fusion,
            critic_hidden: 32,
            comm_hidden: 16,
            rnn_hidden: 16,
            ..Default::default()
        }
    }

    fn all_variants() -> Vec<(CommMethod, Fusion)> {
        use CommMethod::*;
        use Fusion::*;
        let mut v: Vec<_> =
            [Learned, Random, LearnedNoExtra, Pca, Hidden].into_iter().map(|f| (Mhci, f)).collect();
        v.extend([(Closest, Learned), (Closest, Pca), (Scratch, Learned), (Imitation, Learned)]);
        v
    }

    #[test]
    fn every_variant_trains_a_few_finite_steps() {
        for (method, fusion) in all_variants() {
            for uses_hidden in [false, true] {
                let cfg = LearnerConfig { comm_uses_hidden: uses_hidden, ..small(method, fusion) };
                let mut t = Trainer::new(&tiny(), &cfg, 1).unwrap();
                for i in 0..3 {
                    let s = t.step(&synthetic::batch(&tiny(), &[5, 3, 6, 2], i)).unwrap();
                    for v in
                        [s.critic_loss, s.actor_loss, s.imitation_loss, s.critic_grad_norm, s.actor_grad_norm]
                    {
                        assert!(v.is_finite(), "{method:?} {fusion:?} {s:?}");
                    }
                    assert_eq!(s.imitation_loss == 0.0, method == CommMethod::Scratch, "{method:?}");
                }
                assert_eq!(t.steps(), 3);
            }
        }
    }

    #[test]
    fn padded_steps_do_not_change_the_losses() {
        let spec = tiny();
        for (method, fusion) in [(CommMethod::Mhci, Fusion::Learned), (CommMethod::Closest, Fusion::Pca)] {
            let t = Trainer::new(&spec, &small(method, fusion), 2).unwrap();
            let clean = synthetic::batch(&spec, &[5, 2, 6, 3], 9);
            let mut junk = clean.clone();
            let (b, tt, n) = (4, 6, 3);
            // Fill every padded row of every field with other values.
            for e in 0..b {
                let len = clean.filled[e * tt..][..tt].iter().filter(|&&f| f == 1).count();
                for step in len..tt {
                    junk.reward[e * tt + step] = 55.0;
                    for i in 0..n {
                        junk.actions[(e * tt + step) * n + i] = 3;
                        for v in &mut junk.messages[((e * tt + step) * n + i) * n * 2..][..n * 2] {
                            *v = -77.0;
                        }
                    }
                }
                for row in len + 1..=tt {
                    for v in &mut junk.obs[(e * (tt + 1) + row) * n * 8..][..n * 8] {
                        *v = 3.0;
                    }
                    for v in &mut junk.state[(e * (tt + 1) + row) * 6..][..6] {
                        *v = -9.0;
                    }
                }
            }
            assert_ne!(clean, junk);
            let (a, j) = (t.losses(&clean).unwrap(), t.losses(&junk).unwrap());
            for (x, y) in [(&a.critic, &j.critic), (&a.actor, &j.actor), (&a.imitation, &j.imitation)] {
                assert_eq!(x.double_value(&[]), y.double_value(&[]), "{method:?}");
            }
        }
    }

    /// The episodes `keep` of `batch`, padded to the same T.
    fn episodes(batch: &Batch, keep: &[usize]) -> Batch {
        fn pick<X: Copy>(v: &[X], b: usize, keep: &[usize]) -> Vec<X> {
            let w = v.len() / b;
            keep.iter().flat_map(|&e| v[e * w..][..w].to_vec()).collect()
        }
        let b = batch.batch_size as usize;
        Batch {
            spec: batch.spec.clone(),
            batch_size: keep.len() as u32,
            max_steps: batch.max_steps,
            sources: batch.sources.clone(),
            source: pick(&batch.source, b, keep),
            ids: pick(&batch.ids, b, keep),
            obs: pick(&batch.obs, b, keep),
            state: pick(&batch.state, b, keep),
            avail: pick(&batch.avail, b, keep),
            actions: pick(&batch.actions, b, keep),
            messages: pick(&batch.messages, b, keep),
            reward: pick(&batch.reward, b, keep),
            terminated: pick(&batch.terminated, b, keep),
            filled: pick(&batch.filled, b, keep),
        }
    }

    #[test]
    fn advantage_statistics_by_hand() {
        // Advantages 1, 2, 6 on three steps: mean 3, variance (4 + 1 + 9) / 3.
        // Weights 0, 1, 1: two effective steps of three; weights 0, 0, 2 would be one.
        let x = SourceWeights {
            steps: 3.0,
            weight: 2.0,
            weight_sq: 2.0,
            advantage: 9.0,
            advantage_sq: 41.0,
            critic_best: 2.0,
            policy_prob: 1.5,
        };
        let (mean, sd) = x.advantage_stats();
        assert_eq!(mean, 3.0);
        assert!((sd - (14.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert!((x.critic_best_share() - 2.0 / 3.0).abs() < 1e-12);
        assert!((x.effective_share() - 2.0 / 3.0).abs() < 1e-12);
        assert_eq!(x.mean_policy_prob(), 0.5);
        assert!((SourceWeights { weight_sq: 4.0, ..x }.effective_share() - 1.0 / 3.0).abs() < 1e-12);
        assert_eq!(SourceWeights::default().advantage_stats(), (0.0, 0.0));
        let mut table = ActorWeights::default();
        table.add(&ActorWeights { by_source: [("a".to_string(), x)].into() });
        table.add(&ActorWeights { by_source: [("a".to_string(), x), ("b".to_string(), x)].into() });
        assert_eq!(table.by_source["a"].advantage, 18.0);
        assert_eq!(table.shares()["b"], (1.0 / 3.0, 1.0 / 3.0));
    }

    #[test]
    fn rl_sources_train_the_policy_on_their_episodes_and_imitate_every_message() {
        let spec = tiny();
        let full = synthetic::batch(&spec, &[5, 2, 6, 3], 4); // expert1, expert2, expert1, expert2
        let only =
            LearnerConfig { rl_sources: vec!["expert1".into()], ..small(CommMethod::Mhci, Fusion::Learned) };
        let all = Trainer::new(&spec, &small(CommMethod::Mhci, Fusion::Learned), 3).unwrap();
        let restricted = Trainer::new(&spec, &only, 3).unwrap();
        let (a, r) = (all.losses(&full).unwrap(), restricted.losses(&full).unwrap());
        let sub = all.losses(&episodes(&full, &[0, 2])).unwrap();
        let v = |x: &Tensor| x.double_value(&[]);
        // Critic and actor: those of the expert1 episodes alone, not those of the whole batch.
        for (x, y, z) in [(&r.critic, &sub.critic, &a.critic), (&r.actor, &sub.actor, &a.actor)] {
            assert!((v(x) - v(y)).abs() <= 1e-5 * v(y).abs().max(1e-3), "{} vs {}", v(x), v(y));
            assert!((v(x) - v(z)).abs() > 1e-4 * v(z).abs().max(1e-3), "{} vs {}", v(x), v(z));
        }
        // Imitation: every episode's messages, expert2's too.
        assert_eq!(v(&r.imitation), v(&a.imitation));
        assert_ne!(v(&r.imitation), v(&sub.imitation));

        // The actor's weight: none on expert2's steps; its steps still counted in the full run.
        let (w_all, w_only) = (all.actor_weights(&full).unwrap(), restricted.actor_weights(&full).unwrap());
        assert_eq!(w_all.by_source["expert1"].steps, ((5 + 6) * 3) as f64);
        assert_eq!(w_all.by_source["expert2"].steps, ((2 + 3) * 3) as f64);
        assert!(w_all.by_source.values().all(|x| x.weight.is_finite() && x.weight > 0.0), "{w_all:?}");
        assert_eq!(w_only.by_source["expert2"], SourceWeights::default());
        for x in w_all.by_source.values() {
            let (mean, sd) = x.advantage_stats();
            assert!(mean.is_finite() && sd.is_finite() && sd >= 0.0, "{x:?}");
            assert!((0.0..=x.steps).contains(&x.critic_best), "{x:?}");
            assert!(x.effective_share() > 0.0 && x.effective_share() <= 1.0 + 1e-9, "{x:?}");
            assert!(x.mean_policy_prob() > 0.0 && x.mean_policy_prob() < 1.0, "{x:?}");
        }
        assert_eq!(w_only.shares()["expert1"], (1.0, 1.0));

        let unknown = LearnerConfig { rl_sources: vec!["oracle".into()], ..only.clone() };
        let err = Trainer::new(&spec, &unknown, 3).unwrap().losses(&full).unwrap_err().to_string();
        assert!(err.contains("rl_sources") && err.contains("oracle") && err.contains("expert2"), "{err}");
        let none = Trainer::new(&spec, &only, 3).unwrap().losses(&episodes(&full, &[1, 3])).unwrap_err();
        assert!(none.to_string().contains("no episode of learner.rl_sources"), "{none}");
    }

    #[test]
    fn training_is_a_function_of_the_seed() {
        let spec = tiny();
        let run = |seed| {
            let mut t = Trainer::new(&spec, &small(CommMethod::Mhci, Fusion::Learned), seed).unwrap();
            (0..3).map(|i| t.step(&synthetic::batch(&spec, &[4, 6], i)).unwrap()).collect::<Vec<_>>()
        };
        assert_eq!(run(5), run(5));
        assert_ne!(run(5), run(6));
    }

    #[test]
    fn the_critic_stepped_per_time_step_takes_one_step_per_time_step() {
        let spec = tiny();
        let batch = synthetic::batch(&spec, &[5, 2, 6, 3], 4); // 6 time steps
        let per_batch = LearnerConfig { target_interval: 4, ..small(CommMethod::Mhci, Fusion::Learned) };
        let per_step = LearnerConfig { critic_updates: CriticUpdates::TimeStep, ..per_batch.clone() };
        let (mut a, mut b) =
            (Trainer::new(&spec, &per_batch, 3).unwrap(), Trainer::new(&spec, &per_step, 3).unwrap());
        let (sa, sb) = (a.step(&batch).unwrap(), b.step(&batch).unwrap());
        assert_eq!((a.critic_steps, b.critic_steps), (1, 6));
        assert!(!sa.target_updated && sb.target_updated);
        // The same logged losses (from the critic before the update) and the same policy: the
        // actor sees the critic before this batch's update either way.
        assert_eq!((sa.critic_loss, sa.actor_loss), (sb.critic_loss, sb.actor_loss));
        let next = synthetic::batch(&spec, &[4, 6], 9);
        let (la, lb) = (a.losses(&next).unwrap(), b.losses(&next).unwrap());
        assert!(la.log_taken.equal(&lb.log_taken));
        assert_eq!(la.imitation.double_value(&[]), lb.imitation.double_value(&[]));
        // The critic moved differently: six steps of one time step each against one of all.
        assert_ne!(la.critic.double_value(&[]), lb.critic.double_value(&[]));
        assert!(lb.critic.double_value(&[]).is_finite());
        // The next batch: 6 more critic steps (12), past the second multiple of 4 (8).
        assert!(b.step(&next).unwrap().target_updated);
        assert_eq!(b.critic_steps, 12);
        // Per batch, the second step (critic step 2) copies nothing.
        assert!(!a.step(&next).unwrap().target_updated);
    }

    #[test]
    fn a_restored_checkpoint_continues_the_same_curve() {
        let spec = tiny();
        let cfg = LearnerConfig { target_interval: 2, ..small(CommMethod::Mhci, Fusion::Pca) };
        let batches: Vec<Batch> = (0..6).map(|i| synthetic::batch(&spec, &[4, 6, 5], i)).collect();
        let mut a = Trainer::new(&spec, &cfg, 3).unwrap();
        for b in &batches[..3] {
            a.step(b).unwrap();
        }
        let saved = a.checkpoint().unwrap();
        let rest_a: Vec<StepStats> = batches[3..].iter().map(|b| a.step(b).unwrap()).collect();

        let mut b = Trainer::new(&spec, &cfg, 99).unwrap();
        b.restore(&saved).unwrap();
        assert_eq!(b.steps(), 3);
        let rest_b: Vec<StepStats> = batches[3..].iter().map(|x| b.step(x).unwrap()).collect();
        assert_eq!(rest_a, rest_b);
        assert!(rest_b.iter().any(|s| s.target_updated));

        let other = LearnerConfig { heads: 2, ..cfg.clone() };
        let mut c = Trainer::new(&spec, &other, 3).unwrap();
        assert!(c.restore(&saved).unwrap_err().to_string().contains("another learner"));
    }

    #[test]
    fn exported_weights_drive_a_policy_that_sends_the_training_messages() {
        let spec = tiny();
        let cfg = small(CommMethod::Mhci, Fusion::Learned);
        let mut t = Trainer::new(&spec, &cfg, 4).unwrap();
        let batch = synthetic::batch(&spec, &[3], 1);
        t.step(&batch).unwrap();
        let mut policy = t.policy(0).unwrap();
        let (n, o) = (3, 8);
        let (messages, actions) = policy.act(&batch.obs[..n * o], &[1; 12]).unwrap();
        assert_eq!((messages.len(), actions.len()), (n * n * 2, n));
        assert!(actions.iter().all(|&a| a < 4));
        // The same messages as the training rollout's first step.
        let inp = Inputs::new(&batch, &spec, false, Device::Cpu).unwrap();
        let roll = tch::no_grad(|| t.nets.comm.sent(&t.nets.comm.forward(&t.nets.rollout(&inp).comm_x)));
        let want = Vec::<f32>::try_from(roll.get(0).get(0).flatten(0, -1)).unwrap();
        for (x, y) in messages.iter().zip(&want) {
            assert!((x - y).abs() < 1e-5, "{messages:?} vs {want:?}");
        }
        // Only available actions are taken; greedy is repeatable.
        let avail = [0, 0, 1, 0, 1, 0, 0, 0, 0, 0, 0, 1];
        for _ in 0..5 {
            let (_, a) = policy.act(&batch.obs[..n * o], &avail).unwrap();
            assert_eq!(a, [2, 0, 3]);
        }
        policy.set_greedy(true);
        policy.reset();
        let g1 = policy.act(&batch.obs[..n * o], &[1; 12]).unwrap();
        policy.reset();
        assert_eq!(policy.act(&batch.obs[..n * o], &[1; 12]).unwrap(), g1);
        // import_weights round-trips.
        let w = t.export_weights().unwrap();
        let mut u = Trainer::new(&spec, &cfg, 77).unwrap();
        u.import_weights(&w).unwrap();
        let named = |bytes: Vec<u8>| {
            let mut v = Tensor::load_multi_from_stream(std::io::Cursor::new(bytes)).unwrap();
            v.sort_by(|a, b| a.0.cmp(&b.0));
            v
        };
        let (mine, theirs) = (named(w), named(u.export_weights().unwrap()));
        assert_eq!(mine.len(), theirs.len());
        for ((n1, t1), (n2, t2)) in mine.iter().zip(&theirs) {
            assert!(n1 == n2 && t1.equal(t2), "{n1}");
        }
        assert!(policy.act(&[0.0; 5], &[1; 12]).is_err());
    }

    #[test]
    fn mhci_puts_opposite_protocols_on_different_heads() {
        // Two sources with Room's protocol and its negation; after 100 steps every head belongs
        // to one source (it holds more of that source's messages), each source has a head, and
        // at least 90% of each source's messages go to its own heads.
        let spec = tiny();
        let mut t = Trainer::new(&spec, &small(CommMethod::Mhci, Fusion::Learned), 0).unwrap();
        let batches: Vec<Batch> = (0..8).map(|i| synthetic::batch(&spec, &[6; 8], 100 + i)).collect();
        for i in 0..100 {
            t.step(&batches[i % batches.len()]).unwrap();
        }
        let mut table = HeadCounts::default();
        for i in 0..4 {
            table.add(&t.head_assignment(&synthetic::batch(&spec, &[6; 8], 200 + i)).unwrap());
        }
        let (a, b) = (&table.counts["expert1"], &table.counts["expert2"]);
        let own_a: Vec<bool> = a.iter().zip(b).map(|(x, y)| x > y).collect();
        let share = |c: &Vec<u64>, mine: bool| {
            let on: u64 = c.iter().zip(&own_a).filter(|(_, &o)| o == mine).map(|(x, _)| x).sum();
            on as f64 / c.iter().sum::<u64>() as f64
        };
        assert!(own_a.iter().any(|&o| o) && own_a.iter().any(|&o| !o), "{table:?}");
        assert!(share(a, true) >= 0.9 && share(b, false) >= 0.9, "{table:?}");
        assert!(a.iter().sum::<u64>() > 100 && b.iter().sum::<u64>() > 100, "{table:?}");
    }
    /// The benchmark's Python reference (`bench/mhci_icq_reference.py --check`) loads these
    /// weights and batches and must find the same losses, before and after one step. Slow (it
    /// starts Python and imports torch): runs with `OFFCOMM_REFERENCE=1`, PYTHONPATH set by
    /// `scripts/lib.sh`.
    #[test]
    fn the_python_reference_computes_the_same_losses() {
        if std::env::var("OFFCOMM_REFERENCE").is_err() {
            eprintln!("skipped: set OFFCOMM_REFERENCE=1 to compare with bench/mhci_icq_reference.py");
            return;
        }
        let spec = synthetic::room_spec();
        let mut t = Trainer::new(&spec, &LearnerConfig::default(), 21).unwrap();
        let b1 = synthetic::batch(&spec, &[20, 13, 7, 20, 3], 1);
        let b2 = synthetic::batch(&spec, &[9, 20, 15], 2);
        let mut named: Vec<(String, Tensor)> = Vec::new();
        for (prefix, vs) in [("", &t.policy_vs), ("", &t.value_vs)] {
            for (name, v) in vs.variables() {
                if !name.starts_with("target_") {
                    named.push((format!("w.{prefix}{name}"), v.detach().copy()));
                }
            }
        }
        for (i, b) in [(1, &b1), (2, &b2)] {
            let (bs, tt) = (b.batch_size as i64, b.max_steps as i64);
            let f = |x: &[f32], shape: &[i64]| Tensor::from_slice(x).view(shape);
            let u = |x: &[u8], shape: &[i64]| Tensor::from_slice(x).view(shape).to_kind(Kind::Float);
            let actions: Vec<i64> = b.actions.iter().map(|&a| a as i64).collect();
            for (name, tensor) in [
                ("obs", f(&b.obs, &[bs, tt + 1, 8, 21])),
                ("state", f(&b.state, &[bs, tt + 1, 32])),
                ("avail", u(&b.avail, &[bs, tt + 1, 8, 5])),
                ("actions", Tensor::from_slice(&actions).view([bs, tt, 8])),
                ("messages", f(&b.messages, &[bs, tt, 8, 8, 3])),
                ("reward", f(&b.reward, &[bs, tt])),
                ("terminated", u(&b.terminated, &[bs, tt])),
                ("filled", u(&b.filled, &[bs, tt])),
            ] {
                named.push((format!("b{i}.{name}"), tensor));
            }
        }
        let s1 = t.step(&b1).unwrap();
        let l2 = t.losses(&b2).unwrap();
        let expected = [
            s1.critic_loss,
            s1.actor_loss,
            s1.imitation_loss,
            l2.critic.double_value(&[]),
            l2.actor.double_value(&[]),
            l2.imitation.double_value(&[]),
        ];
        named.push(("expected".into(), Tensor::from_slice(&expected)));
        let dir = std::env::temp_dir().join(format!("offcomm-reference-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("check.safetensors");
        Tensor::write_safetensors(&named, &file).unwrap();
        let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../bench/mhci_icq_reference.py");
        let out =
            std::process::Command::new("python3").arg(script).arg("--check").arg(&file).output().unwrap();
        let _ = std::fs::remove_dir_all(&dir);
        let text = String::from_utf8_lossy(&out.stdout);
        eprintln!("{text}{}", String::from_utf8_lossy(&out.stderr));
        assert!(out.status.success() && text.contains("the same losses"), "{text}");
    }
}

#[cfg(test)]
mod profile {
    use super::*;
    use std::time::Instant;

    /// Where a step's time goes (`cargo test --release -p offcomm-learner profile -- --ignored
    /// --nocapture`); not a test of anything.
    #[test]
    #[ignore]
    fn profile_phases() {
        let spec = crate::synthetic::room_spec();
        let t = Trainer::new(&spec, &LearnerConfig::default(), 0).unwrap();
        let batch = crate::synthetic::batch(&spec, &[20; 16], 0);
        eprintln!("parameters per group (actor, comm, critic): {:?}", t.group_sizes());
        let inp = Inputs::new(&batch, &spec, false, Device::Cpu).unwrap();
        let time = |name: &str, f: &mut dyn FnMut()| {
            f();
            let n = 20;
            let s = Instant::now();
            for _ in 0..n {
                f();
            }
            eprintln!("{name}: {:.2} ms", s.elapsed().as_secs_f64() * 1e3 / n as f64);
        };
        time("inputs", &mut || drop(Inputs::new(&batch, &spec, false, Device::Cpu).unwrap()));
        time("rollout fwd", &mut || drop(tch::no_grad(|| t.nets.rollout(&inp))));
        time("rollout fwd+bwd", &mut || t.nets.rollout(&inp).logits.sum(Kind::Float).backward());
        let (tt, b) = (inp.t, inp.b);
        let fs = inp.state.view([(tt + 1) * b, 32]);
        let fo = inp.obs.view([(tt + 1) * b, 8, 21]);
        let fa = inp.actions.view([tt * b, 8]);
        time("targets", &mut || drop(tch::no_grad(|| t.targets(&inp, &fs, &fo, &fa))));
        let (s, o, a) =
            (fs.index_select(0, &inp.rows), fo.index_select(0, &inp.rows), fa.index_select(0, &inp.rows));
        time("critic fwd+bwd", &mut || t.online.forward(&s, &o, &a).3.sum(Kind::Float).backward());
        let roll = tch::no_grad(|| t.nets.rollout(&inp));
        let x = roll.comm_x.detach();
        time("comm fwd", &mut || drop(tch::no_grad(|| t.nets.comm.forward(&x))));
        let out = tch::no_grad(|| t.nets.comm.forward(&x));
        time("errors", &mut || drop(Comm::errors_of(&out.heads, &inp.messages)));
        let errors = Comm::errors_of(&out.heads, &inp.messages);
        time("head weights", &mut || {
            drop(tch::no_grad(|| t.nets.comm.head_weights(&x, &inp.messages, &errors)))
        });
        time("imitation fwd+bwd (comm only)", &mut || {
            let out = t.nets.comm.forward(&x);
            let errors = Comm::errors_of(&out.heads, &inp.messages);
            let w = t.nets.comm.head_weights(&x, &inp.messages, &errors);
            Comm::imitation_loss(&w, &errors, &inp.held).backward();
        });
        time("policy+logp", &mut || {
            let pi = policy(&roll.logits, &inp.avail, 0.01);
            drop(log_taken(&pi, &inp.actions, &inp.agent_mask));
        });
        time("compute", &mut || drop(t.compute(&inp).unwrap()));
        time("compute+backward", &mut || {
            let (l, _) = t.compute(&inp).unwrap();
            (&l.critic + &l.actor + &l.imitation).backward();
        });
        let mut t = t;
        time("optimizer", &mut || {
            t.critic.clip_and_step(0.99, 1e-5, 20.0);
            t.actor.clip_and_step(0.99, 1e-5, 20.0);
            t.comm.clip_and_step(0.99, 1e-5, 20.0);
        });
        time("zero_grad", &mut || {
            for g in [&mut t.actor, &mut t.comm, &mut t.critic] {
                g.zero_grad();
            }
        });
        time("step", &mut || {
            t.step(&batch).unwrap();
        });
    }
}
