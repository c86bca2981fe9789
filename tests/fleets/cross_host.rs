//! A fleet across hosts (issue 13): two hosts as network namespaces joined by a veth pair, each
//! its own iceoryx2 domain, so that only the link over Zenoh joins them. The set-up needs root
//! (`ip netns add`); elsewhere those tests say so and pass without flying.
//!
//! Built with the feature `cross-host` only (`cargo test --workspace --features cross-host`).
#![cfg(feature = "cross-host")]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use crate::common::live::*;
use crate::common::*;

/// Network namespaces, one per host: `a` (the coordinator's), then `b`, `c`, ... (the hosts),
/// each joined to a bridge in `a` by a veth pair of its own, and the fleet's keys (`coordinator
/// keys`: the coordinator, every host, and a host `c` even where no namespace is `c`: a member
/// of the fleet in no hosts file); the namespaces are removed on drop.
struct NetHosts {
    namespaces: Vec<String>,
    /// The bridge in `a`, then each host's own end of its veth pair.
    veth: Vec<String>,
    addresses: Vec<String>,
    keys: tempfile::TempDir,
    /// The coordinator program every side runs: `coordinator`, or a build of its own.
    program: &'static str,
}

/// The name of the host in namespace `side` (1: `b`, 2: `c`, ...).
fn host_name(side: usize) -> String {
    char::from(b'a' + side as u8).to_string()
}

/// Make a fleet's keys in `dir` with `coordinator keys`.
fn make_keys(dir: &Path, hosts: &[&str]) {
    let mut command = crate::common::coordinator();
    command.arg("keys").arg(dir);
    for host in hosts {
        command.args(["--host", host]);
    }
    let output = command.output().expect("coordinator keys");
    assert!(
        output.status.success(),
        "coordinator keys: {}",
        String::from_utf8_lossy(&output.stderr)
    );
}

/// Remove the namespaces a test process that was killed left (`qf<pid>s...`, the pid gone).
fn remove_stale_namespaces() {
    let Ok(listing) = Command::new("ip").args(["netns", "list"]).output() else {
        return;
    };
    for line in String::from_utf8_lossy(&listing.stdout).lines() {
        let Some(name) = line.split_whitespace().next() else {
            continue;
        };
        let pid = name
            .strip_prefix("qf")
            .and_then(|rest| rest.split_once('s'))
            .and_then(|(pid, _)| pid.parse::<u32>().ok());
        if pid.is_some_and(|pid| !Path::new(&format!("/proc/{pid}")).exists()) {
            ip(&["netns", "del", name]);
        }
    }
}

fn ip(args: &[&str]) -> bool {
    Command::new("ip")
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success())
}

impl NetHosts {
    /// The coordinator's namespace and host b's, or say why not (`None`: the caller skips).
    fn new(subnet: u8) -> Option<NetHosts> {
        NetHosts::with_hosts(subnet, 1)
    }

    /// The coordinator's namespace and `host_count` hosts' (`b`, `c`, ...), or say why not.
    fn with_hosts(subnet: u8, host_count: usize) -> Option<NetHosts> {
        // SAFETY: geteuid has no preconditions.
        if unsafe { libc::geteuid() } != 0 {
            eprintln!("SKIPPED: network namespaces need root (CI runs as root)");
            return None;
        }
        remove_stale_namespaces();
        let tag = format!("qf{}s{subnet}", std::process::id() % 100_000);
        let sides = 0..=host_count;
        let namespaces: Vec<String> = sides
            .clone()
            .map(|side| format!("{tag}{}", host_name(side)))
            .collect();
        let veth: Vec<String> = sides.clone().map(|side| format!("{tag}v{side}")).collect();
        let octet = 100 + (std::process::id() % 100) as u8;
        let addresses: Vec<String> = sides
            .map(|side| format!("10.{octet}.{subnet}.{}", side + 1))
            .collect();
        let keys = tempfile::tempdir().expect("keys dir");
        let mut members: Vec<String> = (1..=host_count).map(host_name).collect();
        if !members.iter().any(|m| m == "c") {
            members.push("c".to_string());
        }
        make_keys(
            keys.path(),
            &members.iter().map(String::as_str).collect::<Vec<_>>(),
        );
        let hosts = NetHosts {
            namespaces,
            veth,
            addresses,
            keys,
            program: "coordinator",
        };
        if !hosts.join_up() {
            eprintln!("SKIPPED: `ip netns add`, the bridge or a veth pair failed here");
            return None;
        }
        Some(hosts)
    }

    /// Make the namespaces, the bridge in `a` (holding `a`'s address) and each host's veth
    /// pair into it, each end up; whether all of it worked.
    fn join_up(&self) -> bool {
        let a = &self.namespaces[0];
        let bridge = &self.veth[0];
        let mut made = self.namespaces.iter().all(|ns| ip(&["netns", "add", ns]))
            && ip(&["-n", a, "link", "add", bridge, "type", "bridge"])
            && ip(&[
                "-n",
                a,
                "addr",
                "add",
                &format!("{}/24", self.addresses[0]),
                "dev",
                bridge,
            ])
            && ip(&["-n", a, "link", "set", bridge, "up"])
            && ip(&["-n", a, "link", "set", "lo", "up"]);
        for side in 1..self.namespaces.len() {
            let (ns, end) = (&self.namespaces[side], &self.veth[side]);
            let peer = format!("{end}p");
            made =
                made && ip(&[
                    "link", "add", end, "netns", ns, "type", "veth", "peer", "name", &peer,
                    "netns", a,
                ]) && ip(&["-n", a, "link", "set", &peer, "master", bridge])
                    && ip(&["-n", a, "link", "set", &peer, "up"])
                    && ip(&[
                        "-n",
                        ns,
                        "addr",
                        "add",
                        &format!("{}/24", self.addresses[side]),
                        "dev",
                        end,
                    ])
                    && ip(&["-n", ns, "link", "set", end, "up"])
                    && ip(&["-n", ns, "link", "set", "lo", "up"]);
        }
        made
    }

    /// Take host b's end of the veth pair down (`up` false) or up again.
    fn set_network(&self, up: bool) {
        let state = if up { "up" } else { "down" };
        assert!(
            ip(&[
                "-n",
                &self.namespaces[1],
                "link",
                "set",
                &self.veth[1],
                state
            ]),
            "setting {} {state}",
            self.veth[1]
        );
    }

    fn endpoint(&self, side: usize) -> String {
        format!("quic/{}:7447", self.addresses[side])
    }

    /// `coordinator ARGS` inside namespace `side`, in iceoryx2 domain `domain`.
    fn coordinator(&self, side: usize, domain: &str) -> Command {
        self.in_namespace(side, domain, self.program)
    }

    /// This workspace's binary `program` inside namespace `side`, in iceoryx2 domain `domain`.
    fn in_namespace(&self, side: usize, domain: &str, program: &str) -> Command {
        let mut command = Command::new("ip");
        command
            .args(["netns", "exec", &self.namespaces[side], "env"])
            .arg(format!("QUADFLEET_DOMAIN={domain}"))
            .arg(quadfleet::paths::binary(program));
        command
    }

    /// Start `coordinator host --name b` in namespace b.
    fn start_host(&self, domain: &str, work_dir: &Path) -> Child {
        self.start_host_with(domain, work_dir, &[])
    }

    /// Start `coordinator host --name b EXTRA` in namespace b.
    fn start_host_with(&self, domain: &str, work_dir: &Path, extra: &[&str]) -> Child {
        self.start_host_on(1, domain, work_dir, extra)
    }

    /// Start `coordinator host --name NAME EXTRA` in the namespace of host `side`.
    fn start_host_on(&self, side: usize, domain: &str, work_dir: &Path, extra: &[&str]) -> Child {
        self.coordinator(side, domain)
            .args([
                "host",
                "--name",
                &host_name(side),
                "--listen",
                &self.endpoint(side),
                "--work-dir",
            ])
            .arg(work_dir)
            .arg("--keys")
            .arg(self.keys.path())
            .args(extra)
            .stdout(Stdio::null())
            .spawn()
            .expect("start coordinator host")
    }

