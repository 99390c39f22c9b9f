//! RMSprop with gradient-norm clipping per parameter group, as PyTorch's `RMSprop` (no momentum,
//! not centred, no weight decay) after `clip_grad_norm_`:
//! `v = alpha v + (1 - alpha) g^2`, `p -= lr g / (sqrt(v) + eps)`.
//!
//! Written here rather than taken from tch's optimizer so that its state (the squared-gradient
//! averages) can be saved in a checkpoint and restored.

use std::collections::HashMap;

use tch::{Kind, Tensor};

use crate::LearnerError;

/// One group of parameters with its learning rate and RMSprop state.
#[derive(Debug)]
pub struct Group {
    pub name: &'static str,
    /// (name, parameter), sorted by name: the order fixes the sum of the gradient norm.
    params: Vec<(String, Tensor)>,
    square_avg: Vec<Tensor>,
    lr: f64,
}

impl Group {
    pub fn new(name: &'static str, mut params: Vec<(String, Tensor)>, lr: f64) -> Group {
        params.sort_by(|a, b| a.0.cmp(&b.0));
        let square_avg = params.iter().map(|(_, p)| Tensor::zeros_like(p)).collect();
        Group { name, params, square_avg, lr }
    }

    pub fn len(&self) -> usize {
        self.params.len()
    }

    pub fn zero_grad(&mut self) {
        for (_, p) in self.params.iter_mut() {
            p.zero_grad();
        }
    }

    /// Clips the group's gradient to L2 norm `clip` and takes one step. Returns the norm before
    /// clipping (0 for a group without gradients).
    pub fn clip_and_step(&mut self, alpha: f64, eps: f64, clip: f64) -> f64 {
        let grads: Vec<(usize, Tensor)> = self
            .params
            .iter()
            .enumerate()
            .filter_map(|(i, (_, p))| {
                let g = p.grad();
                g.defined().then_some((i, g))
            })
            .collect();
        if grads.is_empty() {
            return 0.0;
        }
        let norms: Vec<Tensor> = grads.iter().map(|(_, g)| g.square().sum(Kind::Float)).collect();
        let norm = Tensor::stack(&norms, 0).sum(Kind::Float).sqrt().double_value(&[]);
        let coef = clip / (norm + 1e-6);
        tch::no_grad(|| {
            for (i, mut g) in grads {
                if coef < 1.0 {
                    let _ = g.g_mul_scalar_(coef);
                }
                let v = &mut self.square_avg[i];
                let _ = v.g_mul_scalar_(alpha);
                let _ = v.addcmul_(&(&g * (1.0 - alpha)), &g);
                let step = g / (v.sqrt() + eps) * self.lr;
                let _ = self.params[i].1.g_sub_(&step);
            }
        });
        norm
    }

    /// The RMSprop state, named `rms.<group>.<parameter>`.
    pub fn state(&self) -> Vec<(String, Tensor)> {
        self.params
            .iter()
            .zip(&self.square_avg)
            .map(|((n, _), v)| (format!("rms.{}.{n}", self.name), v.shallow_clone()))
            .collect()
    }

    /// Restores the state written by `state`; every entry must be present.
    pub fn load_state(&mut self, saved: &HashMap<String, Tensor>) -> Result<(), LearnerError> {
        for ((n, _), v) in self.params.iter().zip(self.square_avg.iter_mut()) {
            let key = format!("rms.{}.{n}", self.name);
            let src = saved.get(&key).ok_or_else(|| LearnerError::Checkpoint(format!("no `{key}`")))?;
            if src.size() != v.size() {
                return Err(LearnerError::Checkpoint(format!(
                    "`{key}` has shape {:?}, the learner {:?}",
                    src.size(),
                    v.size()
                )));
            }
            tch::no_grad(|| v.copy_(src));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn one_step_matches_pytorch_rmsprop_by_hand() {
        // p = (1, 2), loss = 3 p0 + 4 p1: g = (3, 4), |g| = 5, clip 2.5 -> g = (1.5, 2).
        // v = 0.01 g^2 = (0.0225, 0.04); sqrt v = (0.15, 0.2);
        // p -= 0.1 g / (sqrt v + 0) = 0.1 * (10, 10) -> (0, 1).
        let p = Tensor::from_slice(&[1f32, 2.]).set_requires_grad(true);
        let mut group = Group::new("test", vec![("p".into(), p.shallow_clone())], 0.1);
        (&p * Tensor::from_slice(&[3f32, 4.])).sum(Kind::Float).backward();
        let norm = group.clip_and_step(0.99, 0.0, 2.5);
        assert!((norm - 5.0).abs() < 1e-6);
        let got = Vec::<f32>::try_from(&p).unwrap();
        assert!((got[0] - 0.0).abs() < 1e-5 && (got[1] - 1.0).abs() < 1e-5, "{got:?}");
        let state = group.state();
        assert_eq!(state[0].0, "rms.test.p");
        let v = Vec::<f32>::try_from(&state[0].1).unwrap();
        assert!((v[0] - 0.0225).abs() < 1e-7 && (v[1] - 0.04).abs() < 1e-7);
        let _ = Device::Cpu;
    }
}
