//! The imaginary communication game's learner (paper section 4 and appendix C; benchmark.md,
//! section 1): a communication module and a policy module per agent, both 3-layer MLPs, no
//! parameter sharing, trained full batch by SGD as a classification problem, with early stopping
//! on the evaluation accuracy. The two ways of training of Figures 1, 6 and 7:
//!
//! - [`GameMethod::Scratch`]: both modules by the downstream BCE loss of the policy's action
//!   logits against the dataset's (optimal) actions, the gradient flowing through the messages;
//! - [`GameMethod::Fit`]: the communication module by the MSE to the dataset's messages, the
//!   policy module by the BCE loss on the *learned* messages (detached, so BCE trains only the
//!   policy). The policy acts on learned messages in both, in training and in evaluation.
//!
//! Shapes: agent-major stacks, so the n separate MLPs are one batched matmul per layer. Sender
//! i's communication module maps `o_i` (q) to its messages to every receiver (n x c); receiver
//! j's policy maps `o_j` and the n messages to it (q + n c) to one logit of action 1. The hidden
//! width is not in the paper; 64 by default (`hidden`). Weights and biases start from
//! `U(-1/sqrt(in), 1/sqrt(in))`, PyTorch's `nn.Linear` default, drawn from the run's seed.
//!
//! Early stopping (the paper's rule): training stops when the accuracy on the evaluation set has
//! not improved for `patience` evaluations (or at `max_steps`), evaluating every `eval_every`
//! steps; `eval_every = 1` is the paper's literal "30 steps". The reported accuracy is measured on a
//! separate test set at the step of the best evaluation accuracy, so the choice of the step does
//! not inflate the number. With one-step episodes whose stored actions are the optimal ones, the
//! accuracy of greedy actions (logit > 0) against those labels is exactly the environment's
//! `r / n`.

use offcomm_wire::Episode;
use tch::nn::OptimizerConfig;
use tch::{nn, Device, Kind, Tensor};

use crate::layers::Vb;

/// Which module learns from what; see the module documentation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum GameMethod {
    Scratch,
    Fit,
}

impl GameMethod {
    /// The name in configs and tables: `scratch` or `fit`.
    pub fn name(self) -> &'static str {
        match self {
            GameMethod::Scratch => "scratch",
            GameMethod::Fit => "fit",
        }
    }

    pub fn parse(s: &str) -> Option<GameMethod> {
        match s {
            "scratch" => Some(GameMethod::Scratch),
            "fit" => Some(GameMethod::Fit),
            _ => None,
        }
    }
}

/// Training settings; the defaults are the paper's (SGD 0.1, patience 30).
#[derive(Debug, Clone, PartialEq)]
pub struct GameTraining {
    pub hidden: i64,
    pub lr: f64,
    /// Evaluations without a better accuracy before stopping.
    pub patience: u32,
    /// Steps between evaluations (1: after every step, the paper's literal rule).
    pub eval_every: u32,
    pub max_steps: u32,
}

impl Default for GameTraining {
    fn default() -> Self {
        GameTraining { hidden: 64, lr: 0.1, patience: 30, eval_every: 1, max_steps: 5000 }
    }
}

/// One-step episodes of one game as agent-major tensors.
#[derive(Debug)]
pub struct GameData {
    /// `[n, N, q]`: agent i's observation.
    pub obs: Tensor,
    /// `[n, N, n c]`: sender i's messages to receivers 0..n.
    pub sent: Tensor,
    /// `[n, N, 1]`: agent i's stored action (0 or 1), the BCE target.
    pub actions: Tensor,
    pub agents: i64,
    pub q: i64,
    pub comm: i64,
}