    /// A hosts file placing agents 4 and 5 on host b.
    fn hosts_file(&self, dir: &Path) -> PathBuf {
        let path = dir.join("hosts.toml");
        std::fs::write(
            &path,
            format!(
                "listen = [\"{}\"]\nkeys = \"{}\"\n\n[[host]]\nname = \"b\"\nendpoint = \"{}\"\nagents = [4, 5]\n",
                self.endpoint(0),
                self.keys.path().display(),
                self.endpoint(1)
            ),
        )
        .expect("write hosts file");
        path
    }
}

impl Drop for NetHosts {
    fn drop(&mut self) {
        for ns in &self.namespaces {
            // Deleting a namespace takes its ends of the veth pairs (and so the pairs) and the
            // bridge.
            ip(&["netns", "del", ns]);
        }
    }
}

/// Ends a child process (SIGTERM, then SIGKILL) and reaps it, whatever way the test ends.
struct Reaped(Option<Child>);

impl Reaped {
    fn pid(&self) -> Option<u32> {
        self.0.as_ref().map(Child::id)
    }

    /// SIGKILL it now and reap it.
    fn kill(&mut self) {
        if let Some(mut child) = self.0.take() {
            let _ = child.kill();
            let _ = child.wait();
        }
    }
}

impl Drop for Reaped {
    fn drop(&mut self) {
        let Some(mut child) = self.0.take() else {
            return;
        };
        // SAFETY: kill(2) on our own child, not yet reaped.
        unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) };
        let deadline = Instant::now() + Duration::from_secs(5);
        while Instant::now() < deadline && matches!(child.try_wait(), Ok(None)) {
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = child.kill();
        let _ = child.wait();
    }
}

/// A fleet flying with agents 4 and 5 on host b: host b's process and the coordinator.
struct SplitRun {
    host: Reaped,
    coordinator: Child,
    out: PathBuf,
    fleet: String,
    /// The iceoryx2 domains of the coordinator's host and of host b, removed when the run is
    /// dropped (after its processes: fields drop in order).
    domains: EndedDomains,
}

impl EndedDomains {
    /// The domains of the coordinator's host and of host b for the run labelled `label`.
    fn for_run(label: &str) -> Self {
        EndedDomains::for_hosts(label, 1)
    }

    /// The domains of the coordinator's host and of `host_count` hosts (`b`, `c`, ...).
    fn for_hosts(label: &str, host_count: usize) -> Self {
        let pid = std::process::id();
        EndedDomains(
            (0..=host_count)
                .map(|side| format!("{}{pid}{label}", host_name(side)))
                .collect(),
        )
    }
}

/// Start host b's process and `coordinator run SCENARIO --hosts ...` (agents 4 and 5 on b,
/// `extra` flags added), each in its namespace and its own iceoryx2 domain.
fn start_split(
    hosts: &NetHosts,
    dir: &Path,
    scenario: &Path,
    label: &str,
    extra: &[&str],
) -> SplitRun {
    let fleet = fleet_name(label);
    let out = dir.join("run");
    let domains = EndedDomains::for_run(label);
    let host = Reaped(Some(hosts.start_host(&domains[1], &dir.join("host-b"))));
    let coordinator = hosts
        .coordinator(0, &domains[0])
        .arg("run")
        .arg(scenario)
        .arg("--hosts")
        .arg(hosts.hosts_file(dir))
        .args(["--fleet", &fleet, "--out"])
        .arg(&out)
        .args(["--quiet", "--no-plots"])
        .args(extra)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run coordinator");
    SplitRun {
        host,
        coordinator,
        out,
        fleet,
        domains,
    }
}

/// Fly `scenario` with agents 4 and 5 on host b to the end; the run's output.
fn fly_split(
    hosts: &NetHosts,
    dir: &Path,
    scenario: &Path,
    label: &str,
    extra: &[&str],
) -> (std::process::Output, PathBuf, String) {
    let mut flags = vec!["--hang-timeout", "5s"];
    flags.extend_from_slice(extra);
    let run = start_split(hosts, dir, scenario, label, &flags);
    let output = run
        .coordinator
        .wait_with_output()
        .expect("coordinator output");
    drop(run.host);
    (output, run.out, run.fleet)
}

/// Start a minute of Case 2 (cooperative, 200 Hz) at four times real time, split as
/// [`start_split`] does with `extra` flags added: the fault tests' run.
fn start_a_minute(hosts: &NetHosts, dir: &Path, label: &str, extra: &[&str]) -> SplitRun {
    let scenario = with_settings(
        "paper-case2-cooperative.toml",
        &[("loop_rate_hz", 200.0), ("duration_s", 60.0)],
        dir,
    );
    let mut flags = vec!["--time-scale", "4"];
    flags.extend_from_slice(extra);
    start_split(hosts, dir, &scenario, label, &flags)
}

/// The restart policy of the restart tests, and a hang timeout a host stall does not reach.
const RESTART_ON_FAILURE: [&str; 6] = [
    "--hang-timeout",
    "5s",
    "--restart",
    "on-failure",
    "--restart-backoff",
    "200ms",
];

fn assert_success(output: &std::process::Output) {
    assert!(
        output.status.success(),
        "coordinator run --hosts failed ({}):\n{}",
        output.status,
        String::from_utf8_lossy(&output.stderr)
    );
}

