//! Helpers shared by the runtime tests: real coordinator and agent processes over real
//! iceoryx2 shared memory, each test with a fleet name of its own.

#![allow(dead_code)]

use std::ffi::{OsStr, OsString};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output};
use std::sync::{Condvar, Mutex};
use std::time::{Duration, Instant};

use quadfleet::paths;

pub mod live;

/// What a test's flight needs of the machine. Tests of one binary run side by side where they
/// cannot disturb each other and apart where they could; each flying test takes its turn with
/// [`fly`] and holds it to its end.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flight {
    /// A realtime flight whose result hangs on its timing (a link kept at the margin of its
    /// range, a loss at a given time, overruns against a probe): no other realtime flight
    /// beside it.
    Alone,
    /// A realtime flight that waits for a fault and its handling (seconds of timeouts): beside
    /// others of its kind, up to [`BESIDE_AT_ONCE`].
    Beside,
    /// No clock kept (lockstep, `simulate`, replay): one at a time, beside realtime flights
    /// only where those run at SCHED_FIFO (as root), which a normal-priority process cannot
    /// take the cores from.
    OffClock,
}

/// Realtime flights of kind [`Flight::Beside`] at once.
const BESIDE_AT_ONCE: usize = 3;

/// The flights flying, by kind, and the alone flights waiting for their turn.
struct Flying {
    alone: usize,
    alone_waiting: usize,
    beside: usize,
    off_clock: usize,
}

impl Flying {
    fn may_start(&self, flight: Flight) -> bool {
        match flight {
            Flight::Alone => self.alone == 0 && self.beside == 0,
            // An alone flight waiting goes first: the alone flights are the suite's longest path.
            Flight::Beside => {
                self.alone == 0 && self.alone_waiting == 0 && self.beside < BESIDE_AT_ONCE
            }
            Flight::OffClock => self.off_clock == 0 && (self.alone == 0 || realtime_is_fifo()),
        }
    }

    fn flying(&mut self, flight: Flight) -> &mut usize {
        match flight {
            Flight::Alone => &mut self.alone,
            Flight::Beside => &mut self.beside,
            Flight::OffClock => &mut self.off_clock,
        }
    }
}

static FLYING: Mutex<Flying> = Mutex::new(Flying {
    alone: 0,
    alone_waiting: 0,
    beside: 0,
    off_clock: 0,
});
static FLYING_CHANGED: Condvar = Condvar::new();

/// Whether realtime flights get SCHED_FIFO here (at the default `--rt-priority`, 80): a run
/// applies the real-time settings where permitted, and this asks the runtime's own question.
fn realtime_is_fifo() -> bool {
    static PERMITTED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *PERMITTED.get_or_init(|| {
        let fifo = runtime::rt::RealtimeSettings {
            fifo_priority: Some(80),
            ..Default::default()
        };
        runtime::rt::realtime_permission(fifo).refused.is_empty()
    })
}

/// A test's turn on the machine, until dropped.
pub struct Turn(Flight);

/// Wait for a turn to fly `flight`.
pub fn fly(flight: Flight) -> Turn {
    let mut flying = FLYING.lock().unwrap_or_else(|e| e.into_inner());
    if flight == Flight::Alone {
        flying.alone_waiting += 1;
    }
    while !flying.may_start(flight) {
        flying = FLYING_CHANGED
            .wait(flying)
            .unwrap_or_else(|e| e.into_inner());
    }
    if flight == Flight::Alone {
        flying.alone_waiting -= 1;
    }
    *flying.flying(flight) += 1;
    Turn(flight)
}

impl Drop for Turn {
    fn drop(&mut self) {
        let mut flying = FLYING.lock().unwrap_or_else(|e| e.into_inner());
        *flying.flying(self.0) -= 1;
        FLYING_CHANGED.notify_all();
    }
}

/// The iceoryx2 domains made for one test (one per network namespace, say); what their ended
/// processes left (the domain's directory, its files in /dev/shm) is removed on drop, so that
/// the tests leave nothing behind.
pub struct EndedDomains(pub Vec<String>);

impl std::ops::Index<usize> for EndedDomains {
    type Output = String;

    fn index(&self, side: usize) -> &String {
        &self.0[side]
    }
}

impl Drop for EndedDomains {
    fn drop(&mut self) {
        for domain in &self.0 {
            runtime::transport::remove_ended_domain(domain);
        }
    }
}

/// A fleet name unique to this test process and `label`.
pub fn fleet_name(label: &str) -> String {
    format!("t{}-{label}", std::process::id())
}

