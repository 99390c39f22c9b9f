//! Feature tests of offcomm-envs; one binary, one module per feature area.

mod config;
mod episode;
mod game;
mod room;
mod smac;
mod sources;

use offcomm_envs::{Room, RoomConfig};

/// A Room with the given agents, width and height, other keys at their defaults.
fn room(agents: u32, width: u32, height: u32) -> Room {
    Room::new(&RoomConfig { agents, width: Some(width), height, ..RoomConfig::default() }).unwrap()
}
