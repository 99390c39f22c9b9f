//! The communication module of MHCI (paper section 5.2, Eq. 11-13, figure 3) and of its
//! baselines (section 6.3, appendices E and F).
//!
//! Sender i's input `x_i` is its observation and id one-hot (and, with `comm_uses_hidden`, its
//! recurrent state from the previous step). Parameters are shared by all senders.
//!
//! - A shared trunk `Linear(in, H) ReLU Linear(H, H) ReLU`, then k heads, each only two layers
//!   of its own, `Linear(H, H) ReLU Linear(H, n p)`: `C_h(x_i)` holds one p-vector per receiver.
//! - A message, for classification and imitation, is what one sender sends at one step: its n
//!   p-vectors `m_i = (m_i1, ..., m_in)`, as `C(o_i)` in the paper's Eq. 6 and 11.
//! - The classifier (MHCI), attention-like: a query per head from the sender's input,
//!   `query(x_i) -> R^{k x d}`, a key from the dataset message, `key(m_i) -> R^d`, and
//!   `prob_h = softmax_h <query_h(x_i), key(m_i)>`.
//! - The imitation loss (Eq. 11) `sum_h prob_h MSE(C_h(x_i), m_i)`, averaged over the messages
//!   the dataset holds. `closest` puts all weight on the head of least error instead; pure
//!   `imitation` has one head and weight 1.
//! - The fusion (Eq. 12, 13): the message sent is `A concat(m^(1..k), C_{k+1}(x_i))`, with A a
//!   learned p x (k+1)p matrix and `C_{k+1}` an extra head on the trunk's features. The heads
//!   1..k enter the fusion detached and the extra head reads the trunk detached, so the actor's
//!   loss trains A and the extra head only, and imitation alone trains the trunk and heads 1..k.
//!   `scratch` sends its one head's output and lets the actor's loss train all of it.

use tch::{Kind, Tensor};

use crate::config::{CommMethod, Fusion};
use crate::layers::{Linear, Vb};

/// Sizes and variant of the communication module.
#[derive(Debug, Clone)]
pub struct Config {
    /// Floats of a sender's input `x_i`.
    pub in_dim: usize,
    pub n_agents: usize,
    /// Width p of a message.
    pub width: usize,
    /// Width H of the trunk and of each head's hidden layer.
    pub hidden: usize,
    /// Heads k built (1 for `scratch` and `imitation`).
    pub heads: usize,
    /// Width d of the classifier's query and key.
    pub key_dim: usize,
    pub method: CommMethod,
    pub fusion: Fusion,
}

/// Two layers with a ReLU between: the trunk's, a head's, the query's and the key's shape.
#[derive(Debug)]
struct TwoLayer {
    fc1: Linear,
    fc2: Linear,
}

impl TwoLayer {
    fn new(vb: &Vb, input: usize, hidden: usize, output: usize) -> TwoLayer {
        TwoLayer {
            fc1: Linear::new(&(vb / "fc1"), input, hidden),
            fc2: Linear::new(&(vb / "fc2"), hidden, output),
        }
    }

    fn forward(&self, x: &Tensor) -> Tensor {
        self.fc2.forward(&self.fc1.forward(x).relu())
    }
}

/// The attention-like classifier of MHCI.
#[derive(Debug)]
struct Classifier {
    query: TwoLayer,
    key: TwoLayer,
    heads: i64,
    key_dim: i64,
}

impl Classifier {
    /// Sender inputs (.., in) and dataset messages (.., n, p) -> head probabilities (.., k).
    ///
    /// The key reads each of the n p-vectors of a message alike (shared weights, averaged over
    /// receivers) and only its direction: a protocol is a property of the sender's encoding,
    /// not of the receiver or of the value sent. Raw, Room's messages (10 (1 + x) in one
    /// receiver's slot) let the classifier route by column and receiver instead, and the heads
    /// then split every source between them (see the learner's Room test).
    fn forward(&self, x: &Tensor, messages: &Tensor) -> Tensor {
        let mut shape = x.size();
        shape.pop();
        shape.extend([self.heads, self.key_dim]);
        let query = self.query.forward(x).view(&shape[..]); // (.., k, d)
        let key = self.key.fc2.forward(&self.key_hidden(messages)); // (.., d)
                                                                    // A broadcast product rather than a batched matmul: one (k x d)(d) product per sender
                                                                    // is far too small for BLAS.
        let scores = (query * key.unsqueeze(-2)).sum_dim_intlist(-1, false, Kind::Float);
        scores.softmax(-1, Kind::Float)
    }