/// Case 2 in real time with agents 1-3 here and 4-5 on host b reproduces the one-host result:
/// the cooperative leader keeps every link; every agent's records and timing come home; the
/// coordinator's live view shows every host's agents to Foxglove's client, their timing
/// intervals as they fly.
#[test]
fn case2_across_two_hosts_keeps_every_link_with_the_cooperative_leader() {
    let _turn = fly(Flight::Alone);
    let Some(hosts) = NetHosts::new(1) else {
        return;
    };
    let dir = temp_dir();
    // The first 100 s: the chain is stretched from 60 s to 90 s (link 3-4 at 3.66 m of the
    // 4 m range at 85 s in simulate), and the agents are back within 1.1 m of each other by
    // 100 s; the rest of the scenario holds that.
    let scenario = with_settings(
        "paper-case2-cooperative.toml",
        &[("loop_rate_hz", 200.0), ("duration_s", 100.0)],
        dir.path(),
    );
    // At time scale 4. The cross-host hop's wall latency is simulated delay times the time
    // scale, and the cooperative leader's margin at the range is small (3.66 m of 4 m for link
    // 3-4 in simulate). While the link went every quarter tick (states about a tick late) a
    // debug build lost link 3-4 (or 4-5) for about 15 s around 85 s in some runs at 4, and at
    // 10 lost 3-4 at 80.9 s. With the states sent when they are due out, four runs at 4 (one
    // with the suite's soak flying beside) stretched 3-4, 4-5 and 2-3 to within 4 mm of
    // simulate's 3.660, 3.712 and 3.675 m.
    // Watched live: the coordinator serves the whole fleet on its own host's address, to
    // Foxglove's client beside it in namespace a.
    let live_at = format!("{}:8765", hosts.addresses[0]);
    let run = start_split(
        &hosts,
        dir.path(),
        &scenario,
        "xcoop",
        &[
            "--hang-timeout",
            "5s",
            "--time-scale",
            "4",
            "--live",
            &live_at,
        ],
    );
    let watched = dir.path().join("received.jsonl");
    let mut node = Command::new("ip");
    node.args(["netns", "exec", &hosts.namespaces[0], "node"]);
    let client = foxglove_client_at(node, &format!("ws://{live_at}"), &watched);
    let output = run
        .coordinator
        .wait_with_output()
        .expect("coordinator output");
    drop(run.host);
    let (out, fleet) = (run.out, run.fleet);
    assert_success(&output);
    let summary = summary(&out);
    assert!(
        summary["first_link_loss_s"].is_null(),
        "links lost: {}",
        summary["links_lost"]
    );
    if let Some(mut client) = client {
        assert!(
            client.wait().expect("client").success(),
            "the client failed"
        );
        let received = received(&watched);
        all_valid(&received, "/scene", &published("SceneUpdate.json"));
        // Host b's agents are in the view to the end of the flight, as the coordinator's own.
        for agent in [1, 4, 5] {
            let topic = format!("/agent_{agent}/state");
            all_valid(&received, &topic, &advertised_schema(&received, &topic));
            let last_t_s = received
                .messages
                .iter()
                .filter(|m| m["topic"] == topic.as_str())
                .filter_map(|m| m["data"]["t_s"].as_f64())
                .fold(0.0, f64::max);
            assert_eq!(last_t_s, 100.0, "agent {agent} watched to the end");
        }
        // Host b's agents' timing intervals come as they fly, their logs copied here.
        let intervals = "/timing/intervals";
        for agent in [4, 5] {
            let flying = received
                .messages
                .iter()
                .filter(|m| m["topic"] == intervals && m["data"]["agent"] == agent)
                .filter(|m| m["data"]["t_s"].as_f64().is_some_and(|t_s| t_s < 90.0))
                .count();
            assert!(flying >= 2, "agent {agent}: {flying} intervals before 90 s");
        }
        assert_eq!(
            summary["live"]["clients"][0]["dropped"], 0,
            "a reading client missed nothing: {}",
            summary["live"]
        );
    }
    let rows = std::fs::read_to_string(out.join("trajectory.csv"))
        .expect("trajectory")
        .lines()
        .count()
        - 1;
    assert_eq!(rows, 1001 * 5, "every record tick of every agent");
    // Host b's agents' timing files came home and count in the fleet's figures.
    for agent in [4, 5] {
        assert!(
            out.join(format!("timing/agent-{agent}.hlog")).is_file(),
            "agent {agent}'s interval log"
        );
    }
    assert_eq!(
        summary["timing"]["fleet"]["wake_lateness_ns"]["count"].as_u64(),
        Some(100 * 200 * 5)
    );
    assert!(fleet_processes(&fleet).is_empty());
}

/// Without the cooperative leader the stretched chain loses link 4-5 (or its neighbours, see
/// tests/fleets/realtime.rs) around 80 s, across hosts as on one.
///
/// At time scale 5, not 10: a state crossing hosts is a tick or two of wall time late, which a
/// time scale multiplies into simulated delay. At 10 the chain parted at 65.5-68 s in two of
/// four runs on a quiet host (the delay loosens the chain's grip), at 5 at 76-81 s in four.
#[test]
fn case2_across_two_hosts_loses_the_stretched_chain_without_the_cooperative_leader() {
    let _turn = fly(Flight::Alone);
    let Some(hosts) = NetHosts::new(2) else {
        return;
    };
    let dir = temp_dir();
    let scenario = with_settings(
        "paper-case2-noncooperative.toml",
        &[("loop_rate_hz", 200.0), ("duration_s", 100.0)],
        dir.path(),
    );
    let (output, out, fleet) = fly_split(
        &hosts,
        dir.path(),
        &scenario,
        "xnoncoop",
        &["--time-scale", "5"],
    );
    assert_success(&output);
    let loss = [(4, 5), (3, 4), (2, 3)]
        .into_iter()
        .filter_map(|(a, b)| first_loss(&out, a, b))
        .min_by(f64::total_cmp);
    assert!(
        loss.is_some_and(|t| (70.0..=90.0).contains(&t)),
        "first loss of the chain at {loss:?} s; links.csv:\n{}",
        std::fs::read_to_string(out.join("links.csv")).unwrap_or_default()
    );
    assert!(fleet_processes(&fleet).is_empty());
}

/// Lockstep across hosts flies byte for byte what `simulate` computes.
#[test]
fn lockstep_across_two_hosts_equals_simulate() {
    let _turn = fly(Flight::OffClock);
    let Some(hosts) = NetHosts::new(3) else {
        return;
    };
    let dir = temp_dir();
    // Lockstep across hosts takes about 18 ms a tick here (each tick crosses twice, and every
    // process of the fleet polls): 4 s at 200 Hz, 800 ticks of every agent compared.
    let scenario = with_settings(
        "paper-case2-cooperative.toml",
        &[("loop_rate_hz", 200.0), ("duration_s", 4.0)],
        dir.path(),
    );
    let sim = dir.path().join("sim");
    simulate(&scenario, &sim);
    let (output, out, fleet) = fly_split(
        &hosts,
        dir.path(),
        &scenario,
        "xlock",
        &["--mode", "lockstep"],
    );
    assert_success(&output);
    let expected = std::fs::read(sim.join("trajectory.csv")).expect("simulate's trajectory");
    let actual = std::fs::read(out.join("trajectory.csv")).expect("lockstep's trajectory");
    assert!(expected.len() > 5_000, "{} bytes", expected.len());
    assert!(
        expected == actual,
        "lockstep across hosts differs from simulate"
    );
    assert!(fleet_processes(&fleet).is_empty());
}

