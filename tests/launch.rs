//! `runtime launch`: five real processes over real iceoryx2 shared memory on
//! real absolute-deadline threads. These tests assert behaviour (traces,
//! supervision, shutdown, cleanup), never timing, except where the issue
//! names a bound on supervision itself.

use hoverguard_runtime::clock::monotonic_ns;
use hoverguard_runtime::group::Signal;
use hoverguard_services::ftc_control::Law;
use hoverguard_services::process::host::{RtMode, ServiceArgs};
use hoverguard_services::rng::RngKind;
use serde_json::Value;
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};
mod common;

/// The start-up lead these flights take: the group is ready about 300 ms
/// after the launcher starts it (each loop logs `ready … before the epoch`),
/// and a test needs no more than that and a margin; the default's 1 s
/// would cost half a second a flight.
const QUICK_START: &str = "timing.startup_ms=500";

/// A launch test's hold on the machine: one flight at a time, and the
/// shared memory as it was before, to find nothing of the run left after.
struct Alone {
    _serial: std::sync::MutexGuard<'static, ()>,
    before: BTreeSet<String>,
}

/// The turn of one group on the machine: they share the CPUs and the
/// shared-memory folders.
fn serial() -> std::sync::MutexGuard<'static, ()> {
    common::one_at_a_time()
}

impl Alone {
    fn new() -> Self {
        Self {
            _serial: serial(),
            before: shm_files(),
        }
    }

    /// Alone, in a fresh folder of the test's own (see [`tmp`]).
    fn in_tmp(name: &str) -> (Self, PathBuf) {
        let alone = Self::new();
        (alone, tmp(name))
    }

    /// Nothing of this test's runs is left: no file that was not there
    /// before. (A run of a dead owner found before may be gone: a launch
    /// removes those.)
    fn assert_clean(&self, what: &str) {
        let left: BTreeSet<String> = shm_files().difference(&self.before).cloned().collect();
        assert!(left.is_empty(), "{what}: {left:?}");
    }
}

/// The flight graph's services, plant first (from the graph itself).
fn services() -> Vec<&'static str> {
    let s = hoverguard_services::scenario::Scenario::load("bebop-hover").unwrap();
    let mut v = hoverguard_services::flight::flight_graph().stop_order(&s);
    v.reverse();
    v
}

/// The folder of `runtime` and the five service binaries: beside the test's
/// own build, or `HOVERGUARD_BIN_DIR` (CI copies them where a normal user may
/// run them).
fn bin_dir() -> PathBuf {
    match std::env::var_os("HOVERGUARD_BIN_DIR") {
        Some(d) => PathBuf::from(d),
        None => Path::new(env!("CARGO_BIN_EXE_runtime"))
            .parent()
            .unwrap()
            .to_path_buf(),
    }
}

fn bin(name: &str) -> PathBuf {
    bin_dir().join(name)
}

/// `runtime launch` with the tests' start-up lead.
fn launch_cmd() -> Command {
    let mut c = Command::new(runtime_bin());
    c.args(["launch", "--set", QUICK_START]);
    c
}