    /// `mean_j relu(fc1(m_j / |m_j|))` over a message's n p-vectors, (.., n, p) -> (.., H); the
    /// key is `fc2` of it (fc2 is linear, so it is applied once per message, not per receiver).
    /// A zero p-vector's term is `relu(b1)` whatever the weights, so fc1 runs on the nonzero
    /// ones alone (most of a dataset's: a sender talks to few receivers) and the zeros add
    /// that constant: the same function, a fraction of the work.
    fn key_hidden(&self, messages: &Tensor) -> Tensor {
        let size = messages.size();
        let (n, p) = (size[size.len() - 2], size[size.len() - 1]);
        let lead = &size[..size.len() - 2];
        let flat = messages.reshape([-1, p]); // (M n, p)
        let norm = flat.square().sum_dim_intlist(-1, true, Kind::Float).sqrt();
        let nonzero = norm.squeeze_dim(-1).gt(0.0).nonzero().squeeze_dim(-1);
        let direction = flat.index_select(0, &nonzero) / norm.index_select(0, &nonzero);
        let base = self.key.fc1.bias.relu(); // (H)
        let terms = self.key.fc1.forward(&direction).relu() - &base; // (K, H)
        let m = flat.size()[0] / n;
        let sums = Tensor::zeros([m, base.size()[0]], (Kind::Float, messages.device())).index_add(
            0,
            &nonzero.divide_scalar_mode(n, "floor"),
            &terms,
        );
        let mut out = lead.to_vec();
        out.push(-1);
        (sums / n as f64 + base).view(&out[..])
    }
}

/// The module's outputs for a set of senders.
#[derive(Debug)]
pub struct CommOut {
    /// The trunk's features (.., H).
    pub hidden: Tensor,
    /// Every head's messages (.., n_receiver, k, p).
    pub heads: Tensor,
    /// The extra head's messages (.., n_receiver, p), for the learned fusion.
    pub extra: Option<Tensor>,
}

#[derive(Debug)]
pub struct Comm {
    trunk: TwoLayer,
    heads: Vec<TwoLayer>,
    extra: Option<TwoLayer>,
    classifier: Option<Classifier>,
    /// A, (p x (k+1)p) or (p x kp); fixed for `random`, recomputed for `pca`.
    fusion: Option<Tensor>,
    cfg: Config,
}

impl Comm {
    pub fn new(cfg: &Config, vb: &Vb) -> Comm {
        let (n, p, h, k) = (cfg.n_agents, cfg.width, cfg.hidden, cfg.heads);
        let fused = matches!(cfg.method, CommMethod::Mhci | CommMethod::Closest);
        let trunk = TwoLayer::new(&(vb / "trunk"), cfg.in_dim, h, h);
        let heads = (0..k).map(|i| TwoLayer::new(&(vb / format!("head{i}").as_str()), h, h, n * p)).collect();
        let extra =
            (fused && cfg.fusion == Fusion::Learned).then(|| TwoLayer::new(&(vb / "extra"), h, h, n * p));
        let classifier = (cfg.method == CommMethod::Mhci).then(|| Classifier {
            query: TwoLayer::new(&(vb / "query"), cfg.in_dim, h, k * cfg.key_dim),
            key: TwoLayer::new(&(vb / "key"), p, h, cfg.key_dim),
            heads: k as i64,
            key_dim: cfg.key_dim as i64,
        });
        let fv = vb / "fusion";
        let fusion = if !fused {
            None
        } else {
            let (rows, cols) = (p as i64, (k * p) as i64);
            match cfg.fusion {
                Fusion::Learned => {
                    Some(fv.uniform("weight", &[rows, cols + rows], 1.0 / ((cols + rows) as f64).sqrt()))
                }
                Fusion::LearnedNoExtra => {
                    Some(fv.uniform("weight", &[rows, cols], 1.0 / (cols as f64).sqrt()))
                }
                Fusion::Random => {
                    Some(fv.fixed("weight", &fv.uniform_values(&[rows, cols], 1.0 / (cols as f64).sqrt())))
                }
                // Until the first update: the first head's message passes through.
                Fusion::Pca => {
                    Some(fv.fixed("weight", &Tensor::eye_m(rows, cols, (Kind::Float, tch::Device::Cpu))))
                }
                Fusion::Hidden => None,
            }
        };
        Comm { trunk, heads, extra, classifier, fusion, cfg: cfg.clone() }
    }

