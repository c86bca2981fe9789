//! The runtime both processes of a fleet share: the agent's command line ([`agent_command`]), the iceoryx2 configuration, services and ports
//! ([`transport`]), the fleet clock ([`schedule`]), the process's clock, signals and real-time
//! settings ([`rt`]), the loop's timing histograms and interval logs ([`timing`]), the counts
//! of the emulated network an agent leaves behind ([`link_counts`]), and a probe of the host's
//! own wake-up lateness beside a fleet ([`probe`]), an allocator that counts for the zero-allocation tests ([`counting_alloc`]), what /proc says of a process ([`procfs`]), and where in the period the host pauses
//! the fleet's cores, to start the fleet's clock clear of it ([`host_pauses`]).
//!
//! The agent and the coordinator binaries both build on this crate and never on each other.

pub mod agent_command;
pub mod counting_alloc;
pub mod host_pauses;
pub mod link_counts;
pub mod probe;
pub mod procfs;
pub mod rt;
pub mod schedule;
pub mod timing;
pub mod transport;
pub mod transport_log;