fn runtime_bin() -> PathBuf {
    bin("runtime")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("hoverguard-launch-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn euid() -> u32 {
    rustix::process::geteuid().as_raw()
}

/// What iceoryx2 keeps for `uid`: its segments in /dev/shm (hoverguard's
/// `hg…_` prefixes, or iceoryx2's default `iox2_`, owned by that uid) and
/// the run folders in that user's iceoryx2 root.
fn shm_files_of(uid: u32, root: &Path) -> BTreeSet<String> {
    use std::os::unix::fs::MetadataExt;
    let mut out = BTreeSet::new();
    for e in std::fs::read_dir("/dev/shm").unwrap().flatten() {
        let n = e.file_name().to_string_lossy().to_string();
        let owner = e.metadata().map(|m| m.uid()).ok();
        if (n.starts_with("hg") && owner == Some(uid))
            || (n.starts_with("iox2_") && owner == Some(uid) && !n.ends_with("global_mgmt"))
        {
            out.insert(e.path().display().to_string());
        }
    }
    for e in std::fs::read_dir(root).into_iter().flatten().flatten() {
        out.insert(e.path().display().to_string());
    }
    out
}

fn shm_files() -> BTreeSet<String> {
    shm_files_of(euid(), &hoverguard_runtime::space::user_root().0)
}

/// Every service of a finished launch ended by itself, or by the launcher's
/// own shutdown, or by a signal the test sent (`sent_by_test`): none died by
/// a signal nobody sent (a SIGSEGV, an abort).
fn assert_no_foreign_signal(summary: &Value, sent_by_test: &[&str]) {
    for e in summary["services"]
        .as_array()
        .expect("summary lists the services")
    {
        let name = e["name"].as_str().unwrap();
        if let Some(sig) = e["signal"].as_i64() {
            assert!(
                e["signal_sent_by_launcher"] == true || sent_by_test.contains(&name),
                "`{name}` died by signal {sig}, which neither the test nor the launcher sent: {e}"
            );
        }
    }
}

fn summary_of(dir: &Path) -> Value {
    let f = dir.join("summary.json");
    serde_json::from_str(
        &std::fs::read_to_string(&f).unwrap_or_else(|e| panic!("{}: {e}", f.display())),
    )
    .unwrap()
}

/// (pid, name, state) of the services of launcher `launcher` (the
/// children of its keeper).
fn children(launcher: u32) -> Vec<(u32, String, char)> {
    hoverguard_runtime::group::services_of(launcher)
}

fn alive(pid: u32) -> bool {
    hoverguard_runtime::group::alive(pid)
}

/// A running `runtime launch`. Dropped unfinished (a test failed while it
/// flew), it stops the flight in order, so that nothing of it is left for
/// the next test to find.
struct Launched(Option<Child>);

impl Launched {
    fn id(&self) -> u32 {
        self.0.as_ref().map_or(0, Child::id)
    }
}

impl Drop for Launched {
    fn drop(&mut self) {
        if let Some(c) = self.0.take() {
            signal(c.id() as i32, Signal::TERM);
            // read its pipes to the end, so that its last words never block it
            let _ = c.wait_with_output();
        }
    }
}

fn spawn_launch(args: &[&str], cwd: &Path) -> Launched {
    Launched(Some(
        launch_cmd()
            .args(args)
            .current_dir(cwd)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("start runtime launch"),
    ))
}

/// Waits until the launcher has its five children; returns them by name.
fn wait_for_group(launcher: u32) -> Vec<(u32, String, char)> {
    wait_for_n(launcher, 5)
}

/// Waits until the launcher has `n` children, each past its exec: a child
/// still named `runtime` is forked but not yet its service.
fn wait_for_n(launcher: u32, n: usize) -> Vec<(u32, String, char)> {
    let t0 = Instant::now();
    loop {
        let c = children(launcher);
        let execed = c.iter().all(|k| k.1 != "runtime");
        if (c.len() == n && execed) || t0.elapsed() > Duration::from_secs(10) {
            return c;
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// A service's command line for a process the test starts itself (FTC1,
/// seed 0, no real time), written by the services' own `ServiceArgs`.
fn service_args(
    scenario: &Path,
    rng: RngKind,
    epoch_ns: u64,
    run: &str,
    out: &Path,
    schema_version: u32,
) -> Vec<String> {
    ServiceArgs {
        scenario: scenario.to_path_buf(),
        controller: Law::Ftc1,
        seed: 0,
        rng,
        epoch_ns,
        run: run.to_string(),
        out: out.to_path_buf(),
        rt: RtMode::Off,
        schema_version,
        incarnation: 0,
        restore: None,
        time_scale: 1,
    }
    .to_args()
}

fn finish(mut l: Launched) -> Output {
    let child = l.0.take().expect("a launcher not yet finished");
    child.wait_with_output().expect("launcher output")
}

/// `out` of a run that had to succeed (`why` and its stderr otherwise).
fn succeeded(out: Output, why: &str) -> Output {
    assert!(
        out.status.success(),
        "{why}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// The `--json` summary of a launch that had to succeed, with no service
/// dead by a signal nobody sent.
fn json_summary(out: Output) -> Value {
    let out = succeeded(out, "the launch");
    let s: Value = serde_json::from_slice(&out.stdout).expect("--json prints the summary");
    assert_no_foreign_signal(&s, &[]);
    s
}

#[test]
fn default_launch_flies_five_processes() {
    let (alone, cwd) = Alone::in_tmp("default");
    // the default flight, whose claim is data (the trace under `wait`, the
    // outputs), on a clock eight times real time
    let child = spawn_launch(&["--time-scale", "8"], &cwd);
    let pid = child.id();
    let kids = wait_for_group(pid);
    let mut names: Vec<String> = kids.iter().map(|k| k.1.clone()).collect();
    names.sort();
    let mut want: Vec<String> = services().iter().map(|s| s.to_string()).collect();
    want.sort();
    assert_eq!(
        names, want,
        "the five services run as children of `runtime`"
    );
    let out = finish(child);
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "stdout:\n{stdout}\nstderr:\n{stderr}");
    // without a terminal, progress comes as plain lines: time flown, mode, alarms
    assert!(
        stderr
            .lines()
            .any(|l| l.starts_with("launch: t ") && l.contains("mode") && l.contains("alarms")),
        "{stderr}"
    );
    // the timing table reports period and wake-up lateness of every loop
    for needle in [
        "ftc_control.inner (100 Hz)",
        "ftc_control.outer (15 Hz)",
        "period",
        "lateness",
        "end to end",
        "budget",
    ] {
        assert!(
            stdout.contains(needle),
            "`{needle}` missing from:\n{stdout}"
        );
    }
    let dir = cwd.join("out/launch");
    let s: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["scenario"], "bebop-hover");
    assert_no_foreign_signal(&s, &[]);
    assert_eq!(s["controller"], "ftc1");
    let listed: BTreeSet<u64> = s["services"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["pid"].as_u64().unwrap())
        .collect();
    let seen: BTreeSet<u64> = kids.iter().map(|k| k.0 as u64).collect();
    assert_eq!(
        listed, seen,
        "summary.json lists every service with its pid"
    );
    assert!(
        s["flight"]["controllers"]["ftc1"]["rmse"]["mean"]
            .as_f64()
            .unwrap()
            > 0.0
    );
    let trace = std::fs::read_to_string(dir.join("trace.csv")).unwrap();
    assert_eq!(trace.lines().count(), 3002, "header + 3001 ticks");
    for n in services() {
        assert!(
            dir.join("logs").join(format!("{n}.log")).is_file(),
            "log of {n}"
        );
        assert!(
            dir.join("timing").join(format!("{n}.json")).is_file(),
            "timing of {n}"
        );
    }
    assert!(dir.join("timing/ftc_control.inner.lateness.hgrm").is_file());
    assert!(dir.join("timing/plant.end_to_end.hgrm").is_file());
    assert!(dir.join("fig7_detection.png").is_file() && dir.join("fig8_control.svg").is_file());
    // the flight is the lockstep flight: same scenario, law and seed
    assert_eq!(
        sim_bebop("ftc1", &cwd.join("sim")),
        trace,
        "bebop-hover: processes = lockstep"
    );
    counterfactual_is_the_other_law_s_lockstep_run(&dir, &cwd, &trace);
    alone.assert_clean("nothing of the run is left in shared memory");
}

/// `runtime sim` of bebop-hover with `law`, written to `out`: its trace.
fn sim_bebop(law: &str, out: &Path) -> String {
    let o = Command::new(runtime_bin())
        .args([
            "sim",
            "--scenario",
            "bebop-hover",
            "--controller",
            law,
            "--out",
        ])
        .arg(out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    std::fs::read_to_string(out.join("trace.csv")).unwrap()
}

/// `runtime replay --controller ftc2` of an FTC1 flight first diverges
/// where the two laws' lockstep runs first differ (v_ref), and flies
/// FTC2's RMSE; the same law replays identical.
fn counterfactual_is_the_other_law_s_lockstep_run(dir: &Path, cwd: &Path, ftc1: &str) {
    let other = cwd.join("sim-ftc2");
    let ftc2 = sim_bebop("ftc2", &other);
    let col = ftc1
        .lines()
        .next()
        .unwrap()
        .split(',')
        .position(|c| c == "v_ref")
        .unwrap();
    let v_ref = |l: &str| l.split(',').nth(col).unwrap().to_string();
    let first = ftc1
        .lines()
        .skip(1)
        .zip(ftc2.lines().skip(1))
        .position(|(a, b)| v_ref(a) != v_ref(b))
        .expect("FTC1 and FTC2 differ somewhere") as u64;
    let replay = |extra: &[&str]| common::replay(&runtime_bin(), dir, extra);
    let (code, same) = replay(&[]);
    assert_eq!(
        (code, &same["identical"]),
        (Some(0), &Value::Bool(true)),
        "{same}"
    );
    let (code, r) = replay(&["--controller", "ftc2"]);
    assert_eq!(code, Some(0), "{r}");
    let d = &r["first_divergence"];
    assert_eq!(
        (d["tick"].as_u64(), d["stream"].as_str()),
        (Some(first), Some("v_ref")),
        "{r}"
    );
    let s: Value =
        serde_json::from_str(&std::fs::read_to_string(other.join("summary.json")).unwrap())
            .unwrap();
    let c = &r["counterfactual"];
    assert_eq!(
        c["replayed"]["rmse"], s["controllers"]["ftc2"]["rmse"]["mean"],
        "{r}"
    );
    assert_eq!(c["recorded"]["law"], "ftc1", "{r}");
    // its figures of both traces, and its trace: FTC2's lockstep run's
    let figs = PathBuf::from(c["figures"].as_str().unwrap());
    for f in ["fig7_detection.png", "fig8_control.png", "fig8_control.svg"] {
        assert!(std::fs::metadata(figs.join(f)).unwrap().len() > 1000, "{f}");
    }
    assert_eq!(
        std::fs::read_to_string(figs.join("trace.csv")).unwrap(),
        ftc2
    );
    let (code, why) = replay(&["--set", "plant.mass=2"]);
    assert_eq!(code, Some(2), "the plant is the recorded world: {why}");
    assert!(
        why.to_string()
            .contains("`plant.mass` changes the recorded world"),
        "{why}"
    );
}

#[test]
fn paper_sim_as_five_processes_equals_the_lockstep_run_and_table_1() {
    let _g = serial();
    let cwd = tmp("paper");
    // the claim is data (under `wait`): on a clock eight times real time
    let s = json_summary(finish(spawn_launch(
        &[
            "--scenario",
            "paper-sim",
            "--controller",
            "ftc1",
            "--out",
            "run",
            "--json",
            "--time-scale",
            "8",
        ],
        &cwd,
    )));
    assert_eq!(
        s["time_scale"], 8,
        "the summary says its clock was not real time"
    );
    let rmse = s["flight"]["controllers"]["ftc1"]["rmse"]["mean"]
        .as_f64()
        .unwrap();
    assert!(
        (rmse / 0.0172 - 1.0).abs() < 0.02,
        "FTC1 as five processes: {rmse} vs Table 1 0.0172"
    );
    let sim = Command::new(runtime_bin())
        .args(common::paper_ftc1_into(cwd.join("sim").to_str().unwrap()))
        .output()
        .unwrap();
    assert!(sim.status.success());
    let a = std::fs::read_to_string(cwd.join("run/trace.csv")).unwrap();
    let b = std::fs::read_to_string(cwd.join("sim/trace.csv")).unwrap();
    assert_eq!(a.lines().count(), 3002);
    for (i, (x, y)) in a.lines().zip(b.lines()).enumerate() {
        assert_eq!(x, y, "trace.csv differs at line {i}");
    }
}

#[test]
fn sigint_stops_every_child_within_a_second_and_leaves_no_shared_memory() {
    let (alone, cwd) = Alone::in_tmp("sigint");
    let child = spawn_launch(&["--out", "run"], &cwd);
    let pid = child.id();
    let kids = wait_for_group(pid);
    assert_eq!(kids.len(), 5);
    std::thread::sleep(Duration::from_millis(2500)); // mid-flight: past the epoch
    signal(pid as i32, Signal::INT);
    let t0 = Instant::now();
    while kids.iter().any(|k| alive(k.0)) && t0.elapsed() < Duration::from_secs(3) {
        std::thread::sleep(Duration::from_millis(5));
    }
    let took = t0.elapsed();
    let out = finish(child);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        took < Duration::from_secs(1),
        "children took {took:?} to exit; {stderr}"
    );
    assert_eq!(
        out.status.code(),
        Some(128 + Signal::INT.as_raw()),
        "{stderr}"
    );
    assert!(stderr.contains("stopped by SIGINT"), "{stderr}");
    assert_no_foreign_signal(&summary_of(&cwd.join("run")), &[]);
    alone.assert_clean("nothing left under /dev/shm or /tmp/iceoryx2");
}

#[test]
fn sigkill_of_a_child_under_restart_never_is_named_and_stops_the_group() {
    let (alone, cwd) = Alone::in_tmp("sigkill");
    let child = spawn_launch(
        &["--out", "run", "--set", "supervision.restart=never"],
        &cwd,
    );
    let pid = child.id();
    let kids = wait_for_group(pid);
    std::thread::sleep(Duration::from_millis(2500));
    let victim = kids
        .iter()
        .find(|k| k.1 == "sensors")
        .expect("sensors runs")
        .0;
    let killed_at = monotonic_ns();
    signal(victim as i32, Signal::KILL);
    let out = finish(child);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{stderr}");
    let line = stderr
        .lines()
        .find(|l| l.starts_with("error: service `sensors`"))
        .unwrap_or_else(|| panic!("{stderr}"));
    assert!(line.contains("SIGKILL"), "{line}");
    let seen: u64 = line
        .split("CLOCK_MONOTONIC ")
        .nth(1)
        .unwrap()
        .split(' ')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    assert!(
        seen >= killed_at && seen - killed_at < 100_000_000,
        "noticed {} ms after the kill",
        (seen - killed_at) / 1_000_000
    );
    assert!(kids.iter().all(|k| !alive(k.0)), "the group was stopped");
    let summary = summary_of(&cwd.join("run"));
    assert_no_foreign_signal(&summary, &["sensors"]);
    let sensors = common::named(&summary["services"], "sensors").unwrap();
    assert_eq!(
        sensors["signal"],
        Signal::KILL.as_raw(),
        "summary.json names the signal: {sensors}"
    );
    alone.assert_clean("the dead node's shared memory was removed");
}

#[test]
fn a_schema_version_mismatch_is_refused_at_connection() {
    let alone = Alone::new();
    let dir = tmp("schema");
    let scenario = dir.join("scenario.toml");
    let show = Command::new(runtime_bin())
        .args(["scenario", "show", "paper-sim"])
        .output()
        .unwrap();
    std::fs::write(&scenario, &show.stdout).unwrap();
    let run = format!("schema-{}", std::process::id());
    let epoch = monotonic_ns() + 30_000_000_000;
    let args = |v: u32| service_args(&scenario, RngKind::Simulink, epoch, &run, &dir, v);
    let mut plant = Command::new(bin("plant"))
        .args(args(1))
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // wait until the plant's streams exist
    std::thread::sleep(Duration::from_millis(500));
    let sensors = Command::new(bin("sensors")).args(args(2)).output().unwrap();
    let err = String::from_utf8_lossy(&sensors.stderr);
    assert_eq!(sensors.status.code(), Some(2), "{err}");
    assert!(
        err.contains("stream `truth`")
            && err.contains("version 2 here")
            && err.contains("created with version 1"),
        "{err}"
    );
    signal(plant.id() as i32, Signal::TERM);
    let st = plant.wait().unwrap();
    assert!(st.success(), "the plant stops cleanly on SIGTERM");
    alone.assert_clean("nothing of the run is left");
}

#[test]
fn bad_launch_input_exits_2() {
    let cwd = tmp("badlaunch");
    let refused = |args: &[&str], needles: &[&str]| {
        common::assert_usage(&finish(spawn_launch(args, &cwd)), needles)
    };
    // the old path still sets the phase; the error names the new one
    refused(
        &["--set", "timing.phase_inner_us=20000"],
        &["timing.phase_us.inner", "tick"],
    );
    refused(&["--scenario", "nowhere.toml"], &[]);
    // a faster clock only where the flight is data
    refused(
        &["--time-scale", "4", "--set", "timing.on_timeout=hold"],
        &["--time-scale 4", "hold"],
    );
    refused(&["--time-scale", "0"], &[]);
}

/// A normal user to fly as, from root: `HOVERGUARD_TEST_USER`, by default
/// `hoverguard`, created (without a home) if missing.
fn test_user() -> (String, u32) {
    let name = std::env::var("HOVERGUARD_TEST_USER").unwrap_or_else(|_| "hoverguard".into());
    let uid = |n: &str| -> Option<u32> {
        let o = Command::new("id").args(["-u", n]).output().ok()?;
        String::from_utf8_lossy(&o.stdout)
            .trim()
            .parse()
            .ok()
            .filter(|_| o.status.success())
    };
    if uid(&name).is_none() {
        let st = Command::new("useradd")
            .args(["--no-create-home", "--shell", "/usr/sbin/nologin", &name])
            .status()
            .unwrap();
        assert!(st.success(), "cannot create the test user `{name}`");
    }
    let u = uid(&name).unwrap();
    assert_ne!(u, 0, "HOVERGUARD_TEST_USER must not be root");
    (name, u)
}

/// The binaries, copied where any user may run them (the build may sit in
/// root's home, which a normal user cannot enter).
fn shared_bin_dir() -> PathBuf {
    use std::os::unix::fs::PermissionsExt;
    let d = std::env::temp_dir().join(format!("hoverguard-bin-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    std::fs::set_permissions(&d, std::fs::Permissions::from_mode(0o755)).unwrap();
    for n in std::iter::once("runtime").chain(services()) {
        let to = d.join(n);
        if !to.exists() {
            std::fs::copy(bin(n), &to).unwrap();
        }
    }
    d
}

/// A folder the user owns, for a flight's output.
fn user_dir(name: &str, uid: u32) -> PathBuf {
    let d = tmp(name);
    if uid != euid() {
        // no gid: the group stays as it is
        std::os::unix::fs::chown(&d, Some(uid), None).unwrap();
    }
    d
}

/// `runtime ARGS` as `user` (None: this process's user), in `cwd`.
fn runtime_as(user: Option<&str>, bins: &Path, cwd: &Path, args: &[&str]) -> Command {
    let mut c = match user {
        Some(u) => {
            let mut c = Command::new("runuser");
            c.args(["-u", u, "--"]).arg(bins.join("runtime"));
            c
        }
        None => Command::new(bins.join("runtime")),
    };
    c.args(args)
        .current_dir(cwd)
        .env_remove("XDG_RUNTIME_DIR")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped());
    c
}

/// `runtime doctor` predicts `runtime launch --rt`: exit 0 with exit 0, and
/// exit 1 with exit 2. Run as this process's user and, from root, as a
/// normal user too.
#[test]
fn doctor_predicts_launch_rt() {
    let _g = serial();
    let mut users: Vec<Option<(String, u32)>> = vec![None];
    if euid() == 0 {
        users.push(Some(test_user()));
    }
    let bins = if euid() == 0 {
        shared_bin_dir()
    } else {
        bin_dir()
    };
    for u in users {
        let (name, uid) = u.clone().map_or((None, euid()), |(n, i)| (Some(n), i));
        let cwd = user_dir(&format!("doctor-{uid}"), uid);
        let doc = runtime_as(name.as_deref(), &bins, &cwd, &["doctor", "--json"])
            .output()
            .unwrap();
        let report: Value = serde_json::from_slice(&doc.stdout).unwrap_or_else(|e| {
            panic!(
                "doctor --json: {e}: {}",
                String::from_utf8_lossy(&doc.stderr)
            )
        });
        let checks = report["checks"].as_array().unwrap();
        for what in [
            "kernel",
            "preempt mode",
            "memory lock",
            "CAP_SYS_NICE",
            "CAP_IPC_LOCK",
            "/dev/cpu_dma_latency",
            "CPU frequency governor",
            "idle states",
            "SMT",
            "isolated CPUs",
            "nohz_full",
            "IRQ affinity",
            "iceoryx2 root",
            "/dev/shm",
        ] {
            assert!(
                checks.iter().any(|c| c["check"] == what),
                "doctor checks {what}: {report}"
            );
        }
        assert!(checks
            .iter()
            .any(|c| c["check"].as_str().unwrap().starts_with("SCHED_FIFO")));
        // every failing line names its fix
        assert!(
            checks
                .iter()
                .filter(|c| c["verdict"] == "fail")
                .all(|c| !c["fix"].as_str().unwrap().is_empty()),
            "{report}"
        );
        let launch = runtime_as(
            name.as_deref(),
            &bins,
            &cwd,
            &[
                "launch",
                "--set",
                QUICK_START,
                "--rt",
                "--duration",
                "2",
                "--out",
                "run",
            ],
        )
        .output()
        .unwrap();
        let err = String::from_utf8_lossy(&launch.stderr);
        match doc.status.code() {
            Some(0) => {
                assert_eq!(report["rt_ready"], true);
                assert_eq!(
                    launch.status.code(),
                    Some(0),
                    "doctor said ready (uid {uid}); launch --rt: {err}"
                );
                assert_no_foreign_signal(&summary_of(&cwd.join("run")), &[]);
            }
            Some(1) => {
                assert_eq!(report["rt_ready"], false);
                assert_eq!(
                    launch.status.code(),
                    Some(2),
                    "doctor said not ready (uid {uid}); launch --rt: {err}"
                );
                // the refusal names the setting that doctor failed
                let failed: Vec<&str> = checks
                    .iter()
                    .filter(|c| c["verdict"] == "fail")
                    .map(|c| c["check"].as_str().unwrap())
                    .collect();
                let named = failed.iter().any(|f| {
                    (f.starts_with("SCHED_FIFO") && err.contains("SCHED_FIFO"))
                        || (*f == "memory lock" && err.contains("mlockall"))
                        || (*f == "/dev/cpu_dma_latency" && err.contains("cpu_dma_latency"))
                });
                assert!(
                    named,
                    "launch --rt names a setting doctor failed ({failed:?}): {err}"
                );
            }
            other => panic!(
                "doctor exited {other:?}: {}",
                String::from_utf8_lossy(&doc.stderr)
            ),
        }
        // XDG_RUNTIME_DIR was removed: the per-uid fallback
        let root = PathBuf::from(format!("/tmp/hoverguard-{uid}"));
        assert!(
            shm_files_of(uid, &root).is_empty(),
            "uid {uid} left {:?}",
            shm_files_of(uid, &root)
        );
    }
}

/// Root, then a normal user, then root again, then both at once: each flight
/// exits 0, no service dies by a signal, and neither leaves anything in
/// /dev/shm or in its iceoryx2 root. Needs root (CI runs it as root; the
/// normal-user pass skips it by name).
#[test]
fn root_and_a_normal_user_fly_in_turn_and_together() {
    let _g = serial();
    assert_eq!(euid(), 0, "this test switches users: run it as root (the normal-user pass skips it with --skip root_and_a_normal_user)");
    let (user, uid) = test_user();
    let bins = shared_bin_dir();
    // iceoryx2's default root, as root's own iceoryx2 programs leave it (0750):
    // it used to stop every other user's node
    let default_root = Path::new("/tmp/iceoryx2");
    let made_default_root = !default_root.exists();
    if made_default_root {
        use std::os::unix::fs::DirBuilderExt;
        std::fs::DirBuilder::new()
            .mode(0o750)
            .create(default_root)
            .unwrap();
    }
    let user_root = PathBuf::from(format!("/tmp/hoverguard-{uid}"));
    // XDG_RUNTIME_DIR is removed for these flights: the per-uid fallback
    let root_root = PathBuf::from("/tmp/hoverguard-0");
    let flight = |who: Option<&str>, tag: &str| -> (Child, PathBuf) {
        let owner = if who.is_some() { uid } else { 0 };
        let cwd = user_dir(tag, owner);
        let c = runtime_as(
            who,
            &bins,
            &cwd,
            &[
                "launch",
                "--set",
                QUICK_START,
                "--scenario",
                "paper-sim",
                "--duration",
                "2",
                "--out",
                "run",
            ],
        )
        .spawn()
        .unwrap();
        (c, cwd)
    };
    let check = |(c, cwd): (Child, PathBuf), tag: &str| {
        let out = c.wait_with_output().unwrap();
        assert!(
            out.status.success(),
            "{tag}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let s = summary_of(&cwd.join("run"));
        assert_no_foreign_signal(&s, &[]);
        assert_eq!(
            std::fs::read_to_string(cwd.join("run/trace.csv"))
                .unwrap()
                .lines()
                .count(),
            202,
            "{tag}: a whole trace"
        );
    };
    let clean = |tag: &str| {
        assert!(
            shm_files_of(0, &root_root).is_empty(),
            "after {tag}, root left {:?}",
            shm_files_of(0, &root_root)
        );
        assert!(
            shm_files_of(uid, &user_root).is_empty(),
            "after {tag}, {user} left {:?}",
            shm_files_of(uid, &user_root)
        );
    };
    check(flight(None, "turn-root-1"), "root");
    clean("root");
    check(flight(Some(&user), "turn-user"), "user");
    clean("user");
    check(flight(None, "turn-root-2"), "root again");
    clean("root again");
    let a = flight(None, "both-root");
    let b = flight(Some(&user), "both-user");
    check(a, "root, together");
    check(b, "user, together");
    clean("both together");
    // the user's root is the user's own, mode 0700
    use std::os::unix::fs::MetadataExt;
    let m = std::fs::metadata(&user_root).unwrap();
    assert_eq!((m.uid(), m.mode() & 0o777), (uid, 0o700));
    if made_default_root {
        let _ = std::fs::remove_dir(default_root);
    }
}

/// With `$XDG_RUNTIME_DIR` (a desktop session) the iceoryx2 root is
/// `$XDG_RUNTIME_DIR/hoverguard`; one that belongs to another user (as after
/// `su` without `-l`) is ignored for the per-uid fallback. Either way the
/// flight leaves nothing behind.
#[test]
fn the_iceoryx2_root_follows_xdg_runtime_dir() {
    use std::os::unix::fs::PermissionsExt;
    let _g = serial();
    let cwd = tmp("xdg");
    // short: iceoryx2's sockets must fit a unix socket path
    let xdg = PathBuf::from(format!("/tmp/hgx-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&xdg);
    std::fs::create_dir_all(&xdg).unwrap();
    std::fs::set_permissions(&xdg, std::fs::Permissions::from_mode(0o700)).unwrap();
    let doctor = |xdg: &Path| -> Value {
        let o = Command::new(runtime_bin())
            .args(["doctor", "--json"])
            .env("XDG_RUNTIME_DIR", xdg)
            .output()
            .unwrap();
        serde_json::from_slice(&o.stdout).unwrap()
    };
    let root_line = |v: &Value| -> String {
        v["checks"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["check"] == "iceoryx2 root")
            .unwrap()["value"]
            .as_str()
            .unwrap()
            .to_string()
    };
    let line = root_line(&doctor(&xdg));
    assert!(
        line.starts_with(&format!(
            "{} ($XDG_RUNTIME_DIR)",
            xdg.join("hoverguard").display()
        )),
        "{line}"
    );
    let out = launch_cmd()
        .args([
            "--scenario",
            "paper-sim",
            "--duration",
            "1",
            "--no-rt",
            "--out",
            "run",
        ])
        .current_dir(&cwd)
        .env("XDG_RUNTIME_DIR", &xdg)
        .output()
        .unwrap();
    let out = succeeded(out, "the run");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains(&format!(
            "iceoryx2 files in {}",
            xdg.join("hoverguard").display()
        )),
        "{err}"
    );
    assert_no_foreign_signal(&summary_of(&cwd.join("run")), &[]);
    assert!(
        shm_files_of(euid(), &xdg.join("hoverguard")).is_empty(),
        "{:?}",
        shm_files_of(euid(), &xdg.join("hoverguard"))
    );
    // a runtime dir of another user is not ours: the per-uid fallback
    if euid() == 0 {
        let (_, uid) = test_user();
        let theirs = cwd.join("theirs");
        std::fs::create_dir_all(&theirs).unwrap();
        // no gid: the group stays as it is
        std::os::unix::fs::chown(&theirs, Some(uid), None).unwrap();
        let line = root_line(&doctor(&theirs));
        assert!(
            line.starts_with("/tmp/hoverguard-0 (per-uid fallback"),
            "{line}"
        );
    }
    // a runtime dir too long for iceoryx2's sockets is refused up front, by name
    let deep = cwd.join("d".repeat(60));
    std::fs::create_dir_all(&deep).unwrap();
    std::fs::set_permissions(&deep, std::fs::Permissions::from_mode(0o700)).unwrap();
    let out = launch_cmd()
        .args(["--duration", "1", "--out", "run2"])
        .current_dir(&cwd)
        .env("XDG_RUNTIME_DIR", &deep)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("unix socket path") && err.contains("XDG_RUNTIME_DIR"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&xdg);
}

// ---- the keeper: a flight that outlives its launcher ----

/// `runtime ps --json`: this user's live flights.
fn flights() -> Vec<Value> {
    let o = common::ran(
        Command::new(runtime_bin()).args(["ps", "--json"]),
        "runtime ps --json",
    );
    serde_json::from_slice::<Value>(&o.stdout)
        .expect("ps --json")
        .as_array()
        .cloned()
        .unwrap_or_default()
}

/// The registry of the flight kept by `keeper`, as `runtime ps` shows it.
fn flight_of(keeper: u32) -> Value {
    let ps = flights();
    ps.into_iter()
        .find(|f| f["keeper_pid"] == keeper)
        .unwrap_or_else(|| panic!("keeper {keeper} not in `runtime ps`"))
}

/// Waits up to `within` for `pids` to end; true if they did.
fn all_end(pids: &[u32], within: Duration) -> bool {
    let t0 = Instant::now();
    while pids.iter().any(|p| alive(*p)) && t0.elapsed() < within {
        std::thread::sleep(Duration::from_millis(20));
    }
    !pids.iter().any(|p| alive(*p))
}

/// A detached flight's keeper, stopped if a test fails while it flies, so
/// that the next test finds nothing of it.
struct StopOnDrop(u32);

impl Drop for StopOnDrop {
    fn drop(&mut self) {
        // still that keeper (its pid not reused since)
        if hoverguard_runtime::keeper::is_keeper(self.0, None) {
            signal(self.0 as i32, Signal::TERM);
            all_end(&[self.0], Duration::from_secs(5));
        }
    }
}

/// The keeper and the services of a group up under `launcher`.
fn keeper_and_services(launcher: u32) -> (u32, Vec<u32>) {
    let kids = wait_for_group(launcher);
    assert_eq!(kids.len(), 5, "{kids:?}");
    let keeper = hoverguard_runtime::group::keeper_of(launcher).expect("a keeper");
    (keeper, kids.iter().map(|k| k.0).collect())
}

/// Each loop of each service ran releases to the flight's end.
fn every_loop_flew_to(dir: &Path, duration_s: f64) {
    for n in services() {
        let f = dir.join("timing").join(format!("{n}.json"));
        let t: Value = serde_json::from_str(&std::fs::read_to_string(&f).unwrap()).unwrap();
        for l in t["loops"].as_array().unwrap() {
            let covered = l["jobs"].as_f64().unwrap() * l["period_ns"].as_f64().unwrap() / 1e9;
            assert!(covered >= duration_s - 0.1, "{n}: {l}");
        }
    }
}

/// A detached flight's end: its keeper gone within 10 s, nothing left,
/// the event `kind` logged with `how`, and every loop flown to `duration_s`.
fn flew_to_its_end_detached(
    alone: &Alone,
    keeper: u32,
    run: &Path,
    (kind, how): (&str, &str),
    duration_s: f64,
) {
    assert!(
        all_end(&[keeper], Duration::from_secs(10)),
        "the keeper ends with the flight"
    );
    alone.assert_clean("over: nothing left");
    let ev = events_of(run);
    let logged = ev.iter().any(|e| e["event"] == kind && e["how"] == how);
    assert!(logged, "no `{kind}` by {how}: {ev:?}");
    every_loop_flew_to(run, duration_s);
}

/// A launcher killed outright (SIGKILL, no handler runs) detaches: the
/// keeper flies the flight to its end, each service ends as it would, and
/// the keeper removes the run's files.
#[test]
fn a_killed_launcher_leaves_the_flight_to_its_keeper() {
    let (alone, cwd) = Alone::in_tmp("killed-launcher");
    let child = spawn_launch(&["--out", "run", "--duration", "5"], &cwd);
    let pid = child.id();
    let (keeper, kids) = keeper_and_services(pid);
    let _flying = StopOnDrop(keeper);
    std::thread::sleep(Duration::from_millis(2500));
    signal(pid as i32, Signal::KILL);
    let _ = finish(child);
    std::thread::sleep(Duration::from_millis(300));
    assert!(kids.iter().all(|k| alive(*k)), "the services fly on");
    let f = flight_of(keeper);
    assert_eq!(
        (f["attached"].clone(), f["scenario"].clone()),
        (false.into(), "bebop-hover".into()),
        "{f}"
    );
    let table = common::ran(Command::new(runtime_bin()).arg("ps"), "runtime ps");
    let line = String::from_utf8_lossy(&table.stdout)
        .lines()
        .find(|l| f["run"].as_str().is_some_and(|r| l.starts_with(r)))
        .map(str::to_string);
    assert!(
        line.as_deref().is_some_and(|l| l.ends_with(" no")),
        "{line:?}"
    );
    assert!(
        all_end(&[keeper], Duration::from_secs(15)),
        "the keeper ends with the flight"
    );
    assert!(kids.iter().all(|k| !alive(*k)));
    alone.assert_clean("the keeper removed the run's files");
    let dir = cwd.join("run");
    let ev = events_of(&dir);
    assert!(ev.iter().any(|e| e["event"] == "detached"), "{ev:?}");
    for n in services() {
        let end = ev
            .iter()
            .find(|e| e["event"] == "exit_while_detached" && e["service"] == n);
        assert_eq!(
            end.map(|e| e["code"].clone()),
            Some(0.into()),
            "{n}: {ev:?}"
        );
    }
    assert_eq!(ev.last().unwrap()["event"], "keeper_end");
    every_loop_flew_to(&dir, 5.0);
}

/// A flight of `duration` s under `hold` (and `sets`) in `cwd`, whose
/// launcher is SIGKILLed `after_ms` after its group is up: its keeper, its
/// services, and the guard that stops the keeper if the test fails.
fn left_under_hold(
    cwd: &Path,
    duration: &str,
    sets: &[&str],
    after_ms: u64,
) -> (u32, Vec<u32>, StopOnDrop) {
    let mut args = vec!["--out", "run", "--duration", duration, "--no-rt"];
    for s in ["timing.on_timeout=hold"].iter().chain(sets) {
        args.extend(["--set", s]);
    }
    let child = spawn_launch(&args, cwd);
    let pid = child.id();
    let (keeper, kids) = keeper_and_services(pid);
    let guard = StopOnDrop(keeper);
    std::thread::sleep(Duration::from_millis(after_ms));
    signal(pid as i32, Signal::KILL);
    let _ = finish(child);
    (keeper, kids, guard)
}

/// The first event of each of `kinds` is logged, in this order.
fn logged_in_order(ev: &[Value], kinds: &[&str]) {
    let logged: Vec<&str> = ev.iter().filter_map(|e| e["event"].as_str()).collect();
    let at: Vec<usize> = (kinds.iter())
        .map(|k| {
            (logged.iter().position(|x| x == k)).unwrap_or_else(|| panic!("no {k}: {logged:?}"))
        })
        .collect();
    assert!(
        at.windows(2).all(|w| w[0] < w[1]),
        "{kinds:?} out of order: {logged:?}"
    );
}

/// `runtime attach RUN` in `cwd`, started (it flies to the flight's end).
fn spawn_attach(run: &str, cwd: &Path) -> Launched {
    Launched(Some(
        Command::new(runtime_bin())
            .args(["attach", run, "--json"])
            .current_dir(cwd)
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .expect("runtime attach"),
    ))
}

/// Deadline misses of every budget in a launch's summary.
fn misses_of(summary: &Value) -> u64 {
    (summary["verdict"].as_array().unwrap().iter())
        .map(|b| b["deadline_misses"].as_u64().unwrap())
        .sum()
}

/// Each deadline miss is accounted for: the verdict's count is every
/// loop's, and where the supervisor watched from the start (not an
/// attaching one) each is listed with its cause. How many there are is a
/// timing, not asserted: without SCHED_FIFO (CI's second pass) a loop may
/// wait a CFS slice behind the attaching supervisor (6.9 ms once), and
/// with it a stall of the whole machine still shows.
fn assert_misses_accounted(s: &Value, what: &str) {
    // how many is the host's timing (a CI run's flight lost 96 ms on every
    // loop of both CPUs at once, 10 s in): counted and printed, not asserted
    let n = misses_of(s);
    eprintln!("deadline misses, {what}: {n} ({})", s["verdict"]);
    let loops: u64 = (s["timing"].as_array().unwrap().iter())
        .flat_map(|t| t["loops"].as_array().unwrap())
        .map(|l| l["deadline_misses"].as_u64().unwrap())
        .sum();
    assert_eq!(loops, n, "{}", s["verdict"]);
    let m = &s["misses"];
    let Some(listed) = m["misses"].as_array() else {
        return;
    };
    assert_eq!(
        listed.len() as u64 + m["unlisted"].as_u64().unwrap(),
        n,
        "{m}"
    );
    assert!(listed.iter().all(|x| x["cause"].is_string()), "{m}");
}

/// The issue's test: the launcher SIGKILLed 7 s into a 20 s flight under
/// `wait`; the loops fly on detached (their misses accounted for); after 5.5 s alone
/// `runtime attach` adopts the flight (a second attach is refused, naming
/// it) and exits 0 at its end. The trace equals the lockstep run's byte
/// for byte, though the kill left a cut last line; the summary's flight
/// is the lockstep run's; the events hold the detach and the attach.
#[test]
fn a_flight_whose_launcher_was_killed_is_attached_and_loses_nothing() {
    let (alone, cwd) = Alone::in_tmp("attach-wait");
    let flight = ["--controller", "ftc1", "--duration", "14"];
    let child = spawn_launch(&[&flight[..], &["--out", "run"]].concat(), &cwd);
    let pid = child.id();
    let (keeper, _) = keeper_and_services(pid);
    let _flying = StopOnDrop(keeper);
    let epoch = Instant::now();
    std::thread::sleep(Duration::from_millis(4000));
    signal(pid as i32, Signal::KILL);
    let _ = finish(child);
    let dir = cwd.join("run");
    // a kill in the middle of a row's write leaves a cut line
    std::fs::OpenOptions::new()
        .append(true)
        .open(dir.join("trace.csv"))
        .and_then(|mut f| std::io::Write::write_all(&mut f, b"4.03,0.98"))
        .unwrap();
    // flight.mcap as the kill cut it, before the attach writes it anew
    std::fs::copy(dir.join("flight.mcap"), cwd.join("cut.mcap")).unwrap();
    let f = flight_of(keeper);
    assert_eq!(f["attached"], false, "{f}");
    let run = f["run"].as_str().unwrap().to_string();
    // detached for at least 5 s
    std::thread::sleep(Duration::from_millis(9_500).saturating_sub(epoch.elapsed()));
    let attached = spawn_attach(&run, &cwd);
    let t0 = Instant::now();
    while flight_of(keeper)["attached"] != true && t0.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(20));
    }
    let second = Command::new(runtime_bin())
        .args(["attach", &run])
        .output()
        .unwrap();
    common::assert_usage(&second, &[&run, &attached.id().to_string()]);
    let s = json_summary(finish(attached));
    assert!(all_end(&[keeper], Duration::from_secs(10)));
    alone.assert_clean("over: nothing left");
    assert_misses_accounted(&s, "detached too");
    let sim = common::ran(
        Command::new(runtime_bin())
            .args(["sim", "--scenario", "bebop-hover", "--json", "--out", "sim"])
            .args(["--set", QUICK_START])
            .args(flight)
            .current_dir(&cwd),
        "runtime sim",
    );
    let a = std::fs::read(dir.join("trace.csv")).unwrap();
    let b = std::fs::read(cwd.join("sim/trace.csv")).unwrap();
    assert_eq!(
        a.len(),
        b.len(),
        "trace.csv: {} bytes, the lockstep's {}",
        a.len(),
        b.len()
    );
    assert!(a == b, "trace.csv differs from the lockstep run's");
    // the flight's summary is the lockstep run's, its time apart
    let mut lockstep: Value = serde_json::from_slice(&sim.stdout).unwrap();
    let mut flown = s["flight"].clone();
    for v in [&mut lockstep, &mut flown] {
        v.as_object_mut().unwrap().remove("elapsed_s");
    }
    assert_eq!(flown, lockstep);
    let sup = &s["supervision"];
    assert_eq!(
        (sup["failures"].as_u64(), sup["restarts"].as_u64()),
        (Some(0), Some(0))
    );
    let ev = events_of(&dir);
    logged_in_order(&ev, &["launch", "detached", "attached"]);
    let alarms: Vec<_> = ev
        .iter()
        .filter(|e| e["event"] == "alarm")
        .map(|e| e["tick"].clone())
        .collect();
    assert!(!alarms.is_empty(), "the flight's faults raise alarms");
    let mut once = alarms.clone();
    once.dedup();
    assert_eq!(alarms, once, "every alarm logged once");
    flight_mcaps_are_the_traces(&cwd, &s);
}

/// The MCAPs of the attach test, read by the registry's Python reader: the
/// attached supervisor's, whole and indexed, every sample its monitor
/// received (the spool's, from the start) and each tick's first its trace
/// row, every event, the scenario; the file the kill cut, repaired, a
/// prefix of the same flight; the lockstep run's, every sample published.
fn flight_mcaps_are_the_traces(cwd: &Path, s: &Value) {
    // .ci/run's second pass, as a user who cannot reach root's venv: the
    // reading is the same for any user, and root's pass did it
    if std::env::var_os("HOVERGUARD_MCAP_READ_BY_ROOT").is_some() {
        eprintln!("flight.mcap not read: HOVERGUARD_MCAP_READ_BY_ROOT (root's pass reads it)");
        return;
    }
    let (dir, sim) = (cwd.join("run"), cwd.join("sim"));
    let rows = std::fs::read_to_string(dir.join("trace.csv"))
        .unwrap()
        .lines()
        .count()
        - 1;
    let events = dir.join("events.jsonl");
    let named = ["--scenario".as_ref(), "bebop-hover".as_ref()];
    let whole = common::check_mcap(
        &dir.join("flight.mcap"),
        &dir.join("trace.csv"),
        &s["received"],
        &[&["--events".as_ref(), events.as_os_str()][..], &named].concat(),
    );
    for stream in ["truth", "altimeter", "pose", "thrust"] {
        assert_eq!(whole["ticks_checked"][stream], rows, "{stream}: {whole}");
    }
    // the IMU's readings, held against each 0.2 s shared altimeter sample
    let imu = whole["ticks_checked"]["imu"].as_u64().unwrap();
    assert!(
        imu as usize >= rows / 20,
        "{imu} IMU readings checked: {whole}"
    );
    assert!(whole["events"].as_u64().unwrap() >= 3, "{whole}");
    let hgrm = whole["attachments"].as_array().unwrap().iter();
    assert!(
        hgrm.filter(|a| a.as_str().unwrap().ends_with(".hgrm"))
            .count()
            > 10
    );
    let cut = cwd.join("cut.mcap");
    let repaired = common::check_mcap(
        &cwd.join("repaired.mcap"),
        &dir.join("trace.csv"),
        &s["received"],
        &[&["--repair-from".as_ref(), cut.as_os_str()][..], &named].concat(),
    );
    assert!(
        repaired["repaired"]["cut_by"].is_string(),
        "the kill cut it: {repaired}"
    );
    // chunks are flushed each second: ~3.4 s of flight before the kill
    let kept = repaired["ticks_checked"]["truth"].as_u64().unwrap();
    assert!(kept >= 150, "{kept} ticks of truth kept: {repaired}");
    let mut sc = hoverguard_services::scenario::Scenario::load("bebop-hover").unwrap();
    sc.duration_s = 14.0;
    let lockstep = common::check_mcap(
        &sim.join("flight.mcap"),
        &sim.join("trace.csv"),
        &common::published_counts(&sc),
        &named,
    );
    assert_eq!(lockstep["ticks_checked"]["truth"], rows, "{lockstep}");
    assert_eq!(
        lockstep["ticks_checked"]["imu"], whole["ticks_checked"]["imu"],
        "{lockstep}"
    );
}

/// Under `hold`, a service SIGKILLed while no supervisor is attached is
/// held (`timing.give_up_ms`, here 8 s); `runtime attach` takes it up and
/// restarts it by its policy from the keeper's snapshots, all logged.
#[test]
fn under_hold_a_service_dead_while_detached_is_restarted_by_the_attaching_supervisor() {
    let (alone, cwd) = Alone::in_tmp("attach-hold");
    let (keeper, kids, _flying) = left_under_hold(&cwd, "8", &["timing.give_up_ms=8000"], 2000);
    std::thread::sleep(Duration::from_millis(500));
    let ftc = (flight_of(keeper)["services"].as_array().unwrap().iter())
        .find(|s| s["name"] == "ftc_control")
        .and_then(|s| s["pid"].as_u64())
        .expect("ftc_control in the registry");
    assert!(kids.contains(&(ftc as u32)));
    signal(ftc as i32, Signal::KILL);
    std::thread::sleep(Duration::from_millis(500));
    let f = flight_of(keeper);
    assert_eq!(f["held"], true, "{f}");
    let s = json_summary(finish(spawn_attach(f["run"].as_str().unwrap(), &cwd)));
    assert!(all_end(&[keeper], Duration::from_secs(10)));
    alone.assert_clean("over: nothing left");
    let ev = events_of(&cwd.join("run"));
    let killed = ev
        .iter()
        .find(|e| e["event"] == "exit_while_detached" && e["signal"] == 9)
        .unwrap_or_else(|| panic!("{ev:?}"));
    let svc = killed["service"].as_str().unwrap();
    assert!(ev
        .iter()
        .any(|e| e["event"] == "held" && e["service"] == svc));
    logged_in_order(&ev, &["held", "attached", "failure", "restart", "rejoined"]);
    assert!(
        has_event(&ev, "restart", svc) && has_event(&ev, "rejoined", svc),
        "{ev:?}"
    );
    let sup = &s["supervision"];
    assert_eq!(
        (sup["failures"].as_u64(), sup["recoveries"].as_u64()),
        (Some(1), Some(1))
    );
    // the restarted service's timing covers its incarnation; the trace, the flight
    let trace = std::fs::read_to_string(cwd.join("run/trace.csv")).unwrap();
    assert_eq!(
        trace.lines().count(),
        1 + 801,
        "every tick of 8 s has its row"
    );
}

/// SIGHUP (a closed terminal) detaches the launcher; `runtime stop` ends the
/// detached flight through its keeper, and refuses a run that is not flying.
#[test]
fn sighup_detaches_and_runtime_stop_ends_the_flight() {
    let (alone, cwd) = Alone::in_tmp("sighup-stop");
    let child = spawn_launch(&["--out", "run", "--duration", "60", "--no-rt"], &cwd);
    let pid = child.id();
    let (keeper, kids) = keeper_and_services(pid);
    let _flying = StopOnDrop(keeper);
    std::thread::sleep(Duration::from_millis(500));
    signal(pid as i32, Signal::HUP);
    let out = finish(child);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(0), "{err}");
    assert!(err.contains("detached (SIGHUP)"), "{err}");
    let f = flight_of(keeper);
    assert_eq!(f["attached"], false, "{f}");
    // the keeper holds the --out lock: a second launch there is refused
    let second = launch_cmd()
        .args(["--out", "run", "--duration", "1"])
        .current_dir(&cwd)
        .output()
        .unwrap();
    common::assert_usage(&second, &["--out", &format!("the keeper, pid {keeper}")]);
    let refused = Command::new(runtime_bin())
        .args(["stop", "no-such-run"])
        .output()
        .unwrap();
    common::assert_usage(&refused, &["no-such-run", f["run"].as_str().unwrap()]);
    common::ran(
        Command::new(runtime_bin()).args(["stop", f["run"].as_str().unwrap()]),
        "runtime stop",
    );
    assert!(all_end(&kids, Duration::from_secs(1)) && !alive(keeper));
    alone.assert_clean("stopped: nothing left");
    let ev = events_of(&cwd.join("run"));
    assert!(ev
        .iter()
        .any(|e| e["event"] == "supervisor_leaves" && e["how"] == "SIGHUP"));
    assert!(ev.iter().any(|e| e["event"] == "keeper_stop"), "{ev:?}");
    let stopped = ev
        .iter()
        .filter(|e| {
            e["event"] == "exit_while_detached" && e["signal"].is_null() | (e["signal"] == 15)
        })
        .count();
    assert_eq!(
        stopped, 5,
        "each service ended by the keeper's stop: {ev:?}"
    );
}

/// `runtime stop` of an attached flight is SIGINT on its launcher: the
/// launcher stops the group in order and writes its summary.
#[test]
fn runtime_stop_of_an_attached_flight_is_its_launchers_sigint() {
    let (alone, cwd) = Alone::in_tmp("stop-attached");
    let child = spawn_launch(&["--out", "run", "--duration", "60", "--no-rt"], &cwd);
    let (keeper, _) = keeper_and_services(child.id());
    std::thread::sleep(Duration::from_millis(300));
    let f = flight_of(keeper);
    assert_eq!(f["attached"], true, "{f}");
    assert_eq!(f["supervisor_pid"], child.id(), "{f}");
    common::ran(
        Command::new(runtime_bin()).args(["stop", f["run"].as_str().unwrap()]),
        "runtime stop",
    );
    let out = finish(child);
    assert_eq!(
        out.status.code(),
        Some(130),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert_eq!(summary_of(&cwd.join("run"))["outcome"], "stopped by SIGINT");
    alone.assert_clean("stopped: nothing left");
}

/// A keeper killed outright ends the flight: its services get their
/// parent-death signal, the launcher reports the keeper gone (exit 1), and
/// nothing is left behind.
#[test]
fn a_killed_keeper_ends_the_flight_with_nothing_left() {
    let (alone, cwd) = Alone::in_tmp("killed-keeper");
    let child = spawn_launch(&["--out", "run", "--duration", "30", "--no-rt"], &cwd);
    let (keeper, kids) = keeper_and_services(child.id());
    std::thread::sleep(Duration::from_millis(800));
    signal(keeper as i32, Signal::KILL);
    let out = finish(child);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("keeper"), "{err}");
    assert!(
        all_end(&kids, Duration::from_secs(5)),
        "the services ended with their keeper"
    );
    let t0 = Instant::now();
    while shm_files() != alone.before && t0.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(20));
    }
    alone.assert_clean("the last service removed the run's files");
    // each stopped by the SIGTERM of its parent-death signal: cleanly, with its log
    for n in services() {
        let log = std::fs::read_to_string(cwd.join("run/logs").join(format!("{n}.log"))).unwrap();
        assert!(
            log.contains("stopped by request") || log.contains("done"),
            "{n}: {log}"
        );
    }
}

/// `launch --detach` returns once the flight is up; the keeper flies it to
/// its end.
#[test]
fn launch_detach_returns_and_the_flight_flies_to_its_end() {
    let (alone, cwd) = Alone::in_tmp("detach");
    let out = common::ran(
        launch_cmd()
            .args(["--detach", "--duration", "4", "--out", "run", "--no-rt"])
            .current_dir(&cwd),
        "launch --detach",
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("detached (launch --detach)"), "{err}");
    let run = cwd.join("run").canonicalize().unwrap();
    let f = flights()
        .into_iter()
        .find(|f| f["out"] == run.display().to_string())
        .unwrap_or_else(|| panic!("the detached flight is in `runtime ps`: {err}"));
    assert_eq!(f["attached"], false);
    let keeper = f["keeper_pid"].as_u64().unwrap() as u32;
    let _flying = StopOnDrop(keeper);
    flew_to_its_end_detached(&alone, keeper, &run, ("detached", "launch --detach"), 4.0);
}

/// Under `hold`, a service killed while no launcher is attached is held
/// for `timing.give_up_ms`; when no supervisor attaches within it, the
/// keeper stops the flight in order; all of it logged.
#[test]
fn under_hold_a_service_dead_while_detached_is_held_then_the_flight_stops() {
    let (alone, cwd) = Alone::in_tmp("held");
    let (keeper, kids, _flying) = left_under_hold(&cwd, "30", &[], 800);
    let plant = kids[0];
    std::thread::sleep(Duration::from_millis(300));
    signal(plant as i32, Signal::KILL);
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(flight_of(keeper)["held"], true);
    assert!(
        kids[1..].iter().all(|k| alive(*k)),
        "the others fly on, held"
    );
    assert!(all_end(&[keeper], Duration::from_secs(8)));
    alone.assert_clean("stopped: nothing left");
    let ev = events_of(&cwd.join("run"));
    let at = |kind: &str| {
        ev.iter()
            .find(|e| e["event"] == kind)
            .and_then(|e| e["t_ns"].as_u64())
            .unwrap_or_else(|| panic!("no {kind}: {ev:?}"))
    };
    assert!(ev
        .iter()
        .any(|e| e["event"] == "held" && e["service"] == "plant"));
    let held_ms = (at("keeper_stop") - at("held")) as f64 / 1e6;
    assert!(
        (2000.0..3000.0).contains(&held_ms),
        "held {held_ms} ms, give_up_ms 2000"
    );
}

/// Closing the tmux session a launcher runs in (SIGHUP from its terminal)
/// leaves the flight flying to its end.
#[test]
fn closing_the_launchers_tmux_session_leaves_the_flight_flying() {
    let (alone, cwd) = Alone::in_tmp("tmux");
    let sock = format!("hg-test-{}", std::process::id());
    let cmd = format!(
        "exec {} launch --duration 5 --out run --no-rt",
        runtime_bin().display()
    );
    let tmux = |args: &[&str]| {
        common::ran(
            Command::new("tmux")
                .env("SHELL", "/bin/sh")
                .arg("-L")
                .arg(&sock)
                .args(args)
                .current_dir(&cwd),
            "tmux",
        )
    };
    tmux(&[
        "new-session",
        "-d",
        "-s",
        "flight",
        "-x",
        "120",
        "-y",
        "30",
        &cmd,
    ]);
    let run = cwd.join("run");
    let t0 = Instant::now();
    let f = loop {
        let abs = run.canonicalize().ok().map(|p| p.display().to_string());
        let found = flights()
            .into_iter()
            .find(|f| abs.as_ref().is_some_and(|a| f["out"] == *a.as_str()));
        match found {
            Some(f) if f["attached"] == true && f["flight_s"].as_f64().is_some_and(|t| t > 0.5) => {
                break f
            }
            _ if t0.elapsed() > Duration::from_secs(10) => panic!("no flight under tmux"),
            _ => std::thread::sleep(Duration::from_millis(100)),
        }
    };
    tmux(&["kill-server"]);
    let keeper = f["keeper_pid"].as_u64().unwrap() as u32;
    let _flying = StopOnDrop(keeper);
    std::thread::sleep(Duration::from_millis(500));
    assert_eq!(flight_of(keeper)["attached"], false);
    flew_to_its_end_detached(&alone, keeper, &run, ("supervisor_leaves", "SIGHUP"), 5.0);
}

/// `runtime top` against a live flight under tmux: its frame names every
/// loop with its misses and lateness; q quits it and the flight flies on.
/// A run that is not flying, or a stdout that is no terminal, is exit 2.
#[test]
fn runtime_top_shows_a_live_flight_under_tmux() {
    let (alone, cwd) = Alone::in_tmp("top");
    let refused = Command::new(runtime_bin())
        .args(["top", "no-such-run"])
        .output()
        .unwrap();
    common::assert_usage(&refused, &["RUN no-such-run"]);
    common::ran(
        launch_cmd()
            .args(["--detach", "--duration", "30", "--out", "run", "--no-rt"])
            .current_dir(&cwd),
        "launch --detach",
    );
    let abs = cwd
        .join("run")
        .canonicalize()
        .unwrap()
        .display()
        .to_string();
    let f = flights()
        .into_iter()
        .find(|f| f["out"] == abs.as_str())
        .expect("in ps");
    let run = f["run"].as_str().unwrap().to_string();
    let piped = Command::new(runtime_bin())
        .args(["top", &run])
        .output()
        .unwrap();
    common::assert_usage(&piped, &["terminal"]);
    let sock = format!("hg-top-{}", std::process::id());
    let tmux = |args: &[&str]| {
        Command::new("tmux")
            .env("SHELL", "/bin/sh")
            .arg("-L")
            .arg(&sock)
            .args(args)
            .output()
            .expect("tmux")
    };
    let top = format!("exec {} top {run}", runtime_bin().display());
    assert!(tmux(&[
        "new-session",
        "-d",
        "-s",
        "top",
        "-x",
        "130",
        "-y",
        "42",
        &top
    ])
    .status
    .success());
    std::thread::sleep(Duration::from_millis(2500));
    let frame =
        String::from_utf8_lossy(&tmux(&["capture-pane", "-p", "-t", "top"]).stdout).to_string();
    let _ = tmux(&["send-keys", "-t", "top", "q"]);
    for needle in [
        run.as_str(),
        "detached (keeper only)",
        "misses",
        "late p99",
        "exec p99",
        "restarts",
        "stream age",
        "last events",
        "z and z_ref",
    ] {
        assert!(
            frame.contains(needle),
            "`{needle}` not in the frame:\n{frame}"
        );
    }
    for l in ["plant", "sensors", "slam", "detector", "outer", "inner"] {
        let row = frame
            .lines()
            .find(|r| r.trim_start_matches('│').starts_with(l));
        // loop, service, period, jobs, misses: a loop's row names its misses
        let cols: Vec<&str> = row
            .unwrap_or_else(|| panic!("no row for {l}:\n{frame}"))
            .trim_matches('│')
            .split_whitespace()
            .collect();
        assert!(
            cols.len() >= 5 && cols[4].parse::<u64>().is_ok(),
            "{l}: {cols:?}"
        );
    }
    let t0 = Instant::now();
    while tmux(&["has-session", "-t", "top"]).status.success()
        && t0.elapsed() < Duration::from_secs(3)
    {
        std::thread::sleep(Duration::from_millis(50));
    }
    assert!(
        !tmux(&["has-session", "-t", "top"]).status.success(),
        "q ends top"
    );
    let _ = tmux(&["kill-server"]);
    let keeper = f["keeper_pid"].as_u64().unwrap() as u32;
    let _flying = StopOnDrop(keeper);
    assert_eq!(
        flight_of(keeper)["attached"],
        false,
        "the flight flies on, undisturbed"
    );
    common::ran(
        Command::new(runtime_bin()).args(["stop", &run]),
        "runtime stop",
    );
    alone.assert_clean("stopped: nothing left");
}

// ---- supervision: restarts with state, stalls, degraded modes, nothing lost ----

/// The events of a run's `events.jsonl`.
fn events_of(dir: &Path) -> Vec<Value> {
    let f = dir.join("events.jsonl");
    std::fs::read_to_string(&f)
        .unwrap_or_else(|e| panic!("{}: {e}", f.display()))
        .lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("{l}: {e}")))
        .collect()
}

