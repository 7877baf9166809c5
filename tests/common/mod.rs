#![allow(dead_code)] // each test binary uses a part
//! What several test binaries fly alike.

/// Table 1's flight: paper-sim, seed 0, Simulink's generator.
pub const TABLE_1: [&str; 7] = [
    "sim",
    "--scenario",
    "paper-sim",
    "--seed",
    "0",
    "--rng",
    "simulink",
];

/// `runtime sim` of paper-sim's FTC1 flight into `out`.
pub fn paper_ftc1_into(out: &str) -> [&str; 7] {
    [
        "sim",
        "--scenario",
        "paper-sim",
        "--controller",
        "ftc1",
        "--out",
        out,
    ]
}

/// An exit 2 whose stderr names each of `needles`.
pub fn assert_usage(out: &std::process::Output, needles: &[&str]) {
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "exit 2 expected: {err}");
    for n in needles {
        assert!(err.contains(n), "`{n}` not in: {err}");
    }
}

/// The element of the JSON array `list` whose `name` is `name`.
pub fn named<'a>(list: &'a serde_json::Value, name: &str) -> Option<&'a serde_json::Value> {
    list.as_array()?.iter().find(|e| e["name"] == name)
}

/// Runs `c` to its end; it must succeed (else what it said fails the test).
pub fn ran(c: &mut std::process::Command, what: &str) -> std::process::Output {
    let o = c
        .output()
        .unwrap_or_else(|e| panic!("{what}: cannot start: {e}"));
    assert!(
        o.status.success(),
        "{what}: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

/// `runtime replay DIR --json` (with `extra`) of the `runtime` binary
/// `bin`: its exit code and report (a refusal prints its reason on
/// stderr, no report: that reason as a JSON string).
pub fn replay(
    bin: &std::path::Path,
    dir: &std::path::Path,
    extra: &[&str],
) -> (Option<i32>, serde_json::Value) {
    let out = std::process::Command::new(bin)
        .arg("replay")
        .arg(dir)
        .arg("--json")
        .args(extra)
        .output()
        .unwrap_or_else(|e| panic!("replay: cannot start: {e}"));
    let v = serde_json::from_slice(&out.stdout)
        .unwrap_or_else(|_| serde_json::Value::String(String::from_utf8_lossy(&out.stderr).into()));
    (out.status.code(), v)
}
