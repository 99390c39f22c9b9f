//! The dataset server: a durable multi-source episode store (`store`), the server process that
//! ingests episodes into it (`server`), and the dataset tools (`tools`).

pub mod server;
pub mod store;
pub mod tools;
