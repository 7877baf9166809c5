//! Byte goldens of what the `runtime` binary prints and writes, taken at
//! commit 9605746: Table 1's digits, one `trace.csv`, every built-in
//! scenario as `scenario show` prints it, and the campaign JSON of each
//! built-in scenario with its generator (per seed and as sums). A refactor
//! that changes any byte of these fails here.
//!
//! `HOVERGUARD_GOLDEN_WRITE=1` writes the files from the build under test
//! and then fails, so that a blessed golden never passes unseen.

use serde_json::Value;
use sha2::{Digest, Sha256};
use std::path::{Path, PathBuf};
use std::process::Command;
mod common;
use common::TABLE_1;

fn golden_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/golden")
}

fn runtime(args: &[&str]) -> Vec<u8> {
    let out = Command::new(env!("CARGO_BIN_EXE_runtime"))
        .args(args)
        .output()
        .expect("run the runtime binary");
    assert!(
        out.status.success(),
        "runtime {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out.stdout
}

/// Compares `got` with the golden file `name`, or writes it when asked.
fn check(name: &str, got: &[u8]) {
    let path = golden_dir().join(name);
    if std::env::var_os("HOVERGUARD_GOLDEN_WRITE").is_some() {
        std::fs::create_dir_all(golden_dir()).unwrap();
        std::fs::write(&path, got).unwrap();
        eprintln!("wrote {}", path.display());
        return;
    }
    let want = std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    if want != got {
        let at = want
            .iter()
            .zip(got)
            .position(|(a, b)| a != b)
            .unwrap_or(want.len().min(got.len()));
        let line = want[..at].iter().filter(|&&b| b == b'\n').count() + 1;
        panic!(
            "{name}: differs from the golden at byte {at} (line {line}); {} bytes against {}",
            got.len(),
            want.len()
        );
    }
}

/// Ends a test that wrote its goldens as a failure.
fn finish() {
    if std::env::var_os("HOVERGUARD_GOLDEN_WRITE").is_some() {
        panic!("goldens written: unset HOVERGUARD_GOLDEN_WRITE to check them");
    }
}

/// Drops the fields that say how a run went, not what it computed.
fn strip_run_facts(v: &mut Value) {
    match v {
        Value::Object(m) => {
            for k in ["elapsed_s", "threads", "commit"] {
                m.remove(k);
            }
            m.values_mut().for_each(strip_run_facts);
        }
        Value::Array(a) => a.iter_mut().for_each(strip_run_facts),
        _ => {}
    }
}

fn json_hash(args: &[&str]) -> String {
    let mut v: Value = serde_json::from_slice(&runtime(args)).expect("stdout is JSON");
    strip_run_facts(&mut v);
    let text = serde_json::to_string(&v).unwrap();
    format!("{:x}\n", Sha256::digest(text.as_bytes()))
}

#[test]
fn table_1_prints_the_same_digits() {
    let out = runtime(&TABLE_1);
    check("table1.txt", &out);
    finish();
}

#[test]
fn one_trace_csv_is_the_same_bytes() {
    let dir = std::env::temp_dir().join(format!("hoverguard-golden-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let d = dir.to_str().unwrap();
    runtime(&[&TABLE_1[..], &["--controller", "ftc1", "--out", d]].concat());
    let trace = std::fs::read(dir.join("trace.csv")).unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    check("trace-paper-sim-ftc1.csv", &trace);
    finish();
}

/// The same flight under Logical Execution Time (`timing.semantics =
/// "let"`): its own golden, taken when LET came in.
#[test]
fn the_let_trace_csv_is_the_same_bytes() {
    let dir = std::env::temp_dir().join(format!("hoverguard-golden-let-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let d = dir.to_str().unwrap();
    let args = [
        "--controller",
        "ftc1",
        "--set",
        "timing.semantics=let",
        "--out",
        d,
    ];
    runtime(&[&TABLE_1[..], &args].concat());
    let trace = std::fs::read(dir.join("trace.csv")).unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    check("trace-paper-sim-ftc1-let.csv", &trace);
    finish();
}

#[test]
fn every_builtin_scenario_shows_the_same_text() {
    for name in ["paper-sim", "paper-literal", "bebop-hover"] {
        check(
            &format!("scenario-{name}.toml"),
            &runtime(&["scenario", "show", name]),
        );
    }
    finish();
}

/// Each built-in with the generator its file names, and paper-sim with PCG
/// (the campaign the docs quote).
const CAMPAIGNS: [(&str, &str); 4] = [
    ("paper-sim", "simulink"),
    ("paper-literal", "simulink"),
    ("bebop-hover", "pcg"),
    ("paper-sim", "pcg"),
];

#[test]
fn every_builtin_campaign_gives_the_same_json() {
    for (s, rng) in CAMPAIGNS {
        let base = [
            "sim",
            "--scenario",
            s,
            "--controller",
            "all",
            "--seeds",
            "0..1000",
            "--rng",
            rng,
            "--json",
        ];
        check(
            &format!("campaign-{s}-{rng}.sha256"),
            json_hash(&base).as_bytes(),
        );
        let mut sums = base.to_vec();
        sums.push("--sums-only");
        check(
            &format!("campaign-{s}-{rng}-sums.sha256"),
            json_hash(&sums).as_bytes(),
        );
    }
    finish();
}
