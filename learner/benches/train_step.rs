//! Training steps per second of MHCI + ICQ on Room-shaped batches (8 agents, T = 20, obs 21,
//! state 32, 5 actions, comm_dim 3), at batch 16 and 32, one libtorch thread; and at batch 16
//! with the critic stepped once per time step (`critic_updates = "time_step"`, 20 critic steps
//! per training step).
//!
//! `cargo bench -p offcomm-learner --bench train_step` (after `source scripts/lib.sh &&
//! ensure_all`). `OFFCOMM_BENCH_SECONDS` sets the measured time per case (default 10),
//! `OFFCOMM_BENCH_DEVICE` the device (default cpu). Compare with
//! `bench/mhci_icq_reference.py`, the same networks and losses in PyTorch from Python.

use std::time::Instant;

use offcomm_learner::config::CriticUpdates;
use offcomm_learner::{synthetic, LearnerConfig, Trainer};

fn main() -> anyhow::Result<()> {
    let seconds: f64 =
        std::env::var("OFFCOMM_BENCH_SECONDS").ok().and_then(|s| s.parse().ok()).unwrap_or(10.0);
    let device = std::env::var("OFFCOMM_BENCH_DEVICE").unwrap_or_else(|_| "cpu".into());
    let spec = synthetic::room_spec();
    println!("MHCI + ICQ training step, Room shape (n 8, T 20, obs 21, state 32, 5 actions, comm 3), device {device}");
    for (batch_size, critic_updates) in
        [(16usize, CriticUpdates::Batch), (32, CriticUpdates::Batch), (16, CriticUpdates::TimeStep)]
    {
        let cfg = LearnerConfig { batch_size, critic_updates, device: device.clone(), ..Default::default() };
        let mut trainer = Trainer::new(&spec, &cfg, 0)?;
        assert_eq!(tch::get_num_threads(), 1);
        let batches: Vec<_> = (0..4).map(|i| synthetic::batch(&spec, &vec![20; batch_size], i)).collect();
        for b in batches.iter().take(3) {
            trainer.step(b)?;
        }
        // Per-step times: the median and the best resist other processes on the machine.
        let (start, mut times) = (Instant::now(), Vec::new());
        while start.elapsed().as_secs_f64() < seconds {
            let t0 = Instant::now();
            trainer.step(&batches[times.len() % batches.len()])?;
            times.push(t0.elapsed().as_secs_f64());
        }
        let mean = times.iter().sum::<f64>() / times.len() as f64;
        times.sort_by(f64::total_cmp);
        let (median, best) = (times[times.len() / 2], times[0]);
        println!(
            "batch {batch_size:>2}, critic per {:<9}: {:.1} steps/s mean, {:.1} median, {:.1} best ({:.2} ms/step median, {} steps)",
            if critic_updates == CriticUpdates::Batch { "batch" } else { "time step" },
            1.0 / mean,
            1.0 / median,
            1.0 / best,
            1e3 * median,
            times.len()
        );
    }
    Ok(())
}
