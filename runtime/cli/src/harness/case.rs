//! A campaign file: `[campaign]` and its `[[case]]` entries, each with its
//! faults, `[case.expect]` and `[case.twin]`. Every error names the file,
//! the line and the field.

use crate::args::Usage;
use hoverguard_runtime::errors::chain;
use hoverguard_services::faults::Fault;
use hoverguard_services::ftc_control::Law;
use hoverguard_services::scenario::{OnTimeout, Scenario};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CampaignFile {
    campaign: CampaignMeta,
    #[serde(rename = "case")]
    cases: Vec<CaseFile>,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CampaignMeta {
    description: String,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Executor {
    /// The five processes (`runtime launch`): every level of fault.
    #[default]
    Launch,
    /// The lockstep flight (`runtime sim`): sensor and transport faults.
    Sim,
}

/// What a case needs of the machine; a case is skipped, with the reason,
/// where it is missing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Require {
    /// SCHED_FIFO (a `cpu_hog` that competes with the loops' priorities).
    Fifo,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
struct CaseFile {
    name: toml::Spanned<String>,
    #[serde(default)]
    description: String,
    #[serde(default = "default_scenario")]
    scenario: String,
    #[serde(default)]
    executor: Executor,
    controller: Option<Law>,
    seed: Option<u64>,
    duration_s: Option<f64>,
    on_timeout: Option<OnTimeout>,
    /// Keep the scenario's own faults (default: only the case's fly).
    #[serde(default)]
    keep_faults: bool,
    #[serde(default)]
    set: Vec<String>,
    #[serde(default)]
    requires: Vec<Require>,
    #[serde(default)]
    faults: Vec<Fault>,
    expect: Expect,
    twin: Twin,
}

fn default_scenario() -> String {
    "bebop-hover".into()
}

/// The expectations of a case. Unset ones are not checked, except the
/// defaults every launched case keeps: completed, z ≥ 0.1 m, nothing left
/// in shared memory, each fault and each recovery in the event log.
#[derive(Debug, Clone, Default, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Expect {
    /// The flight flew to its end (exit 0, a full trace).
    pub completed: Option<bool>,
    /// Lowest true height over the flight [m]: no ground contact.
    pub z_min: Option<f64>,
    /// Highest true height over the flight [m].
    pub z_max: Option<f64>,
    /// Largest |z − z_ref| over the scored window (`metric.rmse_*`) [m].
    pub max_deviation: Option<f64>,
    /// RMSE of z_ref − z over the scored window [m].
    pub rmse_max: Option<f64>,
    /// Every fault burst raised the alarm within this many seconds.
    pub detected_within_s: Option<f64>,
    /// False alarms per flight, after `metric.startup_s`.
    pub false_alarms_max: Option<f64>,
    /// Every restart had its first release sent within this many ms of the death.
    pub restart_within_ms: Option<f64>,
    /// At most this many restarts of any service.
    pub restarts_max: Option<u64>,
    /// At least this many range readings flagged invalid and rejected.
    pub rejected_min: Option<u64>,
    /// At least this many samples corrupted by the injector (seq logs).
    pub corrupted_min: Option<u64>,
    /// At most this many corrupted samples used by a consumer (seq logs).
    pub corrupt_used_max: Option<u64>,
    /// At most this many corrupt, stale, duplicated or flagged samples acted
    /// on by a consumer, by (stream, seq) (seq logs; 0 for a launch).
    pub acted_on_max: Option<u64>,
    /// At most this share of all loop releases missed its deadline.
    pub deadline_miss_share_max: Option<f64>,
    /// Nothing of the run left in /dev/shm or the iceoryx2 root.
    pub no_shm_left: Option<bool>,
    /// Each fault named by a `fault_injected` event, and each failure
    /// followed by a recovery (`rejoined`).
    pub events_logged: Option<bool>,
}

/// The mitigation a twin switches off.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Mitigation {
    /// The fault-tolerant law: the twin flies PD.
    Ftc,
    /// Rejection of invalid sensor readings (`mitigation.reject_invalid`).
    Rejection,
    /// Checksums on receive (`mitigation.verify_checksum`).
    Checksum,
    /// Restarts (`supervision.restart = "never"`).
    Restart,
    /// Holding the last sample when one is late (`timing.on_timeout = "wait"`).
    Hold,
    /// The control loops' FIFO priorities above other work (the twin's
    /// loops run at FIFO 2 and 1).
    RtPriority,
}

