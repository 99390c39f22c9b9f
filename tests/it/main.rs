//! Multi-process tests of the whole pipeline, through the `offcomm` binary.
//!
//! Every test runs in its own temporary run folder (so its own transport namespace), is bounded
//! by a timeout, and checks that no process of the run is left behind.

mod collect;
mod configs;
mod dataset;
mod support;
mod sweep;
mod train;
