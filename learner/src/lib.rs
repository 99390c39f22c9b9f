//! The learner: MHCI heads, fusion and ICQ with tch (libtorch).
//!
//! Only this crate links libtorch. Following `shared/design/algorithms.md`:
//!
//! - networks, one file each: [`agent`] (the recurrent policy), [`critic`] (ICQ's per-agent
//!   critic), [`mixer`] (the linear state-conditioned mixer), [`comm`] (MHCI's heads,
//!   classifier and fusion, and the baselines');
//! - [`losses`]: TD(lambda), the softmax over the batch, the policy with its epsilon floor;
//! - [`trainer`]: one [`Trainer`] step trains the communication, the policy and the critic;
//! - [`policy`]: the [`Policy`] runner actors use, pure inference;
//! - [`run`]: the learner process (batches, weights, scores, CSVs, checkpoints, resume) and
//!   [`curve`], its `curve.png`;
//! - [`config`]: [`LearnerConfig`], the `[learner]` section (defined in `offcomm-settings`).
//!
//! Every process calls [`init_torch`] (the trainer and the policy runner do) before tensor work.

pub mod agent;
pub mod comm;
/// The `[learner]` section, defined with the rest of the config in `offcomm-settings`.
pub mod config {
    pub use offcomm_settings::learner::*;
}
pub mod critic;
pub mod curve;
pub mod game;
mod inputs;
mod layers;
pub mod losses;
pub mod mixer;
mod optim;
pub mod policy;
pub mod run;
pub mod synthetic;
pub mod trainer;

use std::path::{Path, PathBuf};

use tch::Device;

pub use config::{CommMethod, Fusion, LearnerConfig};
pub use policy::Policy;
pub use trainer::{ActorWeights, HeadCounts, SourceWeights, StepStats, Trainer};

/// What can go wrong in the learner; messages name the key, field or file.
#[derive(Debug, thiserror::Error)]
pub enum LearnerError {
    #[error("learner.{key}: {why}")]
    Config { key: String, why: String },
    #[error("bad batch: {0}")]
    Batch(String),
    #[error("{0}")]
    Weights(String),
    #[error("checkpoint: {0}")]
    Checkpoint(String),
    /// The io error is the source, not part of the message, so a printed chain names it once.
    #[error("{op} {path}")]
    Io {
        op: &'static str,
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// The libtorch error is part of the message and not a source, so a printed chain names it
    /// once; the same holds for the dataset server's wrapped errors.
    #[error("libtorch: {0}")]
    Torch(tch::TchError),
}

impl From<tch::TchError> for LearnerError {
    fn from(e: tch::TchError) -> Self {
        LearnerError::Torch(e)
    }
}

/// `LearnerError::Io` for `op` on `path`, as `map_err`'s argument.
pub(crate) fn io_err<'a>(
    op: &'static str,
    path: &'a Path,
) -> impl FnOnce(std::io::Error) -> LearnerError + 'a {
    move |source| LearnerError::Io { op, path: path.to_path_buf(), source }
}

impl From<config::LearnerKeyError> for LearnerError {
    fn from(e: config::LearnerKeyError) -> Self {
        LearnerError::Config { key: e.key, why: e.why }
    }
}

/// Sets libtorch's thread count (one per process unless configured, so actors and learner
/// never oversubscribe the cores) and resolves `device` (`"cpu"`, `"cuda"`, `"cuda:N"`).
/// Call before any tensor work.
pub fn init_torch(threads: usize, device: &str) -> Result<Device, LearnerError> {
    let bad = |why: String| Err(LearnerError::Config { key: "device".into(), why });
    if threads == 0 {
        return Err(LearnerError::Config { key: "threads".into(), why: "must be at least 1".into() });
    }
    if tch::get_num_threads() != threads as i32 {
        tch::set_num_threads(threads as i32);
    }
    match device {
        "cpu" => Ok(Device::Cpu),
        "cuda" | "cuda:0" if tch::Cuda::is_available() => Ok(Device::Cuda(0)),
        d if d.starts_with("cuda") => {
            let Ok(index) = d.strip_prefix("cuda:").unwrap_or("0").parse::<usize>() else {
                return bad(format!("`{d}`: expected cpu, cuda or cuda:N"));
            };
            if index >= tch::Cuda::device_count() as usize {
                return bad(format!(
                    "`{d}`: libtorch sees {} CUDA device(s); use device = \"cpu\"",
                    tch::Cuda::device_count()
                ));
            }
            Ok(Device::Cuda(index))
        }
        d => bad(format!("`{d}`: expected cpu, cuda or cuda:N")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_thread_on_cpu_computes() {
        let device = init_torch(1, "cpu").unwrap();
        assert_eq!(tch::get_num_threads(), 1);
        let x = tch::Tensor::from_slice(&[1.0f32, 2.0, 3.0]).to_device(device);
        assert_eq!((&x * &x).sum(tch::Kind::Float).double_value(&[]), 14.0);
    }

    #[test]
    fn a_libtorch_error_is_printed_once_in_a_chain() {
        let inner = tch::TchError::Kind("no such kind".into());
        let chain = format!("{:#}", anyhow::Error::from(LearnerError::from(inner)));
        assert_eq!(chain.matches("no such kind").count(), 1, "{chain}");
        assert!(chain.starts_with("libtorch: "), "{chain}");
    }

    #[test]
    fn bad_devices_are_refused_with_the_key() {
        assert!(init_torch(0, "cpu").unwrap_err().to_string().contains("learner.threads"));
        assert!(init_torch(1, "tpu").unwrap_err().to_string().contains("expected cpu"));
    }
}
