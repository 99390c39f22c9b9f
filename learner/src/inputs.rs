//! A padded [`Batch`] as the learner's tensors: time-major (`(T, B, ..)`), so that one step of
//! the recurrence reads a contiguous slice, plus the masks and the row indices of real steps.

use offcomm_wire::{Batch, EnvSpec};
use tch::{Device, Kind, Tensor};

use crate::LearnerError;

/// Row-major (B, T, w) -> time-major (T, B, w).
fn time_major<X: Copy>(x: &[X], b: usize, t: usize, w: usize) -> Vec<X> {
    let mut out = Vec::with_capacity(x.len());
    for ti in 0..t {
        for bi in 0..b {
            out.extend_from_slice(&x[(bi * t + ti) * w..][..w]);
        }
    }
    out
}

#[derive(Debug)]
pub struct Inputs {
    pub b: i64,
    pub t: i64,
    /// (T + 1, B, n, obs_dim).
    pub obs: Tensor,
    /// (T + 1, B, state_dim).
    pub state: Tensor,
    /// (T, B, n, A), 1 = available.
    pub avail: Tensor,
    /// (T, B, n).
    pub actions: Tensor,
    /// (T, B, n, A): the previous step's action one-hot, zeros at t = 0.
    pub last_actions: Tensor,
    /// (T, B, n_sender, n_receiver, p): the dataset's messages.
    pub messages: Tensor,
    /// (T, B, n_sender): 1 where the dataset holds the sender's message (its n p-vectors).
    pub held: Tensor,
    /// (T, B): PyMARL's mask, `filled` and not after a terminal step (and 0 on the episodes
    /// `Inputs::rl_episodes` leaves out). `held` does not depend on that choice.
    pub mask: Tensor,
    /// (T, B, n): the mask per agent.
    pub agent_mask: Tensor,
    /// Indices into the (T + 1) B rows of the real steps (t < T, mask 1), time-major.
    pub rows: Tensor,
    /// The same steps as `rows`, as (t, b).
    pub row_steps: Vec<(usize, usize)>,
    /// Host copies, time-major (T, B): reward, terminated, mask.
    pub reward: Vec<f32>,
    pub terminated: Vec<f32>,
    pub mask_host: Vec<f32>,
    /// (B): index into `sources` of each episode.
    pub source: Vec<u16>,
}

impl Inputs {
    pub fn new(
        batch: &Batch,
        spec: &EnvSpec,
        skip_zero: bool,
        device: Device,
    ) -> Result<Inputs, LearnerError> {
        Self::build(batch, spec, skip_zero, None, device)
    }

    /// As [`Inputs::new`], with the episodes where `rl[e]` is false taken out of the masks and
    /// the rows (so out of the critic's and the actor's losses) and left in `held` (so in the
    /// imitation loss): `learner.rl_sources`. `rl` has one entry per episode.
    pub fn rl_episodes(
        batch: &Batch,
        spec: &EnvSpec,
        skip_zero: bool,
        rl: &[bool],
        device: Device,
    ) -> Result<Inputs, LearnerError> {
        Self::build(batch, spec, skip_zero, Some(rl), device)
    }