    /// Trunk, heads and extra head for sender inputs (.., in).
    pub fn forward(&self, x: &Tensor) -> CommOut {
        let hidden = self.trunk.forward(x).relu();
        let mut shape = x.size();
        shape.pop();
        shape.extend([self.cfg.n_agents as i64, self.cfg.width as i64]);
        let heads: Vec<Tensor> = self.heads.iter().map(|h| h.forward(&hidden).view(&shape[..])).collect();
        let heads = Tensor::stack(&heads, -2);
        let extra = self.extra.as_ref().map(|e| e.forward(&hidden.detach()).view(&shape[..]));
        CommOut { hidden, heads, extra }
    }

    /// The messages actually sent, (.., n_receiver, width received).
    pub fn sent(&self, out: &CommOut) -> Tensor {
        match self.cfg.method {
            CommMethod::Scratch => out.heads.select(-2, 0),
            CommMethod::Imitation => out.heads.select(-2, 0).detach(),
            CommMethod::Mhci | CommMethod::Closest => {
                if self.cfg.fusion == Fusion::Hidden {
                    let mut shape = out.hidden.size();
                    shape.insert(shape.len() - 1, self.cfg.n_agents as i64);
                    return out.hidden.detach().unsqueeze(-2).expand(&shape[..], false);
                }
                let heads = out.heads.detach().flatten(-2, -1); // (.., n, k p)
                let x = match &out.extra {
                    Some(extra) => Tensor::cat(&[&heads, extra], -1),
                    None => heads,
                };
                x.matmul(&self.fusion.as_ref().expect("fused methods have A").tr())
            }
        }
    }

    /// Each head's mean squared error per dataset message: heads (.., n, k, p) and messages
    /// (.., n, p) -> (.., k).
    pub fn errors_of(heads: &Tensor, messages: &Tensor) -> Tensor {
        (heads - messages.unsqueeze(-2)).square().mean_dim(&[-3i64, -1][..], false, Kind::Float)
    }

    /// The weight of each head in the imitation loss of each message, (.., k): the
    /// classifier's probabilities (`mhci`), the one-hot of the least error (`closest`), or 1.
    pub fn head_weights(&self, x: &Tensor, messages: &Tensor, errors: &Tensor) -> Tensor {
        match (&self.classifier, self.cfg.method) {
            (Some(c), _) => c.forward(x, messages),
            (None, CommMethod::Closest) => {
                errors.argmin(-1, false).one_hot(self.cfg.heads as i64).to_kind(Kind::Float).detach()
            }
            _ => Tensor::ones_like(errors).detach(),
        }
    }

    /// Eq. 11 over the messages where `valid` (..) is 1; zero where none is.
    pub fn imitation_loss(weights: &Tensor, errors: &Tensor, valid: &Tensor) -> Tensor {
        let per_message = (weights * errors).sum_dim_intlist(-1, false, Kind::Float);
        (per_message * valid).sum(Kind::Float) / valid.sum(Kind::Float).clamp_min(1.0)
    }

