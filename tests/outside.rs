//! Nodes in other languages against a live flight: `examples/python/
//! flight_client.py`, on iceoryx2's own Python package (pinned in
//! `scripts/requirements-nodes.txt` to Cargo.lock's version) and the
//! generated schemas, subscribes to `truth` and `pose` of a real launch;
//! every sample it received is the one `trace.csv`'s row of its tick was
//! made from. `examples/python/orb_odometry.py`, OpenCV's ORB odometry on
//! the flight's frames and depth from shared memory, flies an `external`
//! flight to its end on its own poses.

mod common;

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn runtime() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_runtime"))
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// The run id and iceoryx2 config of the flight writing to `out`, once
/// `runtime ps` lists it.
fn run_of(out: &Path) -> (String, PathBuf) {
    let t0 = Instant::now();
    while t0.elapsed() < Duration::from_secs(10) {
        let o = common::ran(Command::new(runtime()).args(["ps", "--json"]), "runtime ps");
        let ps: Value = serde_json::from_slice(&o.stdout).unwrap();
        let found = ps
            .as_array()
            .into_iter()
            .flatten()
            .find(|f| f["out"] == out.display().to_string());
        if let Some(f) = found {
            let run = f["run"].as_str().unwrap().to_string();
            let config = PathBuf::from(f["iceoryx2_config"].as_str().unwrap());
            // the run's own folder under this user's iceoryx2 root
            let (root, _) = hoverguard_runtime::space::user_root();
            assert_eq!(config, root.join(&run).join("config/iceoryx2.toml"));
            return (run, config);
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    panic!("no flight writing {} in `runtime ps`", out.display());
}

/// An empty folder of this test run's own under the temporary one.
fn fresh(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("hoverguard-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A real 6 s launch of FTC1 writing to `out`, its output piped.
fn launch_6s(out: &Path) -> std::process::Child {
    Command::new(runtime())
        .args([
            "launch",
            "--controller",
            "ftc1",
            "--duration",
            "6",
            "--json",
            "--no-mcap",
        ])
        .args(["--set", "timing.startup_ms=500", "--out"])
        .arg(out)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// The trace of the launch writing to `out`, once it ended well.
fn flown(launch: std::process::Child, out: &Path) -> String {
    let l = launch.wait_with_output().unwrap();
    assert!(l.status.success(), "{}", String::from_utf8_lossy(&l.stderr));
    std::fs::read_to_string(out.join("trace.csv")).unwrap()
}

/// A trace's header and rows.
fn table(trace: &str) -> (Vec<&str>, Vec<Vec<&str>>) {
    let mut lines = trace.lines();
    let head = lines.next().unwrap().split(',').collect();
    (head, lines.map(|l| l.split(',').collect()).collect())
}

fn column<'a>(head: &[&str], row: &'a [&'a str], name: &str) -> &'a str {
    row[head.iter().position(|h| *h == name).unwrap()]
}

#[test]
fn a_python_node_reads_a_live_flight_as_its_trace_has_it() {
    let d = fresh("outside");
    let out = d.join("run");
    let launch = launch_6s(&out);
    let (run, config) = run_of(&out);
    let received = d.join("received.jsonl");
    let client = common::ran(
        Command::new(common::python())
            .arg(repo().join("examples/python/flight_client.py"))
            .args(["--run", &run, "--config"])
            .arg(&config)
            .arg("--out")
            .arg(&received)
            .args(["--until-tick", "600", "--seconds", "30"]),
        "flight_client.py",
    );
    let report: Value = serde_json::from_slice(&client.stdout).unwrap();
    assert_eq!(report["refused"], 0, "{report}");
    let trace = flown(launch, &out);
    let (head, rows) = table(&trace);
    let mut seen = std::collections::BTreeMap::<&str, Vec<u64>>::new();
    let text = std::fs::read_to_string(&received).unwrap();
    for line in text.lines() {
        let v: Value = serde_json::from_str(line).unwrap();
        let stream = if v["stream"] == "truth" {
            "truth"
        } else {
            "pose"
        };
        let tick = v["header.tick"].as_u64().unwrap();
        seen.entry(stream).or_default().push(tick);
        let Some(row) = rows.get(tick as usize) else {
            continue; // truth(last + 1): the plant's step after the last row
        };
        let cols: &[(&str, &str)] = match stream {
            "truth" => &[("z", "z"), ("v", "v")],
            _ => &[
                ("y_v", "y_v"),
                ("capture_tick", "capture_tick"),
                ("tracking", "tracking"),
            ],
        };
        for (col, field) in cols {
            let want: f64 = column(&head, row, col).parse().unwrap();
            assert_eq!(v[field].as_f64(), Some(want), "{stream} tick {tick}: {col}");
        }
    }
    for stream in ["truth", "pose"] {
        let ticks = &seen[stream];
        assert!(ticks.len() > 300, "{stream}: {} samples", ticks.len());
        // from where it joined, every tick once, in order
        assert!(
            ticks.windows(2).all(|w| w[1] == w[0] + 1),
            "{stream}: {ticks:?}"
        );
        assert!(
            *ticks.last().unwrap() >= 600,
            "{stream}: up to {}",
            ticks.last().unwrap()
        );
    }
}

/// A float of a JSON object, named in the failure.
fn num(v: &Value, key: &str) -> f64 {
    v[key]
        .as_f64()
        .unwrap_or_else(|| panic!("no number `{key}` in {v}"))
}

#[test]
fn opencv_s_orb_odometry_flies_an_external_flight_to_its_end_on_its_own_poses() {
    let d = fresh("orb");
    // bad input is exit 2, naming the flag
    let node = repo().join("examples/python/orb_odometry.py");
    let bad = Command::new(common::python())
        .arg(&node)
        .args([
            "--run",
            "r",
            "--config",
            "/nonexistent.toml",
            "--scenario",
            "/nonexistent.toml",
        ])
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("--config /nonexistent.toml"));
    let emulated = d.join("emulated.toml");
    std::fs::write(
        &emulated,
        "tick_ns = 10000000\n[slam]\nsource = \"emulated\"\n",
    )
    .unwrap();
    let bad = Command::new(common::python())
        .arg(&node)
        .args(["--run", "r", "--config"])
        .arg(&emulated)
        .arg("--scenario")
        .arg(&emulated)
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(2));
    assert!(
        String::from_utf8_lossy(&bad.stderr).contains("--scenario"),
        "{}",
        String::from_utf8_lossy(&bad.stderr)
    );
    let o = common::ran(
        Command::new(common::python())
            .arg(repo().join("examples/python/orb_flight.py"))
            .arg("--out")
            .arg(&d)
            .arg("--runtime")
            .arg(runtime())
            .args(["--duration", "12"]),
        "orb_flight.py",
    );
    let all: Value = serde_json::from_slice(&o.stdout).unwrap();
    let r = &all["external"];
    let orb = &r["orb"];
    // every frame and depth image it took was sound, and it tracked them
    assert_eq!(orb["refused"], 0, "{orb}");
    assert!(num(orb, "ok") > 100.0, "{orb}");
    assert!(num(r, "tracked_frames") > 100.0, "{r}");
    // millimetres, as the tracked source (docs/vision.md's 3 mm bar)
    assert!(num(r, "at_capture_mm") < 3.0, "{r}");
    assert!(num(r, "at_use_mm").is_finite(), "{r}");
    // the flight flew on its lines: every tracked row's capture is a pose it sent
    let out = d.join("external");
    let sent: std::collections::BTreeSet<u64> = std::fs::read_to_string(out.join("orb_poses.tum"))
        .unwrap()
        .lines()
        .filter(|l| l.ends_with(" ok"))
        .map(|l| (l.split(' ').next().unwrap().parse::<f64>().unwrap() * 100.0).round() as u64)
        .collect();
    let trace = std::fs::read_to_string(out.join("trace.csv")).unwrap();
    let mut lines = trace.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    let mut tracked = 0;
    for l in lines {
        let row: Vec<&str> = l.split(',').collect();
        if column(&head, &row, "tracking") == "1" {
            let cap: u64 = column(&head, &row, "capture_tick").parse().unwrap();
            assert!(
                sent.contains(&cap),
                "tick {}: capture {cap} not sent",
                row[0]
            );
            tracked += 1;
        }
    }
    assert!(tracked > 600, "{tracked} rows on the odometry's poses");
}

#[test]
fn a_c_program_on_the_generated_header_follows_a_live_stream() {
    let d = fresh("c");
    let exe = d.join("spool_tail");
    common::ran(
        Command::new("cc")
            .args(["-std=c11", "-Wall", "-Wextra", "-Werror", "-pedantic", "-I"])
            .arg(repo().join("shm_schemas/generated"))
            .arg(repo().join("examples/c/spool_tail.c"))
            .arg("-o")
            .arg(&exe),
        "cc spool_tail.c",
    );
    // bad arguments are exit 2, naming what is wrong
    let bad = Command::new(&exe)
        .args(["x", "thrust", "5"])
        .output()
        .unwrap();
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("stream `thrust`"));
    let out = d.join("run");
    let launch = launch_6s(&out);
    // while the flight flies: it ends at tick 600
    let tails: Vec<_> = ["truth", "pose"]
        .iter()
        .map(|s| {
            Command::new(&exe)
                .arg(&out)
                .args([s, "550", "30"])
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    let tails: Vec<_> = tails
        .into_iter()
        .map(|c| c.wait_with_output().unwrap())
        .collect();
    let trace = flown(launch, &out);
    let (head, rows) = table(&trace);
    for (t, cols) in tails
        .iter()
        .zip([&["z", "v"][..], &["y_v", "capture_tick", "tracking"]])
    {
        assert!(t.status.success(), "{}", String::from_utf8_lossy(&t.stderr));
        let text = String::from_utf8_lossy(&t.stdout);
        let mut ticks = Vec::new();
        for line in text.lines() {
            let f: Vec<&str> = line.split(',').collect();
            let tick: usize = f[1].parse().unwrap();
            ticks.push(tick);
            let Some(row) = rows.get(tick) else { continue };
            for (i, col) in cols.iter().enumerate() {
                let want: f64 = column(&head, row, col).parse().unwrap();
                let got: f64 = f[2 + i].parse().unwrap();
                assert_eq!(got, want, "{line}: {col}");
            }
        }
        // the keeper's record of each tick, from the first, in order; a
        // restarted producer's redone ticks would come again (none here)
        assert_eq!(ticks.first(), Some(&0), "{text}");
        assert!(ticks.windows(2).all(|w| w[1] == w[0] + 1));
        assert!(*ticks.last().unwrap() >= 550);
    }
}