fn has_event(ev: &[Value], kind: &str, service: &str) -> bool {
    ev.iter()
        .any(|e| e["event"] == kind && e["service"] == service)
}

/// Flies `runtime launch` with `args`, runs `act` on the group's pids
/// `after_ms` after the group is up, and returns the run's folder and output.
fn fly_and(
    name: &str,
    args: &[&str],
    after_ms: u64,
    act: impl FnOnce(&[(u32, String, char)]),
) -> (PathBuf, Output) {
    fly_group_and(name, args, 5, after_ms, act)
}

/// As [`fly_and`], for a graph of `services` processes.
fn fly_group_and(
    name: &str,
    args: &[&str],
    services: usize,
    after_ms: u64,
    act: impl FnOnce(&[(u32, String, char)]),
) -> (PathBuf, Output) {
    let cwd = tmp(name);
    let mut a = vec!["--out", "run", "--no-rt"];
    a.extend_from_slice(args);
    let child = spawn_launch(&a, &cwd);
    let kids = wait_for_n(child.id(), services);
    assert_eq!(kids.len(), services, "{kids:?}");
    std::thread::sleep(Duration::from_millis(after_ms));
    act(&kids);
    (cwd.join("run"), finish(child))
}

fn pid_of(kids: &[(u32, String, char)], name: &str) -> i32 {
    kids.iter()
        .find(|k| k.1 == name)
        .unwrap_or_else(|| panic!("{name} runs: {kids:?}"))
        .0 as i32
}

