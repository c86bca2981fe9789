//! One quadrotor agent in its own process: its command line ([`cli`]), the process
//! ([`process`]) and its loop ([`agent_loop`]), which steps the paper's control (the `control` crate) from its neighbours'
//! states received over iceoryx2 (the `runtime` crate).

pub mod agent_loop;
pub mod cli;
pub mod process;
