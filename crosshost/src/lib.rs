//! A fleet across hosts, over Zenoh.
//!
//! Each host is its own iceoryx2 system (its own domain, see
//! `runtime::transport::DOMAIN_VARIABLE`). Within a host everything stays zero-copy shared
//! memory; between hosts two things cross, both over one Zenoh session per process:
//!
//! - the fleet's own services (`quadfleet/<fleet>/...`): the agents' states in one message per
//!   host and round ([`states`]), the rest through iceoryx2's link to other systems
//!   (`iceoryx2-link` driving the tunnel backend over the Zenoh carrier), both on the thread of
//!   [`link::FleetLink`];
//! - the host control words (launch agents, stop them, is the host there), as Zenoh queries
//!   and a liveliness token of the host process, see [`control`].
//!
//! Sessions never scout: every endpoint is given ([`session::Endpoints`]).
//!
//! Empty unless built with the feature `link` (Zenoh is a large build).
#![cfg(feature = "link")]

pub mod access;
pub mod control;
pub mod keys;
pub mod link;
pub mod send_times;
pub mod session;
pub mod states;

/// The Zenoh this crate is built on, for the benches that measure Zenoh itself beside the link.
pub use zenoh;
