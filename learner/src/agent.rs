//! The recurrent agent (the policy) of ICQ's public multi-agent code, shared by all agents:
//! `Linear(in, 64) -> ReLU -> GRUCell(64, 64) -> Linear(64, actions)`, logits out.
//!
//! Input of agent j at step t: its observation, its previous action one-hot (zeros at t = 0),
//! its id one-hot, and the n messages addressed to it at t, sender-major (`m_1j, ..., m_nj`):
//! the fused *learned* messages (paper Eq. 12, 13), never the dataset's.

use tch::Tensor;

use crate::layers::{GruCell, Linear, Vb};

/// Sizes of the agent network.
#[derive(Debug, Clone)]
pub struct Config {
    pub obs_dim: usize,
    pub n_agents: usize,
    pub n_actions: usize,
    /// Floats each sender's message to this agent carries.
    pub received_width: usize,
    pub hidden: usize,
}

impl Config {
    pub fn input_dim(&self) -> usize {
        self.obs_dim + self.n_actions + self.n_agents + self.n_agents * self.received_width
    }
}

#[derive(Debug)]
pub struct Agent {
    fc1: Linear,
    rnn: GruCell,
    fc2: Linear,
}

impl Agent {
    pub fn new(cfg: &Config, vb: &Vb) -> Agent {
        Agent {
            fc1: Linear::new(&(vb / "fc1"), cfg.input_dim(), cfg.hidden),
            rnn: GruCell::new(&(vb / "rnn"), cfg.hidden, cfg.hidden),
            fc2: Linear::new(&(vb / "fc2"), cfg.hidden, cfg.n_actions),
        }
    }

    /// Everything before the recurrence, for any leading shape: (.., in) -> (.., 3 hidden).
    /// Independent of the state, so a whole sequence goes through it in one product.
    pub fn project(&self, input: &Tensor) -> Tensor {
        self.rnn.project(&self.fc1.forward(input).relu())
    }

    /// The recurrence: projected input and previous state -> next state.
    pub fn recur(&self, projected: &Tensor, h: &Tensor) -> Tensor {
        self.rnn.step(projected, h)
    }

    /// Action logits from the state.
    pub fn logits(&self, h: &Tensor) -> Tensor {
        self.fc2.forward(h)
    }
}

/// The agent's input from its parts, all with the same leading shape (.., n):
/// observation (.., n, obs), previous action one-hot (.., n, A), id one-hot (.., n, n), and
/// the messages as sent, (.., n_sender, n_receiver, width).
pub fn agent_input(obs: &Tensor, last_action: &Tensor, ids: &Tensor, sent: &Tensor) -> Tensor {
    let received = sent.transpose(-3, -2); // (.., receiver, sender, width)
    let mut shape = received.size();
    let w = shape.pop().unwrap();
    let s = shape.pop().unwrap();
    shape.push(s * w);
    Tensor::cat(&[obs, last_action, ids, &received.reshape(&shape)], -1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{nn, Device, Kind};

    #[test]
    fn messages_reach_their_receiver_sender_major() {
        // Two agents, width 1: m_ij = 10 i + j.
        let sent = Tensor::from_slice(&[0f32, 1., 10., 11.]).view([2, 2, 1]);
        let z = Tensor::zeros([2, 0], (Kind::Float, Device::Cpu));
        let x = agent_input(&z, &z, &z, &sent);
        // Receiver 0 gets (m_00, m_10), receiver 1 (m_01, m_11).
        assert_eq!(Vec::<f32>::try_from(x.flatten(0, -1)).unwrap(), [0., 10., 1., 11.]);
    }

    #[test]
    fn a_sequence_runs_through_the_cell() {
        let vs = nn::VarStore::new(Device::Cpu);
        let cfg = Config { obs_dim: 3, n_agents: 2, n_actions: 4, received_width: 1, hidden: 8 };
        let agent = Agent::new(&cfg, &Vb::new(vs.root(), 0));
        let x = Tensor::ones([5, 2, cfg.input_dim() as i64], (Kind::Float, Device::Cpu));
        let gi = agent.project(&x);
        let mut h = Tensor::zeros([2, 8], (Kind::Float, Device::Cpu));
        for t in 0..5 {
            h = agent.recur(&gi.get(t), &h);
        }
        assert_eq!(agent.logits(&h).size(), [2, 4]);
    }
}