    fn build(
        batch: &Batch,
        spec: &EnvSpec,
        skip_zero: bool,
        rl: Option<&[bool]>,
        device: Device,
    ) -> Result<Inputs, LearnerError> {
        let s = &batch.spec;
        if (s.n_agents, s.obs_dim, s.state_dim, s.n_actions, s.comm_dim)
            != (spec.n_agents, spec.obs_dim, spec.state_dim, spec.n_actions, spec.comm_dim)
        {
            return Err(LearnerError::Batch(format!("batch of spec {s:?}, the learner's is {spec:?}")));
        }
        let (b, t) = (batch.batch_size as usize, batch.max_steps as usize);
        let n = s.n_agents as usize;
        let (o, st, a, p) =
            (s.obs_dim as usize, s.state_dim as usize, s.n_actions as usize, s.comm_dim as usize);
        let check = |field: &str, got: usize, want: usize| {
            if got == want {
                Ok(())
            } else {
                Err(LearnerError::Batch(format!(
                    "{field} holds {got} values, (B, T) = ({b}, {t}) needs {want}"
                )))
            }
        };
        check("obs", batch.obs.len(), b * (t + 1) * n * o)?;
        check("state", batch.state.len(), b * (t + 1) * st)?;
        check("avail", batch.avail.len(), b * (t + 1) * n * a)?;
        check("actions", batch.actions.len(), b * t * n)?;
        check("messages", batch.messages.len(), b * t * n * n * p)?;
        for (f, x) in [
            ("reward", batch.reward.len()),
            ("terminated", batch.terminated.len()),
            ("filled", batch.filled.len()),
        ] {
            check(f, x, b * t)?;
        }
        check("source", batch.source.len(), b)?;
        if let Some(rl) = rl {
            check("the episode selection", rl.len(), b)?;
        }
        if b == 0 || t == 0 {
            return Err(LearnerError::Batch("an empty batch".into()));
        }
        let (bi, ti, ni) = (b as i64, t as i64, n as i64);
        let f32t = |v: Vec<f32>, shape: &[i64]| Tensor::from_slice(&v).view(shape).to_device(device);

        let obs = f32t(time_major(&batch.obs, b, t + 1, n * o), &[ti + 1, bi, ni, o as i64]);
        let state = f32t(time_major(&batch.state, b, t + 1, st), &[ti + 1, bi, st as i64]);
        let avail: Vec<f32> =
            time_major(&batch.avail, b, t + 1, n * a)[..t * b * n * a].iter().map(|&x| x as f32).collect();
        let avail = f32t(avail, &[ti, bi, ni, a as i64]);
        let act: Vec<i64> = time_major(&batch.actions, b, t, n).iter().map(|&x| x as i64).collect();
        let actions = Tensor::from_slice(&act).view([ti, bi, ni]).to_device(device);
        let onehot = actions.one_hot(a as i64).to_kind(Kind::Float);
        let last_actions =
            Tensor::cat(&[&onehot.zeros_like().narrow(0, 0, 1), &onehot.narrow(0, 0, ti - 1)], 0);
        let msgs = time_major(&batch.messages, b, t, n * n * p);

        let filled: Vec<f32> = time_major(&batch.filled, b, t, 1).iter().map(|&x| x as f32).collect();
        let terminated: Vec<f32> = time_major(&batch.terminated, b, t, 1).iter().map(|&x| x as f32).collect();
        let reward = time_major(&batch.reward, b, t, 1);
        // mask[t] = filled[t] * (1 - terminated[t - 1]), as the public code.
        let mut mask = filled.clone();
        for tt in 1..t {
            for e in 0..b {
                mask[tt * b + e] *= 1.0 - terminated[(tt - 1) * b + e];
            }
        }
        let mut held = Vec::with_capacity(t * b * n);
        for (step, m) in msgs.chunks(n * n * p).enumerate() {
            for msg in m.chunks(n * p) {
                let nonzero = msg.iter().any(|&x| x != 0.0);
                held.push(if skip_zero && !nonzero { 0.0 } else { mask[step] });
            }
        }
        if let Some(rl) = rl {
            // Time-major: entry i belongs to episode i % B.
            for (i, m) in mask.iter_mut().enumerate() {
                if !rl[i % b] {
                    *m = 0.0;
                }
            }
        }
        let row_steps: Vec<(usize, usize)> = (0..t)
            .flat_map(|tt| (0..b).map(move |e| (tt, e)))
            .filter(|&(tt, e)| mask[tt * b + e] > 0.5)
            .collect();
        let rows: Vec<i64> = row_steps.iter().map(|&(tt, e)| (tt * b + e) as i64).collect();
        let mask_t = f32t(mask.clone(), &[ti, bi]);
        Ok(Inputs {
            b: bi,
            t: ti,
            obs,
            state,
            avail,
            actions,
            last_actions,
            messages: f32t(msgs, &[ti, bi, ni, ni, p as i64]),
            held: f32t(held, &[ti, bi, ni]),
            agent_mask: mask_t.unsqueeze(-1).expand([ti, bi, ni], false).contiguous(),
            mask: mask_t,
            rows: Tensor::from_slice(&rows).to_device(device),
            row_steps,
            reward,
            terminated,
            mask_host: mask,
            source: batch.source.clone(),
        })
    }

    /// Per-agent values of the real steps, (R, n) in the order of `rows`, on the (T, B, n) grid,
    /// 0 on every other step.
    pub fn grid(&self, x: &Tensor) -> Tensor {
        let (t, b, n) = (self.t, self.b, x.size()[1]);
        Tensor::zeros([t * b, n], (x.kind(), x.device())).index_copy(0, &self.rows, x).view([t, b, n])
    }

    /// The agents' id one-hots, (T, B, n, n).
    pub fn ids(&self, n: i64) -> Tensor {
        Tensor::eye(n, (Kind::Float, self.obs.device())).expand([self.t, self.b, n, n], false)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn time_major_transposes_the_leading_axes() {
        // B = 2, T = 3, w = 1: episode 0 is 0 1 2, episode 1 is 10 11 12.
        let x = [0, 1, 2, 10, 11, 12];
        assert_eq!(time_major(&x, 2, 3, 1), [0, 10, 1, 11, 2, 12]);
    }
}
