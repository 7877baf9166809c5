//! The flights of this user that outlive their launcher: `runtime ps`,
//! `runtime attach`, `runtime stop`, and the keeper's own entry, `runtime keep`.

use super::keep::{flights, registry_of};
use crate::args::Usage;
use anyhow::{Context, Result};
use hoverguard_runtime::group::{alive, kill, Signal};
use hoverguard_runtime::keeper::{self, read_registry, registry_path, KeeperConfig};
use std::process::ExitCode;
use std::time::{Duration, Instant};

#[derive(clap::Subcommand)]
pub enum FlightCmd {
    /// List this user's running flights: run, scenario, law, flight time,
    /// mode, restarts, and whether a launcher is attached.
    Ps {
        /// Print the flights' registries as JSON on stdout.
        #[arg(long)]
        json: bool,
    },
    /// Adopt flight RUN, whose launcher left, in the foreground: its trace,
    /// events and report go on from the keeper's spool as an unbroken run's,
    /// and it exits as `launch` would. Refused (exit 2) while another
    /// supervisor is attached.
    Attach {
        run: String,
        /// Print the summary as JSON on stdout, as `launch --json`.
        #[arg(long)]
        json: bool,
    },
    /// End flight RUN as SIGINT on its launcher does (a detached flight's
    /// keeper stops its services in order); waits until it is over.
    Stop {
        run: String,
        /// Give up waiting after this many seconds (exit 1).
        #[arg(long, default_value_t = 30.0)]
        timeout: f64,
    },
    /// The keeper of one flight (started by `runtime launch`).
    #[command(hide = true)]
    Keep {
        #[arg(long)]
        config: String,
    },
}

pub fn run(cmd: FlightCmd) -> Result<ExitCode> {
    match cmd {
        FlightCmd::Ps { json } => ps(json),
        FlightCmd::Stop { run, timeout } => stop(&run, timeout),
        FlightCmd::Attach { run, json } => {
            let code = super::attach::attach(&run, json)?;
            Ok(ExitCode::from(code.clamp(0, 255) as u8))
        }
        FlightCmd::Keep { config } => {
            let cfg: KeeperConfig = serde_json::from_str(&config)
                .map_err(|e| Usage(format!("--config: not a keeper's config: {e}")))?;
            let code = keeper::serve(cfg)?;
            Ok(ExitCode::from(code.clamp(0, 255) as u8))
        }
    }
}

fn ps(json: bool) -> Result<ExitCode> {
    let v = flights();
    if json {
        println!("{}", serde_json::to_string_pretty(&v)?);
        return Ok(ExitCode::SUCCESS);
    }
    println!(
        "{:<24} {:<16} {:<5} {:>13} {:<12} {:>8}  attached",
        "run", "scenario", "law", "t [s]", "mode", "restarts"
    );
    for f in &v {
        let s = |k: &str| f[k].as_str().unwrap_or("?").to_string();
        let t = match (f["flight_s"].as_f64(), f["duration_s"].as_f64()) {
            (Some(t), Some(d)) => format!("{:.1}/{d:.1}", t.clamp(0.0, d)),
            _ => "?".into(),
        };
        let attached = match f["supervisor_pid"].as_u64() {
            Some(p) if f["attached"] == true => format!("yes (pid {p})"),
            _ if f["held"] == true => "no, a service failed: held".into(),
            _ => "no".into(),
        };
        println!(
            "{:<24} {:<16} {:<5} {:>13} {:<12} {:>8}  {attached}",
            s("run"),
            s("scenario"),
            s("controller"),
            t,
            s("mode"),
            f["restarts"].as_u64().unwrap_or(0),
        );
    }
    Ok(ExitCode::SUCCESS)
}

fn stop(run: &str, timeout_s: f64) -> Result<ExitCode> {
    let f = registry_of(run)?;
    let keeper_pid = f["keeper_pid"]
        .as_u64()
        .context("registry: no keeper_pid")? as u32;
    match f["supervisor_pid"].as_u64() {
        // the launcher stops it in order and writes its report
        Some(p) if f["attached"] == true => kill(p as u32, Signal::INT),
        _ => kill(keeper_pid, Signal::TERM),
    }
    let t0 = Instant::now();
    // over once the keeper has removed the run's files and ended
    while read_registry(&registry_path(run)).is_some() || alive(keeper_pid) {
        if t0.elapsed().as_secs_f64() > timeout_s {
            eprintln!("stop: {run} still runs after {timeout_s} s (keeper pid {keeper_pid})");
            return Ok(ExitCode::from(1));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    eprintln!("stop: {run} is over");
    Ok(ExitCode::SUCCESS)
}
