//! Topic names and options every process of a run agrees on.

use std::time::Duration;

use offcomm_transport::{Delivery, Subscriber, TopicOpts};
use offcomm_wire::{Control, Message};

pub const EPISODES: &str = "episodes";
pub const CONTROL: &str = "control";
pub const STATUS: &str = "status";
/// Request-reply: a learner's `BatchRequest`, answered with a `Batch` or a `BatchError`.
pub const BATCHES: &str = "batches";
/// The learner's policy weights (`Weights`), newest wins.
pub const WEIGHTS: &str = "weights";
/// Evaluation actors to the learner (`EvalResult`), queued.
pub const EVAL: &str = "eval";

/// Largest request and reply the batch service expects at first (iceoryx2 grows beyond it).
pub const BATCH_MAX_LEN: usize = 4 << 20;

pub fn acks(actor_id: u32) -> String {
    format!("acks/{actor_id}")
}

/// Episodes: queued, `in_flight` deep per actor.
pub fn episode_opts(in_flight: usize) -> TopicOpts {
    TopicOpts { delivery: Delivery::Queue { depth: in_flight }, initial_max_len: 64 << 10 }
}

/// Acks: queued, room for two windows.
pub fn ack_opts(in_flight: usize) -> TopicOpts {
    TopicOpts { delivery: Delivery::Queue { depth: 2 * in_flight }, initial_max_len: 512 }
}

/// Control: the newest command wins, late joiners see it.
pub fn control_opts() -> TopicOpts {
    TopicOpts { delivery: Delivery::Latest, initial_max_len: 256 }
}

/// Weights: the newest version wins; a late joiner gets it.
pub fn weights_opts() -> TopicOpts {
    TopicOpts { delivery: Delivery::Latest, initial_max_len: 1 << 20 }
}

/// Evaluation results: queued, a few per evaluation actor.
pub fn eval_opts() -> TopicOpts {
    TopicOpts { delivery: Delivery::Queue { depth: 64 }, initial_max_len: 1024 }
}

/// Drains the control topic without waiting; true if a `Stop` was among what arrived (or is
/// the latest value). Every process's loop asks this between units of work.
pub fn stop_requested(control: &mut dyn Subscriber) -> offcomm_transport::Result<bool> {
    let mut stop = false;
    while control.recv(Duration::ZERO, &mut |b| stop |= Control::decode(b) == Ok(Control::Stop))? {}
    Ok(stop)
}