pub fn coordinator() -> Command {
    Command::new(paths::binary("coordinator"))
}

/// Run the coordinator with `args` to completion.
pub fn coordinator_output(args: &[&str]) -> Output {
    coordinator()
        .args(args)
        .output()
        .expect("run coordinator (build it first: cargo build --workspace)")
}

/// Run the coordinator to completion and insist on success.
pub fn run_ok(args: &[&str]) -> Output {
    let out = coordinator_output(args);
    assert!(
        out.status.success(),
        "coordinator {args:?} failed ({}):\n{}",
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// A `coordinator run` (or `soak`) of a scenario as a fleet of its own, writing into a run
/// directory, quietly and without plots: what every runtime test starts from, with the
/// options each adds.
pub struct FleetRun {
    args: Vec<OsString>,
    env: Vec<(OsString, OsString)>,
}

impl FleetRun {
    /// `coordinator run SCENARIO --fleet FLEET --out OUT --no-plots --quiet`.
    pub fn run(scenario: &Path, fleet: &str, out: &Path) -> Self {
        Self::new("run", scenario, fleet, out).arg("--no-plots")
    }

    /// `coordinator soak SCENARIO --duration DURATION --fleet FLEET --out OUT --quiet`.
    pub fn soak(scenario: &Path, fleet: &str, out: &Path, duration: &str) -> Self {
        Self::new("soak", scenario, fleet, out).args(["--duration", duration])
    }

    fn new(subcommand: &str, scenario: &Path, fleet: &str, out: &Path) -> Self {
        let args = vec![
            OsString::from(subcommand),
            scenario.as_os_str().to_owned(),
            "--fleet".into(),
            fleet.into(),
            "--out".into(),
            out.as_os_str().to_owned(),
            "--quiet".into(),
        ];
        Self {
            args,
            env: Vec::new(),
        }
    }

    pub fn arg(mut self, arg: impl AsRef<OsStr>) -> Self {
        self.args.push(arg.as_ref().to_owned());
        self
    }

    pub fn args<S: AsRef<OsStr>>(self, args: impl IntoIterator<Item = S>) -> Self {
        args.into_iter().fold(self, Self::arg)
    }

    /// `--mode lockstep`.
    pub fn lockstep(self) -> Self {
        self.args(["--mode", "lockstep"])
    }

    pub fn env(mut self, key: &str, value: &str) -> Self {
        self.env.push((key.into(), value.into()));
        self
    }

    pub fn command(&self) -> Command {
        let mut command = coordinator();
        command.args(&self.args).envs(self.env.iter().cloned());
        command
    }

    pub fn output(&self) -> Output {
        self.command().output().expect("run coordinator")
    }

    pub fn spawn(&self) -> Child {
        self.command().spawn().expect("spawn coordinator")
    }

    /// Run to the end and insist on success.
    pub fn run_ok(&self) -> Output {
        let out = self.output();
        assert!(
            out.status.success(),
            "coordinator {:?} failed ({}):\n{}",
            self.args,
            out.status,
            String::from_utf8_lossy(&out.stderr)
        );
        out
    }
}

pub fn simulate(scenario: &Path, out: &Path) {
    run_ok(&[
        "simulate",
        scenario.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
        "--no-plots",
        "--quiet",
    ]);
}

pub fn summary(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).expect("summary.json"))
        .expect("json")
}

/// The kinds of agent `agent`'s faults in a run summary, in order.
pub fn fault_kinds(summary: &serde_json::Value, agent: u64) -> Vec<String> {
    summary["faults"]
        .as_array()
        .map(|faults| {
            faults
                .iter()
                .filter(|f| f["agent"].as_u64() == Some(agent))
                .map(|f| f["kind"].as_str().unwrap_or("").to_string())
                .collect()
        })
        .unwrap_or_default()
}

/// (t_s, a, b, event, cause) per line of links.csv.
pub fn link_events(dir: &Path) -> Vec<(f64, usize, usize, String, String)> {
    let text = std::fs::read_to_string(dir.join("links.csv")).expect("links.csv");
    text.lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (
                f[0].parse().unwrap(),
                f[1].parse().unwrap(),
                f[2].parse().unwrap(),
                f[3].to_string(),
                f[4].to_string(),
            )
        })
        .collect()
}

