//! The real agent, plus a second publisher on its own state service that sends garbage from
//! the fault time on: non-finite values, another agent's id, an id outside the fleet, and a
//! sequence number that goes backwards, one after the other every 5 ms. Its neighbours and the
//! coordinator must reject and count them and keep flying on the agent's good states.

use std::process::ExitCode;
use std::time::Duration;

use agent::cli::{AgentCli, RunAgent};
use clap::Parser;
use ipc_types::{names, AgentStateMsg};
use runtime::transport::{self, FleetServices, FleetSizing};
use scenario::Scenario;

fn main() -> ExitCode {
    let cli = AgentCli::parse();
    let (fleet, agent_id, scenario) = (cli.fleet.clone(), cli.id, cli.scenario.clone());
    fault_agents::strike_once(&cli, move || {
        if let Err(e) = publish_garbage(&fleet, agent_id, &scenario) {
            eprintln!("garbage-agent {agent_id}: {e}");
        }
    });
    cli.run()
}

fn publish_garbage(fleet: &str, agent_id: usize, scenario: &std::path::Path) -> Result<(), String> {
    let scenario = Scenario::load(scenario).map_err(|e| e.to_string())?;
    let node_name = format!("{}/garbage", names::agent_node(fleet, agent_id));
    let node = transport::create_node(&node_name).map_err(|e| e.to_string())?;
    let services = FleetServices {
        node: &node,
        fleet,
        sizing: FleetSizing::from_scenario(&scenario),
    };
    let name = names::agent_state(fleet, agent_id);
    let service = services.agent_state(agent_id).map_err(|e| e.to_string())?;
    let publisher = transport::publisher(&service, &name).map_err(|e| e.to_string())?;
    let good = AgentStateMsg {
        agent_id: agent_id as u32,
        ..AgentStateMsg::zeroed()
    };
    let other_agent = if agent_id == 1 { 2 } else { 1 };
    let garbage = [
        AgentStateMsg {
            plant: [f64::NAN; ipc_types::PLANT_STATES],
            sequence: u64::MAX / 2,
            ..good
        },
        AgentStateMsg {
            integral: [f64::INFINITY; ipc_types::CHANNELS],
            sequence: u64::MAX / 2,
            ..good
        },
        AgentStateMsg {
            agent_id: other_agent,
            sequence: u64::MAX / 2,
            ..good
        },
        AgentStateMsg {
            agent_id: ipc_types::MAX_AGENTS as u32 + 7,
            sequence: u64::MAX / 2,
            ..good
        },
        // Finite, the right id, but a sequence number from the past.
        AgentStateMsg {
            sequence: 0,
            ..good
        },
    ];
    for message in garbage.iter().cycle() {
        let message = AgentStateMsg {
            send_time_ns: runtime::rt::monotonic_ns(),
            ..*message
        };
        transport::send(&publisher, message, &name).map_err(|e| e.to_string())?;
        std::thread::sleep(Duration::from_millis(5));
    }
    Ok(())
}
