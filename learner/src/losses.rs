//! ICQ's pieces that are not networks (public ICQ code, algorithms.md "ICQ"): the TD(lambda)
//! target, the softmax over the batch, and the policy with its epsilon floor.
//!
//! The softmax over the batch runs over the episodes that hold a real step at that time (and
//! agent); padded steps take no share, and the weights are scaled by the number of episodes that
//! do, which is B wherever no episode has ended: the public code's `B * softmax`, without
//! padding diluting it.

use tch::{Kind, Tensor};

/// PyMARL's `build_td_lambda_targets` for one episode: rewards, terminated and mask have T
/// entries, `target_q` T + 1 (the value of each step's state, the last one the state after the
/// final transition). Returns the T lambda-returns:
/// `ret_T = q_T (1 - sum terminated)`,
/// `ret_t = lambda gamma ret_{t+1} + mask_t (r_t + (1 - lambda) gamma q_{t+1} (1 - terminated_t))`.
pub fn td_lambda(
    rewards: &[f32],
    terminated: &[f32],
    mask: &[f32],
    target_q: &[f32],
    gamma: f64,
    lambda: f64,
) -> Vec<f32> {
    let t = rewards.len();
    assert!(terminated.len() == t && mask.len() == t && target_q.len() == t + 1);
    let (g, l) = (gamma as f32, lambda as f32);
    let ended: f32 = terminated.iter().sum();
    let mut ret = vec![0f32; t + 1];
    ret[t] = target_q[t] * (1.0 - ended);
    for i in (0..t).rev() {
        ret[i] = l * g * ret[i + 1]
            + mask[i] * (rewards[i] + (1.0 - l) * g * target_q[i + 1] * (1.0 - terminated[i]));
    }
    ret.truncate(t);
    ret
}

/// `count * softmax(x)` along `dim` over the entries where `mask` is 1, `count` being how many
/// there are in that slice; 0 where `mask` is 0. A slice with no entry is all 0.
pub fn softmax_over_batch(x: &Tensor, mask: &Tensor, dim: i64) -> Tensor {
    let held = mask.gt(0.5);
    let w = x.masked_fill(&held.logical_not(), f64::NEG_INFINITY).softmax(dim, Kind::Float);
    let w = w.masked_fill(&held.logical_not(), 0.0);
    w * mask.sum_dim_intlist(dim, true, Kind::Float)
}

/// The policy from logits (.., A) and availability (.., A, 1 = available): softmax over the
/// available actions, mixed with `epsilon / available` (PyMARL's floor), 0 on unavailable ones.
pub fn policy(logits: &Tensor, avail: &Tensor, epsilon: f64) -> Tensor {
    let off = avail.lt(0.5);
    let pi = logits.masked_fill(&off, -1e10).softmax(-1, Kind::Float);
    if epsilon == 0.0 {
        return pi;
    }
    let count = avail.sum_dim_intlist(-1, true, Kind::Float).clamp_min(1.0);
    let pi = pi * (1.0 - epsilon) + epsilon / count;
    pi.masked_fill(&off, 0.0)
}

