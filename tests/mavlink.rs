//! The `mavlink` endpoint of a real `runtime launch`, with pymavlink as the
//! ground station (`tests/gcs/ground_station.py`, pinned in
//! `scripts/requirements-gcs.txt`, installed by `scripts/setup.sh`).

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

fn runtime() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_runtime"))
}

fn script() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/gcs/ground_station.py")
}

/// bebop-hover with FTC1, no scenario faults, the endpoint on.
const SETS: [&str; 6] = [
    "--set",
    "mavlink.enabled=true",
    "--set",
    "faults=[]",
    "--set",
    "outer.z_ref=0.48",
];

/// Every file under `dir`.
fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p);
        }
    }
    out
}

fn columns(trace: &str) -> (Vec<String>, Vec<Vec<f64>>) {
    let mut l = trace.lines();
    let head = l.next().unwrap().split(',').map(String::from).collect();
    let rows = l
        .map(|r| r.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    (head, rows)
}

/// One flight at a time: both tests fly on the machine's two CPUs.
static ONE_FLIGHT: std::sync::Mutex<()> = std::sync::Mutex::new(());

#[test]
fn a_pymavlink_ground_station_sees_moves_and_injects_a_launched_flight() {
    let _one = ONE_FLIGHT.lock().unwrap_or_else(|e| e.into_inner());
    let py = common::python();
    let d = std::env::temp_dir().join(format!("hoverguard-mavlink-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    // a MAVLink 2 signing key in a 0600 file
    let key: String = (0..32)
        .map(|i| format!("{:02x}", (i * 37 + 11) % 256))
        .collect();
    let key_file = d.join("signing.key");
    std::fs::write(&key_file, &key).unwrap();
    std::fs::set_permissions(
        &key_file,
        std::os::unix::fs::PermissionsExt::from_mode(0o600),
    )
    .unwrap();
    let key_set = format!("mavlink.key_file={}", key_file.display());
    let mut launch = Command::new(runtime())
        .current_dir(&d)
        // --trace: each miss judged by the bench's rule, from the kernel's trace
        .args(["launch", "--trace", "--scenario", "bebop-hover"])
        .args(["--controller", "ftc1", "--duration", "32", "--out"])
        .arg(d.join("run"))
        .args(SETS)
        .args(["--set", &key_set])
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(d.join("launch.err")).unwrap())
        .spawn()
        .unwrap();
    let gcs = Command::new(&py)
        .arg(script())
        .args(["0.8", &key])
        .arg(d.join("run"))
        .output()
        .unwrap();
    let status = launch.wait().unwrap();
    let report = String::from_utf8_lossy(&gcs.stdout).to_string();
    assert!(
        gcs.status.success(),
        "ground station: {report}\n{}",
        String::from_utf8_lossy(&gcs.stderr)
    );
    let err = std::fs::read_to_string(d.join("launch.err")).unwrap();
    assert!(status.success(), "launch: {err}");
    let r: serde_json::Value = serde_json::from_str(report.trim()).unwrap();
    assert_eq!(r["inject_denied"], 2, "{r}");
    assert_eq!(r["custom_mode"].as_u64().unwrap() & 0xff, 2, "{r}");
    // the endpoint came back once; what its SIGKILL and the flood cost the
    // loops is a timing (docs/mavlink.md): printed, not asserted
    let run = d.join("run");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).unwrap()).unwrap();
    assert_eq!(
        summary["supervision"]["restarts"], 1,
        "{}",
        summary["supervision"]
    );
    for v in summary["verdict"].as_array().unwrap() {
        eprintln!(
            "{}: {} deadline misses, {} the host's",
            v["budget"], v["deadline_misses"], v["host_misses"]
        );
    }
    let log = std::fs::read_to_string(run.join("logs/mavlink.log")).unwrap();
    assert!(log.contains("with a refused part"), "{log}");
    // the key is in no file of the run, only its file's name
    for e in walk(&run) {
        let bytes = std::fs::read(&e).unwrap();
        assert!(
            !bytes.windows(key.len()).any(|w| w == key.as_bytes()),
            "the key is in {}",
            e.display()
        );
    }

    // the trace: z_ref moved to 0.8 (as f32), z within 2 cm of it 10 s later
    let trace = std::fs::read_to_string(run.join("trace.csv")).unwrap();
    let (head, rows) = columns(&trace);
    let col = |n: &str| head.iter().position(|h| h == n).unwrap();
    let (t, z, z_ref) = (col("t"), col("z"), col("z_ref"));
    let moved = rows
        .iter()
        .find(|r| (r[z_ref] - 0.8).abs() < 1e-6)
        .expect("z_ref never moved to 0.8");
    let settled = rows
        .iter()
        .find(|r| r[t] >= moved[t] + 10.0)
        .expect("the flight ended within 10 s of the setpoint");
    assert!(
        (settled[z] - 0.8).abs() < 0.02,
        "z {} at {} s",
        settled[z],
        settled[t]
    );
    // held after the stream stopped, to the end
    assert!(rows.last().unwrap()[z_ref] == moved[z_ref]);

    // under `wait`, the lockstep run given the recorded commands flies the
    // trace byte for byte, and the replay of the record agrees
    let mut sim = Command::new(runtime());
    sim.current_dir(&d)
        .args(["sim", "--scenario", "bebop-hover", "--controller", "ftc1"])
        .args(["--set", "duration_s=32", "--out", "sim", "--inputs", "run"])
        .args(SETS)
        .args(["--set", &key_set]);
    common::ran(&mut sim, "sim --inputs");
    let fed = std::fs::read_to_string(d.join("sim/trace.csv")).unwrap();
    assert!(fed == trace, "the lockstep run fed the commands differs");
    let (code, rep) = common::replay(&runtime(), &run, &[]);
    assert_eq!(code, Some(0), "{rep}");
    assert_eq!(rep["identical"], true, "{rep}");
    let _ = std::fs::remove_dir_all(&d);
}