impl GameData {
    /// The tensors of `episodes`: all of one game (one spec), one step each, two actions.
    /// Errors name the first episode that does not fit.
    pub fn from_episodes(episodes: &[Episode]) -> Result<GameData, String> {
        let first = episodes.first().ok_or("no episodes")?;
        let spec = &first.spec;
        let (n, q, c) = (spec.n_agents as usize, spec.obs_dim as usize, spec.comm_dim as usize);
        if spec.n_actions != 2 {
            return Err(format!(
                "{}: the game learner needs two actions, the spec has {}",
                spec.name, spec.n_actions
            ));
        }
        let count = episodes.len();
        let (mut obs, mut sent, mut actions) =
            (vec![0f32; n * count * q], vec![0f32; n * count * n * c], vec![0f32; n * count]);
        for (e, ep) in episodes.iter().enumerate() {
            if ep.spec != *spec {
                return Err(format!("episode {e} is of {} but the first of {}", ep.spec.name, spec.name));
            }
            if ep.steps != 1 {
                return Err(format!("episode {e} has {} steps; the game has one", ep.steps));
            }
            for i in 0..n {
                obs[(i * count + e) * q..][..q].copy_from_slice(&ep.obs[i * q..][..q]);
                sent[(i * count + e) * n * c..][..n * c].copy_from_slice(&ep.messages[i * n * c..][..n * c]);
                actions[i * count + e] = f32::from(ep.actions[i]);
            }
        }
        let (n, count, q, c) = (n as i64, count as i64, q as i64, c as i64);
        Ok(GameData {
            obs: Tensor::from_slice(&obs).view([n, count, q]),
            sent: Tensor::from_slice(&sent).view([n, count, n * c]),
            actions: Tensor::from_slice(&actions).view([n, count, 1]),
            agents: n,
            q,
            comm: c,
        })
    }

    pub fn len(&self) -> i64 {
        self.obs.size()[1]
    }

    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

/// n separate MLPs of three layers as stacked weights: `[n, in, out]` per layer.
struct Stack {
    layers: Vec<(Tensor, Tensor)>,
}

impl Stack {
    fn new(vb: &Vb, n: i64, dims: &[i64]) -> Stack {
        let layers = dims
            .windows(2)
            .enumerate()
            .map(|(l, w)| {
                let bound = 1.0 / (w[0] as f64).sqrt();
                let v = vb / &format!("layer{l}");
                (v.uniform("weight", &[n, w[0], w[1]], bound), v.uniform("bias", &[n, 1, w[1]], bound))
            })
            .collect();
        Stack { layers }
    }

    /// `x`: `[n, N, in]` to `[n, N, out]`, ReLU between layers.
    fn forward(&self, x: &Tensor) -> Tensor {
        let last = self.layers.len() - 1;
        let mut h = x.shallow_clone();
        for (l, (w, b)) in self.layers.iter().enumerate() {
            h = b.baddbmm(&h, w, 1.0, 1.0);
            h = if l < last { h.relu() } else { h };
        }
        h
    }
}

/// The communication and policy modules of one game.
pub struct GameNets {
    _vs: nn::VarStore,
    /// Over every variable of the store; its learning rate is set at each step.
    opt: nn::Optimizer,
    comm: Stack,
    policy: Stack,
    n: i64,
    c: i64,
}

impl GameNets {
    pub fn new(agents: i64, q: i64, comm: i64, hidden: i64, seed: u64) -> GameNets {
        let vs = nn::VarStore::new(Device::Cpu);
        let vb = Vb::new(vs.root(), seed);
        let comm_net = Stack::new(&(&vb / "comm"), agents, &[q, hidden, hidden, agents * comm]);
        let policy = Stack::new(&(&vb / "policy"), agents, &[q + agents * comm, hidden, hidden, 1]);
        let opt = nn::Sgd::default().build(&vs, 0.0).expect("an SGD optimizer over a CPU var store");
        GameNets { _vs: vs, opt, comm: comm_net, policy, n: agents, c: comm }
    }

    /// Sender-major messages `[n, N, n c]`.
    pub fn messages(&self, obs: &Tensor) -> Tensor {
        self.comm.forward(obs)
    }

    /// Action-1 logits `[n, N, 1]` of every receiver given sender-major messages.
    pub fn logits(&self, obs: &Tensor, sent: &Tensor) -> Tensor {
        let (n, c, count) = (self.n, self.c, obs.size()[1]);
        // [sender, N, receiver, c] -> [receiver, N, sender, c] -> [receiver, N, n c]
        let inbox = sent.view([n, count, n, c]).permute([2, 1, 0, 3]).reshape([n, count, n * c]);
        self.policy.forward(&Tensor::cat(&[obs, &inbox], 2))
    }

