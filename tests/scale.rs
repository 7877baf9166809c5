//! Campaigns at scale, through the built binary: shards of a campaign and
//! their exact merge, resuming an interrupted campaign, and sweeps.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
mod common;
use common::assert_usage;

fn runtime_env(args: &[&str], env: &[(&str, &str)]) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_runtime"));
    c.args(args);
    // a job array's variables of the test's own environment must not leak in
    for v in [
        "SLURM_ARRAY_TASK_ID",
        "SLURM_ARRAY_TASK_MIN",
        "SLURM_ARRAY_TASK_STEP",
        "SLURM_ARRAY_TASK_COUNT",
        "JOB_COMPLETION_INDEX",
        "AWS_BATCH_JOB_ARRAY_INDEX",
    ] {
        c.env_remove(v);
    }
    c.envs(env.iter().copied());
    c.output().expect("run the runtime binary")
}

fn runtime(args: &[&str]) -> Output {
    runtime_env(args, &[])
}

fn ok(out: &Output, what: &str) -> Value {
    assert!(
        out.status.success(),
        "{what}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("stdout is JSON")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("hoverguard-scale-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The JSON less what may differ between a merge and the unsharded run.
fn comparable(mut v: Value) -> Value {
    let o = v.as_object_mut().unwrap();
    for k in ["elapsed_s", "threads", "shard"] {
        o.remove(k);
    }
    v
}

fn files(dir: &Path) -> Vec<String> {
    let mut f: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path().display().to_string())
        .filter(|p| p.ends_with(".json"))
        .collect();
    f.sort();
    f
}

fn merge(paths: &[String]) -> Output {
    let mut a = vec!["merge"];
    a.extend(paths.iter().map(String::as_str));
    a.push("--json");
    runtime(&a)
}

const SCENARIO: &str = "bebop-hover";
const SEEDS: &str = "3..20";

fn whole() -> Value {
    ok(
        &runtime(&["sim", "--scenario", SCENARIO, "--seeds", SEEDS, "--json"]),
        "the unsharded campaign",
    )
}

#[test]
fn any_sharding_merges_to_exactly_the_unsharded_campaign() {
    let want = comparable(whole());
    assert_eq!(want["seeds"].as_array().unwrap().len(), 17);
    assert!(
        want["controllers"]["ftc1"]["per_seed_detection"]
            .as_array()
            .unwrap()
            .len()
            == 17
    );
    // 17 seeds in 5 shards (sizes 3 and 4), in 40 (most empty), and a
    // Slurm-style array 1-4 whose index does not start at 0
    for (name, n) in [("five", 5u64), ("forty", 40)] {
        let dir = tmp(name);
        for i in 0..n {
            let d = dir.display().to_string();
            let out = shard_run(SEEDS, &format!("{i}/{n}"), &d, false, &[]);
            let shard = ok(&out, "a shard");
            assert_eq!(shard["shard"]["index"], i);
            assert_eq!(
                shard["provenance"]["campaign_seeds"],
                serde_json::json!([3, 20])
            );
        }
        let got = ok(&merge(&files(&dir)), "merge");
        assert_eq!(comparable(got), want, "{n} shards");
        let _ = std::fs::remove_dir_all(&dir);
    }
    let dir = tmp("slurm");
    let mut sizes = Vec::new();
    for id in 1..=4 {
        let d = dir.display().to_string();
        let id = id.to_string();
        let out = runtime_env(
            &shard_args(SEEDS, "auto", &d, false),
            &[
                ("SLURM_ARRAY_TASK_ID", &id),
                ("SLURM_ARRAY_TASK_MIN", "1"),
                ("SLURM_ARRAY_TASK_COUNT", "4"),
            ],
        );
        let s = ok(&out, "a Slurm task's shard");
        assert_eq!(s["shard"]["from"], "slurm");
        sizes.push(s["seeds"].as_array().unwrap().len());
    }
    assert_eq!(sizes, [4, 4, 4, 5], "⌊i·17/4⌋ splits");
    assert_eq!(comparable(ok(&merge(&files(&dir)), "merge")), want);
    let _ = std::fs::remove_dir_all(&dir);
}

/// One shard of a campaign of SCENARIO (per seed, or `sums` only), its
/// summary on stdout as JSON.
/// `runtime sim` of the campaign of SEEDS, with `extra`.
fn campaign(extra: &[&str]) -> Output {
    runtime(
        &[
            &["sim", "--scenario", SCENARIO, "--seeds", SEEDS][..],
            extra,
        ]
        .concat(),
    )
}

fn shard_run(seeds: &str, shard: &str, out: &str, sums: bool, extra: &[&str]) -> Output {
    runtime(&[&shard_args(seeds, shard, out, sums)[..], extra].concat())
}

fn shard_args<'a>(seeds: &'a str, shard: &'a str, out: &'a str, sums: bool) -> Vec<&'a str> {
    let mut a = vec!["sim", "--scenario", SCENARIO, "--seeds", seeds];
    if sums {
        a.push("--sums-only");
    }
    a.extend_from_slice(&["--shard", shard, "--out", out, "--json"]);
    a
}

