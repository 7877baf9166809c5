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
