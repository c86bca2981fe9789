//! The tests that fly fleets, in one binary so that they share the machine by what each flight
//! needs of it ([`common::Flight`]) rather than one test binary after another: a flight whose
//! result hangs on its timing flies alone, the others side by side.
//!
//! `cargo test --test fleets cross_host::` runs one module; `.cargo/config.toml` gives the
//! suite enough test threads that a flight waiting for its turn does not hold up the others.

#[path = "../common/mod.rs"]
mod common;

mod cross_host;
mod faults;
mod formation;
mod live;
mod lockstep;
mod mcap;
mod realtime;
mod soak;
