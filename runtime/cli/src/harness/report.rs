//! The verdicts of a campaign: per case and expectation, the bound, what
//! the case measured and what its twin measured; the pass/fail table, and
//! `report.json` / `report.md`.

use super::case::{Campaign, Case, Expect};
use super::measure::Measured;
use serde::Serialize;

#[derive(Clone, Debug, Serialize)]
pub struct Check {
    pub expectation: String,
    pub bound: String,
    pub case: String,
    pub case_ok: bool,
    pub twin: String,
    pub twin_ok: bool,
    /// The bound is on the host's timing (a restart's latency, the share
    /// of deadlines missed), not on the flight's values.
    pub host_timing: bool,
}

/// The expectations that bound the host's timing ([`Check::host_timing`]).
const HOST_TIMING: [&str; 2] = ["restart within [ms]", "deadline misses (share)"];

#[derive(Clone, Debug, Serialize)]
pub struct CaseReport {
    pub name: String,
    pub origin: String,
    pub description: String,
    pub mitigation_off_in_twin: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub skipped: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    pub checks: Vec<Check>,
    /// Every expectation held in the case.
    pub case_passed: bool,
    /// The twin broke at least one expectation.
    pub twin_failed: bool,
    pub passed: bool,
    pub case_measured: Option<Measured>,
    pub twin_measured: Option<Measured>,
}

#[derive(Clone, Debug, Serialize)]
pub struct Report {
    pub campaign: String,
    pub description: String,
    pub cases: Vec<CaseReport>,
    pub passed: usize,
    pub failed: usize,
    pub skipped: usize,
}

fn f(x: f64) -> String {
    if x.is_nan() {
        "NaN".into()
    } else if x.abs() >= 100.0 || x == 0.0 {
        format!("{x:.0}")
    } else {
        format!("{x:.4}")
    }
}

/// (expectation, bound, measured text, holds) for every expectation set.
fn checks(e: &Expect, m: &Measured) -> Vec<(String, String, String, bool)> {
    let mut out = Vec::new();
    let mut add =
        |n: &str, bound: String, got: String, ok: bool| out.push((n.to_string(), bound, got, ok));
    flight_checks(e, m, &mut add);
    process_checks(e, m, &mut add);
    out
}

/// Adds one check: (expectation, bound, measured text, holds).
type Add<'a> = dyn FnMut(&str, String, String, bool) + 'a;

/// What the trace and the summary show: the flight's bounds and detection.
fn flight_checks(e: &Expect, m: &Measured, add: &mut Add<'_>) {
    if let Some(want) = e.completed {
        let got = if m.completed {
            "yes".to_string()
        } else {
            format!(
                "no ({})",
                m.outcome
                    .clone()
                    .unwrap_or_else(|| format!("exit {:?}", m.exit_code))
            )
        };
        add("completed", format!("{want}"), got, m.completed == want);
    }
    if let Some(b) = e.z_min {
        add("z_min [m]", format!("≥ {b}"), f(m.z_min), m.z_min >= b);
    }
    if let Some(b) = e.z_max {
        add("z_max [m]", format!("≤ {b}"), f(m.z_max), m.z_max <= b);
    }
    if let Some(b) = e.max_deviation {
        add(
            "max |z − z_ref| [m]",
            format!("≤ {b}"),
            f(m.max_deviation),
            m.max_deviation <= b,
        );
    }
    if let Some(b) = e.rmse_max {
        add("RMSE [m]", format!("≤ {b}"), f(m.rmse), m.rmse <= b);
    }
    if let Some(b) = e.detected_within_s {
        let ok = m.bursts > 0
            && m.detection_rate == Some(1.0)
            && m.detection_latency_max_s.is_some_and(|l| l <= b);
        let got = format!(
            "{}/{} bursts, worst {}",
            (m.detection_rate.unwrap_or(0.0) * m.bursts as f64).round(),
            m.bursts,
            m.detection_latency_max_s
                .map_or("—".into(), |l| format!("{l:.2} s"))
        );
        add("detected within [s]", format!("≤ {b}"), got, ok);
    }
    if let Some(b) = e.false_alarms_max {
        add(
            "false alarms / flight",
            format!("≤ {b}"),
            f(m.false_alarms_per_flight),
            m.false_alarms_per_flight <= b,
        );
    }
}

