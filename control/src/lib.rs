//! The paper's control, as a library: the quadrotor (eq. 1-3), its feedback linearization
//! (eq. 7-15), the distributed consensus-tracking law with a cooperative leader (eq. 20-22),
//! its design by pole placement and Proposition 1 (eq. 18-28), the interaction graph, the
//! reference signals and the one-tick step of an agent. No processes, no files, no IPC: the
//! simulator and the agent process both build on it.
//!
//! Where each equation lives: [`plant::state_rate`] (eq. 1-3),
//! [`linearization::feedback_linearize`] (eq. 7-11), [`channel::ConsensusLaw::input`] and
//! [`channel::ConsensusLaw::integral_rate`] (eq. 20, 21), [`design::cooperative_leader_matrix`]
//! (eq. 18-19), [`design::mode_matrix`] (eq. 27), [`design::analyse`] (eq. 24),
//! [`design::place_poles`] (eq. 28); [`vehicle::step_agent`] steps one agent by one tick under
//! any [`law::TrackingLaw`] (the paper's is [`law::PaperLaw`]).
//! [`network`] emulates the delays and losses the paper leaves to future work (section 6);
//! [`position`] is formation flight's outer loop (x and y through the attitude).
//!
//! # Example: the paper's Case 2 with a cooperative leader
//!
//! Design the gains from the paper's poles on H_(b), check them with Proposition 1, and fly five
//! quadrotors on a path for 20 s at 1 kHz, every agent stepping from the states of the same tick:
//!
//! ```
//! use control::design::{analyse, place_poles, ChannelModel};
//! use control::plant::{PlantState, VehicleParams};
//! use control::topology::{Preset, Topology};
//! use control::vehicle::{step_agent, AgentConfig, AgentState, Term, TickInput};
//! use control::channel::ConsensusGains;
//! use nalgebra::{Complex, RowVector2};
//!
//! let topology = Topology::from_preset(Preset::Path, 5, true); // H_(b)
//! let model = ChannelModel::double_integrator();
//! let min_re = analyse(&topology, &model, &nalgebra::RowDVector::from_row_slice(&[2.0, 2.0]), 0.01)?
//!     .min_re_eigenvalue;
//! let poles = [Complex::new(-0.0785, 0.3938), Complex::new(-0.0785, -0.3938), Complex::new(-0.005, 0.0)];
//! let (k, f) = place_poles(&model, min_re, &poles)?; // eq. 28: K = [2 2], F = 0.01
//! analyse(&topology, &model, &k, f)?; // Proposition 1: every closed-loop pole has Re < 0
//! let gains = ConsensusGains { k: RowVector2::new(k[0], k[1]), f, g: k[0] };
//!
//! let dt_s = 0.001;
//! let configs: Vec<_> = (0..5)
//!     .map(|_| AgentConfig::consensus(VehicleParams::default(), gains, dt_s))
//!     .collect();
//! let mut states: Vec<AgentState> = (0..5)
//!     .map(|i| AgentState::at(PlantState::new([i as f64, 0.0, 0.0], [0.0; 3], [0.0; 3], [0.0; 3])))
//!     .collect();
//! for tick in 0..20_000 {
//!     let reference = [0.5 * tick as f64 * dt_s, 0.0, 0.0, 0.0, 0.0, 0.0]; // r_z = 0.5 t
//!     let before = states.clone();
//!     for (i, state) in states.iter_mut().enumerate() {
//!         let neighbours = topology.hears(i).iter().map(|&j| Term::now(&before[j].plant));
//!         let leader_reference = (i == topology.leader()).then_some(&reference);
//!         step_agent(&configs[i], state, neighbours, TickInput::new(leader_reference, false));
//!     }
//! }
//! let altitudes: Vec<f64> = states.iter().map(|s| s.plant.position_m()[2]).collect();
//! assert!(altitudes.iter().all(|z| (z - altitudes[0]).abs() < 1.0), "{altitudes:?}");
//! assert!(altitudes[0] > 5.0); // climbing after r_z
//! # Ok::<(), control::design::DesignError>(())
//! ```

pub mod channel;
pub mod delay_margin;
pub mod design;
pub mod law;
pub mod linearization;
pub mod network;
pub mod plant;
pub mod position;
pub mod reference;
pub mod topology;
pub mod vehicle;
