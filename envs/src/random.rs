//! The random source: communication and policy networks with random initial weights, one pair
//! per agent (no parameter sharing), for any environment.
//!
//! - Communication net of sender i: `obs_i -> 32 (ReLU) -> n * comm_dim`, read as `m_i0 .. m_i(n-1)`
//!   (its message to itself included, so every sender has the same shape).
//! - Policy net of agent j: `[obs_j, m_0j, .., m_(n-1)j] -> 32 (ReLU) -> n_actions` logits; the
//!   action is sampled from the softmax over the available actions.
//! - Weights and biases are drawn as PyTorch's `nn.Linear` initialises them,
//!   `U(-1/sqrt(fan_in), 1/sqrt(fan_in))`, afresh at every [`Source::begin`] from the episode
//!   seed (ChaCha8 stream 1), so each episode has its own network and the same seed gives the
//!   same episode; action sampling uses stream 2 of the same seed. [`RandomSource::fixed`]
//!   instead draws one set of weights from a seed of its own and keeps it for every episode
//!   (one randomly initialised policy collecting a whole dataset).

use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;

use offcomm_wire::EnvSpec;

use crate::Source;

const HIDDEN: usize = 32;

/// A two-layer perceptron `inp -> hid (ReLU) -> out`. `w1` is input-major (the `hid` weights
/// of input k are contiguous) so the first layer is a sum of scaled columns that skips zero
/// inputs (observations are mostly one-hot zeros); `w2` is output-major.
struct Mlp {
    hid: usize,
    fan_in: usize,
    w1: Vec<f32>,
    b1: Vec<f32>,
    w2: Vec<f32>,
    b2: Vec<f32>,
}

impl Mlp {
    fn new(inp: usize, hid: usize, out: usize) -> Mlp {
        Mlp {
            hid,
            fan_in: inp,
            w1: vec![0.0; inp * hid],
            b1: vec![0.0; hid],
            w2: vec![0.0; out * hid],
            b2: vec![0.0; out],
        }
    }

    fn init(&mut self, rng: &mut ChaCha8Rng) {
        // 24 random bits per value mapped onto [-b, b): cheaper than `gen_range`.
        let fill = |xs: &mut [f32], fan_in: usize, rng: &mut ChaCha8Rng| {
            let b = 1.0 / (fan_in as f32).sqrt();
            let scale = 2.0 * b / (1u32 << 24) as f32;
            xs.iter_mut().for_each(|x| *x = (rng.next_u32() >> 8) as f32 * scale - b);
        };
        fill(&mut self.w1, self.fan_in, rng);
        fill(&mut self.b1, self.fan_in, rng);
        fill(&mut self.w2, self.hid, rng);
        fill(&mut self.b2, self.hid, rng);
    }

    /// `y = W2 relu(W1 x + b1) + b2`; `h` is scratch of `hid` floats.
    fn forward(&self, x: &[f32], h: &mut [f32], y: &mut [f32]) {
        h.copy_from_slice(&self.b1);
        for (&xk, col) in x.iter().zip(self.w1.chunks_exact(self.hid)) {
            if xk != 0.0 {
                h.iter_mut().zip(col).for_each(|(hj, w)| *hj += xk * w);
            }
        }
        h.iter_mut().for_each(|v| *v = v.max(0.0));
        for ((yo, w), b) in y.iter_mut().zip(self.w2.chunks_exact(self.hid)).zip(&self.b2) {
            *yo = b + dot(w, h);
        }
    }
}

/// Dot product in eight independent lanes, so the compiler vectorises it.
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let tail: f32 = ca.remainder().iter().zip(cb.remainder()).map(|(x, y)| x * y).sum();
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            acc[k] += x[k] * y[k];
        }
    }
    acc.iter().sum::<f32>() + tail
}

/// Sizes the networks were built for.
#[derive(Clone, Copy, PartialEq, Eq, Default)]
struct Dims {
    n: usize,
    obs: usize,
    comm: usize,
    actions: usize,
}

/// Random-weight communication and policy networks; label `random`.
pub struct RandomSource {
    dims: Dims,
    comm: Vec<Mlp>,
    policy: Vec<Mlp>,
    rng: ChaCha8Rng,
    /// `Some(seed)`: the weights of every episode are drawn from this seed, not the episode's.
    weights_seed: Option<u64>,
    hidden: Vec<f32>,
    input: Vec<f32>,
    logits: Vec<f32>,
}