impl Mitigation {
    fn sets(self) -> &'static [&'static str] {
        match self {
            Mitigation::Ftc => &[],
            Mitigation::Rejection => &["mitigation.reject_invalid=false"],
            Mitigation::Checksum => &["mitigation.verify_checksum=false"],
            Mitigation::Restart => &["supervision.restart=never"],
            Mitigation::Hold => &["timing.on_timeout=wait"],
            Mitigation::RtPriority => {
                &["timing.fifo_priority_fast=2", "timing.fifo_priority_slow=1"]
            }
        }
    }

    pub fn label(self) -> &'static str {
        match self {
            Mitigation::Ftc => "ftc (twin flies pd)",
            Mitigation::Rejection => "rejection",
            Mitigation::Checksum => "checksum",
            Mitigation::Restart => "restart",
            Mitigation::Hold => "hold",
            Mitigation::RtPriority => "rt_priority",
        }
    }
}

#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct Twin {
    pub mitigation: Mitigation,
    /// More overrides of the twin only.
    #[serde(default)]
    pub set: Vec<String>,
}

/// One case, resolved: its scenario loads and both flights validate.
#[derive(Debug, Clone)]
pub struct Case {
    pub name: String,
    pub description: String,
    /// `FILE:LINE` of the case's `name`.
    pub origin: String,
    pub executor: Executor,
    pub controller: Option<Law>,
    pub seed: Option<u64>,
    pub requires: Vec<Require>,
    pub expect: Expect,
    pub twin: Twin,
    scenario: Scenario,
    twin_scenario: Scenario,
}

#[derive(Debug)]
pub struct Campaign {
    pub file: PathBuf,
    pub description: String,
    pub cases: Vec<Case>,
}

impl Case {
    pub fn scenario_of(&self, role: Role) -> anyhow::Result<Scenario> {
        Ok(match role {
            Role::Case => self.scenario.clone(),
            Role::Twin => self.twin_scenario.clone(),
        })
    }

    pub fn law_of(&self, role: Role, s: &Scenario) -> Law {
        match (role, self.twin.mitigation) {
            (Role::Twin, Mitigation::Ftc) => Law::Pd,
            _ => self.controller.unwrap_or(s.controller),
        }
    }

    /// A CPU fault (a hog) acts on a CPU, not on the case's own flight:
    /// under `--jobs` above 1 such a case and its twin fly alone.
    pub fn reaches_other_flights(&self) -> bool {
        [&self.scenario, &self.twin_scenario].iter().any(|s| {
            s.faults
                .iter()
                .any(|f| matches!(f.spec, hoverguard_services::faults::FaultSpec::Cpu(_)))
        })
    }

    pub fn skip_reason(&self, fifo: bool) -> Option<String> {
        (self.requires.contains(&Require::Fifo) && !fifo).then(|| {
            "needs SCHED_FIFO, which this user may not ask for (see `runtime doctor`)".to_string()
        })
    }

    /// The expectations in force: the file's, with the defaults of a launch.
    pub fn expectations(&self) -> Expect {
        let mut e = self.expect.clone();
        e.completed.get_or_insert(true);
        e.z_min.get_or_insert(0.1);
        if self.executor == Executor::Launch {
            e.no_shm_left.get_or_insert(true);
            e.events_logged.get_or_insert(true);
            e.acted_on_max.get_or_insert(0);
        }
        e
    }
}

impl Case {
    /// Refuses a faster clock (`inject --time-scale`) for a case whose
    /// result depends on real time: a flight or twin under `hold`, or an
    /// expectation of restart latency or deadline misses.
    pub fn check_time_scale(&self, scale: u64) -> Result<(), Usage> {
        use hoverguard_services::scenario::OnTimeout;
        let why = if [&self.scenario, &self.twin_scenario]
            .iter()
            .any(|s| s.timing.on_timeout == OnTimeout::Hold)
        {
            Some("it flies under timing.on_timeout = \"hold\"")
        } else if self.expect.restart_within_ms.is_some() {
            Some("it expects a restart latency (restart_within_ms)")
        } else if self.expect.deadline_miss_share_max.is_some() {
            Some("it expects a share of deadline misses (deadline_miss_share_max)")
        } else {
            None
        };
        match why {
            Some(why) => Err(Usage(format!(
                "--time-scale {scale}: case `{}`'s result depends on real time: {why}; fly this campaign at --time-scale 1",
                self.name
            ))),
            None => Ok(()),
        }
    }
}

