//! ICQ's linear, state-conditioned mixer (public ICQ code, the `k(states)` of its QMixer):
//! `k(s) = |W1(s)| @ |Wf(s)|`, the n agents' weights through a 32-wide embedding, normalised to
//! sum to 1, and `Q_tot(s, a) = sum_i k_i(s) Q_i(s, o_i, a_i)` (algorithms.md, "Mixer").

use tch::{Kind, Tensor};

use crate::layers::{Linear, Vb};

/// Sizes of the mixer.
#[derive(Debug, Clone)]
pub struct Config {
    pub state_dim: usize,
    pub n_agents: usize,
    pub embed: usize,
}

#[derive(Debug)]
pub struct Mixer {
    hyper_w1: Linear,
    hyper_wf: Linear,
    n_agents: i64,
    embed: i64,
}

impl Mixer {
    pub fn new(cfg: &Config, vb: &Vb) -> Mixer {
        Mixer {
            hyper_w1: Linear::new(&(vb / "hyper_w1"), cfg.state_dim, cfg.n_agents * cfg.embed),
            hyper_wf: Linear::new(&(vb / "hyper_wf"), cfg.state_dim, cfg.embed),
            n_agents: cfg.n_agents as i64,
            embed: cfg.embed as i64,
        }
    }

    /// The agents' weights: state (R, S) -> (R, n), non-negative, each row summing to 1.
    pub fn weights(&self, state: &Tensor) -> Tensor {
        let r = state.size()[0];
        let w1 = self.hyper_w1.forward(state).abs().view([r, self.n_agents, self.embed]);
        let wf = self.hyper_wf.forward(state).abs().view([r, self.embed, 1]);
        let k = w1.bmm(&wf).view([r, self.n_agents]);
        let total = k.sum_dim_intlist(-1, true, Kind::Float).clamp_min(1e-12);
        k / total
    }

    /// `Q_tot = sum_i k_i Q_i`: weights (R, n) and the agents' Qs (R, n) -> (R).
    pub fn mix(weights: &Tensor, qs: &Tensor) -> Tensor {
        (weights * qs).sum_dim_intlist(-1, false, Kind::Float)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{nn, Device};

    #[test]
    fn weights_are_positive_and_sum_to_one() {
        let vs = nn::VarStore::new(Device::Cpu);
        let vb = Vb::new(vs.root(), 5);
        let mixer = Mixer::new(&Config { state_dim: 6, n_agents: 4, embed: 32 }, &vb);
        let k = mixer.weights(&vb.uniform_values(&[10, 6], 3.0));
        assert_eq!(k.size(), [10, 4]);
        assert!(k.min().double_value(&[]) >= 0.0);
        let sums = k.sum_dim_intlist(-1, false, Kind::Float);
        assert!(sums.allclose(&Tensor::ones([10], (Kind::Float, Device::Cpu)), 1e-6, 1e-6, false));
    }

    #[test]
    fn the_mix_is_the_weighted_sum() {
        let k = Tensor::from_slice(&[0.25f32, 0.75]).view([1, 2]);
        let q = Tensor::from_slice(&[4f32, 8.]).view([1, 2]);
        assert_eq!(Mixer::mix(&k, &q).double_value(&[0]), 7.0);
    }
}