impl Default for RandomSource {
    fn default() -> Self {
        RandomSource::new()
    }
}

impl RandomSource {
    /// Networks are sized at the first [`Source::begin`] and drawn afresh at each.
    pub fn new() -> RandomSource {
        RandomSource {
            dims: Dims::default(),
            comm: Vec::new(),
            policy: Vec::new(),
            rng: ChaCha8Rng::seed_from_u64(0),
            weights_seed: None,
            hidden: vec![0.0; HIDDEN],
            input: Vec::new(),
            logits: Vec::new(),
        }
    }

    /// The same networks in every episode, drawn from `weights_seed` (an environment of other
    /// sizes gets networks of its sizes from the same seed); actions are still sampled from the
    /// episode's seed.
    pub fn fixed(weights_seed: u64) -> RandomSource {
        RandomSource { weights_seed: Some(weights_seed), ..RandomSource::new() }
    }
}

impl Source for RandomSource {
    fn name(&self) -> &str {
        "random"
    }

    fn begin(&mut self, spec: &EnvSpec, seed: u64) {
        let d = Dims {
            n: spec.n_agents as usize,
            obs: spec.obs_dim as usize,
            comm: spec.comm_dim as usize,
            actions: spec.n_actions as usize,
        };
        let resized = d != self.dims;
        if resized {
            self.dims = d;
            let nc = d.n * d.comm;
            self.comm = (0..d.n).map(|_| Mlp::new(d.obs, HIDDEN, nc)).collect();
            self.policy = (0..d.n).map(|_| Mlp::new(d.obs + nc, HIDDEN, d.actions)).collect();
            self.input = vec![0.0; d.obs + nc];
            self.logits = vec![0.0; d.actions];
        }
        if resized || self.weights_seed.is_none() {
            let mut weights = ChaCha8Rng::seed_from_u64(self.weights_seed.unwrap_or(seed));
            weights.set_stream(1);
            for (c, p) in self.comm.iter_mut().zip(&mut self.policy) {
                c.init(&mut weights);
                p.init(&mut weights);
            }
        }
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        self.rng.set_stream(2);
    }

    fn communicate(&mut self, obs: &[f32], sent: &mut [f32]) {
        let Dims { n, obs: od, comm: c, .. } = self.dims;
        for (i, net) in self.comm.iter().enumerate() {
            let out = &mut sent[i * n * c..(i + 1) * n * c];
            net.forward(&obs[i * od..(i + 1) * od], &mut self.hidden, out);
        }
    }

    fn act(&mut self, obs: &[f32], received: &[f32], avail: &[u8], actions: &mut [u16]) {
        let Dims { n, obs: od, comm: c, actions: na } = self.dims;
        for (j, net) in self.policy.iter().enumerate() {
            self.input[..od].copy_from_slice(&obs[j * od..(j + 1) * od]);
            for i in 0..n {
                let m = (i * n + j) * c;
                self.input[od + i * c..od + (i + 1) * c].copy_from_slice(&received[m..m + c]);
            }
            net.forward(&self.input, &mut self.hidden, &mut self.logits);
            let ok = &avail[j * na..(j + 1) * na];
            actions[j] = sample(&mut self.logits, ok, &mut self.rng);
        }
    }
}

/// Samples from the softmax of `logits` restricted to the available actions (turns `logits`
/// into unnormalised probabilities). With nothing available it returns 0.
fn sample(logits: &mut [f32], ok: &[u8], rng: &mut ChaCha8Rng) -> u16 {
    let max =
        logits.iter().zip(ok).filter(|(_, &f)| f != 0).map(|(&l, _)| l).fold(f32::NEG_INFINITY, f32::max);
    let mut total = 0.0;
    for (l, &f) in logits.iter_mut().zip(ok) {
        *l = if f != 0 { (*l - max).exp() } else { 0.0 };
        total += *l;
    }
    let mut u = rng.gen::<f32>() * total;
    let mut last = 0;
    for (a, &p) in logits.iter().enumerate() {
        if p > 0.0 {
            last = a;
            if u < p {
                return a as u16;
            }
            u -= p;
        }
    }
    last as u16
}
