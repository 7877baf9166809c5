//! `runtime sim` and `runtime scenario`, driven through the built binary.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
mod common;
use common::assert_usage;

fn runtime(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_runtime"))
        .args(args)
        .output()
        .expect("run the runtime binary")
}

/// A run that had to succeed (its stderr shown otherwise).
fn runtime_ok(args: &[&str]) -> Output {
    let out = runtime(args);
    assert!(
        out.status.success(),
        "runtime {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

fn json(args: &[&str]) -> Value {
    let mut a = args.to_vec();
    a.push("--json");
    let out = runtime_ok(&a);
    serde_json::from_slice(&out.stdout).expect("stdout is the JSON summary")
}

fn rmse(v: &Value, law: &str) -> f64 {
    v["controllers"][law]["rmse"]["mean"].as_f64().unwrap()
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("hoverguard-test-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn table_1_within_tolerance() {
    let v = json(&common::TABLE_1);
    for (law, paper, tol) in [
        ("pd", 0.0214, 0.02),
        ("ftc1", 0.0172, 0.02),
        ("ftc2", 0.0155, 0.08),
    ] {
        let got = rmse(&v, law);
        assert!(
            (got / paper - 1.0).abs() < tol,
            "{law}: {got} vs Table 1 {paper}"
        );
    }
    assert_eq!(v["scenario"], "paper-sim");
    assert_eq!(v["seeds"], serde_json::json!([0]));
    // the default run is the paper's own: same numbers without flags
    let d = json(&["sim"]);
    assert_eq!(d["controllers"], v["controllers"]);
}

/// An independent implementation of REFERENCE-MODEL.md in numpy
/// (`scripts/numpy_reference.py`, none of hoverguard's code) flies the
/// campaign's seeds under the three laws: every seed's RMSE agrees with
/// `runtime sim`'s to 1e-12 m (on 1000 seeds the largest difference
/// measured was 1.4e-15), and seed 0 is the page's own check values.
#[test]
fn a_campaign_agrees_seed_by_seed_with_the_independent_numpy_reference() {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scripts/numpy_reference.py");
    let out = Command::new(common::python())
        .arg(&script)
        .args(["--against", env!("CARGO_BIN_EXE_runtime")])
        .args(["--seeds", "0..48", "--rounds", "1", "--tolerance", "1e-12"])
        .output()
        .expect("run the numpy reference");
    let r: Value = serde_json::from_slice(&out.stdout).unwrap_or_else(|_| {
        panic!(
            "no report from the numpy reference: {}",
            String::from_utf8_lossy(&out.stderr)
        )
    });
    assert_eq!(r["flights"], 144, "{r}");
    for law in ["pd", "ftc1", "ftc2"] {
        let w = &r["worst_rmse_difference"][law];
        let d = w["abs_diff"].as_f64().unwrap();
        assert!(d <= 1e-12, "{law}: numpy and runtime differ by {d} m: {w}");
    }
    assert_eq!(
        (out.status.code(), &r["agree"]),
        (Some(0), &Value::Bool(true))
    );
    // the page's independent implementation: PD 0.02149, FTC1 0.01727, FTC2 0.01473
    let seed0 = Command::new(common::python())
        .arg(&script)
        .args(["--seeds", "0..1", "--json"])
        .output()
        .unwrap();
    let s: Value = serde_json::from_slice(&seed0.stdout).unwrap();
    for (law, page) in [("pd", 0.02149), ("ftc1", 0.01727), ("ftc2", 0.01473)] {
        let got = s["rmse"][law][0].as_f64().unwrap();
        assert!(
            (got - page).abs() < 5e-6,
            "{law}: {got} against the page's {page}"
        );
    }
}
#[test]
fn paper_literal_makes_ftc1_worse_than_pd() {
    let v = json(&["sim", "--scenario", "paper-literal"]);
    assert!(rmse(&v, "ftc1") > rmse(&v, "pd"), "{v}");
}

#[test]
fn campaign_summary_shape() {
    let v = json(&[
        "sim",
        "--scenario",
        "paper-sim",
        "--seeds",
        "3..11",
        "--rng",
        "pcg",
    ]);
    assert_eq!(v["seeds"], serde_json::json!([3, 4, 5, 6, 7, 8, 9, 10]));
    for law in ["pd", "ftc1", "ftc2"] {
        let c = &v["controllers"][law];
        let per: Vec<f64> = c["rmse"]["per_seed"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        assert_eq!(per.len(), 8);
        let mean = per.iter().sum::<f64>() / 8.0;
        assert!((c["rmse"]["mean"].as_f64().unwrap() - mean).abs() < 1e-12);
        let ci = c["rmse"]["ci95"].as_array().unwrap();
        assert!(ci[0].as_f64().unwrap() < mean && mean < ci[1].as_f64().unwrap());
        let d = &c["detection"];
        assert_eq!(d["bursts"], 24, "three bursts per seed");
        assert!(d["detection_rate"].as_f64().unwrap() > 0.9);
        assert!(d["false_alarm_episodes_total"].is_u64());
    }
    let b = v["controllers"]["ftc1"]["beats_pd"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&b));
    assert!(v["controllers"]["pd"].get("beats_pd").is_none());
    let d = tmp("campaign");
    runtime_ok(&[
        "sim",
        "--seeds",
        "0..4",
        "--rng",
        "pcg",
        "--out",
        d.to_str().unwrap(),
    ]);
    assert_eq!(
        &std::fs::read(d.join("campaign_rmse.png")).unwrap()[..4],
        b"\x89PNG"
    );
    let s: Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("summary.json")).unwrap()).unwrap();
    assert_eq!(s["seeds"].as_array().unwrap().len(), 4);
    // a campaign is the same whatever the thread count: seed 5 alone matches
    let one = json(&[
        "sim",
        "--scenario",
        "paper-sim",
        "--seed",
        "5",
        "--rng",
        "pcg",
    ]);
    assert_eq!(
        one["controllers"]["ftc2"]["rmse"]["mean"],
        v["controllers"]["ftc2"]["rmse"]["per_seed"][2]
    );
}

#[test]
fn out_dir_has_trace_summary_and_figures() {
    let d = tmp("out");
    runtime_ok(&common::paper_ftc1_into(d.to_str().unwrap()));
    let trace = std::fs::read_to_string(d.join("trace.csv")).unwrap();
    let mut lines = trace.lines();
    assert_eq!(
        lines.next().unwrap(),
        "t,z,v,y_r,dy_r,y_i,y_v,z_ref,r1,r2,j_eval,fault,mode,v_ref,u_v,delta,capture_tick,tracking"
    );
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|x| x.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), 3001);
    assert_eq!(rows[0][1], 1.0, "z(0) = 1 m");
    assert_eq!(rows[3000][0], 30.0);
    // the RMSE recomputed from the trace equals the summary's
    let sq: f64 = rows
        .iter()
        .filter(|r| r[0] >= 5.0 - 1e-9)
        .map(|r| (r[7] - r[1]).powi(2))
        .sum();
    let n = rows.iter().filter(|r| r[0] >= 5.0 - 1e-9).count() as f64;
    let s: Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("summary.json")).unwrap()).unwrap();
    assert!(((sq / n).sqrt() - rmse(&s, "ftc1")).abs() < 1e-12);
    // the fault column is nonzero exactly inside the closed windows
    let faulty: Vec<f64> = rows.iter().filter(|r| r[15] != 0.0).map(|r| r[0]).collect();
    assert_eq!(
        (faulty.first().copied(), faulty.last().copied()),
        (Some(5.0), Some(28.0))
    );
    assert!(rows.iter().any(|r| r[12] == 1.0), "FTC1 mode engaged");
    for f in ["fig7_detection.png", "fig8_control.png"] {
        let b = std::fs::read(d.join(f)).unwrap();
        assert_eq!(&b[..4], b"\x89PNG", "{f}");
    }
    for f in ["fig7_detection.svg", "fig8_control.svg"] {
        assert!(
            std::fs::read_to_string(d.join(f)).unwrap().contains("<svg"),
            "{f}"
        );
    }
}

