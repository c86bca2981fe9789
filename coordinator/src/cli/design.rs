//! `coordinator design`: H = L + Q, its eigenvalues, the gains and every closed-loop pole.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Result};
use nalgebra::Complex;
use scenario::Scenario;

use super::output::{parse_json_target, print_scenario_warnings, JsonTarget};

/// `coordinator design`'s flags.
#[derive(clap::Args)]
pub struct DesignArgs {
    /// Scenario file (TOML).
    pub scenario: PathBuf,
    /// Design K and F from these poles at min Re(lambda(H)) instead of the scenario's
    /// gains: comma-separated, e.g. "-0.0785+0.3938i,-0.0785-0.3938i,-0.005".
    #[arg(long, allow_hyphen_values = true)]
    pub poles: Option<String>,
    /// Print the design as JSON instead of the text: on stdout (`--json`, `--json -`) or into
    /// FILE (`--json FILE`; put it after the positional arguments).
    #[arg(long, value_name = "FILE", num_args = 0..=1, default_missing_value = "-", value_parser = parse_json_target)]
    pub json: Option<JsonTarget>,
}

/// `coordinator design`.
pub fn design(args: DesignArgs) -> Result<ExitCode> {
    // A refused design shows what was computed (H, eigenvalues, the poles with the failing
    // ones marked) before the error, which `main` prints with exit status 2.
    let show_refused = |refused: &control::design::RefusedDesign, message: &str| {
        if let Some(target) = &args.json {
            let value = design::refused_json(&args.scenario, refused, message);
            if let Err(error) = target.write(&value) {
                eprintln!("error: {error:#}");
            }
        } else {
            print!("{}", design::refused_text(&args.scenario, refused));
        }
    };
    let mut scenario = match Scenario::load(&args.scenario) {
        Ok(scenario) => {
            print_scenario_warnings(&scenario);
            scenario
        }
        Err(error) => {
            if let scenario::ScenarioError::Design { refused, .. } = &error {
                show_refused(refused, &error.to_string());
            }
            return Err(error.into());
        }
    };
    if let Some(poles) = args.poles {
        let poles = parse_poles(&poles)?;
        let context = format!("--poles {}", format_poles(&poles));
        scenario = match scenario.with_poles(&poles) {
            Ok(scenario) => scenario,
            Err(error) => {
                if let scenario::PolesError::Refused(refused) = &error {
                    show_refused(refused, &format!("{context}: {error}"));
                }
                return Err(anyhow::Error::new(error).context(context));
            }
        };
    }
    if let Some(target) = &args.json {
        target.write(&design::design_json(&scenario))?;
    }
    if !JsonTarget::is_stdout(&args.json) {
        print!("{}", design::design_text(&scenario));
    }
    Ok(ExitCode::SUCCESS)
}

/// "-0.0785+0.3938i,-0.0785-0.3938i,-0.005" → poles.
pub fn parse_poles(text: &str) -> Result<Vec<Complex<f64>>> {
    text.split(',').map(|p| parse_complex(p.trim())).collect()
}

pub fn parse_complex(text: &str) -> Result<Complex<f64>> {
    let bad = || anyhow::anyhow!("--poles: cannot read `{text}` as a number like -0.0785+0.3938i");
    let Some(body) = text.strip_suffix('i') else {
        return text
            .parse::<f64>()
            .map(|re| Complex::new(re, 0.0))
            .map_err(|_| bad());
    };
    // The sign that starts the imaginary part is the last + or - not at the start or after e.
    let bytes = body.as_bytes();
    let split = (1..bytes.len())
        .rev()
        .find(|&i| (bytes[i] == b'+' || bytes[i] == b'-') && !matches!(bytes[i - 1], b'e' | b'E'));
    match split {
        Some(i) => {
            let re = body[..i].parse::<f64>().map_err(|_| bad())?;
            let im_text = &body[i..];
            let im = match im_text {
                "+" => 1.0,
                "-" => -1.0,
                t => t.parse::<f64>().map_err(|_| bad())?,
            };
            Ok(Complex::new(re, im))
        }
        None => {
            if body.is_empty() {
                bail!(bad());
            }
            Ok(Complex::new(0.0, body.parse::<f64>().map_err(|_| bad())?))
        }
    }
}

pub fn format_poles(poles: &[Complex<f64>]) -> String {
    poles
        .iter()
        .map(control::design::complex_text)
        .collect::<Vec<_>>()
        .join(", ")
}
