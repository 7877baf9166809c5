//! `runtime inject --campaign FILE`: the fault-injection test harness. A
//! campaign is a list of cases; each case flies a scenario with its faults
//! (a `runtime launch` of the five processes, or a lockstep `runtime sim`),
//! measures the flight from what the run wrote (summary, trace, events,
//! timing, seq logs, what is left in shared memory) and checks its
//! expectations. Each case has a twin with its mitigation off, which must
//! violate at least one of them: a case cannot pass vacuously.

mod case;
pub mod chaos;
pub mod figure;
mod measure;
mod nemesis;
mod report;

pub use case::{fifo_permitted, load_campaign, Campaign, Case, Role};
pub use measure::{Measured, Point};
pub use report::{CaseReport, Report};

use anyhow::{Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::Mutex;

/// How a campaign's flights fly: at a time, and on what clock.
#[derive(Clone, Copy, Debug)]
pub struct Pace {
    /// Flights at a time.
    pub jobs: usize,
    /// The launched flights' clock against real time (`launch --time-scale`).
    pub time_scale: u64,
}

/// Runs every case of the campaign and its twin, `jobs` flights at a time
/// (a case with a CPU fault, and its twin, alone after the others), and
/// writes `report.json`, `report.md` and a figure per flight into `out`.
pub fn run(c: &Campaign, out: &Path, how: Pace, show: bool) -> Result<Report> {
    let jobs = how.jobs;
    if how.time_scale > 1 {
        for case in c
            .cases
            .iter()
            .filter(|k| k.executor == case::Executor::Launch)
        {
            case.check_time_scale(how.time_scale)?;
        }
    }
    std::fs::create_dir_all(out)
        .with_context(|| format!("cannot create --out {}", out.display()))?;
    let exe = std::env::current_exe().context("cannot find the `runtime` binary")?;
    let fifo = fifo_permitted();
    let mut flights: Vec<(usize, Role)> = Vec::new();
    for (i, case) in c.cases.iter().enumerate() {
        if case.skip_reason(fifo).is_none() {
            flights.push((i, Role::Case));
            flights.push((i, Role::Twin));
        }
    }
    let bar = if show {
        ProgressBar::new(flights.len() as u64)
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(
        ProgressStyle::with_template("{prefix} [{bar:30}] {pos}/{len} {msg}")
            .expect("template")
            .progress_chars("=> "),
    );
    bar.set_prefix("inject");
    let results: Mutex<Vec<(usize, Role, Result<measure::Measured>)>> = Mutex::new(Vec::new());
    let fly_one = |(i, role): (usize, Role)| {
        let case = &c.cases[i];
        bar.set_message(format!("{} ({})", case.name, role.label()));
        let dir = flight_dir(out, case, role);
        let m = fly(&exe, case, role, &dir, how.time_scale);
        results.lock().expect("results").push((i, role, m));
        bar.inc(1);
    };
    // `jobs` at a time, but a flight whose fault reaches the others alone
    let (alone, shared): (Vec<_>, Vec<_>) = flights
        .into_iter()
        .partition(|&(i, _)| jobs > 1 && c.cases[i].reaches_other_flights());
    let next = Mutex::new(shared.into_iter());
    std::thread::scope(|scope| {
        for _ in 0..jobs.max(1) {
            scope.spawn(|| loop {
                let Some(f) = next.lock().expect("queue").next() else {
                    break;
                };
                fly_one(f);
            });
        }
    });
    alone.into_iter().for_each(&fly_one);
    bar.finish_and_clear();
    let mut results: std::collections::BTreeMap<(usize, bool), Result<measure::Measured>> = results
        .into_inner()
        .expect("results")
        .into_iter()
        .map(|(i, r, m)| ((i, r == Role::Twin), m))
        .collect();
    let mut cases = Vec::new();
    for (i, case) in c.cases.iter().enumerate() {
        if let Some(why) = case.skip_reason(fifo) {
            cases.push(CaseReport::skipped(case, why));
            continue;
        }
        let mut of = |role: Role| -> Result<measure::Measured> {
            results
                .remove(&(i, role == Role::Twin))
                .expect("every flight ran")
        };
        let (m, t) = (of(Role::Case), of(Role::Twin));
        let r = CaseReport::judge(case, m, t);
        for (role, m) in [
            (Role::Case, &r.case_measured),
            (Role::Twin, &r.twin_measured),
        ] {
            if let Some(m) = m {
                let dir = flight_dir(out, case, role);
                if let Err(e) = figure::write_case_figure(&dir, case, role, m) {
                    eprintln!(
                        "warning: figure of `{}` ({}): {e:#}",
                        case.name,
                        role.label()
                    );
                }
            }
        }
        cases.push(r);
    }
    let report = Report::new(c, cases);
    crate::report::write_json(&out.join("report.json"), &report)?;
    hoverguard_runtime::files::write_atomic(&out.join("report.md"), report.markdown().as_bytes())
        .with_context(|| format!("cannot write {}", out.join("report.md").display()))?;
    Ok(report)
}

fn flight_dir(out: &Path, case: &Case, role: Role) -> PathBuf {
    out.join(match role {
        Role::Case => case.name.clone(),
        Role::Twin => format!("{}.twin", case.name),
    })
}

/// Flies one flight as a child `runtime` and measures what it wrote.
fn fly(
    exe: &Path,
    case: &Case,
    role: Role,
    dir: &Path,
    time_scale: u64,
) -> Result<measure::Measured> {
    if dir.exists() {
        std::fs::remove_dir_all(dir).with_context(|| format!("cannot clear {}", dir.display()))?;
    }
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let scenario = case.scenario_of(role)?;
    let file = dir.join("scenario.in.toml");
    hoverguard_runtime::files::write_atomic(&file, scenario.to_toml().as_bytes())
        .with_context(|| format!("cannot write {}", file.display()))?;
    let law = case.law_of(role, &scenario);
    let mut cmd = Command::new(exe);
    match case.executor {
        case::Executor::Launch => {
            cmd.arg("launch").arg("--out").arg(dir.join("run"));
            cmd.arg("--time-scale").arg(time_scale.to_string());
        }
        case::Executor::Sim => {
            cmd.arg("sim").arg("--out").arg(dir.join("run"));
        }
    }
    cmd.arg("--scenario")
        .arg(&file)
        .arg("--controller")
        .arg(law.name())
        .arg("--seed")
        .arg(case.seed.unwrap_or(scenario.seed).to_string());
    let log = std::fs::File::create(dir.join("runtime.log"))
        .with_context(|| format!("cannot create {}", dir.join("runtime.log").display()))?;
    let status = cmd
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log)
        .status()
        .with_context(|| format!("cannot start {}", exe.display()))?;
    measure::measure(
        case.executor,
        &scenario,
        law,
        &dir.join("run"),
        status.code(),
    )
}