#[test]
fn bad_input_exits_2_and_names_the_problem() {
    let d = tmp("bad");
    let show = runtime(&["scenario", "show", "paper-sim"]);
    let text = String::from_utf8(show.stdout).unwrap();
    let bad = d.join("bad.toml");
    std::fs::write(&bad, text.replace("kp1 = 1.0", "kp1 = \"stiff\"")).unwrap();
    assert_usage(
        &runtime(&["sim", "--scenario", bad.to_str().unwrap()]),
        &["bad.toml", "kp1"],
    );
    let neg = d.join("neg.toml");
    std::fs::write(
        &neg,
        text.replace(
            "mass = 0.5\ngravity = 9.81\ndrag",
            "mass = -0.5\ngravity = 9.81\ndrag",
        ),
    )
    .unwrap();
    assert_usage(
        &runtime(&["sim", "--scenario", neg.to_str().unwrap()]),
        &["neg.toml", "plant.mass", "positive"],
    );
    assert_usage(
        &runtime(&["sim", "--set", "outer.kq1=2"]),
        &["--set outer.kq1", "no field `kq1`"],
    );
    assert_usage(
        &runtime(&["sim", "--set", "outer.kp1=true"]),
        &["--set outer.kp1", "expected a number", "a boolean"],
    );
    assert_usage(
        &runtime(&["sim", "--scenario", "no-such-scenario"]),
        &["no-such-scenario", "paper-sim"],
    );
    assert_usage(&runtime(&["sim", "--seeds", "5..5"]), &["--seeds", "empty"]);
    assert_usage(
        &runtime(&["sim", "--set", "timing.spin_us=6000"]),
        &["timing.spin_us", "at most 5000", "half the tick"],
    );
}

