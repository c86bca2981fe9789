//! One quadrotor agent: its plant (eq. 1-3), feedback linearization (eq. 7-15), the
//! distributed tracking laws (eq. 20-21 and the Li et al. 2013 benchmark), their design
//! (eq. 18-28), scenario files, and the one-tick step both the simulator and the agent process
//! run.

pub mod channel;
pub mod cli;
pub mod design;
pub mod linearization;
pub mod metrics;
pub mod plant;
pub mod process;
pub mod reference;
pub mod rt;
pub mod scenario;
pub mod topology;
pub mod transport;
pub mod vehicle;