/// The rest: restarts, rejected readings, and what only processes show
/// (corruption, deadlines, shared memory, the event log).
fn process_checks(e: &Expect, m: &Measured, add: &mut Add<'_>) {
    if let Some(b) = e.restart_within_ms {
        let worst = m.restart_ms.iter().copied().fold(f64::NAN, f64::max);
        let ok = !m.restart_ms.is_empty() && worst <= b;
        let got = if m.restart_ms.is_empty() {
            "no restart".to_string()
        } else {
            format!("{} restarts, worst {worst:.0} ms", m.restart_ms.len())
        };
        add("restart within [ms]", format!("≤ {b}"), got, ok);
    }
    if let Some(b) = e.restarts_max {
        add(
            "restarts",
            format!("≤ {b}"),
            m.restarts.to_string(),
            m.restarts <= b,
        );
    }
    if let Some(b) = e.rejected_min {
        add(
            "readings rejected",
            format!("≥ {b}"),
            m.rejected_readings.to_string(),
            m.rejected_readings >= b,
        );
    }
    if let Some(b) = e.corrupted_min {
        let n = m.corrupted.unwrap_or(0);
        add("samples corrupted", format!("≥ {b}"), n.to_string(), n >= b);
    }
    if let Some(b) = e.corrupt_used_max {
        let n = m.corrupt_used.unwrap_or(u64::MAX);
        add(
            "corrupt samples used",
            format!("≤ {b}"),
            m.corrupt_used.map_or("—".into(), |n| n.to_string()),
            n <= b,
        );
    }
    if let Some(b) = e.acted_on_max {
        let got = m.acted_on.as_ref().map_or("— (no seq logs)".into(), |a| {
            let kinds: Vec<String> = a
                .by_kind
                .iter()
                .filter(|(_, n)| **n > 0)
                .map(|(k, n)| format!("{k} {n}"))
                .collect();
            if kinds.is_empty() {
                a.total().to_string()
            } else {
                format!("{} ({})", a.total(), kinds.join(", "))
            }
        });
        let ok = m.acted_on.as_ref().is_some_and(|a| a.total() <= b);
        add("bad samples acted on", format!("≤ {b}"), got, ok);
    }
    if let Some(b) = e.deadline_miss_share_max {
        add(
            "deadline misses (share)",
            format!("≤ {b}"),
            m.deadline_miss_share
                .map_or("— (no timing written)".into(), |x| format!("{x:.4}")),
            m.deadline_miss_share.is_some_and(|x| x <= b),
        );
    }
    // a list that must be empty: `want` when it is, else what it holds
    let mut none_of = |name: &str, want: &str, list: &[String], sep: &str| {
        let ok = list.is_empty();
        let got = if ok { want.to_string() } else { list.join(sep) };
        add(name, want.into(), got, ok);
    };
    if e.no_shm_left == Some(true) {
        none_of("left in shared memory", "none", &m.shm_left, " ");
    }
    if e.events_logged == Some(true) {
        none_of("faults and recoveries logged", "all", &m.unlogged, "; ");
    }
}

impl CaseReport {
    pub fn skipped(c: &Case, why: String) -> Self {
        Self {
            name: c.name.clone(),
            origin: c.origin.clone(),
            description: c.description.clone(),
            mitigation_off_in_twin: c.twin.mitigation.label().into(),
            skipped: Some(why),
            error: None,
            checks: Vec::new(),
            case_passed: false,
            twin_failed: false,
            passed: false,
            case_measured: None,
            twin_measured: None,
        }
    }

    pub fn judge(c: &Case, m: anyhow::Result<Measured>, t: anyhow::Result<Measured>) -> Self {
        let mut r = Self::skipped(c, String::new());
        r.skipped = None;
        let (m, t) = match (m, t) {
            (Ok(m), Ok(t)) => (m, t),
            (m, t) => {
                let e = [m.err(), t.err()]
                    .into_iter()
                    .flatten()
                    .map(|e| format!("{e:#}"))
                    .collect::<Vec<_>>()
                    .join("; ");
                r.error = Some(e);
                return r;
            }
        };
        let e = c.expectations();
        let (cm, tm) = (checks(&e, &m), checks(&e, &t));
        r.checks = cm
            .into_iter()
            .zip(tm)
            .map(|((n, bound, got, ok), (_, _, tgot, tok))| Check {
                bound,
                case: got,
                case_ok: ok,
                twin: tgot,
                twin_ok: tok,
                host_timing: HOST_TIMING.contains(&n.as_str()),
                expectation: n,
            })
            .collect();
        r.case_passed = r.checks.iter().all(|x| x.case_ok);
        r.twin_failed = r.checks.iter().any(|x| !x.twin_ok);
        r.passed = r.case_passed && r.twin_failed;
        r.case_measured = Some(m);
        r.twin_measured = Some(t);
        r
    }
}