fn signal(pid: i32, sig: Signal) {
    hoverguard_runtime::group::kill(pid as u32, sig);
}

/// The vehicle stayed above 10 cm over `rows` (t, z, z_ref).
fn assert_aloft(rows: &[(f64, f64, f64)], what: &str) {
    let z_min = rows.iter().map(|r| r.1).fold(f64::INFINITY, f64::min);
    assert!(z_min > 0.1, "{what}z fell to {z_min}");
}

/// `runtime replay` of a flight under `hold`: identical with its record,
/// and diverged without it (the record was needed); the report of each.
fn assert_replays(dir: &Path, what: &str) -> (Value, Value) {
    let replay = |extra: &[&str]| common::replay(&runtime_bin(), dir, extra);
    let (code, with) = replay(&[]);
    assert_eq!(code, Some(0), "{what}: replayed with its record: {with}");
    assert_eq!(with["identical"], true, "{what}: {with}");
    // its size, reported: a 30 s flight's under 5 MiB by far
    let per_s = with["record_bytes_per_flight_s"].as_f64().unwrap();
    assert!(
        per_s > 0.0 && per_s * 30.0 < 5.0 * 1048576.0,
        "{what}: {with}"
    );
    assert!(
        with["samples_compared"].as_u64().unwrap() > 1000,
        "{what}: {with}"
    );
    let (code, without) = replay(&["--ignore-record"]);
    assert_eq!(code, Some(1), "{what}: the lockstep run alone: {without}");
    assert_eq!(without["identical"], false, "{what}: {without}");
    // open loop: the recorded world fed to the flight computer's nodes
    // gives back every output they published
    let (code, open) = replay(&["--open-loop"]);
    assert_eq!(
        (code, &open["identical"]),
        (Some(0), &Value::Bool(true)),
        "{what}: {open}"
    );
    (with, without)
}

