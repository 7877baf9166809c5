#![allow(dead_code)] // each test binary uses a part
//! What several test binaries fly alike.

/// The turn of one run that pins loops to the control CPU (a launch, a
/// campaign, a bench): one at a time within a test binary, or one's loops
/// are the other's host. A test that fails leaves its turn.
pub fn one_at_a_time() -> std::sync::MutexGuard<'static, ()> {
    static ONE: std::sync::Mutex<()> = std::sync::Mutex::new(());
    ONE.lock().unwrap_or_else(|e| e.into_inner())
}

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

/// The tests' Python (pymavlink, MAVProxy, mcap): `HOVERGUARD_PYTHON`, else
/// setup.sh's venv.
pub fn python() -> std::path::PathBuf {
    let p = std::env::var_os("HOVERGUARD_PYTHON").map_or_else(
        || std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../target/pyenv/bin/python"),
        std::path::PathBuf::from,
    );
    assert!(
        p.exists(),
        "{}: no Python with the tests' packages; run ./scripts/setup.sh",
        p.display()
    );
    p
}

/// `flight` (an MCAP) read by the registry's Python `mcap` reader
/// (`tests/mcap/check_flight.py`) against `trace` and `expect`, the
/// messages of each stream, with `extra` arguments; what it checked.
pub fn check_mcap(
    flight: &std::path::Path,
    trace: &std::path::Path,
    expect: &serde_json::Value,
    extra: &[&std::ffi::OsStr],
) -> serde_json::Value {
    let script =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/mcap/check_flight.py");
    let e = flight.with_extension("expect.json");
    std::fs::write(&e, expect.to_string()).unwrap();
    let o = ran(
        std::process::Command::new(python())
            .arg(script)
            .arg(flight)
            .arg("--trace")
            .arg(trace)
            .arg("--expect")
            .arg(&e)
            .args(extra),
        &format!("check_flight.py {}", flight.display()),
    );
    serde_json::from_slice(&o.stdout).expect("check_flight.py prints JSON")
}

/// The samples a lockstep flight of `s` publishes on each stream its
/// trace is made of: each release of its producer, a leading producer's
/// first tick included, up to the last tick.
pub fn published_counts(s: &hoverguard_services::scenario::Scenario) -> serde_json::Value {
    let g = hoverguard_services::flight::graph_of(s);
    let sched = g.schedule(s);
    let mut m = serde_json::Map::new();
    for stream in [
        "truth",
        "altimeter",
        "imu",
        "pose",
        "fault_status",
        "v_ref",
        "thrust",
    ] {
        let (id, lead) = g.source(&sched, stream).expect("a producer");
        let n = (0..=s.last_tick())
            .filter(|&k| k < lead || sched.is_due(id, k - lead))
            .count();
        m.insert(stream.into(), n.into());
    }
    serde_json::Value::Object(m)
}