/// Three shards of SEEDS in `d` (per seed, or as `sums`), and what a merge
/// of a wrong set of them says: a missing shard, an overlap, a shard of
/// another scenario. Returns the path of shard `i`.
fn assert_wrong_sets_refused(d: &str, sums: bool) -> impl Fn(u64) -> String + '_ {
    for i in 0..3 {
        ok(
            &shard_run(SEEDS, &format!("{i}/3"), d, sums, &[]),
            "a shard",
        );
    }
    let f = move |i: u64| format!("{d}/shard-{i}-of-3.json");
    // missing: shard 1 holds 8..14
    assert_usage(&merge(&[f(0), f(2)]), &["8..14", "in no file"]);
    // overlapping
    assert_usage(
        &merge(&[f(0), f(1), f(1), f(2)]),
        &["8..14", "in both", "shard-1-of-3.json"],
    );
    // another scenario: a --set changes its hash
    let other = format!("{d}/other");
    let set = ["--set", "outer.kp1=0.7"];
    ok(
        &shard_run(SEEDS, "1/3", &other, sums, &set),
        "another scenario",
    );
    assert_usage(
        &merge(&[f(0), format!("{other}/shard-1-of-3.json"), f(2)]),
        &["other/shard-1-of-3.json", "scenario hash"],
    );
    f
}