/// `log pi(a)` of the taken actions (.., ) from the policy (.., A), 0 where `mask` is 0 (so a
/// padded step's value never matters, not even as a NaN).
pub fn log_taken(pi: &Tensor, actions: &Tensor, mask: &Tensor) -> Tensor {
    let taken = pi.gather(-1, &actions.unsqueeze(-1), false).squeeze_dim(-1);
    let taken = taken.where_self(&mask.gt(0.5), &Tensor::ones_like(&taken));
    taken.log() * mask
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    fn close(a: &[f32], b: &[f32]) {
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(b) {
            assert!((x - y).abs() < 1e-5, "{a:?} vs {b:?}");
        }
    }

    fn values(t: &Tensor) -> Vec<f32> {
        Vec::<f32>::try_from(t.flatten(0, -1)).unwrap()
    }

    #[test]
    fn td_lambda_of_a_terminated_three_step_episode_by_hand() {
        // gamma 0.5, lambda 0.5, rewards 1, 2, 3, terminal at the third step,
        // state values q = (10, 20, 30, 40) (q_0 is never used, q_3 is cut by the terminal).
        // ret_3 = 40 * (1 - 1) = 0
        // ret_2 = 0.25 * 0  + (3 + 0.25 * 40 * 0)     = 3
        // ret_1 = 0.25 * 3  + (2 + 0.25 * 30)         = 0.75 + 9.5  = 10.25
        // ret_0 = 0.25 * 10.25 + (1 + 0.25 * 20)      = 2.5625 + 6  = 8.5625
        let ret = td_lambda(&[1., 2., 3.], &[0., 0., 1.], &[1., 1., 1.], &[10., 20., 30., 40.], 0.5, 0.5);
        close(&ret, &[8.5625, 10.25, 3.0]);
    }

    #[test]
    fn td_lambda_bootstraps_a_truncated_episode_and_ignores_padding() {
        // Truncated (never terminated): ret_3 = q_3 = 40.
        // ret_2 = 0.25 * 40 + (3 + 0.25 * 40) = 23
        // ret_1 = 0.25 * 23 + (2 + 0.25 * 30) = 15.25
        // ret_0 = 0.25 * 15.25 + (1 + 0.25 * 20) = 9.8125
        let ret = td_lambda(&[1., 2., 3.], &[0., 0., 0.], &[1., 1., 1.], &[10., 20., 30., 40.], 0.5, 0.5);
        close(&ret, &[9.8125, 15.25, 23.0]);
        // A one-step episode padded to three: whatever the padding holds, step 0's target is
        // r_0 = 1 (terminal) and the padded steps' targets are 0.
        for junk in [0.0, 7.0, -100.0] {
            let ret =
                td_lambda(&[1., junk, junk], &[1., 0., 0.], &[1., 0., 0.], &[10., 0., junk, junk], 0.5, 0.5);
            close(&ret, &[1.0, 0.0, 0.0]);
        }
    }

    #[test]
    fn softmax_over_the_batch_by_hand() {
        // Two columns (times) of three episodes; the second column holds two real steps.
        // Column 0: x = (0, ln 2, ln 3)/1 -> softmax (1/6, 2/6, 3/6), times 3 -> (0.5, 1, 1.5).
        // Column 1: x = (0, ln 3, padded) -> softmax (1/4, 3/4), times 2 -> (0.5, 1.5, 0).
        let (l2, l3) = (2f32.ln(), 3f32.ln());
        let x = Tensor::from_slice(&[0f32, 0., l2, l3, l3, 99.]).view([3, 2]);
        let mask = Tensor::from_slice(&[1f32, 1., 1., 1., 1., 0.]).view([3, 2]);
        let w = softmax_over_batch(&x, &mask, 0);
        close(&values(&w), &[0.5, 0.5, 1.0, 1.5, 1.5, 0.0]);
        // A column with no real step is zero, not NaN.
        let w = softmax_over_batch(&x, &Tensor::zeros([3, 2], (Kind::Float, Device::Cpu)), 0);
        close(&values(&w), &[0.0; 6]);
    }

    #[test]
    fn the_policy_has_its_floor_and_no_mass_on_unavailable_actions() {
        // Logits (0, 0, 5) with the third action unavailable: softmax (0.5, 0.5, 0); floor 0.1
        // over 2 available actions: 0.9 * 0.5 + 0.05 = 0.5 each.
        let logits = Tensor::from_slice(&[0f32, 0., 5.]).view([1, 3]);
        let avail = Tensor::from_slice(&[1f32, 1., 0.]).view([1, 3]);
        close(&values(&policy(&logits, &avail, 0.1)), &[0.5, 0.5, 0.0]);
        // Logits (ln 3, 0): softmax (0.75, 0.25); floor 0.2 -> (0.7, 0.3).
        let logits = Tensor::from_slice(&[3f32.ln(), 0.]).view([1, 2]);
        let avail = Tensor::ones([1, 2], (Kind::Float, Device::Cpu));
        let pi = policy(&logits, &avail, 0.2);
        close(&values(&pi), &[0.7, 0.3]);
        let actions = Tensor::from_slice(&[1i64, 0]);
        let mask = Tensor::from_slice(&[1f32, 0.]);
        let pi2 = Tensor::cat(&[&pi, &Tensor::zeros([1, 2], (Kind::Float, Device::Cpu))], 0);
        close(&values(&log_taken(&pi2, &actions, &mask)), &[0.3f32.ln(), 0.0]);
    }
}