/// Every fault entry of `dir`'s records: (service, node, kind, tick).
fn faults_recorded(dir: &Path) -> Vec<(String, String, String, u64)> {
    use hoverguard_runtime::record::{Entry, Record};
    let mut out = Vec::new();
    for f in std::fs::read_dir(dir.join("records")).unwrap().flatten() {
        let r = Record::read(&f.path()).unwrap();
        for e in r.entries {
            if let Entry::Fault { node, kind, tick } = e {
                out.push((r.service.clone(), node, kind, tick));
            }
        }
    }
    out
}

/// The releases of `dir`'s records at which a node used another sample than
/// the one in force (its `Held` entries), sorted.
fn holds_recorded(dir: &Path) -> Vec<u64> {
    use hoverguard_runtime::record::{Entry, Record};
    let mut out = Vec::new();
    for f in std::fs::read_dir(dir.join("records")).unwrap().flatten() {
        for e in Record::read(&f.path()).unwrap().entries {
            if let Entry::Held { release, .. } = e {
                out.push(release);
            }
        }
    }
    out.sort_unstable();
    out
}

/// A copy of `dir`'s files, one level of folders deep, beside it as `name`.
fn copy_run(dir: &Path, name: &str) -> PathBuf {
    let to = dir.with_file_name(name);
    let _ = std::fs::remove_dir_all(&to);
    for e in walk(dir) {
        let rel = e.strip_prefix(dir).unwrap();
        let t = to.join(rel);
        std::fs::create_dir_all(t.parent().unwrap()).unwrap();
        std::fs::copy(&e, &t).unwrap();
    }
    to
}

fn walk(d: &Path) -> Vec<PathBuf> {
    let mut v = Vec::new();
    for e in std::fs::read_dir(d).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            v.extend(walk(&p));
        } else {
            v.push(p);
        }
    }
    v
}

/// `runtime replay` refuses, exit 2 naming why, a record cut short, one of
/// another version and a missing one (copies of `dir`'s).
fn assert_replay_refuses(dir: &Path, restarted: &str) {
    let copy = copy_run(dir, "refused");
    let refused = |why: &str| {
        let out = Command::new(runtime_bin())
            .arg("replay")
            .arg(&copy)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{why}: {err}");
        assert!(err.contains(why), "{why}: {err}");
    };
    let plant = copy.join("records/plant.0");
    let whole = std::fs::read(&plant).unwrap();
    std::fs::write(&plant, &whole[..whole.len() - 3]).unwrap();
    refused("cut short");
    let mut other = whole.clone();
    other[8] = 9;
    std::fs::write(&plant, &other).unwrap();
    refused("version 9");
    std::fs::write(&plant, &whole).unwrap();
    std::fs::remove_file(copy.join(format!("records/{restarted}.1"))).unwrap();
    refused(&format!("records/{restarted}.1: missing"));
    std::fs::remove_dir_all(copy.join("records")).unwrap();
    refused("records/");
    let _ = std::fs::remove_dir_all(&copy);
}

/// `trace.csv` as (t, z, z_ref) rows.
fn trace_tz(dir: &Path) -> Vec<(f64, f64, f64)> {
    std::fs::read_to_string(dir.join("trace.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<f64> = l
                .split(',')
                .map(|x| x.parse().unwrap_or(f64::NAN))
                .collect();
            // t, z, v, y_r, dy_r, y_i, y_v, z_ref, …
            (f[0], f[1], f[7])
        })
        .collect()
}

/// RMSE of z_ref − z from `t0` on.
fn rmse_from(rows: &[(f64, f64, f64)], t0: f64) -> f64 {
    let e: Vec<f64> = rows
        .iter()
        .filter(|r| r.0 >= t0)
        .map(|r| (r.2 - r.1).powi(2))
        .collect();
    (e.iter().sum::<f64>() / e.len() as f64).sqrt()
}

/// The lockstep trace of a launch's resolved scenario.
/// Under `timing.trigger = "event"` only the plant keeps its timer; every
/// other loop wakes on its inputs. Under `wait` the trace is still the
/// lockstep run's, line for line: data, so on a clock four times real time.
#[test]
fn an_event_triggered_chain_flies_the_lockstep_trace() {
    let _g = serial();
    event_chain_trace("event", &["--time-scale", "4"]);
}

/// With spin windows (`timing.spin_us`), in real time so that they are
/// learnt and used: the same trace. Only the loops whose every input comes
/// from another CPU spin (sensors on `truth`, the plant on `thrust`), and
/// each spun wait is counted once.
#[test]
fn a_spinning_event_chain_flies_the_lockstep_trace() {
    let _g = serial();
    let sum = event_chain_trace("spin", &["--set", "timing.spin_us=200"]);
    let mut spun = Vec::new();
    for t in sum["timing"].as_array().unwrap() {
        for st in t["streams"].as_array().unwrap() {
            let Some(x) = st.get("spin") else { continue };
            spun.push(
                st["consumer"].as_str().unwrap().to_string() + ":" + st["stream"].as_str().unwrap(),
            );
            let n = |k: &str| x[k].as_u64().unwrap();
            assert_eq!(n("max_window_ns"), 200_000, "{x}");
            assert!(n("waits") > 0 && n("waits") <= 401, "{x}");
            let parts = [
                "hits",
                "at_start",
                "early",
                "fallback",
                "learning",
                "over_budget",
            ];
            assert_eq!(parts.iter().map(|k| n(k)).sum::<u64>(), n("waits"), "{x}");
        }
    }
    spun.sort();
    assert_eq!(spun, ["plant.plant:thrust", "sensors.sensors:truth"]);
}

/// Flies paper-sim FTC2 for 4 s event-triggered under `wait` with `extra`
/// arguments, checks its trace against the lockstep run's; its summary.
fn event_chain_trace(dir: &str, extra: &[&str]) -> serde_json::Value {
    let cwd = tmp(dir);
    let mut args = vec![
        "--scenario",
        "paper-sim",
        "--controller",
        "ftc2",
        "--duration",
        "4",
        "--set",
        "timing.trigger=event",
        "--set",
        "timing.on_timeout=wait",
        "--out",
        "run",
        "--json",
    ];
    args.extend(extra);
    let sum = json_summary(finish(spawn_launch(&args, &cwd)));
    let scenario = std::fs::read_to_string(cwd.join("run/scenario.toml")).unwrap();
    assert!(scenario.contains("trigger = \"event\""), "{scenario}");
    let a = std::fs::read_to_string(cwd.join("run/trace.csv")).unwrap();
    let b = sim_trace(&cwd.join("run"), "ftc2");
    assert_eq!(a.lines().count(), 402);
    for (i, (x, y)) in a.lines().zip(b.lines()).enumerate() {
        assert_eq!(x, y, "trace.csv differs at line {i}");
    }
    // the launch writes the TUM trajectories as the lockstep run does
    for f in ["vision.tum", "groundtruth.tum"] {
        let read = |d: &str| std::fs::read_to_string(cwd.join(d).join(f)).unwrap();
        assert_eq!(read("run"), read("sim"), "{f}");
    }
    sum
}

/// Under `timing.semantics = "let"` a node's outputs are the samples of
/// its release plus its LET, so values are the schedule's alone: the
/// default flight's five processes compute the lockstep LET trace line for
/// line under `wait` and under `hold`.
#[test]
fn under_let_the_default_launch_flies_the_lockstep_trace_under_wait_and_hold() {
    let _g = serial();
    let cwd = fly_default_under_let_each_policy("let", "ftc1", &[]);
    let scenario = std::fs::read_to_string(cwd.join("run/scenario.toml")).unwrap();
    assert!(scenario.contains("semantics = \"let\""), "{scenario}");
}

/// LET with the event trigger: a loop's inputs of tick k exist one LET
/// before k, so the chain runs ahead of the plant's timer; the values stay
/// the lockstep LET run's, under `wait` and under `hold`.
#[test]
fn under_let_the_event_triggered_chain_flies_the_lockstep_trace_under_wait_and_hold() {
    let _g = serial();
    fly_default_under_let_each_policy("let-event", "ftc2", &["timing.trigger=event"]);
}

/// The default launch under LET (and `sets`), 3 s of `law`, under `wait`
/// and then `hold`, each in its own folder: each must fly the lockstep LET
/// trace line for line. Returns the last folder.
/// bebop-hover's outer loop releases every 6 or 7 ticks while its LET is 6
/// ticks: the detector's sample of the last tick (4 s: tick 400) is made by
/// a release whose next one is past the flight. The replay keeps it as the
/// flight published it (it once said that sample was missing).
#[test]
fn under_let_the_last_sample_of_a_loop_spaced_past_its_let_replays_identical() {
    let alone = Alone::new();
    let args = [
        "--duration",
        "4",
        "--set",
        "timing.semantics=let",
        "--set",
        "timing.on_timeout=hold",
    ];
    let (cwd, _) = fly_bebop_with("let-spacing", "", &args, "a LET flight of bebop-hover");
    let (code, r) = common::replay(&runtime_bin(), &cwd.join("run"), &[]);
    assert_eq!(
        (code, &r["identical"]),
        (Some(0), &Value::Bool(true)),
        "{r}"
    );
    alone.assert_clean("nothing of the run is left");
}

fn fly_default_under_let_each_policy(tag: &str, law: &str, sets: &[&str]) -> PathBuf {
    let mut cwd = PathBuf::new();
    for policy in ["wait", "hold"] {
        cwd = tmp(&format!("{tag}-{policy}"));
        let on_timeout = format!("timing.on_timeout={policy}");
        let mut args = vec![
            "--controller",
            law,
            "--duration",
            "3",
            "--out",
            "run",
            "--json",
        ];
        for kv in ["timing.semantics=let", on_timeout.as_str()]
            .iter()
            .chain(sets)
        {
            args.extend(["--set", kv]);
        }
        json_summary(finish(spawn_launch(&args, &cwd)));
        assert_same_trace(&cwd, law, policy);
    }
    cwd
}

/// What LET buys: every service's jobs wait a seeded share of up to half
/// their period (their LET) after the step and before the send
/// (`job_delay`), under `hold`; the five processes still compute the
/// lockstep LET trace, in which no job waits, when none overran (a busy
/// host's overruns are recorded and replayed identical).
#[test]
fn under_let_and_hold_jobs_slowed_by_half_their_let_fly_the_lockstep_trace() {
    let _g = serial();
    let cwd = tmp("let-delay");
    let mut faults = String::new();
    for svc in [
        "plant",
        "sensors",
        "slam_bridge",
        "fault_detection",
        "ftc_control",
    ] {
        faults += &format!(
            "\n[[faults]]\nkind = \"job_delay\"\ntarget = \"{svc}\"\nstart = 0.0\nend = 10.0\nmax_share = 0.5\n"
        );
    }
    json_summary(fly_paper_sim_under_let_and_hold(&cwd, &faults, "ftc2", &[]));
    // a busy host can push a job past its LET (two CPU-bound processes beside
    // it: 9 overruns in one run): then its record holds the overruns and the
    // holds they made, and the replay flies them; without any, the trace is
    // the lockstep run's
    let r = replay_json(&cwd);
    assert_eq!(r["identical"], true, "{r}");
    let (overruns, holds) = (r["let_overruns"].as_u64(), r["holds"].as_u64());
    if (overruns, holds) == (Some(0), Some(0)) {
        assert_same_trace(&cwd, "ftc2", "hold, jobs delayed");
    } else {
        eprintln!("the host pushed jobs past their LET: {overruns:?} overruns, {holds:?} holds, replayed identical");
    }
}

/// The detector's jobs wait up to two periods (its LET is one).
const SLOW_DETECTOR: &str = "\n[[faults]]\nkind = \"job_delay\"\ntarget = \"fault_detection\"\nstart = 0.0\nend = 10.0\nmax_share = 2.0\n";

/// A job longer than its LET is an overrun, and its producer decides it:
/// the detector's jobs wait up to two periods (its LET is one), under
/// `hold`. Each overrun's outputs are not sent, its consumers hold after
/// the LET's end and a margin, the record names the overrun with how late,
/// and `runtime replay` flies the flight again, overruns included: identical.
#[test]
fn under_let_an_overrun_is_the_producers_and_its_flight_replays_identical() {
    let _g = serial();
    let cwd = tmp("let-overrun");
    json_summary(fly_paper_sim_under_let_and_hold(
        &cwd,
        SLOW_DETECTOR,
        "ftc1",
        &[],
    ));
    let r = replay_json(&cwd);
    let n = |k: &str| r[k].as_u64().unwrap();
    // a job that waits past its LET delays the loop's next ones too, so
    // most of its 60 overrun, and its consumer (the outer law) holds; how
    // many holds the overruns make is the host's timing (one CI run: 60
    // overruns, 58 holds), so only that there are some is asserted: the
    // test is the replay's
    eprintln!("overruns {}, holds {}", n("let_overruns"), n("holds"));
    assert!(n("let_overruns") >= 5, "{r}");
    assert!(n("holds") >= 1, "{r}");
    assert_eq!(r["identical"], true, "{r}");
}

