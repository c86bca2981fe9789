//! One quadrotor agent in its own process: its command line ([`cli`]) and its loop
//! ([`process`]), which steps the paper's control (the `control` crate) from its neighbours'
//! states received over iceoryx2 (the `runtime` crate).

pub mod cli;
pub mod process;
