//! ICQ's per-agent critic (public ICQ code, `ICQCritic`): shared across agents, no recurrence.
//! Input: the state, the agent's observation and its id one-hot; two ReLU layers of 256; then
//! `Q_i(s, o_i, .) = A(.) + V(.)` over the actions (`fc3` the advantage, `fc_v` the value).
//!
//! The critic sees no messages: the state already holds everything the observations (and so the
//! messages, functions of them) do, and it keeps the critic and its cost the same for every
//! communication method. The fusion matrix and the extra head learn from the actor's loss alone.
//!
//! Cost: the first layer on `[s, o_i, e_i]` is `W_s s + W_o o_i + W_e[:, i] + b`. The state's
//! part is the same for the n agents of one step, so it is computed once per step and
//! broadcast; the id's part is a column of `W_e`. The parameters are exactly `nn.Linear`'s on the
//! concatenated input (`forward_naive`), which a test checks the fast form against.

use tch::Tensor;

use crate::layers::{Linear, Vb};

/// Sizes of the critic.
#[derive(Debug, Clone)]
pub struct Config {
    pub state_dim: usize,
    pub obs_dim: usize,
    pub n_agents: usize,
    pub n_actions: usize,
    pub hidden: usize,
}

#[derive(Debug)]
pub struct Critic {
    fc1: Linear,
    fc2: Linear,
    fc3: Linear,
    fc_v: Linear,
    state_dim: i64,
    obs_dim: i64,
    n_agents: i64,
}

impl Critic {
    pub fn new(cfg: &Config, vb: &Vb) -> Critic {
        let input = cfg.state_dim + cfg.obs_dim + cfg.n_agents;
        Critic {
            fc1: Linear::new(&(vb / "fc1"), input, cfg.hidden),
            fc2: Linear::new(&(vb / "fc2"), cfg.hidden, cfg.hidden),
            fc3: Linear::new(&(vb / "fc3"), cfg.hidden, cfg.n_actions),
            fc_v: Linear::new(&(vb / "fc_v"), cfg.hidden, 1),
            state_dim: cfg.state_dim as i64,
            obs_dim: cfg.obs_dim as i64,
            n_agents: cfg.n_agents as i64,
        }
    }

    /// `Q_i(s, o_i, .)` for every agent: state (R, S) and observations (R, n, O) -> (R, n, A),
    /// with the state's part of the first layer computed once per row R (one step).
    pub fn forward(&self, state: &Tensor, obs: &Tensor) -> Tensor {
        let (s, o, n) = (self.state_dim, self.obs_dim, self.n_agents);
        let r = obs.size()[0];
        let w = &self.fc1.weight;
        // W_o o_i for every agent row, then, added in place (one buffer, no broadcast copy),
        // the state's part once per row R and the id's part, a column of W_e, with the bias.
        // (In place on the product itself, never on a view of it: autograd would copy the
        // whole gradient back through the view.)
        let mut h1 = obs.matmul(&w.narrow(1, s, o).tr()); // (R, n, H)
        let from_state = state.matmul(&w.narrow(1, 0, s).tr()).unsqueeze(1); // (R, 1, H)
        let from_id = w.narrow(1, s + o, n).tr() + &self.fc1.bias; // (n, H)
        let _ = h1.g_add_(&from_state);
        let _ = h1.g_add_(&from_id);
        let _ = h1.relu_();
        let mut h2 = self.fc2.forward(&h1.view([r * n, -1]));
        let _ = h2.relu_();
        self.head(&h2).reshape([r, n, -1])
    }

    /// The same function on the concatenated input `[s, o_i, e_i]`, one row per agent: the
    /// public code's form, kept as the reference of the test.
    pub fn forward_naive(&self, state: &Tensor, obs: &Tensor) -> Tensor {
        let (r, n) = (obs.size()[0], self.n_agents);
        let ids = Tensor::eye(n, (obs.kind(), obs.device())).unsqueeze(0).expand([r, n, n], false);
        let x = Tensor::cat(&[&state.unsqueeze(1).expand([r, n, self.state_dim], false), obs, &ids], -1);
        let h = self.fc2.forward(&self.fc1.forward(&x).relu()).relu();
        self.head(&h)
    }

    /// `A(h) + V(h)`, both from one product with the stacked `[fc3; fc_v]`.
    fn head(&self, h: &Tensor) -> Tensor {
        let w = Tensor::cat(&[&self.fc3.weight, &self.fc_v.weight], 0);
        let b = Tensor::cat(&[&self.fc3.bias, &self.fc_v.bias], 0);
        let out = h.linear(&w, Some(&b));
        let a = self.fc3.weight.size()[0];
        out.narrow(-1, 0, a) + out.narrow(-1, a, 1)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{nn, Device};

    #[test]
    fn the_fast_critic_equals_the_naive_one() {
        let vs = nn::VarStore::new(Device::Cpu);
        let vb = Vb::new(vs.root(), 3);
        let cfg = Config { state_dim: 32, obs_dim: 21, n_agents: 8, n_actions: 5, hidden: 256 };
        let critic = Critic::new(&cfg, &vb);
        let state = vb.uniform_values(&[40, 32], 2.0);
        let obs = vb.uniform_values(&[40, 8, 21], 2.0);
        let fast = critic.forward(&state, &obs);
        let naive = critic.forward_naive(&state, &obs);
        assert_eq!(fast.size(), [40, 8, 5]);
        let diff = (&fast - &naive).abs().max().double_value(&[]);
        assert!(diff < 1e-5, "largest difference {diff}");
        // The gradients agree too.
        let g = |q: Tensor| {
            vs.trainable_variables().iter_mut().for_each(|v| v.zero_grad());
            q.square().sum(tch::Kind::Float).backward();
            critic.fc1.weight.grad().copy()
        };
        let (gf, gn) = (g(critic.forward(&state, &obs)), g(critic.forward_naive(&state, &obs)));
        assert!(gf.allclose(&gn, 1e-4, 1e-3, false));
    }
}
