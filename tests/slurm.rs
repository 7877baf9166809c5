//! The Slurm job-array scripts on a real single-node Slurm cluster, which
//! `.ci/run` starts (`scripts/slurm/cluster.sh start DIR`) and stops around
//! this test, apart from the launch tests. Ignored by a plain `cargo test`:
//! it needs the cluster and `SLURM_CONF`.

use serde_json::Value;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn sh(cmd: &mut Command) -> String {
    let out = cmd.output().expect("run a command");
    assert!(
        out.status.success(),
        "{cmd:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn comparable(mut v: Value) -> Value {
    let o = v.as_object_mut().unwrap();
    for k in ["elapsed_s", "threads", "shard"] {
        o.remove(k);
    }
    v
}

/// Submits `kind` as an array 1-4 and its merge, waits, and returns the
/// merged JSON with the (array, merge) job ids.
fn submit_and_wait(kind: &str, out: &Path, args: &[&str]) -> (Value, u64, u64) {
    let ids = sh(Command::new(repo().join("scripts/slurm/submit.sh"))
        .args([kind, out.to_str().unwrap(), "--array=1-4", "--"])
        .args(args)
        .env("HOVERGUARD_RUNTIME", env!("CARGO_BIN_EXE_runtime")));
    let ids: Vec<u64> = ids
        .split_whitespace()
        .map(|s| s.parse().expect("a job id"))
        .collect();
    let (array, merge) = (ids[0], ids[1]);
    let t0 = Instant::now();
    loop {
        let q = sh(Command::new("squeue").args(["-h", "-o", "%i %T"]));
        if q.trim().is_empty() {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(600),
            "jobs still queued after 600 s:\n{q}"
        );
        std::thread::sleep(Duration::from_millis(300));
    }
    let merged = std::fs::read_to_string(out.join("merged.json"))
        .unwrap_or_else(|e| panic!("{}/merged.json: {e}", out.display()));
    (serde_json::from_str(&merged).unwrap(), array, merge)
}

/// (job name, state) of the jobs from `first` on, as `sacct` reports them.
/// The merge is what `runtime sim` gives for the campaign unsharded.
fn assert_equals_unsharded(merged: Value, runtime: &str, campaign: &[&str]) {
    let whole: Value = serde_json::from_str(&sh(Command::new(runtime)
        .arg("sim")
        .args(campaign)
        .arg("--json")))
    .unwrap();
    assert_eq!(comparable(merged), comparable(whole));
}

fn sacct(first: u64) -> Vec<(String, String)> {
    // jobcomp/filetxt: sacct reads job completions, no database
    let out = Command::new("sacct")
        .args(["--completion", "-n", "-P", "-o", "jobid,jobname,state"])
        .output()
        .expect("sacct");
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| {
            let f: Vec<&str> = l.split('|').collect();
            let id: u64 = f.first()?.parse().ok()?;
            (id >= first).then(|| (f[1].to_string(), f[2].to_string()))
        })
        .collect()
}

/// How many of `jobs` named `name` ended COMPLETED.
/// Of the jobs from `first` on, `n` of each name completed.
fn assert_completed(first: u64, want: &[(&str, usize)]) {
    let jobs = sacct(first);
    for (name, n) in want {
        let done = jobs
            .iter()
            .filter(|(j, s)| j == name && s == "COMPLETED")
            .count();
        assert_eq!(done, *n, "{name}: sacct: {jobs:?}");
    }
}

#[test]
#[ignore = "needs a Slurm cluster: scripts/slurm/cluster.sh start DIR, then SLURM_CONF (see .ci/run)"]
fn job_arrays_from_1_merge_to_the_unsharded_run_on_a_real_cluster() {
    assert!(
        std::env::var_os("SLURM_CONF").is_some(),
        "SLURM_CONF is not set: start the cluster with scripts/slurm/cluster.sh"
    );
    let base = std::env::temp_dir().join(format!("hoverguard-slurm-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&base);
    let runtime = env!("CARGO_BIN_EXE_runtime");

    let campaign = ["--scenario", "bebop-hover", "--seeds", "0..37"];
    let (merged, array, _) = submit_and_wait("campaign", &base.join("campaign"), &campaign);
    assert_completed(array, &[("hg-campaign", 4), ("hg-merge", 1)]);
    let mut shards: Vec<u64> = merged["seeds"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s.as_u64().unwrap())
        .collect();
    shards.dedup();
    assert_eq!(shards, (0..37).collect::<Vec<_>>());
    for i in 0..4 {
        assert!(base.join(format!("campaign/shard-{i}-of-4.json")).is_file());
    }
    assert_equals_unsharded(merged, runtime, &campaign);

    // the same campaign as sums: the shards and the merge hold no per-seed values
    let sums = [
        "--scenario",
        "bebop-hover",
        "--seeds",
        "0..37",
        "--sums-only",
    ];
    let (merged, array, _) = submit_and_wait("campaign", &base.join("sums"), &sums);
    assert_completed(array, &[("hg-campaign", 4), ("hg-merge", 1)]);
    assert_eq!(merged["kind"], "campaign-sums");
    assert_eq!(merged["seed_ranges"], serde_json::json!([[0, 37]]));
    assert_equals_unsharded(merged, runtime, &sums);

    let sweep = [
        "--scenario",
        "bebop-hover",
        "--grid",
        "outer.ka_pos=0:1:3",
        "--grid",
        "outer.ka_neg=0,0.2",
        "--seeds",
        "0..10",
        "--controller",
        "pd,ftc1",
    ];
    let (merged, array, _) = submit_and_wait("sweep", &base.join("sweep"), &sweep);
    assert_completed(array, &[("hg-sweep", 4)]);
    let local = base.join("sweep-local");
    let whole: Value = serde_json::from_str(&sh(Command::new(runtime)
        .arg("sweep")
        .args(sweep)
        .args(["--out", local.to_str().unwrap(), "--json"])))
    .unwrap();
    assert_eq!(comparable(merged), comparable(whole));
    assert!(base.join("sweep/merged/sweep.png").is_file());
    let _ = std::fs::remove_dir_all(&base);
}