/// A host process killed mid-run: its agents are reported gone, the rest fly on, the run
/// keeps its records and exits 1 (an agent failure), and nothing is left running.
#[test]
fn a_killed_host_process_is_reported_with_its_agents() {
    let _turn = fly(Flight::Beside);
    let Some(hosts) = NetHosts::new(4) else {
        return;
    };
    let dir = temp_dir();
    let mut run = start_a_minute(&hosts, dir.path(), "xkill", &["--hang-timeout", "5s"]);
    // Kill the host process once records are coming in (`ip netns exec` execs, so the child is
    // the host process itself).
    wait_for_records(&run.out, 50, Duration::from_secs(60));
    assert!(run.host.pid().is_some());
    run.host.kill();
    let output = run
        .coordinator
        .wait_with_output()
        .expect("coordinator output");
    let (out, fleet) = (run.out, run.fleet);
    assert_eq!(
        output.status.code(),
        Some(1),
        "an agent failure: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    // Named as gone when its session ends, or as silent with nothing said when the silence
    // rule comes first (a killed QUIC peer's session lasts until its lease runs out).
    let summary = summary(&out);
    let faults = summary["faults"].to_string();
    assert!(
        faults.contains("host `b` is gone") || faults.contains("host `b` said nothing of it"),
        "{faults}"
    );
    for agent in [4, 5] {
        assert!(
            fault_kinds(&summary, agent).contains(&"exited".to_string()),
            "{faults}"
        );
    }
    assert!(
        fleet_processes(&fleet).is_empty(),
        "host b's agents are left"
    );
}

/// `coordinator run` of Case 2 with a hosts file placing agent 5 on host `host` at a plain TCP
/// port nobody listens on (`extra` flags added): its output, its fleet name and its folder.
fn run_with_plain_host(
    host: &str,
    label: &str,
    extra: &[&str],
) -> (std::process::Output, String, tempfile::TempDir) {
    let dir = temp_dir();
    let hosts = dir.path().join("hosts.toml");
    std::fs::write(
        &hosts,
        format!("[[host]]\nname = \"{host}\"\nendpoint = \"tcp/127.0.0.1:9\"\nagents = [5]\n"),
    )
    .expect("write hosts file");
    let fleet = fleet_name(label);
    let output = FleetRun::run(
        &scenario("paper-case2-cooperative.toml"),
        &fleet,
        &dir.path().join("run"),
    )
    .arg("--hosts")
    .arg(&hosts)
    .args(extra)
    .output();
    (output, fleet, dir)
}

/// A host that does not answer is named, and nothing starts (no root needed: nobody listens
/// on the port).
#[test]
fn a_host_that_does_not_answer_is_named_and_nothing_starts() {
    let [timeout_flag, timeout] = REFUSED_STARTUP_TIMEOUT;
    let (output, fleet, _dir) =
        run_with_plain_host("nobody", "xnobody", &["--insecure", timeout_flag, timeout]);
    assert_eq!(output.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("host `nobody` (tcp/127.0.0.1:9)")
            && stderr.contains("did not answer within 10 s"),
        "{stderr}"
    );
    assert!(
        stderr.contains("--insecure: this fleet's sessions are plain TCP"),
        "{stderr}"
    );
    assert!(fleet_processes(&fleet).is_empty());
}

/// Nobody gets in who was not given the fleet's keys: from the coordinator's namespace, a peer
/// on plain TCP, one with a certificate of another CA, and one with a certificate of the
/// fleet's CA under the name of a host that is in no hosts file (host c) get no answer from
/// host b and cannot stop what it flies; the fleet's coordinator's certificate gets one, so the
/// stranger is heard when it should be.
#[test]
fn only_the_fleets_coordinator_gets_an_answer_from_a_host() {
    let _turn = fly(Flight::Beside);
    let Some(hosts) = NetHosts::new(8) else {
        return;
    };
    let dir = temp_dir();
    let other_ca = dir.path().join("other-keys");
    make_keys(&other_ca, &["b"]);
    let domain = format!("b{}xstranger", std::process::id());
    let _domains = EndedDomains(vec![
        format!("a{}xstranger", std::process::id()),
        domain.clone(),
    ]);
    let _host = Reaped(Some(hosts.start_host(&domain, &dir.path().join("host-b"))));
    let plain_endpoint = hosts.endpoint(1).replace("quic/", "tcp/");
    let ask = |endpoint: &str, keys: Option<(&Path, &str)>| {
        let mut command = hosts.in_namespace(0, &_domains[0], "fleet-stranger");
        command.args([
            "--connect",
            endpoint,
            "--host",
            "b",
            "--stop",
            "anything",
            "--timeout-s",
            "3",
        ]);
        if let Some((dir, member)) = keys {
            command.arg("--keys").arg(dir).args(["--member", member]);
        }
        let output = command.output().expect("fleet-stranger");
        assert!(
            output.status.success(),
            "fleet-stranger: {}",
            String::from_utf8_lossy(&output.stderr)
        );
        let report: serde_json::Value =
            serde_json::from_slice(&output.stdout).expect("the stranger's report");
        report
    };
    let fleet_keys = hosts.keys.path();
    // The host needs a moment to listen; the coordinator's own certificate is answered.
    let deadline = Instant::now() + Duration::from_secs(20);
    let coordinator = loop {
        let report = ask(&hosts.endpoint(1), Some((fleet_keys, "coordinator")));
        if report["hello"]
            .as_str()
            .is_some_and(|h| h.starts_with("answered"))
            || Instant::now() > deadline
        {
            break report;
        }
    };
    assert!(
        coordinator["hello"]
            .as_str()
            .is_some_and(|h| h.contains("\"busy_with\":null")),
        "{coordinator}"
    );
    for (who, report) in [
        ("plain TCP", ask(&plain_endpoint, None)),
        (
            "another CA",
            ask(&hosts.endpoint(1), Some((&other_ca, "coordinator"))),
        ),
        (
            "host c",
            ask(&hosts.endpoint(1), Some((fleet_keys, "host-c"))),
        ),
    ] {
        for request in ["hello", "stop"] {
            assert!(
                report[request]
                    .as_str()
                    .is_some_and(|r| r.starts_with("no answer")),
                "{who} got an answer to {request}: {report}"
            );
        }
    }
}

/// A second coordinator holding the fleet's own keys (the coordinator's certificate) cannot
/// stop a flight it did not launch: host b refuses its Stop for want of the flight's key, says
/// so, and the fleet flies to its end with every agent and every row.
#[test]
fn a_second_coordinator_with_the_fleets_keys_cannot_stop_a_flight() {
    let _turn = fly(Flight::Beside);
    let Some(hosts) = NetHosts::new(9) else {
        return;
    };
    let dir = temp_dir();
    let run = start_a_minute(&hosts, dir.path(), "xsecond", &["--hang-timeout", "5s"]);
    wait_for_records(&run.out, 50, Duration::from_secs(60));
    let output = hosts
        .in_namespace(0, &run.domains[0], "fleet-stranger")
        .args([
            "--connect",
            &hosts.endpoint(1),
            "--host",
            "b",
            "--stop",
            &run.fleet,
        ])
        .arg("--keys")
        .arg(hosts.keys.path())
        .args(["--member", "coordinator"])
        .output()
        .expect("fleet-stranger");
    let report: serde_json::Value =
        serde_json::from_slice(&output.stdout).expect("the stranger's report");
    let stop = report["stop"].as_str().unwrap_or_default();
    assert!(
        stop.contains("Refused") && stop.contains("without its flight key"),
        "{report}"
    );
    let output = run
        .coordinator
        .wait_with_output()
        .expect("coordinator output");
    assert_success(&output);
    let summary = summary(&run.out);
    assert!(summary["faults"].is_null(), "faults: {}", summary["faults"]);
    assert_eq!(
        summary["timing"]["missing_record_rows"], 0,
        "{}",
        summary["timing"]
    );
    assert!(fleet_processes(&run.fleet).is_empty());
}

/// How long the refusal tests wait for a host that never answers (the default is 30 s; a host
/// that does answer, with a refusal, does so within a second or two).
const REFUSED_STARTUP_TIMEOUT: [&str; 2] = ["--startup-timeout", "10s"];

/// `coordinator run` of Case 2 with agents 4 and 5 on host b, expected to be refused before
/// anything flies (exit 2): its error output.
fn refused_run(hosts: &NetHosts, domains: &EndedDomains, dir: &Path, fleet: &str) -> String {
    let output = hosts
        .coordinator(0, &domains[0])
        .arg("run")
        .arg(scenario("paper-case2-cooperative.toml"))
        .arg("--hosts")
        .arg(hosts.hosts_file(dir))
        .args(["--fleet", fleet, "--out"])
        .arg(dir.join("run"))
        .args(["--quiet", "--no-plots"])
        .args(REFUSED_STARTUP_TIMEOUT)
        .output()
        .expect("run coordinator");
    let stderr = String::from_utf8_lossy(&output.stderr).into_owned();
    assert_eq!(output.status.code(), Some(2), "{stderr}");
    assert!(fleet_processes(fleet).is_empty());
    stderr
}

/// A host decides what a coordinator may ask of it: host b, started with `--max-agents 1`
/// and `--max-rt-priority 10`, refuses a launch of two agents at priority 80, naming the limit;
/// the run names host b and the reason, exits 2, and nothing flies.
#[test]
fn a_launch_beyond_the_hosts_limits_is_refused_with_the_reason() {
    let _turn = fly(Flight::Beside);
    let Some(hosts) = NetHosts::new(10) else {
        return;
    };
    let dir = temp_dir();
    let label = "xlimits";
    let fleet = fleet_name(label);
    let domains = EndedDomains::for_run(label);
    let _host = Reaped(Some(hosts.start_host_with(
        &domains[1],
        &dir.path().join("host-b"),
        &["--max-agents", "1", "--max-rt-priority", "10"],
    )));
    let stderr = refused_run(&hosts, &domains, dir.path(), &fleet);
    assert!(
        stderr.contains("host `b`") && stderr.contains("--max-agents 1"),
        "{stderr}"
    );
}

/// A host holding another fleet's keys never gets through the handshake: the coordinator
/// names it within the start-up timeout (`--startup-timeout`, 10 s here), says what a refused handshake looks like, exits
/// 2, and nothing flies.
#[test]
fn a_host_with_another_fleets_keys_is_named_and_nothing_starts() {
    // Nothing flies, but its seconds of refused handshakes ran beside the flights once, and in two
    // full runs then a flight failed each time (the cut-network test lost host b's timing
    // files once, which it never did alone in five runs): alone, as the timing-sensitive flights.
    let _turn = fly(Flight::Alone);
    let Some(hosts) = NetHosts::new(11) else {
        return;
    };
    let dir = temp_dir();
    let other_keys = dir.path().join("other-keys");
    make_keys(&other_keys, &["b"]);
    let label = "xotherca";
    let fleet = fleet_name(label);
    let domains = EndedDomains::for_run(label);
    let _host = Reaped(Some(
        hosts
            .coordinator(1, &domains[1])
            .args([
                "host",
                "--name",
                "b",
                "--listen",
                &hosts.endpoint(1),
                "--work-dir",
            ])
            .arg(dir.path().join("host-b"))
            .arg("--keys")
            .arg(&other_keys)
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("start coordinator host"),
    ));
    let stderr = refused_run(&hosts, &domains, dir.path(), &fleet);
    assert!(
        stderr.contains("host `b`")
            && stderr.contains("did not answer")
            && stderr.contains("ca.pem"),
        "{stderr}"
    );
}

/// A hosts file without keys is plain TCP: refused, naming the file, unless --insecure.
#[test]
fn a_hosts_file_without_keys_is_refused_unless_insecure() {
    let (output, fleet, dir) = run_with_plain_host("b", "xnokeys", &[]);
    assert_eq!(output.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(
        stderr.contains("hosts.toml: names no `keys`") && stderr.contains("--insecure"),
        "{stderr}"
    );
    assert!(!dir.path().join("run").join("summary.json").exists());
    assert!(fleet_processes(&fleet).is_empty());
    // A host process likewise: --keys or --insecure.
    let host = crate::common::coordinator()
        .args(["host", "--name", "b", "--listen", "tcp/127.0.0.1:9"])
        .output()
        .expect("coordinator host");
    assert_eq!(host.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&host.stderr);
    assert!(stderr.contains("--keys"), "{stderr}");
}

/// `coordinator TOOL ... --json` on `side` of a split run, parsed.
fn tool_json(hosts: &NetHosts, run: &SplitRun, side: usize, args: &[&str]) -> serde_json::Value {
    let output = hosts
        .coordinator(side, &run.domains[side])
        .args(args)
        .output()
        .expect("coordinator tool");
    assert!(
        output.status.success(),
        "{args:?}: {}",
        String::from_utf8_lossy(&output.stderr)
    );
    serde_json::from_slice(&output.stdout).expect("one JSON document")
}

/// While the fleet flies: `status` on the coordinator's host says each agent's host, `list`
/// says which agents fly where, and `list` on host b says what that machine is to the fleet.
fn assert_status_and_list_name_the_hosts(hosts: &NetHosts, run: &SplitRun) {
    let status = tool_json(hosts, run, 0, &["status", &run.fleet, "--once", "--json"]);
    let placed: Vec<serde_json::Value> = status["agents"]
        .as_array()
        .expect("agents")
        .iter()
        .map(|agent| agent["host"].clone())
        .collect();
    let b = serde_json::json!("b");
    assert_eq!(
        placed,
        [
            serde_json::Value::Null,
            serde_json::Value::Null,
            serde_json::Value::Null,
            b.clone(),
            b
        ],
        "{status}"
    );
    assert!(
        status["hosts_file"]
            .as_str()
            .is_some_and(|path| path.ends_with("hosts.toml")),
        "{status}"
    );
    let listing = |side: usize| {
        tool_json(hosts, run, side, &["list", "--json"])
            .as_array()
            .expect("fleets")
            .iter()
            .find(|fleet| fleet["fleet"] == run.fleet.as_str())
            .cloned()
            .unwrap_or_else(|| panic!("fleet {} not listed on side {side}", run.fleet))
    };
    let here = listing(0);
    assert_eq!(here["agents"], 3, "{here}");
    assert_eq!(
        here["hosts"],
        serde_json::json!([{"host": null, "agents": [1, 2, 3]}, {"host": "b", "agents": [4, 5]}]),
        "{here}"
    );
    let there = listing(1);
    assert_eq!(there["agents"], 2, "{there}");
    assert_eq!(there["this_host"], "b", "{there}");
    assert!(there["coordinator_pid"].is_null(), "{there}");
    let elsewhere = hosts
        .coordinator(1, &run.domains[1])
        .args(["status", &run.fleet, "--once"])
        .output()
        .expect("status on host b");
    let stderr = String::from_utf8_lossy(&elsewhere.stderr);
    assert_eq!(elsewhere.status.code(), Some(2), "{stderr}");
    assert!(stderr.contains("its host `b`"), "{stderr}");
}

/// The network between the two hosts cut for two seconds mid-run, then restored: the link that
/// crosses it (3-4) goes stale and its terms are dropped as a lost link until it is back; no
/// process dies, and no record row is lost.
#[test]
fn a_cut_network_between_hosts_loses_the_crossing_link_for_a_while_and_nothing_else() {
    let _turn = fly(Flight::Alone);
    let Some(hosts) = NetHosts::new(5) else {
        return;
    };
    let dir = temp_dir();
    let run = start_a_minute(&hosts, dir.path(), "xcut", &["--hang-timeout", "10s"]);
    wait_for_records(&run.out, 100, Duration::from_secs(60));
    assert_status_and_list_name_the_hosts(&hosts, &run);
    hosts.set_network(false);
    std::thread::sleep(Duration::from_secs(2));
    hosts.set_network(true);
    let output = run
        .coordinator
        .wait_with_output()
        .expect("coordinator output");
    assert_success(&output);
    let (out, fleet) = (run.out, run.fleet);
    let summary = summary(&out);
    assert!(summary["faults"].is_null(), "faults: {}", summary["faults"]);
    // What host b's agents recorded during the cut does not all come over the link (the
    // carrier's 64-frame inbox overflows when the backlog arrives at once, see docs/hosts.md);
    // host b kept those rows, and the coordinator asked for them: every row is written.
    let rows = std::fs::read_to_string(out.join("trajectory.csv"))
        .expect("trajectory")
        .lines()
        .count() as u64
        - 1;
    let missing = summary["timing"]["missing_record_rows"]
        .as_u64()
        .expect("missing_record_rows");
    let from_host_b = summary["timing"]["record_rows_from_hosts"]
        .as_u64()
        .expect("record_rows_from_hosts");
    eprintln!("record rows asked of host b: {from_host_b}");
    assert_eq!(
        (rows, missing),
        (601 * 5, 0),
        "{rows} rows written and {missing} missing ({from_host_b} from host b)"
    );
    // The other's states never arrive for a while (their terms are dropped as a lost link) and
    // show as samples the neighbour sent that this agent never saw: about 2,900 each here, 3.6 s
    // of wall time for a 2 s cut (the retransmission backs off while the link is down). The
    // agents that hear only their own host's neighbours miss a few, as on one host.
    let missed = |agent: usize| {
        summary["timing"]["agents"][agent - 1]["overwritten_samples"]
            .as_u64()
            .unwrap_or_else(|| {
                panic!(
                    "no overwritten_samples of agent {agent}: timing {}\ncoordinator:\n{}",
                    summary["timing"],
                    String::from_utf8_lossy(&output.stderr)
                )
            })
    };
    eprintln!("missed: {:?}", [1, 2, 3, 4, 5].map(missed));
    assert!(
        missed(3) > 1000 && missed(4) > 1000,
        "agents 3 and 4 missed {} and {}",
        missed(3),
        missed(4)
    );
    assert!(
        missed(1) + missed(2) + missed(5) < 1000,
        "agents 1, 2 and 5 missed {}, {} and {}",
        missed(1),
        missed(2),
        missed(5)
    );
    assert!(fleet_processes(&fleet).is_empty());
}

/// The process of agent `agent_id` of `fleet` (an agent's command line names its fleet and
/// `--id`), if one runs.
fn agent_process(fleet: &str, agent_id: usize) -> Option<u32> {
    let id = agent_id.to_string();
    fleet_processes(fleet).into_iter().find(|pid| {
        let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
        let args: Vec<&[u8]> = cmdline.split(|b| *b == 0).collect();
        args.windows(2)
            .any(|w| w[0] == b"--id" && w[1] == id.as_bytes())
    })
}

/// Wait for a run's `coordinator` to end: its exit status, the summary in `out`, and what a
/// failed assertion prints with it (the coordinator's stderr and the faults).
fn landed(coordinator: Child, out: &Path) -> (Option<i32>, serde_json::Value, String) {
    let output = coordinator.wait_with_output().expect("coordinator output");
    let summary = summary(out);
    let context = format!(
        "{}\nfaults: {}",
        String::from_utf8_lossy(&output.stderr),
        summary["faults"]
    );
    (output.status.code(), summary, context)
}

/// Fly `run` to its end and check it recovered: exit status 3, every agent up at the end, and
/// agent `agent_id`'s faults beginning with `first_faults`. The run's summary.
fn assert_recovered(run: SplitRun, agent_id: u64, first_faults: &[&str]) -> serde_json::Value {
    let (status, summary, context) = landed(run.coordinator, &run.out);
    assert_eq!(status, Some(3), "recovered: {context}");
    assert_eq!(summary["outcome"], "recovered", "{context}");
    let kinds = fault_kinds(&summary, agent_id);
    assert!(kinds.len() >= first_faults.len(), "{context}");
    assert_eq!(kinds[..first_faults.len()], *first_faults, "{context}");
    assert!(
        summary["timing"]["agents_down_at_end"]
            .as_array()
            .is_some_and(Vec::is_empty),
        "{context}"
    );
    drop(run.host);
    assert!(fleet_processes(&run.fleet).is_empty(), "processes left");
    summary
}

/// An agent killed on host b, with `--restart on-failure`: host b reports its exit, the
/// coordinator asks host b for its next process, and it rejoins; the run recovered.
#[test]
fn an_agent_killed_on_another_host_is_restarted_there_and_rejoins() {
    let _turn = fly(Flight::Beside);
    let Some(hosts) = NetHosts::new(6) else {
        return;
    };
    let dir = temp_dir();
    let run = start_a_minute(&hosts, dir.path(), "xagent", &RESTART_ON_FAILURE);
    wait_for_records(&run.out, 50, Duration::from_secs(60));
    let pid = agent_process(&run.fleet, 5).expect("agent 5 runs on host b");
    // SAFETY: kill(2) on a process of this test's fleet.
    unsafe { libc::kill(pid as libc::pid_t, libc::SIGKILL) };
    let summary = assert_recovered(run, 5, &["exited", "restarted", "rejoined"]);
    let faults = summary["faults"].to_string();
    assert!(faults.contains("(on host `b`)"), "{faults}");
}

/// Host b's process killed mid-run and started again, with `--restart on-failure`: its agents
/// are reported gone (or silent), restarted until host b's new process starts them, and they
/// rejoin; the run recovered and nothing is left running.
#[test]
fn a_host_process_started_again_gets_its_agents_back() {
    let _turn = fly(Flight::Beside);
    let Some(hosts) = NetHosts::new(7) else {
        return;
    };
    let dir = temp_dir();
    let mut run = start_a_minute(&hosts, dir.path(), "xback", &RESTART_ON_FAILURE);
    wait_for_records(&run.out, 50, Duration::from_secs(60));
    run.host.kill();
    // Its agents end with it; a second later the same host comes back.
    std::thread::sleep(Duration::from_secs(1));
    run.host = Reaped(Some(
        hosts.start_host(&run.domains[1], &dir.path().join("host-b")),
    ));
    let summary = assert_recovered(run, 4, &[]);
    let faults = summary["faults"].to_string();
    for agent in [4, 5] {
        // Gone, or given up on as silent first (see a_killed_host_process_is_reported_...).
        // Then restarted, until a restart reaches host b's new process: one asked while the
        // dead process's session lasts goes to it, and fails when that session ends.
        let mut kinds = fault_kinds(&summary, agent);
        if kinds.first().is_some_and(|k| k == "hung") {
            kinds.remove(0);
        }
        assert_eq!(kinds[..2], ["exited", "restarted"], "{faults}");
        assert_eq!(
            kinds.last().map(String::as_str),
            Some("rejoined"),
            "{faults}"
        );
    }
    assert!(
        faults.contains("host `b` is gone") || faults.contains("host `b` said nothing of it"),
        "{faults}"
    );
}

/// An agent on host b that stops publishing (SIGSTOP: hung, as far as anyone can tell): host b,
/// which hears its own agents whatever the network does, kills it after the hang timeout and
/// says why; the coordinator restarts it there, as on one host.
#[test]
fn a_hung_agent_on_another_host_is_killed_by_its_host_and_restarted() {
    let _turn = fly(Flight::Beside);
    let Some(hosts) = NetHosts::new(16) else {
        return;
    };
    let dir = temp_dir();
    let mut flags = RESTART_ON_FAILURE;
    flags[1] = "2s";
    let run = start_a_minute(&hosts, dir.path(), "xhung", &flags);
    wait_for_records(&run.out, 50, Duration::from_secs(60));
    let pid = agent_process(&run.fleet, 5).expect("agent 5 runs on host b");
    // SAFETY: kill(2) on a process of this test's fleet.
    unsafe { libc::kill(pid as libc::pid_t, libc::SIGSTOP) };
    let summary = assert_recovered(run, 5, &["hung", "exited", "restarted", "rejoined"]);
    let faults = summary["faults"].to_string();
    assert!(
        faults.contains("killed by its host (on host `b`)"),
        "{faults}"
    );
}

/// Host b's process frozen (SIGSTOP) for 3 s mid-run: its agents fly on, but nothing of theirs
/// crosses and host b says nothing. The coordinator gives up on agents 4 and 5 once their
/// silence passes the hang timeout (and its host's grace), naming host b; without a restart
/// policy the run fails (exit 1), it does not end `completed`.
#[test]
fn a_host_gone_quiet_is_a_fault_of_its_agents_named_with_the_host() {
    let _turn = fly(Flight::Beside);
    let Some(hosts) = NetHosts::new(12) else {
        return;
    };
    let dir = temp_dir();
    let run = start_a_minute(&hosts, dir.path(), "xquiet", &["--hang-timeout", "1s"]);
    wait_for_records(&run.out, 50, Duration::from_secs(60));
    let host_pid = run.host.pid().expect("host b runs") as libc::pid_t;
    // SAFETY: kill(2) on this test's own child.
    unsafe { libc::kill(host_pid, libc::SIGSTOP) };
    std::thread::sleep(Duration::from_secs(3));
    // SAFETY: as above.
    unsafe { libc::kill(host_pid, libc::SIGCONT) };
    let (status, summary, context) = landed(run.coordinator, &run.out);
    assert_eq!(status, Some(1), "failed: {context}");
    assert_eq!(summary["outcome"], "failed", "{context}");
    for agent in [4, 5] {
        assert_eq!(
            fault_kinds(&summary, agent),
            ["hung", "exited", "gave_up"],
            "agent {agent}: {context}"
        );
    }
    let faults = summary["faults"].to_string();
    assert!(faults.contains("host `b` said nothing of it"), "{faults}");
    assert!(fault_kinds(&summary, 3).is_empty(), "{context}");
    drop(run.host);
    assert!(fleet_processes(&run.fleet).is_empty(), "processes left");
}

/// `--inject kill-agent-every` with agents 4 and 5 on host b and `--restart on-failure`: the
/// victims go round agents 2-5, on both hosts; host b sends agents 4 and 5 their SIGKILL when
/// the coordinator asks, each is restarted and rejoins, and the run recovered as planned.
#[test]
fn injected_faults_reach_the_agents_of_another_host() {
    let _turn = fly(Flight::Beside);
    let Some(hosts) = NetHosts::new(13) else {
        return;
    };
    let dir = temp_dir();
    let mut flags = RESTART_ON_FAILURE.to_vec();
    flags.extend(["--inject", "kill-agent-every=2s"]);
    let run = start_a_minute(&hosts, dir.path(), "xinject", &flags);
    let (status, summary, context) = landed(run.coordinator, &run.out);
    assert_eq!(status, Some(0), "{context}");
    assert_eq!(summary["outcome"], "recovered_as_planned", "{context}");
    for agent in [2, 4, 5] {
        assert_eq!(
            fault_kinds(&summary, agent)[..4],
            ["injected_kill", "exited", "restarted", "rejoined"],
            "agent {agent}: {context}"
        );
    }
    let faults = summary["faults"].to_string();
    assert!(
        faults.contains("SIGKILL by --inject (on host `b`)"),
        "{faults}"
    );
    drop(run.host);
    assert!(fleet_processes(&run.fleet).is_empty(), "processes left");
}

/// The altitude of every agent at every record tick of a run's `trajectory.csv`.
fn altitudes(out: &Path) -> Vec<f64> {
    let text = std::fs::read_to_string(out.join("trajectory.csv")).expect("trajectory.csv");
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    let z = header
        .iter()
        .position(|c| *c == "z_m")
        .expect("a z_m column");
    lines
        .map(|line| {
            line.split(',')
                .nth(z)
                .and_then(|v| v.parse().ok())
                .expect("z_m")
        })
        .collect()
}

/// Case 2 with every agent on a computer of its own (agent k on the host of namespace k, b to
/// f; the coordinator's namespace flies none), every state crossing two links. Lockstep is
/// byte-equal to `simulate`. In realtime every row comes, no link is lost and no agent fails;
/// the altitudes follow `simulate`'s, within 0.5 m (what the delay across hosts moves them is
/// printed: six computers on this machine's two cores leave the links short of CPU, and it
/// was up to 0.19 m here, see docs/hosts.md).
#[test]
fn case2_with_every_agent_on_a_host_of_its_own() {
    let _turn = fly(Flight::Alone);
    let Some(hosts) = NetHosts::with_hosts(14, 5) else {
        return;
    };
    let dir = temp_dir();
    let domains = EndedDomains::for_hosts("xeach", 5);
    let _host_processes: Vec<Reaped> = (1..=5)
        .map(|side| {
            let work_dir = dir.path().join(format!("host-{}", host_name(side)));
            Reaped(Some(hosts.start_host_on(
                side,
                &domains[side],
                &work_dir,
                &[],
            )))
        })
        .collect();
    let hosts_file = dir.path().join("hosts.toml");
    let mut plan = format!(
        "listen = [\"{}\"]\nkeys = \"{}\"\n",
        hosts.endpoint(0),
        hosts.keys.path().display()
    );
    for side in 1..=5 {
        plan += &format!(
            "\n[[host]]\nname = \"{}\"\nendpoint = \"{}\"\nagents = [{side}]\n",
            host_name(side),
            hosts.endpoint(side)
        );
    }
    std::fs::write(&hosts_file, plan).expect("hosts file");
    let fly = |scenario: &Path, label: &str, extra: &[&str]| {
        let out = dir.path().join(label);
        let output = hosts
            .coordinator(0, &domains[0])
            .arg("run")
            .arg(scenario)
            .arg("--hosts")
            .arg(&hosts_file)
            .args(["--fleet", &fleet_name(label), "--out"])
            .arg(&out)
            .args(["--quiet", "--no-plots", "--hang-timeout", "5s"])
            .args(extra)
            .output()
            .expect("coordinator run");
        assert_success(&output);
        out
    };
    // Lockstep: 2 s at 200 Hz, 400 ticks of every agent.
    let short = with_settings(
        "paper-case2-cooperative.toml",
        &[("loop_rate_hz", 200.0), ("duration_s", 2.0)],
        dir.path(),
    );
    let sim = dir.path().join("sim-short");
    simulate(&short, &sim);
    let lockstep = fly(&short, "xeachlock", &["--mode", "lockstep"]);
    let expected = std::fs::read(sim.join("trajectory.csv")).expect("simulate's trajectory");
    let actual = std::fs::read(lockstep.join("trajectory.csv")).expect("lockstep's trajectory");
    assert!(
        expected == actual,
        "lockstep on five hosts differs from simulate"
    );
    // Realtime: the climb of the first 20 s, at twice real time.
    let climb = dir.path().join("climb");
    std::fs::create_dir_all(&climb).expect("climb dir");
    let climb = with_settings(
        "paper-case2-cooperative.toml",
        &[("loop_rate_hz", 200.0), ("duration_s", 20.0)],
        &climb,
    );
    let sim = dir.path().join("sim-climb");
    simulate(&climb, &sim);
    let realtime = fly(&climb, "xeachrt", &["--time-scale", "1"]);
    let (expected, actual) = (altitudes(&sim), altitudes(&realtime));
    assert_eq!(
        expected.len(),
        actual.len(),
        "every record tick of every agent"
    );
    let worst = expected
        .iter()
        .zip(&actual)
        .map(|(e, a)| (e - a).abs())
        .fold(0.0, f64::max);
    eprintln!("realtime on five hosts: altitude at most {worst:.4} m from simulate's");
    assert!(worst < 0.5, "altitude {worst} m from simulate's");
    let summary = summary(&realtime);
    assert!(
        summary["first_link_loss_s"].is_null(),
        "links lost: {}",
        summary["links_lost"]
    );
    assert!(summary["faults"].is_null(), "faults: {}", summary["faults"]);
}

/// `soak --hosts`: a 10 s soak of Case 2 with agents 4 and 5 on host b. It passes (or is
/// host-limited, never failed), and its whole-run figures count host b's agents' ticks too:
/// their files came home at the end, with the probe that host b ran beside them. Its interval
/// lines give host b's agents as they fly.
#[test]
fn a_soak_across_two_hosts_counts_every_agent() {
    let _turn = fly(Flight::Alone);
    let Some(hosts) = NetHosts::new(15) else {
        return;
    };
    let dir = temp_dir();
    let domains = EndedDomains::for_run("xsoak");
    let _host = Reaped(Some(
        hosts.start_host(&domains[1], &dir.path().join("host-b")),
    ));
    let scenario = with_settings(
        "paper-case2-cooperative.toml",
        &[("loop_rate_hz", 200.0)],
        dir.path(),
    );
    let out = dir.path().join("soak");
    let fleet = fleet_name("xsoak");
    let output = hosts
        .coordinator(0, &domains[0])
        .arg("soak")
        .arg(&scenario)
        .args([
            "--duration",
            "10s",
            "--interval",
            "2s",
            "--hang-timeout",
            "5s",
        ])
        .arg("--hosts")
        .arg(hosts.hosts_file(dir.path()))
        .args(["--fleet", &fleet, "--out"])
        .arg(&out)
        // A loop that falls behind, not a noisy host (see tests/fleets/soak.rs).
        .args([
            "--max-lateness-p99-us",
            "50000",
            "--max-overrun-rate",
            "0.05",
        ])
        .args(["--quiet", "--json", "-"])
        .output()
        .expect("coordinator soak");
    let report: serde_json::Value = serde_json::from_slice(&output.stdout).unwrap_or_default();
    let context = format!(
        "status {}\n{}\nreport: {report}",
        output.status,
        String::from_utf8_lossy(&output.stderr)
    );
    match output.status.code() {
        Some(0) => assert_eq!(report["verdict"], "pass", "{context}"),
        Some(4) => assert_eq!(report["verdict"], "host_limited", "{context}"),
        _ => panic!("the soak across hosts failed: {context}"),
    }
    assert!(
        report["faults"].as_array().is_none_or(Vec::is_empty),
        "{context}"
    );
    // 10 s at 200 Hz, every agent's ticks, host b's among them.
    let ticks = report["ticks"].as_u64().expect("ticks");
    assert!(
        (5 * 2000..=5 * 2001).contains(&ticks),
        "{ticks} ticks: {context}"
    );
    for agent in [4, 5] {
        assert!(
            out.join(format!("timing/agent-{agent}.hlog")).is_file(),
            "agent {agent}'s interval log came home"
        );
    }
    // Each host's agents with the probe that ran beside them there: the verdict's figures.
    let hosts = report["hosts"].as_array().expect("hosts in the report");
    let names: Vec<&str> = hosts.iter().filter_map(|h| h["host"].as_str()).collect();
    assert_eq!(names, ["(coordinator)", "b"], "{context}");
    for (host, agents) in hosts.iter().zip([[1, 2, 3].as_slice(), &[4, 5]]) {
        assert_eq!(host["agents"], serde_json::json!(agents), "{context}");
        let host_ticks = host["figures"]["ticks"].as_u64().unwrap_or(0);
        let expected = agents.len() as u64 * 2000;
        assert!(
            (expected..=expected + agents.len() as u64).contains(&host_ticks),
            "{host}: {context}"
        );
        // At 200 Hz for about 10 s, each probe thread woke near 2,000 times.
        let wake_ups = host["probe"]["wake_ups"].as_u64().unwrap_or(0);
        assert!(wake_ups > 1000, "{host}: {context}");
    }
    assert!(
        out.join("timing/host-b.probe").is_file(),
        "host b's probe came home"
    );
    // The interval lines show host b's agents while they fly, apart from this host's: each of
    // their ticks in one line, and lines before the last with both of them.
    let lines: Vec<serde_json::Value> = std::fs::read_to_string(out.join("soak-intervals.jsonl"))
        .expect("interval lines")
        .lines()
        .map(|line| serde_json::from_str(line).expect("an interval line"))
        .collect();
    let of_b = |line: &serde_json::Value| -> Option<serde_json::Value> {
        let hosts = line["other_hosts"].as_array()?;
        hosts.iter().find(|h| h["host"] == "b").cloned()
    };
    let b_ticks: u64 = lines
        .iter()
        .filter_map(of_b)
        .map(|b| b["ticks"].as_u64().unwrap_or(0))
        .sum();
    assert!((4000..=4002).contains(&b_ticks), "{b_ticks}: {lines:?}");
    let flying = &lines[..lines.len().saturating_sub(1)];
    assert!(
        flying
            .iter()
            .filter_map(of_b)
            .any(|b| b["agents_reporting"] == 2),
        "{lines:?}"
    );
    assert!(
        lines
            .iter()
            .all(|l| l["agents_reporting"].as_u64() <= Some(3)),
        "{lines:?}"
    );
    assert!(fleet_processes(&fleet).is_empty());
}

/// `bench fleet --hosts --spread-over-hosts`: six agents on a ring, three here and three on
/// host b, for 3 s at 200 Hz. `fleet.json` has a row per host with the host probe that ran
/// beside its agents there, and the table a line per host.
#[test]
fn a_fleet_bench_across_two_hosts_puts_each_hosts_agents_beside_its_own_probe() {
    let _turn = fly(Flight::Alone);
    let Some(hosts) = NetHosts::new(18) else {
        return;
    };
    let dir = temp_dir();
    let domains = EndedDomains::for_run("xbench");
    let _host = Reaped(Some(
        hosts.start_host(&domains[1], &dir.path().join("host-b")),
    ));
    let out = dir.path().join("bench");
    let output = hosts
        .coordinator(0, &domains[0])
        .args(["bench", "fleet", "--agents", "6", "--topology", "ring"])
        .args(["--rate", "200", "--duration", "3s", "--no-cyclictest"])
        .arg("--hosts")
        .arg(hosts.hosts_file(dir.path()))
        .arg("--spread-over-hosts")
        .arg("--out")
        .arg(&out)
        .output()
        .expect("coordinator bench fleet");
    let stdout = String::from_utf8_lossy(&output.stdout);
    let context = format!(
        "status {}\n{stdout}\n{}",
        output.status,
        String::from_utf8_lossy(&output.stderr)
    );
    assert!(output.status.success(), "{context}");
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("fleet.json")).expect("fleet.json"))
            .expect("fleet.json reads");
    let rows = report["cases"][0]["hosts"].as_array().expect("hosts rows");
    let placed: Vec<(&str, &serde_json::Value)> = rows
        .iter()
        .map(|h| (h["host"].as_str().unwrap_or(""), &h["agents"]))
        .collect();
    assert_eq!(
        placed,
        [
            ("(coordinator)", &serde_json::json!([1, 2, 3])),
            ("b", &serde_json::json!([4, 5, 6]))
        ],
        "{context}"
    );
    for row in rows {
        // 3 s at 200 Hz: each of the host's three agents about 600 ticks, its probe threads
        // about 600 wake-ups each.
        let ticks = row["figures"]["ticks"].as_u64().unwrap_or(0);
        assert!((1700..=1810).contains(&ticks), "{row}: {context}");
        let wake_ups = row["probe"]["wake_ups"].as_u64().unwrap_or(0);
        assert!(wake_ups > 300, "{row}: {context}");
    }
    for host in ["(coordinator)", "b"] {
        assert!(
            stdout
                .lines()
                .any(|l| l.contains(&format!("| {host:<14}")) && l.contains(" of ")),
            "no table line of host {host}: {context}"
        );
    }
}