    /// PCA fusion: A's rows become the top p principal directions of `concat` (N, k p), the
    /// concatenated head outputs of the messages held; each direction's largest entry positive
    /// so that A does not flip sign from one step to the next.
    pub fn update_pca(&mut self, concat: &Tensor) {
        let Some(a) = self.fusion.as_mut().filter(|_| self.cfg.fusion == Fusion::Pca) else { return };
        let n = concat.size()[0];
        if n < 2 {
            return;
        }
        tch::no_grad(|| {
            let x = concat.to_kind(Kind::Double);
            let centred = &x - x.mean_dim(0, true, Kind::Double);
            let cov = centred.tr().matmul(&centred) / (n - 1) as f64;
            let (_, vectors) = cov.linalg_eigh("L"); // ascending eigenvalues, vectors in columns
            let p = self.cfg.width as i64;
            let cols = vectors.size()[1];
            let top = vectors.narrow(1, cols - p, p).flip([1]).tr(); // (p, k p), largest first
            let largest = top.abs().argmax(1, true);
            let sign = top.gather(1, &largest, false).sign();
            let sign = sign.where_self(&sign.ne(0.0), &Tensor::ones_like(&sign));
            a.copy_(&(top * sign).to_kind(Kind::Float));
        });
    }

    /// The fusion matrix, if the method has one.
    pub fn fusion_matrix(&self) -> Option<&Tensor> {
        self.fusion.as_ref()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{nn, Device};

    fn build(method: CommMethod, fusion: Fusion) -> (nn::VarStore, Comm) {
        let vs = nn::VarStore::new(Device::Cpu);
        let heads = if matches!(method, CommMethod::Mhci | CommMethod::Closest) { 3 } else { 1 };
        let cfg = Config { in_dim: 7, n_agents: 4, width: 3, hidden: 16, heads, key_dim: 5, method, fusion };
        let comm = Comm::new(&cfg, &Vb::new(vs.root(), 11));
        (vs, comm)
    }

    #[test]
    fn every_variant_sends_messages_of_its_width() {
        use CommMethod::*;
        use Fusion::*;
        let cases = [
            (Mhci, Learned, 3),
            (Mhci, Random, 3),
            (Mhci, LearnedNoExtra, 3),
            (Mhci, Pca, 3),
            (Mhci, Hidden, 16),
            (Closest, Learned, 3),
            (Closest, Pca, 3),
            (Scratch, Learned, 3),
            (Imitation, Learned, 3),
        ];
        for (method, fusion, width) in cases {
            let (_, comm) = build(method, fusion);
            let x = Tensor::ones([2, 5, 4, 7], (Kind::Float, Device::Cpu)); // (T, B, sender, in)
            let out = comm.forward(&x);
            assert_eq!(out.heads.size(), [2, 5, 4, 4, comm.cfg.heads as i64, 3], "{method:?}");
            let sent = comm.sent(&out);
            assert_eq!(sent.size(), [2, 5, 4, 4, width], "{method:?} {fusion:?}");
            let a = comm.fusion_matrix().map(|a| a.size());
            let expected = match (method, fusion) {
                (Scratch | Imitation, _) | (_, Hidden) => None,
                (_, Learned) => Some(vec![3, 12]),
                _ => Some(vec![3, 9]),
            };
            assert_eq!(a, expected, "{method:?} {fusion:?}");
        }
    }

    #[test]
    fn the_actor_loss_reaches_a_and_the_extra_head_but_not_the_imitation_heads() {
        let (vs, comm) = build(CommMethod::Mhci, Fusion::Learned);
        let x = Tensor::ones([6, 4, 7], (Kind::Float, Device::Cpu));
        comm.sent(&comm.forward(&x)).sum(Kind::Float).backward();
        for (name, v) in vs.variables() {
            let reached = v.grad().defined() && v.grad().abs().sum(Kind::Float).double_value(&[]) > 0.0;
            let expected = name.starts_with("fusion") || name.starts_with("extra");
            assert_eq!(reached, expected, "{name}");
        }
    }

    #[test]
    fn the_imitation_loss_weights_each_heads_error_by_its_probability() {
        // One sender, two receivers (p = 1), two heads: C_1 = (1, 0), C_2 = (3, 2) against the
        // dataset's m = (0, 0): errors (1 + 0) / 2 = 0.5 and (9 + 4) / 2 = 6.5.
        // prob = (0.25, 0.75): 0.25 * 0.5 + 0.75 * 6.5 = 5.
        let heads = Tensor::from_slice(&[1f32, 3., 0., 2.]).view([1, 2, 2, 1]); // (sender, n, k, p)
        let m = Tensor::zeros([1, 2, 1], (Kind::Float, Device::Cpu));
        let errors = Comm::errors_of(&heads, &m);
        assert_eq!(Vec::<f32>::try_from(errors.flatten(0, -1)).unwrap(), [0.5, 6.5]);
        let prob = Tensor::from_slice(&[0.25f32, 0.75]).view([1, 2]);
        let valid = Tensor::ones([1], (Kind::Float, Device::Cpu));
        assert_eq!(Comm::imitation_loss(&prob, &errors, &valid).double_value(&[]), 5.0);
        // A second message that the dataset does not hold changes nothing.
        let prob2 = Tensor::cat(&[&prob, &prob], 0);
        let errors2 = Tensor::cat(&[&errors, &(&errors * 100.0)], 0);
        let valid2 = Tensor::from_slice(&[1f32, 0.]);
        assert_eq!(Comm::imitation_loss(&prob2, &errors2, &valid2).double_value(&[]), 5.0);
        // Two held messages: the mean, (5 + 2 * 5) / 2.
        let prob3 = Tensor::cat(&[&prob, &prob], 0);
        let errors3 = Tensor::cat(&[&errors, &(&errors * 2.0)], 0);
        let valid3 = Tensor::ones([2], (Kind::Float, Device::Cpu));
        assert_eq!(Comm::imitation_loss(&prob3, &errors3, &valid3).double_value(&[]), 7.5);
    }

    #[test]
    fn the_classifier_gives_a_distribution_per_message_and_closest_a_one_hot() {
        let (_, comm) = build(CommMethod::Mhci, Fusion::Learned);
        let x = Tensor::ones([5, 4, 7], (Kind::Float, Device::Cpu));
        let m = Tensor::ones([5, 4, 4, 3], (Kind::Float, Device::Cpu));
        let out = comm.forward(&x);
        let e = Comm::errors_of(&out.heads, &m);
        let w = comm.head_weights(&x, &m, &e);
        assert_eq!(w.size(), [5, 4, 3]);
        let sums = w.sum_dim_intlist(-1, false, Kind::Float);
        assert!(sums.allclose(&Tensor::ones_like(&sums), 1e-6, 1e-6, false));

        let (_, closest) = build(CommMethod::Closest, Fusion::Learned);
        let out = closest.forward(&x);
        let e = Comm::errors_of(&out.heads, &m);
        let w = closest.head_weights(&x, &m, &e);
        assert!(w.argmax(-1, false).equal(&e.argmin(-1, false)));
        assert_eq!(w.sum(Kind::Float).double_value(&[]), (5 * 4) as f64);
    }

    #[test]
    fn pca_fusion_keeps_the_directions_of_largest_variance() {
        let (_, mut comm) = build(CommMethod::Mhci, Fusion::Pca);
        // Nine features; orthogonal, zero-mean variation only along features 4, 0 and 7, of
        // decreasing size (Walsh patterns: signs alternating every 1, 2 and 4 rows).
        let rows: Vec<f32> = (0..512)
            .flat_map(|r: i32| {
                let mut row = [0f32; 9];
                row[4] = 10.0 * (-1f32).powi(r);
                row[0] = 5.0 * (-1f32).powi(r / 2);
                row[7] = (-1f32).powi(r / 4);
                row
            })
            .collect();
        let x = Tensor::from_slice(&rows).view([512, 9]);
        comm.update_pca(&x);
        let a = comm.fusion_matrix().unwrap();
        let expected = Tensor::zeros([3, 9], (Kind::Float, Device::Cpu));
        for (row, col) in [(0, 4), (1, 0), (2, 7)] {
            let _ = expected.get(row).get(col).fill_(1.0);
        }
        assert!(a.allclose(&expected, 1e-3, 1e-3, false), "{a}");
    }
}