/// Reads and checks a campaign file; any problem is a [`Usage`] error that
/// names the file, the line and the field.
pub fn load_campaign(path: &Path) -> anyhow::Result<Campaign> {
    let origin = path.display().to_string();
    let text = std::fs::read_to_string(path)
        .map_err(|e| Usage(format!("--campaign {origin}: cannot read: {e}")))?;
    let line_of = |at: usize| text[..at.min(text.len())].matches('\n').count() + 1;
    let f: CampaignFile = toml::from_str(&text).map_err(|e| {
        let at = e
            .span()
            .map_or(String::new(), |s| format!(":{}", line_of(s.start)));
        Usage(format!("{origin}{at}: {}", e.message().trim_end()))
    })?;
    if f.cases.is_empty() {
        return Err(Usage(format!(
            "{origin}: no [[case]]: a campaign needs at least one"
        ))
        .into());
    }
    let dir = path.parent().unwrap_or(Path::new("."));
    let mut cases: Vec<Case> = Vec::new();
    for c in f.cases {
        let line = line_of(c.name.span().start);
        let case = load_case(c, &format!("{origin}:{line}"), dir, &cases)?;
        cases.push(case);
    }
    Ok(Campaign {
        file: path.to_path_buf(),
        description: f.campaign.description,
        cases,
    })
}
/// Reads and checks one `[[case]]` (at `at`, `file:line`); `taken`: the
/// cases before it.
fn load_case(c: CaseFile, at: &str, dir: &Path, taken: &[Case]) -> anyhow::Result<Case> {
    let name = c.name.into_inner();
    let at = at.to_string();
    let bad = |field: &str, problem: String| -> anyhow::Error {
        Usage(format!("{at}: case `{name}`: field `{field}`: {problem}")).into()
    };
    if name.is_empty()
        || !name
            .chars()
            .all(|ch| ch.is_ascii_alphanumeric() || ch == '-' || ch == '_')
    {
        return Err(bad(
            "name",
            "must be letters, digits, `-` or `_` (it names a folder)".into(),
        ));
    }
    if taken.iter().any(|x| x.name == name) {
        return Err(bad("name", "another case has this name".into()));
    }
    // a scenario file is relative to the campaign file
    let scen = if hoverguard_services::scenario::builtin_text(&c.scenario).is_some() {
        c.scenario.clone()
    } else {
        dir.join(&c.scenario).display().to_string()
    };
    let base = Scenario::load(&scen).map_err(|e| bad("scenario", chain(&e)))?;
    let has_transport = c.faults.iter().any(|x| x.spec.is_transport());
    let mut s = base;
    if !c.keep_faults {
        s.faults.clear();
    }
    s.faults.extend(c.faults);
    let mut sets = Vec::new();
    if let Some(d) = c.duration_s {
        sets.push(format!("duration_s={d}"));
    }
    if let Some(p) = c.on_timeout {
        let p = match p {
            OnTimeout::Wait => "wait",
            OnTimeout::Hold => "hold",
        };
        sets.push(format!("timing.on_timeout={p}"));
    }
    sets.extend(c.set.iter().cloned());
    let origin_case = format!("{at}: case `{name}`");
    let s = s
        .with_sets(&sets)
        .and_then(|s| s.validate(&origin_case).map(|()| s))
        .map_err(|e| {
            let m = chain(&e);
            if m.starts_with(&origin_case) {
                Usage(m)
            } else {
                Usage(format!("{origin_case}: {m}"))
            }
        })?;
    if c.executor == Executor::Launch
        && has_transport
        && s.timing.on_timeout != OnTimeout::Hold
        && c.twin.mitigation != Mitigation::Hold
    {
        return Err(bad(
            "on_timeout",
            "a launched case with transport faults flies under `hold` (under `wait` a lost sample ends the run by design): write on_timeout = \"hold\"".into(),
        ));
    }
    if c.executor == Executor::Sim {
        sim_only(&c.expect, &c.twin.mitigation, &s, &bad)?;
    }
    expect_numbers(&c.expect, &bad)?;
    let mut twin_sets: Vec<String> = c
        .twin
        .mitigation
        .sets()
        .iter()
        .map(|x| x.to_string())
        .collect();
    twin_sets.extend(c.twin.set.iter().cloned());
    let twin_scenario = s
        .clone()
        .with_sets(&twin_sets)
        .map_err(|e| Usage(format!("{origin_case}: twin: {}", chain(&e))))?;
    Ok(Case {
        name,
        description: c.description,
        origin: at,
        executor: c.executor,
        controller: c.controller,
        seed: c.seed,
        requires: c.requires,
        expect: c.expect,
        twin: c.twin,
        scenario: s,
        twin_scenario,
    })
}