impl Report {
    pub fn new(c: &Campaign, cases: Vec<CaseReport>) -> Self {
        let skipped = cases.iter().filter(|x| x.skipped.is_some()).count();
        let passed = cases.iter().filter(|x| x.passed).count();
        Self {
            campaign: c.file.display().to_string(),
            description: c.description.clone(),
            failed: cases.len() - passed - skipped,
            passed,
            skipped,
            cases,
        }
    }

    pub fn all_passed(&self) -> bool {
        self.failed == 0
    }

    /// The pass/fail table: one row per case and expectation.
    pub fn table(&self) -> String {
        let mut rows: Vec<[String; 6]> = vec![[
            "case".into(),
            "expectation".into(),
            "bound".into(),
            "measured".into(),
            "twin (mitigation off)".into(),
            "verdict".into(),
        ]];
        for c in &self.cases {
            let unflown = (c.skipped.as_ref().map(|why| format!("SKIPPED: {why}")))
                .or_else(|| c.error.as_ref().map(|e| format!("ERROR: {e}")));
            if let Some(verdict) = unflown {
                let dash = || "—".to_string();
                rows.push([c.name.clone(), dash(), dash(), dash(), dash(), verdict]);
                continue;
            }
            for (i, x) in c.checks.iter().enumerate() {
                rows.push([
                    if i == 0 {
                        c.name.clone()
                    } else {
                        String::new()
                    },
                    x.expectation.clone(),
                    x.bound.clone(),
                    format!("{} {}", if x.case_ok { "✓" } else { "✗" }, x.case),
                    format!("{} {}", if x.twin_ok { "✓" } else { "✗" }, x.twin),
                    String::new(),
                ]);
            }
            let verdict = match (c.case_passed, c.twin_failed) {
                (true, true) => "PASS".to_string(),
                (false, _) => "FAIL: an expectation broke".to_string(),
                (true, false) => "FAIL: the twin broke none (vacuous)".to_string(),
            };
            rows.push([
                String::new(),
                format!("twin: {} off", c.mitigation_off_in_twin),
                String::new(),
                String::new(),
                String::new(),
                verdict,
            ]);
        }
        let widths: Vec<usize> = (0..6)
            .map(|i| {
                rows.iter()
                    .map(|r| r[i].chars().count())
                    .max()
                    .unwrap_or(0)
                    .min(60)
            })
            .collect();
        let mut s = String::new();
        for r in &rows {
            let cells: Vec<String> = r
                .iter()
                .zip(&widths)
                .map(|(c, w)| {
                    let n = c.chars().count();
                    format!("{c}{}", " ".repeat(w.saturating_sub(n)))
                })
                .collect();
            s.push_str(cells.join("  ").trim_end());
            s.push('\n');
        }
        s.push_str(&format!(
            "{} passed, {} failed, {} skipped\n",
            self.passed, self.failed, self.skipped
        ));
        s
    }

    pub fn markdown(&self) -> String {
        let mut s = format!(
            "# Fault-injection campaign `{}`\n\n{}\n\n| case | expectation | bound | measured | twin (mitigation off) | verdict |\n|---|---|---|---|---|---|\n",
            self.campaign, self.description
        );
        for c in &self.cases {
            if let Some(why) = &c.skipped {
                s.push_str(&format!("| {} | | | | | skipped: {why} |\n", c.name));
                continue;
            }
            if let Some(e) = &c.error {
                s.push_str(&format!("| {} | | | | | error: {e} |\n", c.name));
                continue;
            }
            for (i, x) in c.checks.iter().enumerate() {
                s.push_str(&format!(
                    "| {} | {} | {} | {} {} | {} {} | |\n",
                    if i == 0 { c.name.as_str() } else { "" },
                    x.expectation.replace('|', "\\|"),
                    x.bound,
                    if x.case_ok { "✓" } else { "✗" },
                    x.case.replace('|', "/"),
                    if x.twin_ok { "✓" } else { "✗" },
                    x.twin.replace('|', "/"),
                ));
            }
            s.push_str(&format!(
                "| | twin: {} off | | | | **{}** |\n",
                c.mitigation_off_in_twin,
                if c.passed { "PASS" } else { "FAIL" }
            ));
        }
        s.push_str(&format!(
            "\n{} passed, {} failed, {} skipped. Figures: `<case>/figure.png`, `<case>.twin/figure.png`.\n",
            self.passed, self.failed, self.skipped
        ));
        s
    }
}