/// Restarts under LET: SIGKILLs of the controller and then the detector. A
/// restarted node writes no first outputs (its dead self sent them), so
/// under `wait` the launcher restores each node far enough back to make
/// again the samples its in-service consumers resume on (the outer loop to
/// the release that made v_ref of the inner loop's resume tick), and the
/// five processes fly the lockstep LET trace; under `hold` the replay flies
/// the record's restarts and holds: identical.
#[test]
fn under_let_restarts_fly_the_lockstep_trace_under_wait_and_replay_identical_under_hold() {
    let _g = serial();
    let kills = "\n[[faults]]\nkind = \"kill\"\ntarget = \"ftc_control\"\nat = 1.5\n\n[[faults]]\nkind = \"kill\"\ntarget = \"fault_detection\"\nat = 2.2\n";
    for policy in ["wait", "hold"] {
        let cwd = tmp(&format!("let-restart-{policy}"));
        let on_timeout = format!("timing.on_timeout={policy}");
        let s = json_summary(fly_paper_sim_under_let_and_hold(
            &cwd,
            kills,
            "ftc1",
            &[&on_timeout],
        ));
        assert_eq!(
            s["supervision"]["restarts"], 2,
            "{policy}: {}",
            s["supervision"]
        );
        if policy == "wait" {
            assert_same_trace(&cwd, "ftc1", "LET, wait, two restarts");
        } else {
            let r = replay_json(&cwd);
            assert_eq!(
                (r["restarts"].as_u64(), &r["identical"]),
                (Some(3), &Value::Bool(true)),
                "{r}"
            );
        }
    }
}

/// `on_overrun = "skip"`: after an overrun the node passes over its next
/// release (no step, no output), so a late job does not make the next one
/// late. Each skip is in the record, and the replay skips the same
/// releases: identical.
#[test]
fn under_let_a_node_that_skips_on_overrun_skips_its_next_release_and_replays_identical() {
    let _g = serial();
    let cwd = tmp("let-skip");
    let skip = ["timing.on_overrun.detector=skip"];
    json_summary(fly_paper_sim_under_let_and_hold(
        &cwd,
        SLOW_DETECTOR,
        "ftc1",
        &skip,
    ));
    let r = replay_json(&cwd);
    let n = |k: &str| r[k].as_u64().unwrap();
    assert!(n("skipped_releases") >= 3, "{r}");
    // one skip after each overrun, but one past the flight's end
    assert!(n("skipped_releases") <= n("let_overruns"), "{r}");
    assert!(n("skipped_releases") + 1 >= n("let_overruns"), "{r}");
    assert_eq!(r["identical"], true, "{r}");
}

/// `on_overrun = "stop"`: the first overrun stops the flight. The service
/// exits 3, the launcher restarts nothing, logs `let_stop` and stops the
/// group, exits 3 and leaves no shared memory; the flown part replays
/// identical.
#[test]
fn under_let_a_node_that_stops_on_overrun_ends_the_flight_with_exit_3_and_a_final_event() {
    let (alone, cwd) = Alone::in_tmp("let-stop");
    let stop = ["timing.on_overrun.detector=stop"];
    let out = fly_paper_sim_under_let_and_hold(&cwd, SLOW_DETECTOR, "ftc1", &stop);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(3), "{err}");
    assert!(
        err.contains("a LET overrun of node `detector` (release "),
        "{err}"
    );
    let events = std::fs::read_to_string(cwd.join("run/events.jsonl")).unwrap();
    let events: Vec<Value> = events
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let named = |e: &str| events.iter().filter(|v| v["event"] == e).count();
    assert_eq!((named("let_stop"), named("restart")), (1, 0), "{events:?}");
    let stop = events.iter().find(|v| v["event"] == "let_stop").unwrap();
    assert_eq!(
        (stop["service"].as_str(), stop["code"].as_i64()),
        (Some("fault_detection"), Some(3))
    );
    // the record's overrun: a release of the detector (every 5 ticks)
    assert_eq!(stop["node"], "detector", "{stop}");
    assert!(
        stop["release"].as_u64().is_some_and(|r| r % 5 == 0),
        "{stop}"
    );
    assert!(stop["by_ns"].as_u64().is_some_and(|b| b > 0), "{stop}");
    let log = std::fs::read_to_string(cwd.join("run/logs/fault_detection.log")).unwrap();
    assert!(log.contains("node `detector`: its job of release"), "{log}");
    let r = replay_json(&cwd);
    assert_eq!(
        (r["let_overruns"].as_u64(), &r["identical"]),
        (Some(1), &Value::Bool(true)),
        "{r}"
    );
    alone.assert_clean("a LET stop");
}

/// Flies paper-sim with `faults` appended, 3 s under LET and `hold` (and
/// `sets`), into `cwd/run`; the launcher's output, whatever its status.
fn fly_paper_sim_under_let_and_hold(cwd: &Path, faults: &str, law: &str, sets: &[&str]) -> Output {
    let text = hoverguard_services::scenario::builtin_text("paper-sim").unwrap();
    let scenario = cwd.join("faulty.toml");
    std::fs::write(&scenario, format!("{text}\n{faults}")).unwrap();
    let mut args = vec![
        "--scenario",
        scenario.to_str().unwrap(),
        "--controller",
        law,
        "--duration",
        "3",
        "--set",
        "timing.semantics=let",
        "--set",
        "timing.on_timeout=hold",
        "--out",
        "run",
        "--json",
    ];
    for kv in sets {
        args.extend(["--set", kv]);
    }
    finish(spawn_launch(&args, cwd))
}

/// `runtime replay run --json` in `cwd`, which must succeed.
fn replay_json(cwd: &Path) -> Value {
    let out = Command::new(runtime_bin())
        .args(["replay", "run", "--json"])
        .current_dir(cwd)
        .output()
        .unwrap();
    let out = succeeded(out, "runtime replay");
    serde_json::from_slice(&out.stdout).unwrap()
}

/// The launch's `run/trace.csv` in `cwd` is the lockstep run's, line for line.
fn assert_same_trace(cwd: &Path, law: &str, what: &str) {
    let a = std::fs::read_to_string(cwd.join("run/trace.csv")).unwrap();
    let b = sim_trace(&cwd.join("run"), law);
    assert!(
        a.lines().count() > 300,
        "{what}: {} lines",
        a.lines().count()
    );
    assert_eq!(a.lines().count(), b.lines().count(), "{what}");
    for (i, (x, y)) in a.lines().zip(b.lines()).enumerate() {
        assert_eq!(x, y, "{what}: trace.csv differs at line {i}");
    }
}

fn sim_trace(dir: &Path, law: &str) -> String {
    let out = dir.parent().unwrap().join("sim");
    let o = Command::new(runtime_bin())
        .args(["sim", "--scenario"])
        .arg(dir.join("scenario.toml"))
        .args(["--controller", law, "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    std::fs::read_to_string(out.join("trace.csv")).unwrap()
}

/// SIGKILLs each of `victims` in turn, `gap_ms` apart, from the group's
/// first pids (each is killed once, so a restarted one is never hit).
fn kill_each_in_turn(kids: &[(u32, String, char)], victims: &[&str], gap_ms: u64) {
    for (i, victim) in victims.iter().enumerate() {
        if i > 0 {
            std::thread::sleep(Duration::from_millis(gap_ms));
        }
        signal(pid_of(kids, victim), Signal::KILL);
    }
}

/// One flight that SIGKILLs every service in turn under `hold`: each is
/// named, restarted and rejoins, and the flight flies on.
#[test]
fn survival_under_hold_sigkill_of_each_service_mid_flight() {
    let alone = Alone::new();
    let args = [
        "--duration",
        "11",
        "--set",
        "timing.on_timeout=hold",
        "--controller",
        "ftc1",
    ];
    // the first kill comes about 2 s into the flight (1 s start-up, then
    // 3 s), the others every 1.5 s after it
    let kill_t = 2.0;
    let victims = services();
    let (dir, out) = fly_and("hold-each", &args, 3000, |k| {
        kill_each_in_turn(k, &victims, 1500)
    });
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "kill each: {err}");
    // without a kill: the lockstep run of the same scenario, which a flight
    // under `hold` that misses nothing equals
    sim_trace(&dir, "ftc1");
    let base_rmse = rmse_from(&trace_tz(&dir.parent().unwrap().join("sim")), kill_t);
    let ev = events_of(&dir);
    for victim in &victims {
        for kind in ["failure", "restart", "rejoined"] {
            assert!(
                has_event(&ev, kind, victim),
                "kill {victim}: no {kind} in {ev:?}"
            );
        }
        let failure = ev
            .iter()
            .find(|e| e["event"] == "failure" && e["service"] == *victim)
            .unwrap();
        assert_eq!(failure["class"], "signal", "{failure}");
        assert_eq!(failure["signal"], Signal::KILL.as_raw(), "{failure}");
    }
    let rows = trace_tz(&dir);
    assert_eq!(rows.len(), 1101, "kill each: every row is there");
    let rmse = rmse_from(&rows, kill_t);
    eprintln!("kill each: RMSE after the first kill {rmse:.5} m, without a kill {base_rmse:.5} m");
    assert!(
        base_rmse > 0.0 && rmse <= 1.25 * base_rmse,
        "kill each: RMSE after the first kill {rmse} vs {base_rmse} without"
    );
    assert_aloft(&rows, "kill each: ");
    let s = summary_of(&dir);
    let n = victims.len() as u64;
    assert_eq!(s["supervision"]["restarts"], n, "{}", s["supervision"]);
    assert_eq!(s["supervision"]["recoveries"], n, "{}", s["supervision"]);
    let (with, _) = assert_replays(&dir, "kill each");
    assert!(with["restarts"].as_u64().unwrap() >= n, "kill each: {with}");
    alone.assert_clean("kill each: nothing of the run is left");
}

/// One flight that SIGKILLs every service in turn under `wait`: each
/// rejoins where it left, and the trace is the lockstep run's, byte for byte.
#[test]
fn deterministic_restart_under_wait_sigkill_of_each_service() {
    let _g = serial();
    // data under `wait`: on a clock twice real time, the kills at about
    // 1, 2.5, 4, 5.5 and 7 s of flight
    let args = [
        "--duration",
        "10",
        "--controller",
        "ftc1",
        "--time-scale",
        "2",
    ];
    let victims = services();
    let (dir, out) = fly_and("wait-each", &args, 1500, |k| {
        kill_each_in_turn(k, &victims, 750)
    });
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "kill each: {err}");
    let ev = events_of(&dir);
    for victim in &victims {
        assert!(has_event(&ev, "rejoined", victim), "kill {victim}: {ev:?}");
    }
    let launch = std::fs::read_to_string(dir.join("trace.csv")).unwrap();
    assert!(
        launch == sim_trace(&dir, "ftc1"),
        "kill each: the trace differs from the lockstep run's"
    );
    state_really_restored(&dir);
}

#[test]
fn deterministic_restart_under_wait_of_the_tracker_with_its_map_and_of_the_camera() {
    let _g = serial();
    // on a clock twice real time: the tracker killed 3 s after the group
    // is up, after the map started (~2 s of flight), whatever the start-up
    // took; the camera 1.5 s of flight later
    let args = [
        "--duration",
        "9",
        "--controller",
        "ftc1",
        "--set",
        "slam.source=tracked",
        "--time-scale",
        "2",
    ];
    let victims = ["slam_bridge", "camera"];
    let (dir, out) = fly_group_and("wait-tracked", &args, 6, 3000, |k| {
        kill_each_in_turn(k, &victims, 750)
    });
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "kill each: {err}");
    let ev = events_of(&dir);
    for victim in victims {
        assert!(has_event(&ev, "rejoined", victim), "kill {victim}: {ev:?}");
    }
    let launch = std::fs::read_to_string(dir.join("trace.csv")).unwrap();
    assert!(
        launch == sim_trace(&dir, "ftc1"),
        "kill each: the trace differs from the lockstep run's"
    );
    // the tracker came back with its map and the two frames it tracks
    // from, and never started a new map
    let restart = ev
        .iter()
        .find(|e| e["event"] == "restart" && e["service"] == "slam_bridge")
        .unwrap();
    let slam = restart["restore"]
        .as_array()
        .unwrap()
        .iter()
        .find(|n| n["node"] == "slam")
        .unwrap();
    assert!(slam["bytes"].as_u64().unwrap() > 2 * 640 * 480, "{restart}");
    let tracking: Vec<&str> = launch
        .lines()
        .skip(1)
        .map(|l| l.rsplit(',').next().unwrap())
        .collect();
    let first = tracking.iter().position(|t| *t == "1").unwrap();
    assert!(
        tracking[first..].iter().all(|t| *t == "1"),
        "tracked without a new map from its first pose on"
    );
}

/// The inner loop's state handed to the restarted ftc_control equals the
/// lockstep flight's at that tick (the integral, bit for bit).
fn state_really_restored(dir: &Path) {
    use hoverguard_services::flight::flight_graph;
    use hoverguard_services::scenario::Scenario;
    use hoverguard_services::sim::Flight;
    let f: Value = serde_json::from_str(
        &std::fs::read_to_string(dir.join("restore/ftc_control.1.json")).unwrap(),
    )
    .unwrap();
    let inner = f["nodes"]
        .as_array()
        .unwrap()
        .iter()
        .find(|n| n["node"] == "inner")
        .expect("the inner loop was restored");
    let resume = inner["resume_tick"].as_u64().unwrap();
    let bytes: Vec<u8> = inner["state"]
        .as_array()
        .unwrap()
        .iter()
        .map(|b| b.as_u64().unwrap() as u8)
        .collect();
    let s = Scenario::load(dir.join("scenario.toml").to_str().unwrap()).unwrap();
    let g = flight_graph();
    let i = g.nodes.iter().position(|n| n.name == "inner").unwrap();
    let mut fl = Flight::new(&g, &s, &[(Law::Ftc1, s.seed)], RngKind::Pcg, false).unwrap();
    fl.run(0, resume - 1);
    let lockstep = &fl.snapshots(i)[0];
    let integral = |b: &[u8]| f64::from_le_bytes(b[8..16].try_into().unwrap());
    assert!(resume > 100, "restored mid-flight, at tick {resume}");
    assert_eq!(
        integral(&bytes).to_bits(),
        integral(lockstep).to_bits(),
        "inner integral at tick {resume}"
    );
    assert_eq!(&bytes, lockstep);
}

#[test]
fn stalls_sigstop_of_the_plant_is_killed_and_restarted_short_ones_of_the_others_are_ridden_through_degraded(
) {
    let _g = serial();
    // the plant stopped for 2 s under `wait`: a stall, caught below give_up_ms
    let (dir, out) = fly_and("stall-plant", &["--duration", "6"], 2500, |k| {
        let p = pid_of(k, "plant");
        signal(p, Signal::STOP);
        std::thread::sleep(Duration::from_millis(2000));
        signal(p, Signal::CONT);
    });
    succeeded(out, "the run");
    let ev = events_of(&dir);
    let stall = ev
        .iter()
        .find(|e| e["event"] == "stall")
        .unwrap_or_else(|| panic!("{ev:?}"));
    assert_eq!(stall["service"], "plant");
    let silent = stall["silent_ms"].as_f64().unwrap();
    assert!(silent < 2000.0, "detected below give_up_ms: {silent} ms");
    let failures: Vec<&Value> = ev.iter().filter(|e| e["event"] == "failure").collect();
    assert_eq!(failures.len(), 1, "no other service failed: {failures:?}");
    assert_eq!(failures[0]["class"], "stall");
    assert!(has_event(&ev, "rejoined", "plant"), "{ev:?}");
    assert!(std::fs::read_to_string(dir.join("trace.csv")).unwrap() == sim_trace(&dir, "ftc1"));

    every_degraded_mode_is_flown_through_with_its_outcome();
}