/// MAVProxy, from the registry (`scripts/requirements-gcs.txt`), as the
/// ground station of a launch without a key: it finds the vehicle and
/// shows its STATUSTEXT, the warning that anyone may command it first.
#[test]
fn mavproxy_sees_the_vehicle() {
    let _one = ONE_FLIGHT.lock().unwrap_or_else(|e| e.into_inner());
    let mavproxy = common::python().with_file_name("mavproxy.py");
    assert!(
        mavproxy.exists(),
        "{}: run ./scripts/setup.sh",
        mavproxy.display()
    );
    let d = std::env::temp_dir().join(format!("hoverguard-mavproxy-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    let mut launch = Command::new(runtime())
        .current_dir(&d)
        .args(["launch", "--duration", "8", "--out"])
        .arg(d.join("run"))
        .args(["--set", "mavlink.enabled=true"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let o = Command::new(common::python())
        .arg(&mavproxy)
        .args(["--master=udpin:127.0.0.1:14550", "--non-interactive"])
        .arg(format!("--state-basedir={}", d.join("mavproxy").display()))
        .stdin(Stdio::null())
        .stderr(Stdio::piped())
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let status = launch.wait().unwrap();
    // the flight is over: MAVProxy has seen all it will
    let _ = rustix::process::kill_process(
        rustix::process::Pid::from_raw(o.id() as i32).unwrap(),
        rustix::process::Signal::TERM,
    );
    let out = o.wait_with_output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(status.success());
    for want in [
        "Detected vehicle 1:1",
        "online system 1",
        "AP: no signing key",
    ] {
        assert!(
            text.contains(want),
            "`{want}` not in MAVProxy's output:\n{text}"
        );
    }
    let log = std::fs::read_to_string(d.join("run/logs/mavlink.log")).unwrap();
    assert!(
        log.contains("anyone who can reach 127.0.0.1:14580"),
        "{log}"
    );
    let _ = std::fs::remove_dir_all(&d);
}

/// A bind beyond loopback must be asked for; asked for, `runtime doctor`
/// warns of it, and of an endpoint without a key; a key others may read
/// is refused, naming its file.
#[test]
fn beyond_loopback_is_opt_in_and_doctor_warns() {
    let d = std::env::temp_dir().join(format!("hoverguard-mavlink-cfg-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    let sim = |sets: &[&str]| {
        let mut c = Command::new(runtime());
        c.current_dir(&d)
            .args([
                "sim",
                "--scenario",
                "bebop-hover",
                "--set",
                "duration_s=0.1",
            ])
            .args(["--set", "mavlink.enabled=true"]);
        for s in sets {
            c.args(["--set", s]);
        }
        c.output().unwrap()
    };
    common::assert_usage(
        &sim(&["mavlink.bind=0.0.0.0:14580"]),
        &["mavlink", "bind", "allow_remote"],
    );
    common::assert_usage(&sim(&["mavlink.z_ref_max=0"]), &["mavlink", "z_ref_max"]);
    let o = Command::new(runtime())
        .args(["doctor", "--json", "--set", "mavlink.enabled=true"])
        .args([
            "--set",
            "mavlink.allow_remote=true",
            "--set",
            "mavlink.bind=0.0.0.0:14580",
        ])
        .output()
        .unwrap();
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    for check in ["MAVLink endpoint", "MAVLink signing"] {
        let c = r["checks"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["check"] == check)
            .unwrap_or_else(|| panic!("no `{check}` in {r}"));
        assert_eq!(c["verdict"], "warn", "{c}");
    }
    // a readable key file: the service refuses to start, naming it
    let key = d.join("open.key");
    std::fs::write(&key, "ab".repeat(32)).unwrap();
    std::fs::set_permissions(&key, std::os::unix::fs::PermissionsExt::from_mode(0o644)).unwrap();
    let o = Command::new(runtime())
        .current_dir(&d)
        .args(["launch", "--duration", "1", "--out"])
        .arg(d.join("run"))
        .args(["--set", "mavlink.enabled=true"])
        .arg("--set")
        .arg(format!("mavlink.key_file={}", key.display()))
        .output()
        .unwrap();
    assert_eq!(
        o.status.code(),
        Some(2),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("open.key") && err.contains("chmod 600"),
        "{err}"
    );
    let _ = std::fs::remove_dir_all(&d);
}