/// Processes whose command line names this fleet.
pub fn fleet_processes(fleet: &str) -> Vec<u32> {
    let mut pids = Vec::new();
    for entry in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = entry.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        let Ok(cmdline) = std::fs::read(entry.path().join("cmdline")) else {
            continue;
        };
        let args: Vec<&[u8]> = cmdline.split(|b| *b == 0).collect();
        let names_fleet = args
            .windows(2)
            .any(|w| w[0] == b"--fleet" && w[1] == fleet.as_bytes());
        if names_fleet {
            // A zombie still has its cmdline emptied; only live processes count.
            pids.push(pid);
        }
    }
    pids
}

/// Whether `node` is the node a `coordinator list` or `status` still running holds in `fleet`
/// (`status-<pid>`): another test's tool, which reads every fleet it lists and takes its node
/// with it when it ends. Not something `fleet` left.
fn is_a_running_tools_node(fleet: &str, node: &str) -> bool {
    // The name of pid 0's node, less the 0.
    let pid_zero = quadfleet::ipc_types::names::status_node(fleet, 0);
    node.strip_prefix(&pid_zero[..pid_zero.len() - 1])
        .and_then(|pid| pid.parse::<u32>().ok())
        .is_some_and(|pid| Path::new(&format!("/proc/{pid}")).exists())
}

/// Assert that nothing of `fleet` is left: no process, no iceoryx2 node or service. A tool
/// another test is running on it ([`is_a_running_tools_node`]) is waited for, up to 10 s, and
/// its node is not counted.
pub fn assert_clean(fleet: &str) {
    let processes = fleet_processes(fleet);
    assert!(
        processes.is_empty(),
        "processes of fleet {fleet} left: {processes:?}"
    );
    // A `list` or `status` of another test reading this fleet right now holds its node and the
    // fleet's info service it opened until it ends: wait for it (bounded), then judge.
    let deadline = Instant::now() + Duration::from_secs(10);
    let (mut nodes, services) = loop {
        let (nodes, services) = runtime::transport::fleet_resources(fleet);
        let tool_reading = nodes
            .iter()
            .any(|node| is_a_running_tools_node(fleet, node));
        if !tool_reading || Instant::now() > deadline {
            break (nodes, services);
        }
        std::thread::sleep(Duration::from_millis(50));
    };
    nodes.retain(|node| !is_a_running_tools_node(fleet, node));
    assert!(
        nodes.is_empty(),
        "iceoryx2 nodes of fleet {fleet} left: {nodes:?}"
    );
    assert!(
        services.is_empty(),
        "iceoryx2 services of fleet {fleet} left: {services:?}"
    );
}

pub fn temp_dir() -> tempfile::TempDir {
    tempfile::tempdir().expect("temp dir")
}

pub fn scenario(name: &str) -> PathBuf {
    paths::scenario(name)
}

/// A copy of a shipped scenario with its duration shortened, for quick runs.
pub fn shortened(name: &str, duration_s: f64, dir: &Path) -> PathBuf {
    with_settings(name, &[("duration_s", duration_s)], dir)
}

/// A copy of a shipped scenario with top-level `key = value` settings replaced.
pub fn with_settings(name: &str, settings: &[(&str, f64)], dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(scenario(name)).expect("scenario");
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    for (key, value) in settings {
        let line = lines
            .iter_mut()
            .find(|l| l.split('=').next().map(str::trim) == Some(*key))
            .unwrap_or_else(|| panic!("{name} has no `{key}` line"));
        *line = format!("{key} = {value:?}");
    }
    let path = dir.join(name);
    std::fs::write(&path, lines.join("\n") + "\n").expect("write scenario");
    path
}

/// When the link between agents `a` and `b` (a < b) was first lost, from links.csv.
pub fn first_loss(dir: &Path, a: usize, b: usize) -> Option<f64> {
    link_events(dir)
        .into_iter()
        .find(|e| e.1 == a && e.2 == b && e.3 == "lost")
        .map(|e| e.0)
}

/// Start Case 2 (cooperative) in real time as fleet `fleet`, writing into `out`, and return
/// once records are coming in.
pub fn start_flying_fleet(fleet: &str, out: &Path) -> Child {
    let child = FleetRun::run(&scenario("paper-case2-cooperative.toml"), fleet, out).spawn();
    wait_for_records(out, 30, Duration::from_secs(30));
    child
}

/// Wait until the run writing into `out` has `lines` lines of trajectory.csv; fail after
/// `within`.
pub fn wait_for_records(out: &Path, lines: usize, within: Duration) {
    let started = Instant::now();
    while std::fs::read_to_string(out.join("trajectory.csv")).map_or(0, |t| t.lines().count())
        < lines
    {
        assert!(
            started.elapsed() < within,
            "fewer than {lines} lines of records within {within:?}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}