/// The degraded modes, as each defines its outcome (`degraded.rs`): one
/// flight under `hold` that stops each service but the plant for 350 ms in
/// turn, below `stall_ms`, so that none restarts.
fn every_degraded_mode_is_flown_through_with_its_outcome() {
    const STOP_MS: u64 = 350;
    let victims = ["slam_bridge", "fault_detection", "sensors", "ftc_control"];
    let (dir, out) = fly_and(
        "stall-each",
        &[
            "--duration",
            "7",
            "--set",
            "timing.on_timeout=hold",
            // the command held after 0.1 s of no pose, the altimeter hold
            // after 0.2 s: both within the stop
            "--set",
            "degraded.vision_down_s=0.1",
            "--set",
            "degraded.vision_hold_s=0.1",
            "--json",
        ],
        2500,
        |k| {
            for victim in victims {
                let p = pid_of(k, victim);
                signal(p, Signal::STOP);
                std::thread::sleep(Duration::from_millis(STOP_MS));
                signal(p, Signal::CONT);
                std::thread::sleep(Duration::from_millis(600));
            }
        },
    );
    let s = json_summary(out);
    assert_no_foreign_signal(&s, &[]);
    assert_eq!(s["realtime"]["mode"], "off");
    let ev = events_of(&dir);
    assert!(
        !ev.iter()
            .any(|e| e["event"] == "restart" || e["event"] == "failure"),
        "a stop below stall_ms is ridden through: {ev:?}"
    );
    // under `hold` every consumer counts the samples that came late and
    // those it held; each stopped producer's consumers held
    let streams: Vec<&Value> = s["timing"]
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|t| t["streams"].as_array().unwrap())
        .collect();
    assert!(streams.len() >= 10, "{streams:?}");
    assert!(streams
        .iter()
        .all(|st| st["held"].is_u64() && st["late"].is_u64()));
    for stream in ["pose", "fault_status", "altimeter", "thrust"] {
        let held: u64 = streams
            .iter()
            .filter(|st| st["stream"] == stream)
            .map(|st| st["held"].as_u64().unwrap())
            .sum();
        assert!(
            held > 0,
            "its producer stopped, `{stream}` was held: {streams:?}"
        );
    }
    // [entered, left) ticks of a mode, once each
    let window = |mode: &str| -> (usize, usize) {
        let at = |state: &str| {
            let e: Vec<&Value> = ev
                .iter()
                .filter(|e| {
                    e["event"] == "degraded_mode" && e["mode"] == mode && e["state"] == state
                })
                .collect();
            assert_eq!(e.len(), 1, "`{mode}` {state} once: {ev:?}");
            e[0]["tick"].as_u64().unwrap() as usize
        };
        let (a, b) = (at("entered"), at("left"));
        assert!(
            a < b && b - a <= STOP_MS as usize / 10 + 10,
            "`{mode}`: ticks {a}..{b}"
        );
        (a, b)
    };
    let rows: Vec<Vec<f64>> = std::fs::read_to_string(dir.join("trace.csv"))
        .unwrap()
        .lines()
        .skip(1)
        .map(|l| {
            l.split(',')
                .map(|x| x.parse().unwrap_or(f64::NAN))
                .collect()
        })
        .collect();
    assert_eq!(rows.len(), 701, "every tick's row is there");
    // t, z, v, y_r, dy_r, y_i, y_v, z_ref, r1, r2, j_eval, fault, mode, v_ref, u_v, …
    let (z, mode, u_v) = (1, 12, 14);
    // vision down: the command held, then altitude on the altimeter
    let (held, _) = window("vision down: outer command held");
    let (alt, alt_end) = window("vision down: altitude held on the altimeter (alarm)");
    assert!(held <= alt, "the hold comes first (or at the same release)");
    assert!(
        rows[alt..alt_end].iter().any(|r| r[mode] == 4.0),
        "mode 4 (altimeter hold) in the trace"
    );
    // detector down: the outer law falls back to PD (mode 0, no r2)
    let (det, det_end) = window("detector down: outer law falls back to PD");
    assert!(alt_end <= det, "in the order of the stops");
    assert!(rows[det..det_end].iter().all(|r| r[mode] == 0.0), "PD");
    // sensors down: the inner loop holds its thrust, without integrating
    let (sen, sen_end) = window("sensors down: inner loop holds its thrust");
    assert!(det_end <= sen);
    let u = rows[sen + 1][u_v];
    assert!(
        u.is_finite() && rows[sen + 1..sen_end].iter().all(|r| r[u_v] == u),
        "the thrust held at {u}"
    );
    // controller down: the plant applies the hover thrust, the vehicle hovers
    let (ctl, ctl_end) = window("controller down: hover thrust");
    assert!(sen_end <= ctl);
    let z0 = rows[ctl][z];
    assert!(
        rows[ctl..ctl_end].iter().all(|r| (r[z] - z0).abs() < 0.05),
        "hovers within 5 cm of {z0}"
    );
    let z_min = rows.iter().map(|r| r[z]).fold(f64::INFINITY, f64::min);
    assert!(z_min > 0.1, "z fell to {z_min}");
}

#[test]
fn a_restart_loop_past_max_restarts_stops_the_group_with_a_terminal_event() {
    let alone = Alone::new();
    let (dir, out) = fly_and(
        "restart-loop",
        &["--duration", "8", "--set", "supervision.max_restarts=1"],
        2500,
        |k| {
            signal(pid_of(k, "sensors"), Signal::KILL);
            // the replacement, once it has rejoined (the launcher's clean-up
            // of the dead node may take ~1 s first): killed again
            let events = std::env::temp_dir()
                .join(format!(
                    "hoverguard-launch-{}-restart-loop",
                    std::process::id()
                ))
                .join("run/events.jsonl");
            let rejoined = || {
                std::fs::read_to_string(&events).is_ok_and(|t| {
                    t.lines()
                        .any(|l| l.contains("\"rejoined\"") && l.contains("\"sensors\""))
                })
            };
            let t0 = Instant::now();
            while t0.elapsed() < Duration::from_secs(5) {
                std::thread::sleep(Duration::from_millis(50));
                if !rejoined() {
                    continue;
                }
                let again = hoverguard_runtime::group::children_of(std::process::id())
                    .into_iter()
                    .flat_map(|c| children(c.0))
                    .find(|c| c.1 == "sensors" && c.0 != pid_of(k, "sensors") as u32);
                if let Some(c) = again {
                    signal(c.0 as i32, Signal::KILL);
                    return;
                }
            }
        },
    );
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    let ev = events_of(&dir);
    let last = ev.last().unwrap();
    let gave_up = ev
        .iter()
        .find(|e| e["event"] == "gave_up")
        .unwrap_or_else(|| panic!("{ev:?}"));
    assert_eq!(gave_up["terminal"], true);
    assert!(
        gave_up["why"].as_str().unwrap().contains("max_restarts"),
        "{gave_up}"
    );
    // every restart ended in a terminal event: the first rejoined, the second gave up
    assert!(has_event(&ev, "rejoined", "sensors"), "{ev:?}");
    let _ = last;
    assert!(summary_of(&dir)["outcome"]
        .as_str()
        .unwrap()
        .starts_with("failed"));
    alone.assert_clean("nothing of the run is left");
}

#[test]
fn nothing_lost_a_launcher_stall_no_stale_results_default_out_twice_one_launch_per_out() {
    let _g = serial();
    // the launcher stopped for 1.5 s: its buffers hold, and no row is lost
    let cwd = tmp("launcher-stall");
    let child = spawn_launch(&["--duration", "5", "--no-rt", "--out", "run"], &cwd);
    let launcher = child.id() as i32;
    wait_for_group(child.id());
    std::thread::sleep(Duration::from_millis(2500));
    signal(launcher, Signal::STOP);
    std::thread::sleep(Duration::from_millis(1500));
    signal(launcher, Signal::CONT);
    let out = finish(child);
    succeeded(out, "the run");
    let dir = cwd.join("run");
    assert!(std::fs::read_to_string(dir.join("trace.csv")).unwrap() == sim_trace(&dir, "ftc1"));
    assert!(
        !events_of(&dir).iter().any(|e| e["event"] == "stall"),
        "the launcher's own stall is not a service's"
    );

    // a second launch into the --out of a running one is refused, exit 2
    let busy = spawn_launch(&["--duration", "2", "--no-rt", "--out", "run"], &cwd);
    wait_for_group(busy.id());
    let second = launch_cmd()
        .args(["--duration", "1", "--no-rt", "--out", "run"])
        .current_dir(&cwd)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&second.stderr);
    assert_eq!(second.status.code(), Some(2), "{err}");
    assert!(err.contains("another launch is writing there"), "{err}");
    let out = finish(busy);
    assert!(
        out.status.success(),
        "the running launch is undisturbed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    let finished_run = summary_of(&dir)["run"].clone();
    assert!(
        dir.join("fig7_detection.png").exists(),
        "the finished run's figure"
    );

    // a failed run into the same --out leaves none of the finished run's results
    let child = spawn_launch(
        &[
            "--duration",
            "6",
            "--no-rt",
            "--out",
            "run",
            "--set",
            "supervision.restart=never",
        ],
        &cwd,
    );
    let kids = wait_for_group(child.id());
    std::thread::sleep(Duration::from_millis(2500));
    signal(pid_of(&kids, "slam_bridge"), Signal::KILL);
    let out = finish(child);
    assert_eq!(out.status.code(), Some(1));
    let s = summary_of(&dir);
    assert!(s["outcome"].as_str().unwrap().starts_with("failed"), "{s}");
    assert_ne!(s["run"], finished_run);
    assert!(!dir.join("fig7_detection.png").exists(), "no stale figure");
    let rows = std::fs::read_to_string(dir.join("trace.csv"))
        .unwrap()
        .lines()
        .count();
    assert!(
        rows < 602,
        "the trace is this run's, up to the failure: {rows} lines"
    );

    // the README's default --out, twice in a row
    let cwd = tmp("default-out");
    for _ in 0..2 {
        let o = launch_cmd()
            .args(["--duration", "1", "--no-rt"])
            .current_dir(&cwd)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        assert!(cwd.join("out/launch/summary.json").exists());
    }
}

#[test]
fn every_shared_memory_file_of_a_run_is_its_owners_alone() {
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    let alone = Alone::new();
    let mut seen = Vec::new();
    let (_, out) = fly_and("perms", &["--duration", "3"], 1500, |_| {
        for f in shm_files().difference(&alone.before) {
            let Ok(m) = std::fs::metadata(f) else {
                continue;
            };
            if m.is_file() && f.starts_with("/dev/shm/") {
                seen.push((f.clone(), m.permissions().mode() & 0o777, m.uid()));
            }
        }
    });
    succeeded(out, "the run");
    assert!(seen.len() > 20, "the run's segments were seen: {seen:?}");
    for (f, mode, uid) in &seen {
        assert_eq!(mode & 0o077, 0, "{f} has mode {mode:o}");
        assert_eq!(*uid, euid(), "{f}");
    }
}

#[test]
fn the_guard_replaces_an_out_of_range_thrust_from_a_test_publisher_with_the_hover() {
    use hoverguard_runtime::space::RunSpace;
    use hoverguard_runtime::transport::{LatePolicy, Transport};
    use hoverguard_schemas::{PlantTruth, ThrustCommand, LIMITS, SCHEMA_VERSION};
    let alone = Alone::new();
    // the plant alone, and this test as the only publisher of `thrust`
    let dir = tmp("guard");
    let scenario = dir.join("scenario.toml");
    let show = Command::new(runtime_bin())
        .args(["scenario", "show", "bebop-hover"])
        .output()
        .unwrap();
    let text = String::from_utf8(show.stdout).unwrap();
    assert!(text.contains("duration_s = 30.0"), "{text}");
    std::fs::write(
        &scenario,
        text.replace("duration_s = 30.0", "duration_s = 1.0"),
    )
    .unwrap();
    let run = format!("guard-{}", std::process::id());
    let epoch = monotonic_ns() + 1_500_000_000;
    let plant = Command::new(bin("plant"))
        .args(service_args(
            &scenario,
            RngKind::Pcg,
            epoch,
            &run,
            &dir,
            SCHEMA_VERSION,
        ))
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let space = RunSpace::open(&run).unwrap();
    let t = Transport::new("hoverguard.test", &space, SCHEMA_VERSION).unwrap();
    let mut thrust = t.publisher::<ThrustCommand>().unwrap();
    let mut truth = t.subscriber::<PlantTruth>(LIMITS.control_buffer).unwrap();
    let hover = 0.5 * 9.81;
    let bad = [30u64, 31, 60];
    let mut commands = Vec::new();
    let mut never = || false;
    for k in 0..100u64 {
        let x = *truth
            .wait_tick(
                k,
                monotonic_ns() + 5_000_000_000,
                LatePolicy::Wait {
                    give_up_ns: monotonic_ns() + 5_000_000_000,
                },
                &mut never,
            )
            .unwrap_or_else(|e| panic!("truth({k}): {e}"))
            .value;
        commands.push(x.command);
        // a NaN cannot leave a publisher; an absurd thrust can
        let u_z = match k {
            30 => 1e3,
            31 => -5.0,
            _ => hover,
        };
        let v_ref = if k == 60 { 50.0 } else { 0.0 };
        thrust
            .publish(
                k,
                ThrustCommand {
                    u_z,
                    u_v: 0.0,
                    v_ref,
                    ..Default::default()
                },
            )
            .unwrap();
    }
    let out = plant.wait_with_output().unwrap();
    succeeded(out, "the run");
    // truth(k+1) says what step k applied: the guard's hover at the bad ticks only
    for (k, c) in commands.iter().enumerate().skip(1) {
        let want = if bad.contains(&(k as u64 - 1)) { 1 } else { 0 };
        assert_eq!(*c, want, "truth({k}).command");
    }
    drop((thrust, truth, t, space));
    alone.assert_clean("nothing of the run is left");
}

/// Flies bebop-hover with `faults` appended, FTC1, into `run` under a
/// fresh folder, which must succeed (`why` says why it should); returns the
/// folder and the launcher's output.
/// `cwd/name.toml`: bebop-hover with `faults` after it.
fn bebop_with(cwd: &Path, name: &str, faults: &str) -> PathBuf {
    let scenario = cwd.join(format!("{name}.toml"));
    let text = hoverguard_services::scenario::builtin_text("bebop-hover").unwrap();
    std::fs::write(&scenario, format!("{text}\n{faults}")).unwrap();
    scenario
}

