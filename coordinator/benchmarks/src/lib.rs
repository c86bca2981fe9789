//! Latency benchmarks: one message between two processes over each transport
//! ([`transport`]), and a real fleet at a given size and rate ([`fleet`]), with the machine
//! they ran on ([`machine`]).

pub mod disturbance;
pub mod fleet;
pub mod machine;
pub mod transport;
