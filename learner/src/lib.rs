//! The learner: MHCI heads, fusion and ICQ with tch (libtorch).
//!
//! Only this crate links libtorch. The networks and losses are being built (see the issue
//! tracker); what is here is the per-process libtorch set-up every learner and policy runner
//! goes through.

use anyhow::{bail, Result};
use tch::Device;

/// Sets libtorch's thread count (one per process unless configured, so actors and learner
/// never oversubscribe the cores) and resolves `device` (`"cpu"`, `"cuda"`, `"cuda:N"`).
/// Call before any tensor work.
pub fn init_torch(threads: usize, device: &str) -> Result<Device> {
    if threads == 0 {
        bail!("learner.threads must be at least 1");
    }
    tch::set_num_threads(threads as i32);
    match device {
        "cpu" => Ok(Device::Cpu),
        "cuda" | "cuda:0" if tch::Cuda::is_available() => Ok(Device::Cuda(0)),
        d if d.starts_with("cuda") => {
            let index: usize = d
                .strip_prefix("cuda:")
                .unwrap_or("0")
                .parse()
                .map_err(|_| anyhow::anyhow!("device `{d}`: expected cpu, cuda or cuda:N"))?;
            if index >= tch::Cuda::device_count() as usize {
                bail!(
                    "device `{d}`: libtorch sees {} CUDA device(s); use device = \"cpu\"",
                    tch::Cuda::device_count()
                );
            }
            Ok(Device::Cuda(index))
        }
        d => bail!("device `{d}`: expected cpu, cuda or cuda:N"),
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
    fn bad_devices_are_refused_with_the_key() {
        assert!(init_torch(0, "cpu").unwrap_err().to_string().contains("learner.threads"));
        assert!(init_torch(1, "tpu").unwrap_err().to_string().contains("expected cpu"));
    }
}
