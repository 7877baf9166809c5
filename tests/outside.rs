//! Nodes in other languages against a live flight: `examples/python/
//! flight_client.py`, on iceoryx2's own Python package (pinned in
//! `scripts/requirements-nodes.txt` to Cargo.lock's version) and the
//! generated schemas, subscribes to `truth` and `pose` of a real launch;
//! every sample it received is the one `trace.csv`'s row of its tick was
//! made from.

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

/// The run id of the flight writing to `out`, once `runtime ps` lists it.
fn run_of(out: &Path) -> String {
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
            return f["run"].as_str().unwrap().to_string();
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    panic!("no flight writing {} in `runtime ps`", out.display());
}

fn column<'a>(head: &[&str], row: &'a [&'a str], name: &str) -> &'a str {
    row[head.iter().position(|h| *h == name).unwrap()]
}

#[test]
fn a_python_node_reads_a_live_flight_as_its_trace_has_it() {
    let d = std::env::temp_dir().join(format!("hoverguard-outside-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    let out = d.join("run");
    let launch = Command::new(runtime())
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
        .arg(&out)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let run = run_of(&out);
    let (root, _) = hoverguard_runtime::space::user_root();
    let config = root.join(&run).join("config/iceoryx2.toml");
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
    let l = launch.wait_with_output().unwrap();
    assert!(l.status.success(), "{}", String::from_utf8_lossy(&l.stderr));
    let trace = std::fs::read_to_string(out.join("trace.csv")).unwrap();
    let mut lines = trace.lines();
    let head: Vec<&str> = lines.next().unwrap().split(',').collect();
    let rows: Vec<Vec<&str>> = lines.map(|l| l.split(',').collect()).collect();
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