#[test]
fn bad_shard_sets_are_refused_naming_the_seeds_or_the_files() {
    let dir = tmp("bad");
    let d = dir.display().to_string();
    let _ = assert_wrong_sets_refused(&d, false);
    // not a campaign's file
    let junk = format!("{d}/junk.json");
    std::fs::write(&junk, "{\"seeds\": 3}").unwrap();
    assert_usage(&merge(&[junk]), &["junk.json", "not a campaign"]);
    // a shard of another campaign in --out is not overwritten
    let out = runtime(&[
        "sim",
        "--scenario",
        SCENARIO,
        "--seeds",
        "3..30",
        "--shard",
        "0/3",
        "--out",
        &d,
    ]);
    assert_usage(&out, &["shard-0-of-3.json", "another campaign"]);
    // bad specs and environments
    assert_usage(
        &runtime(&["sim", "--seeds", SEEDS, "--shard", "3/3"]),
        &["--shard", "below the count"],
    );
    assert_usage(
        &runtime(&["sim", "--seeds", SEEDS, "--shard", "auto"]),
        &["--shard auto", "SLURM_ARRAY_TASK_ID"],
    );
    assert_usage(
        &runtime_env(
            &["sim", "--seeds", SEEDS, "--shard", "auto"],
            &[("JOB_COMPLETION_INDEX", "2")],
        ),
        &["auto/N"],
    );
    assert_usage(
        &runtime_env(
            &["sim", "--seeds", SEEDS, "--shard", "auto"],
            &[
                ("SLURM_ARRAY_TASK_ID", "9"),
                ("SLURM_ARRAY_TASK_MIN", "1"),
                ("SLURM_ARRAY_TASK_COUNT", "4"),
            ],
        ),
        &["index 8", "count 4"],
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_interrupted_campaign_flies_only_the_missing_shards() {
    let dir = tmp("resume");
    let d = dir.display().to_string();
    let run = |i: u64| campaign(&["--shard", &format!("{i}/4"), "--out", &d]);
    assert!(run(0).status.success() && run(2).status.success());
    let before = std::fs::read(format!("{d}/shard-0-of-4.json")).unwrap();
    // the second pass: 0 and 2 are there and are not flown again
    for i in 0..4 {
        let out = run(i);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(out.status.success(), "{err}");
        assert_eq!(
            err.contains("not flown again"),
            i % 2 == 0,
            "shard {i}: {err}"
        );
    }
    assert_eq!(
        std::fs::read(format!("{d}/shard-0-of-4.json")).unwrap(),
        before
    );
    assert_eq!(
        comparable(ok(&merge(&files(&dir)), "merge")),
        comparable(whole())
    );
    let _ = std::fs::remove_dir_all(&dir);
}

fn sweep_args<'a>(out: &'a str, extra: &[&'a str]) -> Vec<&'a str> {
    let mut a = vec![
        "sweep",
        "--scenario",
        SCENARIO,
        "--grid",
        "outer.ka_pos=0:1:3",
        "--grid",
        "outer.ka_neg=0,0.2",
        "--seeds",
        "0..12",
        "--controller",
        "pd,ftc1",
        "--out",
        out,
    ];
    a.extend_from_slice(extra);
    a
}

#[test]
fn a_sweep_flies_every_point_on_the_same_seeds_and_its_shards_merge_exactly() {
    let dir = tmp("sweep");
    let d = dir.display().to_string();
    let whole = ok(&runtime(&sweep_args(&d, &["--json"])), "the sweep");
    let rows = whole["rows"].as_array().unwrap();
    assert_eq!(rows.len(), 3 * 2 * 2);
    for f in ["sweep.csv", "sweep.json", "sweep.png", "sweep.svg"] {
        assert!(dir.join(f).is_file(), "{f}");
    }
    let csv = std::fs::read_to_string(dir.join("sweep.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + rows.len());
    assert!(csv.starts_with("outer.ka_pos,outer.ka_neg,law,"));
    // common random numbers: PD does not read ka_pos or ka_neg, so every
    // point flies it to the same RMSE; FTC1 with both gains 0 is PD
    let at = |pos: &str, neg: &str, law: &str| {
        rows.iter()
            .find(|r| r["values"] == serde_json::json!([pos, neg]) && r["law"] == law)
            .unwrap_or_else(|| panic!("no row {pos} {neg} {law}"))["rmse_mean"]
            .as_f64()
            .unwrap()
    };
    let pd = at("0", "0", "pd");
    for pos in ["0", "0.5", "1"] {
        for neg in ["0", "0.2"] {
            assert_eq!(at(pos, neg, "pd"), pd);
        }
    }
    assert_eq!(at("0", "0", "ftc1"), pd);
    assert_ne!(at("0.5", "0.2", "ftc1"), pd);
    // the same point as a campaign gives the same numbers
    let c = ok(
        &runtime(&[
            "sim",
            "--scenario",
            SCENARIO,
            "--seeds",
            "0..12",
            "--controller",
            "pd,ftc1",
            "--set",
            "outer.ka_pos=0.5",
            "--set",
            "outer.ka_neg=0.2",
            "--json",
        ]),
        "one point as a campaign",
    );
    assert_eq!(
        c["controllers"]["ftc1"]["rmse"]["mean"].as_f64().unwrap(),
        at("0.5", "0.2", "ftc1")
    );
    // shards of the grid's six points: 4 of them, and a merge
    let sd = format!("{d}/shards");
    for i in 0..4 {
        let out = runtime(&sweep_args(&sd, &["--shard", &format!("{i}/4")]));
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let shards = files(Path::new(&sd));
    assert_eq!(shards.len(), 4);
    let merged = ok(&merge(&shards), "the sweep's merge");
    assert_eq!(comparable(merged), comparable(whole.clone()));
    assert_usage(&merge(&shards[1..]), &["0..1", "in no file"]);
    // bad axes
    assert_usage(
        &runtime(&sweep_args(&d, &["--grid", "outer.kp1=1:2"])),
        &["--grid outer.kp1=1:2", "A:B:N"],
    );
    assert_usage(
        &runtime(&sweep_args(&d, &["--grid", "outer.nope=1,2"])),
        &["--grid", "outer.nope"],
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn every_simd_level_flies_the_same_campaign_and_a_missing_one_is_refused() {
    let fly = |l: &str| campaign(&["--lanes", l, "--json"]);
    let at = |l: &str| comparable(ok(&fly(l), l));
    let scalar = at("scalar");
    assert_eq!(at("auto"), scalar);
    // sse2 is x86-64's baseline; avx2 and avx512 where this CPU has them
    let mut flown = 0;
    for l in ["sse2", "avx2", "avx512"] {
        let out = fly(l);
        if out.status.success() {
            assert_eq!(
                comparable(serde_json::from_slice(&out.stdout).unwrap()),
                scalar,
                "{l}"
            );
            flown += 1;
        } else {
            assert_usage(&out, &["--lanes", "this CPU lacks it"]);
        }
    }
    assert!(flown >= 1, "sse2 at least");
    assert_usage(
        &runtime(&["sim", "--seeds", SEEDS, "--lanes", "avx1024"]),
        &["--lanes", "avx1024"],
    );
}

fn sums_shard(seeds: &str, shard: &str, out: &str, extra: &[&str]) -> Output {
    shard_run(seeds, shard, out, true, extra)
}

/// A campaign kept as sums: any sharding merges to the unsharded sums run
/// bit for bit; its counts and latency statistics are the per-seed run's
/// exactly, its means and spreads the same to rounding.
#[test]
fn sums_merge_to_exactly_the_unsharded_sums_run_and_agree_with_the_per_seed_one() {
    let per_seed = whole();
    let want = comparable(ok(
        &runtime(&[
            "sim",
            "--scenario",
            SCENARIO,
            "--seeds",
            SEEDS,
            "--sums-only",
            "--json",
        ]),
        "the unsharded sums run",
    ));
    assert_eq!(want["kind"], "campaign-sums");
    assert_eq!(want["seed_ranges"], serde_json::json!([[3, 20]]));
    assert!(
        want.get("seeds").is_none() && want["controllers"]["pd"]["rmse"].get("per_seed").is_none()
    );
    for (law, c) in want["controllers"].as_object().unwrap() {
        let p = &per_seed["controllers"][law];
        assert_eq!(c["detection"]["bursts"], p["detection"]["bursts"], "{law}");
        for k in [
            "detected",
            "detection_rate",
            "latency_s",
            "false_alarm_episodes_total",
            "false_alarm_episodes_per_flight",
            "alarm_episodes_per_flight",
            "rejected_readings_total",
        ] {
            assert_eq!(c["detection"][k], p["detection"][k], "{law} {k}");
        }
        if law != "pd" {
            assert_eq!(c["beats_pd"], p["beats_pd"], "{law}");
        }
        for (k, rel) in [("mean", 1e-14), ("std", 1e-12)] {
            let (a, b) = (
                c["rmse"][k].as_f64().unwrap(),
                p["rmse"][k].as_f64().unwrap(),
            );
            assert!((a - b).abs() <= rel * b.abs(), "{law} {k}: {a} against {b}");
        }
        assert_eq!(c["sums"]["seeds"], 17);
    }
    // unequal shards (17 seeds in 5), more shards than seeds, and shards
    // resumed from --out
    for n in [5u64, 40] {
        let dir = tmp(&format!("sums-{n}"));
        let d = dir.display().to_string();
        for i in 0..n {
            let s = ok(
                &sums_shard(SEEDS, &format!("{i}/{n}"), &d, &[]),
                "a sums shard",
            );
            assert_eq!(s["shard"]["index"], i);
        }
        // a second pass finds the shard there and does not fly it again
        let again = sums_shard(SEEDS, &format!("1/{n}"), &d, &[]);
        assert!(String::from_utf8_lossy(&again.stderr).contains("not flown again"));
        let got = ok(&merge(&files(&dir)), "merge of sums");
        assert_eq!(comparable(got), want, "{n} shards");
        let _ = std::fs::remove_dir_all(&dir);
    }
    // missing, overlapping, another scenario, mixed kinds, a tampered sum
    let dir = tmp("sums-bad");
    let d = dir.display().to_string();
    let f = assert_wrong_sets_refused(&d, true);
    let per = format!("{d}/per-seed");
    ok(
        &shard_run(SEEDS, "1/3", &per, false, &[]),
        "a per-seed shard",
    );
    assert_usage(
        &merge(&[f(0), format!("{per}/shard-1-of-3.json"), f(2)]),
        &["shard-1-of-3.json", "not a campaign's sums"],
    );
    let text = std::fs::read_to_string(f(2)).unwrap();
    let mut v: Value = serde_json::from_str(&text).unwrap();
    v["controllers"]["ftc1"]["sums"]["rmse"]["limbs"] = serde_json::json!([[2, -5]]);
    std::fs::write(f(2), serde_json::to_string(&v).unwrap()).unwrap();
    assert_usage(
        &merge(&[f(0), f(1), f(2)]),
        &["shard-2-of-3.json", "limb 2"],
    );
    let mut v: Value = serde_json::from_str(&text).unwrap();
    v["controllers"]["ftc1"]["sums"]["seeds"] = serde_json::json!(99);
    std::fs::write(f(2), serde_json::to_string(&v).unwrap()).unwrap();
    assert_usage(
        &merge(&[f(0), f(1), f(2)]),
        &["shard-2-of-3.json", "sums.seeds is 99"],
    );
    let _ = std::fs::remove_dir_all(&dir);
}