/// What a lockstep case may not ask: measures, mitigations and faults of
/// processes.
fn sim_only(
    e: &Expect,
    mitigation: &Mitigation,
    s: &Scenario,
    bad: &dyn Fn(&str, String) -> anyhow::Error,
) -> anyhow::Result<()> {
    for (f, set) in [
        ("restart_within_ms", e.restart_within_ms.is_some()),
        ("restarts_max", e.restarts_max.is_some()),
        ("corrupted_min", e.corrupted_min.is_some()),
        ("corrupt_used_max", e.corrupt_used_max.is_some()),
        ("acted_on_max", e.acted_on_max.is_some()),
        (
            "deadline_miss_share_max",
            e.deadline_miss_share_max.is_some(),
        ),
        ("no_shm_left", e.no_shm_left.is_some()),
        ("events_logged", e.events_logged.is_some()),
    ] {
        if set {
            return Err(bad(
                &format!("expect.{f}"),
                "is measured on processes: it needs executor = \"launch\"".into(),
            ));
        }
    }
    if matches!(
        *mitigation,
        Mitigation::Restart | Mitigation::Hold | Mitigation::RtPriority | Mitigation::Checksum
    ) {
        return Err(bad(
            "twin.mitigation",
            format!(
                "`{}` acts on processes: it needs executor = \"launch\"",
                mitigation.label()
            ),
        ));
    }
    if let Some(f) = s
        .faults
        .iter()
        .find(|f| !f.target.is_sensor() && !f.spec.is_transport())
    {
        return Err(bad(
            "faults",
            format!(
                "`{}` of `{}` needs processes: it needs executor = \"launch\"",
                f.spec.kind(),
                f.target.name()
            ),
        ));
    }
    Ok(())
}

/// Every number an expectation holds is finite and ≥ 0.
fn expect_numbers(e: &Expect, bad: &dyn Fn(&str, String) -> anyhow::Error) -> anyhow::Result<()> {
    for (f, v) in [
        ("z_min", e.z_min),
        ("z_max", e.z_max),
        ("max_deviation", e.max_deviation),
        ("rmse_max", e.rmse_max),
        ("detected_within_s", e.detected_within_s),
        ("false_alarms_max", e.false_alarms_max),
        ("restart_within_ms", e.restart_within_ms),
        ("deadline_miss_share_max", e.deadline_miss_share_max),
    ] {
        if let Some(v) = v {
            if !v.is_finite() || v < 0.0 {
                return Err(bad(
                    &format!("expect.{f}"),
                    format!("must be a finite number ≥ 0, got {v}"),
                ));
            }
        }
    }
    Ok(())
}

/// One flight of a case: the case itself or its twin.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Role {
    Case,
    Twin,
}

impl Role {
    pub fn label(self) -> &'static str {
        match self {
            Role::Case => "case",
            Role::Twin => "twin",
        }
    }
}

/// Whether this process may ask for SCHED_FIFO (a case that needs it is
/// skipped, with the reason, where it may not).
pub fn fifo_permitted() -> bool {
    let r = hoverguard_runtime::rt::probe(None, 1);
    !r.refused
        .iter()
        .any(|x| x.setting() == Some(hoverguard_runtime::rt::Setting::Fifo))
}