    /// Share of agents' greedy actions equal to the stored ones, on learned messages.
    pub fn accuracy(&self, data: &GameData) -> f64 {
        tch::no_grad(|| {
            let logits = self.logits(&data.obs, &self.messages(&data.obs));
            logits
                .gt(0.0)
                .to_kind(Kind::Float)
                .eq_tensor(&data.actions)
                .to_kind(Kind::Float)
                .mean(Kind::Float)
                .double_value(&[])
        })
    }

    /// The method's loss on `data` (full batch): BCE of the actions, plus for `Fit` the MSE of
    /// the messages with the messages detached before the policy.
    pub fn loss(&self, data: &GameData, method: GameMethod) -> Tensor {
        let sent = self.messages(&data.obs);
        let policy_in = match method {
            GameMethod::Scratch => sent.shallow_clone(),
            GameMethod::Fit => sent.detach(),
        };
        let bce = self.logits(&data.obs, &policy_in).binary_cross_entropy_with_logits::<Tensor>(
            &data.actions,
            None,
            None,
            tch::Reduction::Mean,
        );
        match method {
            GameMethod::Scratch => bce,
            GameMethod::Fit => bce + sent.mse_loss(&data.sent, tch::Reduction::Mean),
        }
    }

    /// One step of plain SGD (no momentum) on `loss`: gradients zeroed, `loss` backpropagated,
    /// every parameter moved by `-lr` times its gradient.
    fn sgd(&mut self, loss: &Tensor, lr: f64) {
        self.opt.set_lr(lr);
        self.opt.backward_step(loss);
    }
}

/// What one training run gives.
#[derive(Debug, Clone, PartialEq)]
pub struct GameResult {
    /// Test accuracy at the step of the best evaluation accuracy.
    pub accuracy: f64,
    pub best_eval: f64,
    /// The step of the best evaluation accuracy (0 = before training).
    pub best_step: u32,
    /// Steps taken before stopping.
    pub steps: u32,
}

/// Trains fresh networks (seeded by `seed`) on `train` with `method`, early stopping on `eval`,
/// and measures `test` at the best step.
pub fn train_game(
    train: &GameData,
    eval: &GameData,
    test: &GameData,
    method: GameMethod,
    cfg: &GameTraining,
    seed: u64,
) -> GameResult {
    let mut nets = GameNets::new(train.agents, train.q, train.comm, cfg.hidden, seed);
    let mut best =
        GameResult { accuracy: nets.accuracy(test), best_eval: nets.accuracy(eval), best_step: 0, steps: 0 };
    let mut since = 0;
    while best.steps < cfg.max_steps && since < cfg.patience {
        nets.sgd(&nets.loss(train, method), cfg.lr);
        best.steps += 1;
        if !best.steps.is_multiple_of(cfg.eval_every.max(1)) && best.steps < cfg.max_steps {
            continue;
        }
        let acc = nets.accuracy(eval);
        if acc > best.best_eval {
            best.best_eval = acc;
            best.best_step = best.steps;
            best.accuracy = nets.accuracy(test);
            since = 0;
        } else {
            since += 1;
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use offcomm_wire::{EnvSpec, EpisodeBuilder, Step};

    /// Hand-made one-step episodes: n = 2, q = 1, c = 1; agent i sends its value to the other,
    /// and its label is the product of both values being positive.
    fn episodes(count: usize, seed: u64) -> Vec<Episode> {
        let spec = EnvSpec {
            name: "game-test".into(),
            n_agents: 2,
            obs_dim: 1,
            state_dim: 2,
            n_actions: 2,
            comm_dim: 1,
            episode_limit: 1,
        };
        (0..count)
            .map(|e| {
                let x = (e as u64).wrapping_mul(6364136223846793005).wrapping_add(seed);
                let s =
                    [if x >> 33 & 1 == 1 { 1.0 } else { -1.0 }, if x >> 40 & 1 == 1 { 1.0 } else { -1.0 }];
                let mut b = EpisodeBuilder::new(spec.clone(), "dataset", 0, e as u64, e as u64);
                b.observe(&s, &s, &[1, 1, 1, 1]);
                let a = u16::from(s[0] * s[1] > 0.0);
                b.step(Step {
                    actions: &[a, a],
                    messages: &[0.0, s[0], s[1], 0.0],
                    reward: 2.0,
                    terminated: true,
                });
                b.observe(&s, &s, &[1, 1, 1, 1]);
                b.finish().unwrap()
            })
            .collect()
    }

    #[test]
    fn tensors_are_agent_major_and_receivers_get_their_inbox() {
        let eps = episodes(3, 1);
        let d = GameData::from_episodes(&eps).unwrap();
        assert_eq!(d.obs.size(), [2, 3, 1]);
        assert_eq!(d.sent.size(), [2, 3, 2]);
        for (e, ep) in eps.iter().enumerate() {
            let e = e as i64;
            assert_eq!(d.obs.double_value(&[1, e, 0]) as f32, ep.obs[1]);
            // sender 0 to receiver 1 is agent 0's value
            assert_eq!(d.sent.double_value(&[0, e, 1]) as f32, ep.obs[0]);
        }
        let nets = GameNets::new(2, 1, 1, 8, 3);
        let logits = nets.logits(&d.obs, &d.sent);
        assert_eq!(logits.size(), [2, 3, 1]);
    }

    #[test]
    fn bad_episodes_are_refused_by_index() {
        let mut eps = episodes(3, 1);
        eps[2].spec.name = "other".into();
        let err = GameData::from_episodes(&eps).unwrap_err();
        assert!(err.contains("episode 2"), "{err}");
        assert!(GameData::from_episodes(&[]).is_err());
    }

    #[test]
    fn both_methods_learn_the_two_agent_game_and_fit_copies_the_messages() {
        tch::set_num_threads(1);
        let (train, eval, test) = (episodes(512, 1), episodes(256, 2), episodes(256, 3));
        let (train, eval, test) = (
            GameData::from_episodes(&train).unwrap(),
            GameData::from_episodes(&eval).unwrap(),
            GameData::from_episodes(&test).unwrap(),
        );
        let cfg = GameTraining { hidden: 16, lr: 0.5, patience: 20, eval_every: 10, max_steps: 2000 };
        for method in [GameMethod::Fit, GameMethod::Scratch] {
            let r = train_game(&train, &eval, &test, method, &cfg, 7);
            assert!(r.accuracy > 0.95, "{method:?}: {r:?}");
            assert!(r.best_step > 0 && r.steps >= r.best_step, "{r:?}");
        }
        // Fit's messages approach the dataset's; scratch has no reason to.
        let mut nets = GameNets::new(2, 1, 1, 16, 7);
        for _ in 0..300 {
            nets.sgd(&nets.loss(&train, GameMethod::Fit), 0.5);
        }
        let mse = tch::no_grad(|| {
            nets.messages(&train.obs).mse_loss(&train.sent, tch::Reduction::Mean).double_value(&[])
        });
        assert!(mse < 0.05, "message MSE {mse}");
    }

    #[test]
    fn fit_does_not_train_the_messages_by_bce() {
        let d = GameData::from_episodes(&episodes(64, 1)).unwrap();
        let nets = GameNets::new(2, 1, 1, 8, 3);
        // With the dataset's messages as targets equal to the learned ones, Fit's message loss
        // is zero, so no gradient may reach the communication module.
        let sent = tch::no_grad(|| nets.messages(&d.obs));
        let d = GameData { sent, ..d };
        nets.loss(&d, GameMethod::Fit).backward();
        let g = nets.comm.layers[0].0.grad();
        assert!(g.abs().max().double_value(&[]) < 1e-7);
        assert!(nets.policy.layers[0].0.grad().abs().max().double_value(&[]) > 0.0);
    }
}
