//! The building blocks every network shares: a variable builder that names parameters after the
//! module path and draws their initial values from a seeded generator, a linear layer and a
//! GRU cell.
//!
//! Initial values come from a ChaCha generator owned by the builder, not from libtorch's global
//! one, so two networks built with one seed are equal even while other threads of the process
//! build theirs (tests run in parallel). The distributions are PyTorch's defaults:
//! `nn.Linear` draws weight and bias from `U(-1/sqrt(in), 1/sqrt(in))`, `nn.GRUCell` every
//! parameter from `U(-1/sqrt(hidden), 1/sqrt(hidden))`.

use std::cell::RefCell;
use std::rc::Rc;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tch::{nn, Kind, Tensor};

/// A path in a `VarStore` plus the generator of initial values; `&vb / "trunk"` descends.
#[derive(Clone)]
pub struct Vb<'a> {
    path: nn::Path<'a>,
    rng: Rc<RefCell<ChaCha8Rng>>,
}

impl<'a> Vb<'a> {
    pub fn new(path: nn::Path<'a>, seed: u64) -> Vb<'a> {
        Vb { path, rng: Rc::new(RefCell::new(ChaCha8Rng::seed_from_u64(seed))) }
    }

    /// The same generator at another store's path (one seed for several stores).
    pub fn with_path<'b>(&self, path: nn::Path<'b>) -> Vb<'b> {
        Vb { path, rng: self.rng.clone() }
    }

    /// Values drawn from `U(-bound, bound)`, on the builder's device.
    pub fn uniform_values(&self, dims: &[i64], bound: f64) -> Tensor {
        let n: i64 = dims.iter().product();
        let mut rng = self.rng.borrow_mut();
        let v: Vec<f32> = (0..n).map(|_| rng.gen_range(-bound..=bound) as f32).collect();
        Tensor::from_slice(&v).view(dims).to_device(self.path.device())
    }

    /// A trainable parameter drawn from `U(-bound, bound)`.
    pub fn uniform(&self, name: &str, dims: &[i64], bound: f64) -> Tensor {
        self.path.var_copy(name, &self.uniform_values(dims, bound))
    }

    /// A parameter saved with the weights but not trained (a fixed or computed matrix).
    pub fn fixed(&self, name: &str, value: &Tensor) -> Tensor {
        let t = value.to_device(self.path.device()).to_kind(Kind::Float).detach().copy();
        self.path.add(name, t, false)
    }
}

impl<'a> std::ops::Div<&str> for &Vb<'a> {
    type Output = Vb<'a>;
    fn div(self, name: &str) -> Vb<'a> {
        Vb { path: &self.path / name, rng: self.rng.clone() }
    }
}

/// `y = x W^T + b`, PyTorch's `nn.Linear` with its default initialisation.
#[derive(Debug)]
pub struct Linear {
    pub weight: Tensor,
    pub bias: Tensor,
}

impl Linear {
    pub fn new(vb: &Vb, in_dim: usize, out_dim: usize) -> Linear {
        let bound = 1.0 / (in_dim as f64).sqrt();
        Linear {
            weight: vb.uniform("weight", &[out_dim as i64, in_dim as i64], bound),
            bias: vb.uniform("bias", &[out_dim as i64], bound),
        }
    }

    pub fn forward(&self, x: &Tensor) -> Tensor {
        x.linear(&self.weight, Some(&self.bias))
    }
}

/// PyTorch's `nn.GRUCell` (gate order r, z, n), with the input projection split off so that a
/// sequence can project all its inputs in one matrix product and recur only on `W_hh h`.
#[derive(Debug)]
pub struct GruCell {
    weight_ih: Tensor,
    weight_hh: Tensor,
    bias_ih: Tensor,
    bias_hh: Tensor,
    hidden: i64,
}

impl GruCell {
    pub fn new(vb: &Vb, in_dim: usize, hidden: usize) -> GruCell {
        let bound = 1.0 / (hidden as f64).sqrt();
        let (h, i) = (hidden as i64, in_dim as i64);
        GruCell {
            weight_ih: vb.uniform("weight_ih", &[3 * h, i], bound),
            weight_hh: vb.uniform("weight_hh", &[3 * h, h], bound),
            bias_ih: vb.uniform("bias_ih", &[3 * h], bound),
            bias_hh: vb.uniform("bias_hh", &[3 * h], bound),
            hidden: h,
        }
    }

    /// `W_ih x + b_ih` for any leading shape: (.., in) -> (.., 3 hidden).
    pub fn project(&self, x: &Tensor) -> Tensor {
        x.linear(&self.weight_ih, Some(&self.bias_ih))
    }

    /// One step from the projected input `gi` (.., 3 hidden) and the state `h` (.., hidden).
    pub fn step(&self, gi: &Tensor, h: &Tensor) -> Tensor {
        // `split` rather than `narrow`: its backward is one concatenation, where each narrow's
        // would write into a zero tensor of the full width.
        let gh = h.linear(&self.weight_hh, Some(&self.bias_hh));
        let hd = self.hidden;
        let gi = gi.split_with_sizes([2 * hd, hd], -1);
        let gh = gh.split_with_sizes([2 * hd, hd], -1);
        let rz = (&gi[0] + &gh[0]).sigmoid().split(hd, -1);
        let (r, z) = (&rz[0], &rz[1]);
        let n = (&gi[1] + r * &gh[1]).tanh();
        // (1 - z) n + z h
        &n + z * (h - &n)
    }

    /// libtorch's own cell, for the test that the split form equals it.
    #[cfg(test)]
    pub fn reference(&self, x: &Tensor, h: &Tensor) -> Tensor {
        x.gru_cell(h, &self.weight_ih, &self.weight_hh, Some(&self.bias_ih), Some(&self.bias_hh))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    #[test]
    fn parameters_are_named_after_the_module_path_and_seeded() {
        let build = |seed| {
            let vs = nn::VarStore::new(Device::Cpu);
            let vb = Vb::new(vs.root(), seed);
            let l = Linear::new(&(&(&vb / "comm") / "trunk"), 3, 2);
            (vs, l)
        };
        let (vs, a) = build(7);
        let (_, b) = build(7);
        let (_, c) = build(8);
        let mut names: Vec<String> = vs.variables().into_keys().collect();
        names.sort();
        assert_eq!(names, ["comm.trunk.bias", "comm.trunk.weight"]);
        assert!(a.weight.equal(&b.weight) && a.bias.equal(&b.bias));
        assert!(!a.weight.equal(&c.weight));
        assert!(a.weight.abs().max().double_value(&[]) <= 1.0 / 3f64.sqrt());
    }

    #[test]
    fn split_gru_cell_equals_libtorch_gru_cell() {
        let vs = nn::VarStore::new(Device::Cpu);
        let vb = Vb::new(vs.root(), 1);
        let cell = GruCell::new(&vb, 5, 4);
        let x = vb.uniform_values(&[3, 5], 1.0);
        let h = vb.uniform_values(&[3, 4], 1.0);
        let ours = cell.step(&cell.project(&x), &h);
        let theirs = cell.reference(&x, &h);
        assert!(ours.allclose(&theirs, 1e-6, 1e-6, false));
    }
}