fn fly_bebop_with(name: &str, faults: &str, args: &[&str], why: &str) -> (PathBuf, Output) {
    let cwd = tmp(name);
    let scenario = bebop_with(&cwd, name, faults);
    let mut a = vec![
        "--scenario",
        scenario.to_str().unwrap(),
        "--controller",
        "ftc1",
        "--out",
        "run",
        "--no-rt",
    ];
    a.extend_from_slice(args);
    let out = finish(spawn_launch(&a, &cwd));
    assert!(
        out.status.success(),
        "{why}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    (cwd, out)
}

/// A bebop flight of `secs` with `faults` under `hold`, ridden through: its
/// run folder.
fn fly_held(name: &str, faults: &str, secs: &str) -> PathBuf {
    let args = ["--duration", secs, "--set", "timing.on_timeout=hold"];
    let why = format!("{name} are ridden through");
    fly_bebop_with(name, faults, &args, &why).0.join("run")
}

/// Sensor faults of every new kind, on three targets, as the test harness
/// writes them: the altimeter's NaN/±inf bursts, spikes at the maximum
/// range, a wrong IMU and a tracking loss on demand.
const SENSOR_FAULTS: &str = include_str!("faults/sensor.toml");

#[test]
fn non_finite_sensor_readings_are_data_rejected_alike_by_five_processes_and_the_lockstep_run() {
    let alone = Alone::new();
    // data under `wait`: on a clock four times real time
    let (cwd, out) = fly_bebop_with(
        "sensor-faults",
        SENSOR_FAULTS,
        &["--duration", "8", "--json", "--time-scale", "4"],
        "a NaN reading is data, not a transport error",
    );
    let s: Value = serde_json::from_slice(&out.stdout).expect("--json prints the summary");
    let det = &s["flight"]["controllers"]["ftc1"]["detection"];
    // 2.0..=2.6 s at 100 Hz: 61 readings, every one rejected by the inner loop
    assert_eq!(det["rejected_readings_total"], 61, "{det}");
    assert!(
        det["rejected_shared_ticks_total"].as_u64().unwrap() > 0,
        "the detector rejected the shared samples: {det}"
    );
    let dir = cwd.join("run");
    assert_aloft(&trace_tz(&dir), "");
    let a = std::fs::read_to_string(dir.join("trace.csv")).unwrap();
    let garbage_rows = a
        .lines()
        .filter(|l| matches!(l.split(',').nth(3), Some("NaN" | "inf" | "-inf")))
        .count();
    assert!(
        garbage_rows > 0,
        "the garbage reaches the trace as it was read"
    );
    // the alarm is up while the altimeter reads garbage
    let alarm_in_garbage = a
        .lines()
        .skip(1)
        .filter(|l| {
            let f: Vec<&str> = l.split(',').collect();
            let t: f64 = f[0].parse().unwrap();
            (2.25..2.6).contains(&t) && f[11] == "1"
        })
        .count();
    assert!(
        alarm_in_garbage >= 30,
        "alarm on {alarm_in_garbage} ticks of the garbage"
    );
    let b = sim_trace(&dir, "ftc1");
    assert_eq!(a.lines().count(), b.lines().count());
    for (i, (x, y)) in a.lines().zip(b.lines()).enumerate() {
        assert_eq!(x, y, "trace.csv differs from the lockstep run at line {i}");
    }
    alone.assert_clean("nothing of the run is left");
}

/// Process faults as the scenario's data, injected by the launcher.
const PROCESS_FAULTS: &str = include_str!("faults/process.toml");

/// Seeded SIGSTOPs of the plant and the controller in turn (each
/// service's stalls 0.4 s apart): 16 of 2–8 ms every 0.2 s from 1 s, then
/// 4 of 15–25 ms from 4.5 s. (fault TOML, each stall's length in ms).
fn random_stalls() -> (String, Vec<u64>) {
    let mut rng = hoverguard_services::rng::XorShift64(0x5eed_0002);
    let (mut toml, mut ms) = (String::new(), Vec::new());
    for i in 0..20u64 {
        let svc = ["plant", "ftc_control"][i as usize % 2];
        let jitter = (rng.next_u64() % 1000) as f64 * 1e-4;
        let (start, len) = if i < 16 {
            (1.0 + 0.2 * i as f64, 2 + rng.next_u64() % 7)
        } else {
            (4.5 + 0.4 * (i - 16) as f64, 15 + rng.next_u64() % 11)
        };
        let start = start + jitter;
        toml += &format!(
            "[[faults]]\nkind = \"stall\"\ntarget = \"{svc}\"\nstart = {start:.4}\nend = {:.4}\n\n",
            start + len as f64 * 1e-3
        );
        ms.push(len);
    }
    (toml, ms)
}

/// Random SIGSTOPs under `hold`, each as long as asked (from the events):
/// 16 of 2–8 ms, then 4 of 15–25 ms, which make holds. The flight replayed
/// from its record is identical, and without it diverges no sooner than
/// the first hold the record holds.
#[test]
fn random_stalls_of_two_services_are_as_long_as_asked_and_replay_identical() {
    let alone = Alone::new();
    let (faults, ms) = random_stalls();
    let dir = fly_held("stalls", &faults, "7");
    let ev = events_of(&dir);
    let at = |event: &str, fault: usize| -> u64 {
        ev.iter()
            .find(|e| e["event"] == event && e["kind"] == "stall" && e["fault"] == fault)
            .and_then(|e| e["t_ns"].as_u64())
            .unwrap_or_else(|| panic!("no {event} of stall {fault}"))
    };
    // the scenario's own faults come first: the stalls are the last ones
    let first = ev
        .iter()
        .filter(|e| e["kind"] == "stall")
        .filter_map(|e| e["fault"].as_u64())
        .min()
        .unwrap() as usize;
    let mut lasted = Vec::new();
    for (j, want) in ms.iter().enumerate() {
        let got = (at("fault_cleared", first + j) - at("fault_injected", first + j)) as f64 / 1e6;
        lasted.push(got);
        // at least as asked; how much longer is the host's (one asked 4 ms
        // lasted 13.6 under the suite's load), a timing, not asserted here
        assert!(
            got >= *want as f64 - 0.2,
            "stall {j}: {got:.2} ms, asked {want} ms ({lasted:?})"
        );
    }
    eprintln!("stalls [ms]: asked {ms:?}, lasted {lasted:.2?}");
    let (with, without) = assert_replays(&dir, "random stalls");
    assert!(with["holds"].as_u64().unwrap() > 0, "{with}");
    // values change only through holds (no restart, no ingress): the
    // lockstep run alone flies the flight up to the first recorded hold.
    // Which stalls made holds is the host's timing (a stall of 8.69 ms, within
    // the slack, made one under the suite's load), reported, not asserted.
    let holds = holds_recorded(&dir);
    let diverged = without["first_divergence"]["tick"].as_u64().unwrap();
    assert!(
        holds.first().is_some_and(|h| diverged >= *h),
        "diverged before the first recorded hold ({:?}): {without}",
        holds.first()
    );
    let start_tick = |j: usize| {
        let e = ev.iter().find(|e| {
            e["event"] == "fault_injected" && e["kind"] == "stall" && e["fault"] == first + j
        });
        (e.unwrap()["flight_s"].as_f64().unwrap() * 100.0).floor() as u64
    };
    let made: Vec<usize> = (0..ms.len())
        .filter(|&j| {
            let (a, b) = (start_tick(j), start_tick(j) + 1 + lasted[j] as u64 / 10);
            holds.iter().any(|h| (a..=b + 1).contains(h))
        })
        .collect();
    eprintln!(
        "stalls that made holds: {made:?} of 0..{}; first divergence at tick {diverged}",
        ms.len()
    );
    alone.assert_clean("nothing of the run is left");
}

#[test]
fn process_faults_of_the_scenario_are_injected_named_and_recovered() {
    let alone = Alone::new();
    let dir = fly_held("process-faults", PROCESS_FAULTS, "9");
    let ev = events_of(&dir);
    let injected = |kind: &str, target: &str| {
        ev.iter().any(|e| {
            e["event"] == "fault_injected"
                && e["kind"] == kind
                && e["target"].as_str().is_some_and(|t| t.starts_with(target))
                && e.get("not_done").is_none()
        })
    };
    for (kind, target) in [
        ("kill", "ftc_control"),
        ("hang", "fault_detection"),
        ("exit", "sensors"),
        ("stall", "slam_bridge"),
        ("cpu_hog", "cpu"),
    ] {
        assert!(injected(kind, target), "no {kind} of {target} in {ev:?}");
    }
    assert!(ev.iter().any(|e| e["event"] == "fault_cleared"
        && e["kind"] == "stall"
        && e.get("not_done").is_none()));
    let failure_of = |svc: &str| {
        ev.iter()
            .find(|e| e["event"] == "failure" && e["service"] == svc)
            .unwrap_or_else(|| panic!("no failure of {svc} in {ev:?}"))
            .clone()
    };
    // each end classified by what it was, then the service rejoined
    let k = failure_of("ftc_control");
    assert_eq!(
        (k["class"].as_str(), k["signal"].as_i64()),
        (Some("signal"), Some(9)),
        "{k}"
    );
    let h = failure_of("fault_detection");
    assert_eq!(h["class"], "stall", "a hang is a stall: {h}");
    let x = failure_of("sensors");
    assert_eq!(
        (x["class"].as_str(), x["code"].as_i64()),
        (Some("error"), Some(4)),
        "{x}"
    );
    for svc in ["ftc_control", "fault_detection", "sensors"] {
        assert!(
            has_event(&ev, "rejoined", svc),
            "{svc} did not rejoin: {ev:?}"
        );
    }
    // 300 ms stopped is below stall_ms: ridden through, no restart
    assert!(
        !ev.iter()
            .any(|e| e["event"] == "failure" && e["service"] == "slam_bridge"),
        "{ev:?}"
    );
    let rows = trace_tz(&dir);
    assert_eq!(rows.len(), 901, "every row is there");
    assert_aloft(&rows, "");
    assert_replays(&dir, "process faults");
    // the launcher's record: each fault at the flight's tick it was injected
    let hog_refused = ev
        .iter()
        .any(|e| e["kind"] == "cpu_hog" && e.get("refused").is_some());
    let recorded = faults_recorded(&dir);
    for (kind, node, at_s) in [
        ("kill", "ftc_control", 2.5),
        ("hang", "fault_detection", 3.5),
        ("exit", "sensors", 4.5),
        ("stall", "slam_bridge", 5.5),
        ("stall_end", "slam_bridge", 5.8),
        ("cpu_hog", "cpu", 6.2),
        ("cpu_hog_end", "cpu", 7.2),
    ] {
        if hog_refused && kind.starts_with("cpu_hog") {
            continue;
        }
        let at = (at_s * 100.0) as u64;
        assert!(
            recorded.iter().any(|(svc, n, k, t)| svc == "launcher"
                && n == node
                && k == kind
                && (at..at + 10).contains(t)),
            "no {kind} of {node} near tick {at} in {recorded:?}"
        );
    }
    // a changed gain of the outer law, open loop: its first release differs
    let (code, r) = common::replay(
        &runtime_bin(),
        &dir,
        &["--open-loop", "--set", "outer.kp1=0.9"],
    );
    let d = &r["first_divergence"];
    assert_eq!(code, Some(0), "{r}");
    assert_eq!(
        (d["tick"].as_u64(), d["stream"].as_str()),
        (Some(0), Some("v_ref")),
        "{r}"
    );
    assert_replay_refuses(&dir, "ftc_control");
    alone.assert_clean("nothing of the run is left");
}

/// Transport faults on four streams, injected in their publishers' runners.
const TRANSPORT_FAULTS: &str = include_str!("faults/transport.toml");

fn stream_report<'a>(t: &'a Value, stream: &str, consumer: &str) -> &'a Value {
    t["streams"]
        .as_array()
        .unwrap()
        .iter()
        .find(|s| s["stream"] == stream && s["consumer"] == consumer)
        .unwrap_or_else(|| panic!("no {stream} → {consumer} in {t}"))
}

#[test]
fn transport_faults_corrupt_and_stale_samples_are_never_used_and_the_flight_completes() {
    let alone = Alone::new();
    let dir = fly_held("transport-faults", TRANSPORT_FAULTS, "8");
    let timing = |svc: &str| -> Value {
        serde_json::from_str(
            &std::fs::read_to_string(dir.join(format!("timing/{svc}.json"))).unwrap(),
        )
        .unwrap()
    };
    // half of 151 thrust samples corrupted: each rejected by its checksum
    let plant = timing("plant");
    let th = stream_report(&plant, "thrust", "plant.plant");
    let corrupt = th["corrupt_rejected"].as_u64().unwrap();
    assert!((50..=151).contains(&corrupt), "{th}");
    // a stale altimeter sample (the previous tick's header) is never taken
    let ftc = timing("ftc_control");
    let alt = stream_report(&ftc, "altimeter", "ftc_control.inner");
    assert!(alt["stale_rejected"].as_u64().unwrap() > 0, "{alt}");
    // a duplicated fault status is dropped as stale too
    let fs = stream_report(&ftc, "fault_status", "ftc_control.outer");
    assert!(fs["stale_rejected"].as_u64().unwrap() > 0, "{fs}");
    // dropped poses are seq gaps at their consumer
    let det = timing("fault_detection");
    let pose = stream_report(&det, "pose", "fault_detection.detector");
    assert!(pose["seq_gaps"].as_u64().unwrap() > 0, "{pose}");
    let rows = trace_tz(&dir);
    assert_eq!(rows.len(), 801, "every row is there");
    assert_aloft(&rows, "");
    assert_replays(&dir, "transport faults");
    // each transport fault, told to the record by its publisher at the
    // tick of the sample it acted on: as many as it counted, in its window
    let recorded = faults_recorded(&dir);
    let log = std::fs::read_to_string(dir.join("logs/ftc_control.log")).unwrap();
    let sent: u64 = log
        .lines()
        .find_map(|l| l.strip_prefix("`thrust`: transport faults injected: "))
        .and_then(|rest| rest.split(", ").find_map(|kv| kv.strip_prefix("corrupt ")))
        .and_then(|n| n.parse().ok())
        .unwrap_or_else(|| panic!("no count of corrupted thrust in {log}"));
    let corrupt_ticks: Vec<u64> = recorded
        .iter()
        .filter(|(_, n, k, _)| n == "inner" && k == "corrupt")
        .map(|r| r.3)
        .collect();
    assert_eq!(corrupt_ticks.len() as u64, sent, "{recorded:?}");
    assert!(
        corrupt_ticks.iter().all(|t| (300..=450).contains(t)),
        "{corrupt_ticks:?}"
    );
    for (node, kind) in [("slam", "drop"), ("sensors", "delay")] {
        assert!(
            recorded.iter().any(|(_, n, k, _)| n == node && k == kind),
            "no {kind} by {node}: {recorded:?}"
        );
    }
    alone.assert_clean("nothing of the run is left");
}

/// `--trace`: each deadline miss gets its cause by the bench's rule. A FIFO
/// 90 hog (the launcher's, above every loop) takes the control CPU for
/// 0.3 s: the loops there miss, and every miss in its window is another
/// process's (the plant's too, which waited for its thrust), none the
/// host's, so the 100 Hz budget fails. Without root,
/// `--trace` is refused before anything flies.
#[test]
fn a_traced_launch_gives_each_miss_its_cause() {
    let (alone, cwd) = Alone::in_tmp("traced");
    let hog =
        "[[faults]]\nkind = \"cpu_hog\"\ntarget = \"cpu\"\nstart = 1.0\nend = 1.3\npriority = 90\n";
    let scenario = bebop_with(&cwd, "hog", hog);
    let args = [
        "--scenario",
        scenario.to_str().unwrap(),
        "--duration",
        "3",
        "--out",
        "run",
        "--trace",
        "--json",
    ];
    let out = finish(spawn_launch(&args, &cwd));
    if euid() != 0 {
        common::assert_usage(&out, &["--trace"]);
        alone.assert_clean("refused: nothing flew");
        return;
    }
    let s = json_summary(out);
    alone.assert_clean("over: nothing left");
    let m = &s["misses"];
    assert_eq!(m["method"], "trace", "{m}");
    assert_eq!(m["lost_events"], false, "{m}");
    let misses = m["misses"].as_array().unwrap();
    let in_hog: Vec<&Value> = misses
        .iter()
        .filter(|x| (1.0..1.29).contains(&x["t_s"].as_f64().unwrap()))
        .collect();
    assert!(!in_hog.is_empty(), "the hog made no miss: {m}");
    // the control CPU: unset, the last
    let control = std::thread::available_parallelism().unwrap().get() - 1;
    for x in &in_hog {
        assert_eq!(x["cause"], "other_process", "{x}");
        // on the control CPU, or waiting there (the plant, for its thrust)
        if x["via"].is_null() {
            assert_eq!(x["cpu"], control, "on the control CPU: {x}");
        } else {
            assert_ne!(x["via"], x["looped"], "{x}");
        }
    }
    let fast = s["verdict"]
        .as_array()
        .unwrap()
        .iter()
        .find(|v| v["period_ns"] == 10_000_000)
        .unwrap();
    assert_eq!(fast["host_misses"], 0, "{fast}");
    assert_eq!(fast["pass"], false, "{fast}");
}
