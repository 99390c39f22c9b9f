//! Integration tests of both transports. Every test runs once per kind (`both!`), in its own
//! namespace, over a pair of `Transport`s that reach each other the way two processes
//! (iceoryx2) or two machines (zenoh over tcp/127.0.0.1) would.

mod process;
mod pubsub;
mod reqrep;
mod support;
