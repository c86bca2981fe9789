//! A process that is not one of the fleet's, for the tests of a fleet's security: it connects
//! to a host's endpoint with the keys it is given (none, another CA's, another member's), asks
//! the host `Hello`, asks it to stop a fleet, and prints what came back as one JSON object:
//! `{"hello": "answered: ..." | "no answer: ...", "stop": ...}`.
//!
//! `fleet-stranger --connect ENDPOINT --host NAME [--keys DIR --member coordinator|host-NAME]
//! [--stop FLEET] [--timeout-s SECONDS]`

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use crosshost::control::{self, HostRequest};
use crosshost::keys::{Member, MemberKeys};
use crosshost::session::{self, Endpoints, Security};

struct Args {
    connect: String,
    host: String,
    keys: Option<(PathBuf, Member)>,
    stop: Option<String>,
    timeout: Duration,
}

fn parse_args() -> Result<Args, String> {
    let mut connect = None;
    let mut host = None;
    let mut keys_dir = None;
    let mut member = None;
    let mut stop = None;
    let mut timeout = Duration::from_secs(3);
    let mut args = std::env::args().skip(1);
    while let Some(flag) = args.next() {
        let mut value = || args.next().ok_or_else(|| format!("{flag} needs a value"));
        match flag.as_str() {
            "--connect" => connect = Some(value()?),
            "--host" => host = Some(value()?),
            "--keys" => keys_dir = Some(PathBuf::from(value()?)),
            "--member" => {
                let text = value()?;
                member = Some(match text.strip_prefix("host-") {
                    Some(name) => Member::Host(name.to_string()),
                    None if text == "coordinator" => Member::Coordinator,
                    None => return Err(format!("`{text}`: give coordinator or host-NAME")),
                });
            }
            "--stop" => stop = Some(value()?),
            "--timeout-s" => {
                let text = value()?;
                let seconds: f64 = text
                    .parse()
                    .map_err(|_| format!("`{text}` is not seconds"))?;
                timeout = Duration::from_secs_f64(seconds);
            }
            other => return Err(format!("unknown flag `{other}`")),
        }
    }
    let keys = match (keys_dir, member) {
        (Some(dir), Some(member)) => Some((dir, member)),
        (None, None) => None,
        _ => return Err("--keys and --member go together".to_string()),
    };
    Ok(Args {
        connect: connect.ok_or("--connect ENDPOINT is needed")?,
        host: host.ok_or("--host NAME is needed")?,
        keys,
        stop,
        timeout,
    })
}

fn outcome(result: Result<control::HostReply, control::AskError>) -> String {
    match result {
        Ok(reply) => format!(
            "answered: {}",
            serde_json::to_string(&reply).unwrap_or_default()
        ),
        Err(error) => format!("no answer: {error}"),
    }
}

fn main() -> ExitCode {
    let args = match parse_args() {
        Ok(args) => args,
        Err(message) => {
            eprintln!("fleet-stranger: {message}");
            return ExitCode::from(2);
        }
    };
    let security = match &args.keys {
        Some((dir, member)) => match MemberKeys::find(dir, member.clone()) {
            Ok(keys) => Security::MutualTls {
                keys,
                // Its own side lets everything through: what is tested is the other side.
                access: serde_json::json!({"enabled": false}),
            },
            Err(error) => {
                eprintln!("fleet-stranger: {error}");
                return ExitCode::from(2);
            }
        },
        None => Security::Insecure,
    };
    let session = match session::open(&Endpoints {
        connect: vec![args.connect.clone()],
        security,
        ..Endpoints::default()
    }) {
        Ok(session) => session,
        Err(error) => {
            eprintln!("fleet-stranger: {error}");
            return ExitCode::from(2);
        }
    };
    // Time for the link to come up (or to be refused).
    std::thread::sleep(Duration::from_secs(1));
    let mut report = serde_json::Map::new();
    let hello = control::ask(&session, &args.host, &HostRequest::Hello, args.timeout);
    report.insert("hello".into(), outcome(hello).into());
    if let Some(fleet) = args.stop {
        let stop = control::ask(
            &session,
            &args.host,
            &HostRequest::Stop {
                fleet,
                // Whatever the stranger may know, it is not the flight's key.
                flight_key: String::new(),
            },
            args.timeout,
        );
        report.insert("stop".into(), outcome(stop).into());
    }
    println!("{}", serde_json::Value::Object(report));
    ExitCode::SUCCESS
}
