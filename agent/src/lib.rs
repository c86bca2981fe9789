//! One quadrotor agent in its own process: its command line ([`cli`]), what it is told
//! ([`options`]), the process ([`process`]) and its loop ([`agent_loop`]), which steps the paper's control (the `control` crate) from its neighbours'
//! states received over iceoryx2 (the `runtime` crate).

pub mod agent_loop;
pub mod cli;
pub mod options;
pub mod process;

// The messages carry one value per channel of the control: the two counts are one contract.
const _: () = assert!(ipc_types::CHANNELS == control::vehicle::CHANNELS);
const _: () = assert!(ipc_types::PLANT_STATES == control::plant::PLANT_STATES);