/// A law of a build of its own (examples/custom-law) flies across hosts: host b's
/// `finite-time-coordinator host` starts `finite-time-agent`, which knows the law, and the
/// lockstep fleet is byte-equal to `simulate` of the same build.
#[test]
fn a_law_of_a_build_of_its_own_flies_across_hosts() {
    let _turn = fly(Flight::Beside);
    let Some(mut hosts) = NetHosts::new(17) else {
        return;
    };
    hosts.program = "finite-time-coordinator";
    let dir = temp_dir();
    let law_scenario = quadfleet::paths::workspace_root()
        .join("examples/custom-law/scenarios/case2-finite-time.toml");
    let text = std::fs::read_to_string(law_scenario)
        .expect("the example's scenario")
        .replace("duration_s = 160.0", "duration_s = 20.0")
        // 4,000 lockstep ticks: each waits for a round trip to host b.
        .replace("loop_rate_hz = 1000.0", "loop_rate_hz = 200.0");
    let scenario = dir.path().join("case2-finite-time.toml");
    std::fs::write(&scenario, text).expect("write the scenario");
    let (output, out, fleet) = fly_split(
        &hosts,
        dir.path(),
        &scenario,
        "xlaw",
        &["--mode", "lockstep"],
    );
    assert_success(&output);
    let simulated = dir.path().join("simulated");
    let simulate = Command::new(quadfleet::paths::binary("finite-time-coordinator"))
        .arg("simulate")
        .arg(&scenario)
        .arg("--out")
        .arg(&simulated)
        .args(["--no-plots", "--quiet"])
        .output()
        .expect("finite-time-coordinator simulate");
    assert!(
        simulate.status.success(),
        "{}",
        String::from_utf8_lossy(&simulate.stderr)
    );
    assert_eq!(summary(&out)["controller"], "finite-time");
    let flown = std::fs::read(out.join("trajectory.csv")).expect("trajectory.csv");
    let expected = std::fs::read(simulated.join("trajectory.csv")).expect("simulated");
    assert!(
        flown == expected,
        "the lockstep fleet across hosts is not byte-equal to simulate"
    );
    assert!(fleet_processes(&fleet).is_empty());
}
