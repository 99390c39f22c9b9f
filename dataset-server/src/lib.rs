//! The dataset server: a durable multi-source episode store (`store`), the server process that
//! ingests episodes into it and serves mixed-source batches (`server`, `batches`), the learner's
//! prefetching batch client (`batches::BatchClient`), and the dataset tools (`tools`: info,
//! verify, mix, mask, export).

pub mod batches;
pub mod export;
pub mod server;
pub mod store;
pub mod tools;