#[test]
fn shown_scenarios_fly_like_the_built_ins() {
    let d = tmp("show");
    for name in ["paper-sim", "paper-literal", "bebop-hover"] {
        let out = runtime(&["scenario", "show", name]);
        assert!(out.status.success());
        let f = d.join(format!("{name}.toml"));
        std::fs::write(&f, &out.stdout).unwrap();
        let a = json(&["sim", "--scenario", name, "--controller", "ftc2"]);
        let shown = f.to_str().unwrap();
        let b = json(&["sim", "--scenario", shown, "--controller", "ftc2"]);
        assert_eq!(a["controllers"], b["controllers"], "{name}");
    }
    let _ = Path::new(&d);
}

#[test]
fn set_changes_the_flight() {
    let a = json(&["sim", "--controller", "pd"]);
    let b = json(&["sim", "--controller", "pd", "--set", "outer.kp1=2.0"]);
    assert_ne!(rmse(&a, "pd"), rmse(&b, "pd"));
    let c = json(&[
        "sim",
        "--controller",
        "pd",
        "--set",
        "faults.0.windows=[[5.0, 6.0]]",
    ]);
    assert_eq!(c["controllers"]["pd"]["detection"]["bursts"], 1);
}

/// `sim --duration S` is `launch --duration S`: `--set duration_s=S`, with
/// the same refusal of a bad value.
#[test]
fn duration_flies_as_long_as_launch_s() {
    let dir = tmp("duration");
    let by_flag = dir.join("flag");
    let by_set = dir.join("set");
    for (out, how) in [
        (&by_flag, ["--duration", "12"]),
        (&by_set, ["--set", "duration_s=12"]),
    ] {
        let o = runtime(
            &[
                &[
                    "sim",
                    "--controller",
                    "ftc1",
                    "--out",
                    out.to_str().unwrap(),
                ][..],
                &how[..],
            ]
            .concat(),
        );
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let a = std::fs::read_to_string(by_flag.join("trace.csv")).unwrap();
    assert_eq!(a.lines().count(), 1202, "header + 1201 ticks of 12 s");
    assert_eq!(
        a,
        std::fs::read_to_string(by_set.join("trace.csv")).unwrap()
    );
    let bad = runtime(&["sim", "--duration=-3"]);
    let err = String::from_utf8_lossy(&bad.stderr);
    assert_eq!(bad.status.code(), Some(2), "{err}");
    assert!(err.contains("duration_s"), "{err}");
}

/// Every `--set` path of a scenario, as dotted keys (`faults.0.start`).
fn set_paths(v: &toml::Value, prefix: &str, out: &mut Vec<String>) {
    match v {
        toml::Value::Table(t) => {
            for (k, x) in t {
                let p = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                set_paths(x, &p, out);
            }
        }
        toml::Value::Array(a) if a.iter().all(|x| x.is_table()) && !a.is_empty() => {
            for (i, x) in a.iter().enumerate() {
                set_paths(x, &format!("{prefix}.{i}"), out);
            }
        }
        _ => out.push(prefix.to_string()),
    }
}

/// Values of every type to every `--set` path, each pair once: the answer
/// is a flight (exit 0) or a named refusal (exit 2), never a panic, an
/// abort or a hang. Two workers (both cores) take the cases in order.
#[test]
fn fuzz_every_set_path_exits_0_or_2() {
    use std::time::{Duration, Instant};
    let text = String::from_utf8(runtime(&["scenario", "show", "bebop-hover"]).stdout).unwrap();
    let v: toml::Value = toml::from_str(&text).unwrap();
    let mut paths = Vec::new();
    set_paths(&v, "", &mut paths);
    paths.extend(
        [
            "timing.priority.inner",
            "timing.cpu_of.plant",
            "supervision.restart_of.plant",
        ]
        .map(String::from),
    );
    assert!(paths.len() > 60, "{paths:?}");
    const VALUES: &[&str] = &[
        "0",
        "1",
        "-1",
        "0.5",
        "-0.5",
        "2.5",
        "1e12",
        "-1e12",
        "1e300",
        "-1e300",
        "1e-300",
        "inf",
        "-inf",
        "nan",
        "18446744073709551615",
        "9223372036854775807",
        "-9223372036854775808",
        "99999999999",
        "true",
        "false",
        "\"x\"",
        "\"never\"",
        "\"always\"",
        "\"hold\"",
        "[]",
        "[1, 2]",
        "[[0.0, 1.0]]",
        "{}",
    ];
    let dir = tmp("fuzz");
    let all: Vec<String> = paths
        .iter()
        .flat_map(|p| VALUES.iter().map(move |v| format!("{p}={v}")))
        .collect();
    let taken = std::sync::atomic::AtomicUsize::new(0);
    let next_case = || -> Option<String> {
        let i = taken.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        all.get(i).cloned()
    };
    let one = |kv: &str, out: &Path| -> bool {
        let mut child = Command::new(env!("CARGO_BIN_EXE_runtime"))
            .args(["sim", "--scenario", "bebop-hover", "--controller", "pd"])
            .args(["--set", "duration_s=0.3", "--set", kv, "--out"])
            .arg(out)
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap();
        let started = Instant::now();
        let status = loop {
            if let Some(s) = child.try_wait().unwrap() {
                break s;
            }
            if started.elapsed() > Duration::from_secs(20) {
                let _ = child.kill();
                panic!("--set {kv}: no answer within 20 s (a hang)");
            }
            std::thread::sleep(Duration::from_millis(2));
        };
        let mut err = String::new();
        use std::io::Read;
        child
            .stderr
            .take()
            .unwrap()
            .read_to_string(&mut err)
            .unwrap();
        assert!(
            matches!(status.code(), Some(0) | Some(2)),
            "--set {kv}: {status} (a panic or an abort):\n{err}"
        );
        if status.code() == Some(2) {
            assert!(err.contains("error"), "--set {kv}: exit 2 says why: {err}");
        }
        status.code() == Some(0)
    };
    let (cases, flown) = std::thread::scope(|scope| {
        let workers: Vec<_> = (0..2)
            .map(|w| {
                let out = dir.join(format!("w{w}"));
                let (next_case, one) = (&next_case, &one);
                scope.spawn(move || {
                    let (mut cases, mut flown) = (0usize, 0usize);
                    while let Some(kv) = next_case() {
                        cases += 1;
                        flown += one(&kv, &out) as usize;
                    }
                    (cases, flown)
                })
            })
            .collect();
        workers
            .into_iter()
            .map(|w| w.join().unwrap())
            .fold((0, 0), |a, b| (a.0 + b.0, a.1 + b.1))
    });
    eprintln!(
        "fuzz: {cases} cases over {} paths, {flown} flew",
        paths.len()
    );
    assert_eq!(
        cases,
        paths.len() * VALUES.len(),
        "every path was tried with every value"
    );
}

#[test]
fn few_false_alarms_without_faults_over_200_seeds_the_start_up_apart() {
    for sc in ["paper-sim", "paper-literal", "bebop-hover"] {
        let v = json(&[
            "sim",
            "--scenario",
            sc,
            "--seeds",
            "0..200",
            "--rng",
            "pcg",
            "--set",
            "faults=[]",
        ]);
        for law in ["pd", "ftc1", "ftc2"] {
            let d = &v["controllers"][law]["detection"];
            let fa = d["false_alarm_episodes_per_flight"].as_f64().unwrap();
            assert!(
                fa <= 0.005,
                "{sc} {law}: {fa} false alarms per flight after 1 s"
            );
            assert!(d["false_alarm_episodes_startup_per_flight"].is_f64(), "{d}");
            assert_eq!(d["bursts"], 0, "{sc}: no fault, no burst");
        }
    }
}

#[test]
fn process_faults_are_skipped_by_the_lockstep_run_and_it_says_so() {
    let dir = tmp("process-faults-sim");
    let f = dir.join("s.toml");
    let base = String::from_utf8(runtime(&["scenario", "show", "bebop-hover"]).stdout).unwrap();
    std::fs::write(
        &f,
        format!("{base}\n[[faults]]\nkind = \"kill\"\ntarget = \"ftc_control\"\nat = 2.0\n"),
    )
    .unwrap();
    let out = runtime_ok(&[
        "sim",
        "--scenario",
        f.to_str().unwrap(),
        "--set",
        "duration_s=3",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("skipped faults.3 (kill of ftc_control)"),
        "{err}"
    );
    // a process fault on no service is refused, naming the field
    std::fs::write(
        &f,
        format!("{base}\n[[faults]]\nkind = \"kill\"\ntarget = \"autopilot\"\nat = 2.0\n"),
    )
    .unwrap();
    let out = runtime(&["sim", "--scenario", f.to_str().unwrap()]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("faults.3.target") && err.contains("autopilot"),
        "{err}"
    );
}

#[test]
fn a_sweep_flies_one_campaign_per_value_with_transport_faults_in_lockstep() {
    let f = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../tests/campaigns/lockstep/vision-loss.toml"
    );
    let sweep = json(&[
        "sim",
        "--scenario",
        f,
        "--seeds",
        "0..20",
        "--controller",
        "ftc2",
        "--sweep",
        "faults.3.probability=0,0.5",
    ]);
    let p = sweep["points"].as_array().unwrap();
    assert_eq!(p.len(), 2);
    // a probability of 0 never acts: bebop-hover itself, seed by seed
    let plain = json(&[
        "sim",
        "--scenario",
        "bebop-hover",
        "--seeds",
        "0..20",
        "--controller",
        "ftc2",
    ]);
    let per = |v: &Value| v["controllers"]["ftc2"]["rmse"]["per_seed"].clone();
    assert_eq!(per(&p[0]["summary"]), per(&plain));
    // half the frames lost: every flight differs
    let (a, b) = (per(&p[0]["summary"]), per(&p[1]["summary"]));
    let differ = a
        .as_array()
        .unwrap()
        .iter()
        .zip(b.as_array().unwrap())
        .filter(|(x, y)| x != y)
        .count();
    assert_eq!(differ, 20);
    let dir = tmp("sweep");
    runtime_ok(&[
        "sim",
        "--scenario",
        f,
        "--seeds",
        "0..4",
        "--sweep",
        "faults.3.probability=0,0.3",
        "--out",
        dir.to_str().unwrap(),
    ]);
    for n in ["sweep.json", "sweep.md", "sweep.png", "sweep.svg"] {
        assert!(dir.join(n).is_file(), "{n}");
    }
    // bad sweeps are exit 2, naming the flag
    for bad in [
        "faults.3.probability=0.1",
        "faults.3.probability",
        "faults.3.probability=0,2",
    ] {
        let o = runtime(&["sim", "--scenario", f, "--seeds", "0..2", "--sweep", bad]);
        assert_eq!(o.status.code(), Some(2), "{bad}");
        assert!(
            String::from_utf8_lossy(&o.stderr).contains("--sweep"),
            "{bad}"
        );
    }
}
