//! The agent's command line: one definition that the agent parses (clap) and the coordinator
//! turns into arguments ([`AgentCli::to_args`]), so that the two cannot drift apart.

use std::ffi::OsString;
use std::path::PathBuf;

use ipc_types::names::FleetName;

/// How long an agent waits on a silent coordinator before it gives up.
pub const DEFAULT_COORDINATOR_TIMEOUT_S: f64 = 30.0;
/// The length of one interval of the agent's interval log.
pub const DEFAULT_REPORT_INTERVAL_S: f64 = 10.0;

/// One quadrotor agent of a fleet: publishes its state, hears its neighbours over iceoryx2,
/// and flies the scenario's law until the coordinator says stop.
///
/// Example: agent --fleet demo --id 2 --scenario scenarios/paper-case2-cooperative.toml
#[derive(Debug, Clone, PartialEq, clap::Parser)]
#[command(version, about)]
pub struct AgentCli {
    /// Fleet name: namespaces every service, so fleets on one machine never mix.
    #[arg(long)]
    pub fleet: FleetName,
    /// This agent's number in the scenario (from 1).
    #[arg(long)]
    pub id: usize,
    /// Scenario file (TOML), the same the coordinator runs.
    #[arg(long)]
    pub scenario: PathBuf,
    /// Pin the loop to this core.
    #[arg(long)]
    pub core: Option<usize>,
    /// Run the loop SCHED_FIFO at this priority.
    #[arg(long)]
    pub rt_priority: Option<i32>,
    /// Lock all memory (mlockall), so the loop never page-faults.
    #[arg(long)]
    pub lock_memory: bool,
    /// Hold /dev/cpu_dma_latency at 0 while the agent runs (the coordinator holds it once for
    /// its whole fleet instead).
    #[arg(long)]
    pub cpu_dma_latency: bool,
    /// Write the loop's timing histograms here at the end.
    #[arg(long)]
    pub timing_file: Option<PathBuf>,
    /// Write what the emulated network did on each link this agent hears here at the end
    /// (only when the scenario's `[network]` delays or loses anything).
    #[arg(long)]
    pub link_counts_file: Option<PathBuf>,
    /// Give up when the coordinator is silent this many seconds (before start, in lockstep,
    /// and after the last tick).
    #[arg(long, default_value_t = DEFAULT_COORDINATOR_TIMEOUT_S)]
    pub coordinator_timeout_s: f64,
    /// Append each interval's timing histograms to this HdrHistogram interval log (realtime).
    #[arg(long)]
    pub interval_log: Option<PathBuf>,
    /// Length of one interval of --interval-log, in seconds.
    #[arg(long, default_value_t = DEFAULT_REPORT_INTERVAL_S)]
    pub report_interval_s: f64,
    /// Hold and exit when the parent process dies (the coordinator passes this).
    #[arg(long)]
    pub exit_with_parent: bool,
    /// A restarted agent: wait for the coordinator's Rejoin command and resume from the state
    /// it carries (the coordinator passes this when it restarts a failed agent).
    #[arg(long)]
    pub rejoin: bool,
    /// Agents that fly on another host (a fleet across hosts: their one-hop latency is also
    /// reported apart), e.g. 4,5.
    #[arg(long, value_delimiter = ',')]
    pub agents_elsewhere: Vec<usize>,
}

impl AgentCli {
    /// The arguments that [`AgentCli`]'s parser reads back as `self` (without the program).
    pub fn to_args(&self) -> Vec<OsString> {
        // Every field by name: a new field that is not passed on fails to compile here.
        let AgentCli {
            fleet,
            id,
            scenario,
            core,
            rt_priority,
            lock_memory,
            cpu_dma_latency,
            timing_file,
            link_counts_file,
            coordinator_timeout_s,
            interval_log,
            report_interval_s,
            exit_with_parent,
            rejoin,
            agents_elsewhere,
        } = self;
        let mut args = Args::default();
        args.value("--fleet", fleet.as_str());
        args.value("--id", id.to_string());
        args.value("--scenario", scenario);
        args.optional("--core", core.map(|c| c.to_string()));
        args.optional("--rt-priority", rt_priority.map(|p| p.to_string()));
        args.switch("--lock-memory", *lock_memory);
        args.switch("--cpu-dma-latency", *cpu_dma_latency);
        args.optional("--timing-file", timing_file.as_ref());
        args.optional("--link-counts-file", link_counts_file.as_ref());
        args.value("--coordinator-timeout-s", coordinator_timeout_s.to_string());
        args.optional("--interval-log", interval_log.as_ref());
        args.value("--report-interval-s", report_interval_s.to_string());
        args.switch("--exit-with-parent", *exit_with_parent);
        args.switch("--rejoin", *rejoin);
        if !agents_elsewhere.is_empty() {
            let list: Vec<String> = agents_elsewhere.iter().map(ToString::to_string).collect();
            args.value("--agents-elsewhere", list.join(","));
        }
        args.0
    }
}

#[derive(Default)]
struct Args(Vec<OsString>);

impl Args {
    fn value(&mut self, flag: &str, value: impl Into<OsString>) {
        self.0.push(flag.into());
        self.0.push(value.into());
    }

    fn optional(&mut self, flag: &str, value: Option<impl Into<OsString>>) {
        if let Some(value) = value {
            self.value(flag, value);
        }
    }

    fn switch(&mut self, flag: &str, on: bool) {
        if on {
            self.0.push(flag.into());
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    fn parsed(cli: &AgentCli) -> AgentCli {
        let args = std::iter::once(OsString::from("agent")).chain(cli.to_args());
        AgentCli::try_parse_from(args).expect("the agent parses what the coordinator passes")
    }

    #[test]
    fn every_field_round_trips() {
        let everything = AgentCli {
            fleet: FleetName::new("round-trip").expect("a fleet name"),
            id: 7,
            scenario: PathBuf::from("/tmp/a scenario.toml"),
            core: Some(1),
            rt_priority: Some(80),
            lock_memory: true,
            cpu_dma_latency: true,
            timing_file: Some(PathBuf::from("/tmp/t/agent-7.r2.timing")),
            link_counts_file: Some(PathBuf::from("/tmp/t/agent-7.network.csv")),
            coordinator_timeout_s: 12.5,
            interval_log: Some(PathBuf::from("/tmp/t/agent-7.hlog")),
            report_interval_s: 0.25,
            exit_with_parent: true,
            rejoin: true,
            agents_elsewhere: vec![4, 5],
        };
        assert_eq!(parsed(&everything), everything);
        let least =
            AgentCli::try_parse_from(["agent", "--fleet", "f", "--id", "1", "--scenario", "s"])
                .expect("the fewest flags");
        assert_eq!(parsed(&least), least);
    }
}
