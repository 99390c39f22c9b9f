//! What iceoryx2 holds of nodes on this machine, and what it costs a new process: counts the
//! nodes iceoryx2 lists (alive, dead, ...) and the node directories it does not, then times
//! making a node (iceoryx2 cleans up every dead node it can each time) five times. With
//! `--cleanup`, runs `Transport::cleanup_dead` first, as the launcher does at start.
//!
//! `cargo run --release -p offcomm-transport --example iox_nodes [-- --cleanup]`

use std::collections::BTreeMap;
use std::time::Instant;

use iceoryx2::node::{NodeState, NodeView};
use iceoryx2::prelude::*;
use offcomm_transport::{Transport, TransportConfig};

fn census() -> Result<(), Box<dyn std::error::Error>> {
    let config = Config::global_config();
    let mut listed = BTreeMap::new();
    let mut ids = Vec::new();
    Node::<ipc::Service>::list(config, |state| {
        let (what, id) = match &state {
            NodeState::Alive(v) => ("alive", v.id().value()),
            NodeState::Dead(v) => ("dead", v.id().value()),
            NodeState::Inaccessible(id) => ("inaccessible", id.value()),
            NodeState::Undefined(id) => ("undefined", id.value()),
        };
        *listed.entry(what).or_insert(0usize) += 1;
        ids.push(id.to_string());
        CallbackProgression::Continue
    })?;
    let dir = config.global.node_dir().to_string();
    let unlisted = match std::fs::read_dir(&dir) {
        Ok(entries) => entries
            .filter_map(|e| e.ok())
            .filter(|e| e.path().is_dir() && !ids.contains(&e.file_name().to_string_lossy().into_owned()))
            .count(),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => 0,
        Err(e) => return Err(format!("listing {dir}: {e}").into()),
    };
    println!("nodes listed by iceoryx2: {listed:?}; node directories it does not list: {unlisted}");
    Ok(())
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    set_log_level_from_env_or(LogLevel::Error);
    census()?;
    if std::env::args().any(|a| a == "--cleanup") {
        let started = Instant::now();
        let removed = Transport::new(TransportConfig::default()).cleanup_dead()?;
        println!("cleanup_dead removed {removed} in {:.1} ms", started.elapsed().as_secs_f64() * 1e3);
        census()?;
    }
    let mut ms = Vec::new();
    for _ in 0..5 {
        let started = Instant::now();
        let node = NodeBuilder::new().create::<ipc::Service>()?;
        ms.push(format!("{:.1}", started.elapsed().as_secs_f64() * 1e3));
        drop(node);
    }
    println!("making a node took {} ms", ms.join(", "));
    Ok(())
}
