//! The command line: the subcommands ([`Command`]), each with its flags and its body in a file
//! of its own, over the shared flags of fleets ([`fleet_flags`]) and the shared output
//! ([`output`]).

pub mod bench;
pub mod completions;
pub mod design;
pub mod fleet_flags;
pub mod host;
pub mod keys;
pub mod live;
pub mod output;
pub mod progress;
pub mod replay;
pub mod run;
pub mod run_records;
pub mod simulate;
pub mod soak;
pub mod sweep;
pub mod tools;

use clap::{Parser, Subcommand};

use bench::{BenchArgs, BenchPeerArgs};
use completions::CompletionsArgs;
use design::DesignArgs;
use host::HostArgs;
use keys::KeysArgs;
use replay::ReplayArgs;
use run::RunArgs;
use run_records::{CompareArgs, PlotArgs, ReportArgs};
use simulate::SimulateArgs;
use soak::SoakArgs;
use sweep::SweepArgs;
use tools::{ListArgs, SpinArgs, StatusArgs, StopArgs};

/// Distributed consensus tracking of quadrotor fleets (Lazim et al., 2020).
#[derive(Parser)]
#[command(version, about, long_about = None)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Subcommand)]
pub enum Command {
    /// Print H = L + Q, its eigenvalues, the gains and every closed-loop pole (Proposition 1).
    ///
    /// Example: coordinator design scenarios/paper-case2-cooperative.toml --poles=-0.0785+0.3938i,-0.0785-0.3938i,-0.005
    Design(DesignArgs),
    /// Run the whole fleet in this process, deterministically, and write its records.
    ///
    /// Example: coordinator simulate scenarios/paper-case2-cooperative.toml --out runs/case2-cooperative
    Simulate(SimulateArgs),
    /// Step one scenario key over values, simulate each case, and tabulate and plot what the
    /// fleet did against the value (with design's prediction where it has one).
    ///
    /// Example: coordinator sweep scenarios/paper-case2-cooperative.toml --set network.delay_ms=0:25:250 --out runs/delay-sweep
    ///
    /// Writes DIR/case-NNN/ (each case's scenario and records), sweep.csv, sweep.json (one row
    /// per case: final and peak altitude spread, worst RMS tracking error, links lost, first
    /// loss) and sweep.png. Exit status: 0 when every case ran (a case whose state became
    /// non-finite is a row marked `diverged`), 2 for bad input, 130 after Ctrl-C.
    Sweep(SweepArgs),
    /// Answer a coordinator on another host: fly the agents a `run --hosts` places here
    /// (feature `cross-host`).
    ///
    /// Example: coordinator host --name b --listen quic/10.77.0.2:7447 --keys fleet-keys
    ///
    /// Runs until Ctrl-C or SIGTERM, one fleet at a time: for each it creates the fleet's
    /// services in this host's iceoryx2 domain (QUADFLEET_DOMAIN, default the machine's),
    /// opens iceoryx2's link to the other hosts over Zenoh, starts the agents it was given and,
    /// when the coordinator stops them, sends their timing files back.
    Host(HostArgs),
    /// Make a fleet's keys for `run --hosts` and `host`: its own CA, and a certificate and key
    /// for the coordinator and each host (feature `cross-host`).
    ///
    /// Example: coordinator keys fleet-keys --host b --host c
    ///
    /// Prints the hosts file that uses them and the command for each host. Private keys are
    /// written 0600; nothing already there is overwritten.
    Keys(KeysArgs),
    /// Run the fleet as one agent process per agent, over iceoryx2 shared memory.
    ///
    /// Example: coordinator run scenarios/paper-case2-cooperative.toml --out runs/rt --time-scale 2
    ///
    /// Exit status: 0 when the run completed with every agent flying, 1 when it completed but
    /// an agent failed on the way, 2 for bad input or a run that could not go on, 130 after
    /// Ctrl-C (what was recorded is kept).
    Run(RunArgs),
    /// Fly a fleet in real time for a long while, under load and faults if asked; print and
    /// record one line per interval; judge the run against thresholds at the end.
    ///
    /// Example: coordinator soak scenarios/paper-case2-cooperative.toml --duration 1h --cores 0,1 --out runs/soak
    ///
    /// Example: coordinator soak scenarios/paper-case2-cooperative.toml --duration 10m --cores 0,1 --load --inject kill-agent-every=30s --out runs/soak-faults
    ///
    /// Thresholds and the restart policy come from these flags, else from the scenario's [soak]
    /// table, else the defaults. Writes the run's records, soak-intervals.jsonl (one line per
    /// interval, as it goes), timing/*.hlog and soak-report.json. Exit status: 0 pass, 1 fail,
    /// 2 bad input or a soak that could not run, 130 after Ctrl-C.
    Soak(SoakArgs),
    /// Busy threads on the given cores (the in-built load of `soak --load`).
    #[command(hide = true)]
    Spin(SpinArgs),
    /// The fleets running on this machine (from iceoryx2's node listing): name, agents,
    /// uptime, coordinator pid.
    ///
    /// Example: coordinator list
    List(ListArgs),
    /// A live per-agent table of a running fleet, refreshed in place: altitude, attitude,
    /// links up, last sample age, period jitter (seen here) and lateness p99 (the agents' own
    /// interval logs). Ends when the fleet does, or with Ctrl-C.
    ///
    /// Example: coordinator status paper-case2-cooperative
    Status(StatusArgs),
    /// Stop a running fleet from another terminal (as Ctrl-C would: its records are kept).
    ///
    /// Example: coordinator stop paper-case2-cooperative
    Stop(StopArgs),
    /// Remove the iceoryx2 resources that crashed processes left behind.
    ///
    /// Example: coordinator clean
    Clean,
    /// Serve a finished run to Foxglove's live view again, at the pace it flew (or
    /// --time-scale), on --live ADDR:PORT (default 127.0.0.1:8765). Nothing in the run
    /// directory is written.
    ///
    /// Example: coordinator replay runs/case2-cooperative --live
    Replay(ReplayArgs),
    /// Print a finished run's summary as tables: links, tracking, timing, faults, soak verdict.
    ///
    /// Example: coordinator report runs/case2-cooperative
    Report(ReportArgs),
    /// Draw every plot of a finished run again (from its records and its copy of the scenario).
    ///
    /// Example: coordinator plot runs/case2-cooperative
    Plot(PlotArgs),
    /// Two runs' figures side by side (B - A too), and both runs' altitudes on one plot.
    ///
    /// Example: coordinator compare runs/case2-cooperative runs/rt --plot runs/compare.png
    Compare(CompareArgs),
    /// Print a shell completion script for the coordinator.
    ///
    /// Example: coordinator completions bash > ~/.local/share/bash-completion/completions/coordinator
    Completions(CompletionsArgs),
    /// Latency benchmarks: `bench transport` (one message between two processes, iceoryx2
    /// against sockets and threads) and `bench fleet` (a real fleet at a given size and rate).
    ///
    /// Example: coordinator bench transport --samples 100000 --out runs/bench-transport
    Bench(BenchArgs),
    /// The echoing side of `bench transport` (started by it).
    #[command(hide = true)]
    BenchPeer(BenchPeerArgs),
}
