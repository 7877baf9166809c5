//! Campaigns at scale: the SIMD levels side by side in one run, the old
//! build against this one, 10⁶ flights (per seed and as sums), the merge of 1000 shards (both kinds), and the
//! projected wall time on N nodes.
//!
//! `cargo bench --bench scale` — prints a table and writes
//! target/bench-scale.json; asserts nothing about time. With
//! `HOVERGUARD_OLD_RUNTIME=path/to/old/runtime`, that binary's campaign is
//! timed in the same interleaved rounds. `HOVERGUARD_SCALE_FLIGHTS` sets the
//! size of the big campaign (default 10⁶).

use hoverguard_runtime::hist::median;
use hoverguard_runtime::lanes::Lanes;
use hoverguard_services::plant::{Plant, PlantConfig, PlantInput};
use std::hint::black_box;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

fn runtime_bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_runtime"))
}

/// Wall seconds, the summary's own `elapsed_s` and the peak RSS [KiB] of one `runtime` run.
fn timed(bin: &Path, args: &[&str]) -> (f64, f64, u64) {
    let t0 = Instant::now();
    let out = Command::new("/usr/bin/time")
        .arg("-f")
        .arg("maxrss_kib=%M")
        .arg(bin)
        .args(args)
        .output()
        .or_else(|_| Command::new(bin).args(args).output())
        .expect("run the runtime binary");
    let wall = t0.elapsed().as_secs_f64();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{bin:?} {args:?}: {err}");
    let rss = err
        .lines()
        .find_map(|l| l.strip_prefix("maxrss_kib="))
        .and_then(|v| v.trim().parse().ok())
        .unwrap_or(0);
    let inside = serde_json::from_slice::<serde_json::Value>(&out.stdout)
        .ok()
        .and_then(|v| v["elapsed_s"].as_f64())
        .unwrap_or(f64::NAN);
    (wall, inside, rss)
}

/// ns per plant-tick of `Plant::step_many` on 48 plants at `lanes`, best of 20.
fn plant_ns(lanes: Lanes) -> f64 {
    let n = 48;
    let mut best = f64::INFINITY;
    for _ in 0..20 {
        let mut plants: Vec<Plant> = (0..n)
            .map(|_| {
                let mut p = Plant::new(PlantConfig::default(), 0.01);
                p.set_lanes(lanes);
                p
            })
            .collect();
        let t0 = Instant::now();
        for k in 0..3001u64 {
            let u: [PlantInput; 48] = std::array::from_fn(|i| PlantInput {
                u_z: black_box(4.9 + 1e-4 * ((k + i as u64) % 7) as f64),
                v_ref: 0.0,
            });
            Plant::step_many(&mut plants, &u);
        }
        black_box(&plants);
        best = best.min(t0.elapsed().as_secs_f64() / (3001.0 * n as f64));
    }
    best * 1e9
}

fn main() {
    let bin = runtime_bin();
    let old = std::env::var_os("HOVERGUARD_OLD_RUNTIME").map(PathBuf::from);
    let levels: Vec<Lanes> = Lanes::ALL.into_iter().filter(|l| l.supported()).collect();
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    println!(
        "levels this CPU has: {}",
        levels
            .iter()
            .map(|l| l.name())
            .collect::<Vec<_>>()
            .join(", ")
    );

    println!("\nplant step_many, 48 plants (ns per plant-tick, best of 20):");
    let mut plant = serde_json::Map::new();
    for &l in &levels {
        let ns = plant_ns(l);
        println!("  {:<7} {ns:6.1}", l.name());
        plant.insert(l.name().into(), ns.into());
    }

    // the 1000-seed campaign, each level (and the old build) once a round, 5 rounds
    let campaign = [
        "sim",
        "--scenario",
        "paper-sim",
        "--seeds",
        "0..1000",
        "--controller",
        "all",
        "--json",
    ];
    let mut runs: Vec<(String, Vec<f64>, Vec<f64>)> = Vec::new();
    if old.is_some() {
        runs.push(("old build".into(), vec![], vec![]));
    }
    for l in &levels {
        runs.push((l.name().into(), vec![], vec![]));
    }
    let rounds: usize = std::env::var("HOVERGUARD_SCALE_ROUNDS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(5)
        .max(1);
    for _round in 0..rounds {
        for (name, wall, inside) in runs.iter_mut() {
            let (w, i, _) = if name == "old build" {
                timed(old.as_deref().unwrap(), &campaign)
            } else {
                let mut a = campaign.to_vec();
                a.extend(["--lanes", name.as_str()]);
                timed(&bin, &a)
            };
            wall.push(w);
            inside.push(i);
        }
    }
    println!("\npaper-sim, 1000 seeds × 3 laws, {threads} threads, {rounds} interleaved rounds (s inside the run; wall with process start):");
    let scalar = median(&runs.iter().find(|r| r.0 == "scalar").unwrap().2);
    let mut camp = serde_json::Map::new();
    for (name, wall, inside) in &runs {
        let m = median(inside);
        let (lo, hi) = (
            inside.iter().copied().fold(f64::INFINITY, f64::min),
            inside.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        );
        let per_core = 3000.0 / m / threads as f64;
        println!(
            "  {name:<9} median {m:.3} s (range {lo:.3}–{hi:.3}; wall {:.3}), {:.0} flights/s/core, {:.2}× scalar",
            median(wall),
            per_core,
            scalar / m
        );
        camp.insert(
            name.clone(),
            serde_json::json!({"median_s": m, "min_s": lo, "max_s": hi, "wall_median_s": median(wall),
                "flights_per_s_per_core": per_core, "speedup_over_scalar": scalar / m}),
        );
    }

    // ratios within a round, where the VM's drift cancels: median and range
    println!("\npaired ratios (one per round, median and range):");
    let mut paired = serde_json::Map::new();
    let refs: Vec<&str> = ["old build", "scalar"]
        .into_iter()
        .filter(|r| runs.iter().any(|x| x.0 == *r))
        .collect();
    for (name, _, inside) in &runs {
        for &r in &refs {
            if name == r || (r == "scalar" && name == "old build") {
                continue;
            }
            let base = &runs.iter().find(|x| x.0 == r).unwrap().2;
            let q: Vec<f64> = inside.iter().zip(base).map(|(a, b)| a / b).collect();
            let (lo, hi) = (
                q.iter().copied().fold(f64::INFINITY, f64::min),
                q.iter().copied().fold(f64::NEG_INFINITY, f64::max),
            );
            let m = median(&q);
            println!("  {name:<7} / {r:<9} {m:.3} ({lo:.3}–{hi:.3})");
            paired.insert(
                format!("{name}/{r}"),
                serde_json::json!({"median": m, "min": lo, "max": hi}),
            );
        }
    }
    camp.insert("paired_ratios".into(), paired.into());

    // the big campaign: time and memory
    let flights: u64 = std::env::var("HOVERGUARD_SCALE_FLIGHTS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1_000_000);
    let seeds = flights.div_ceil(3);
    let range = format!("0..{seeds}");
    let campaign = [
        "sim",
        "--scenario",
        "paper-sim",
        "--seeds",
        &range,
        "--controller",
        "all",
        "--json",
    ];
    let (wall, inside, rss) = timed(&bin, &campaign);
    println!(
        "\n{} flights (paper-sim, {seeds} seeds × 3 laws): {inside:.1} s inside the run, {wall:.1} s wall, peak RSS {:.0} MiB",
        seeds * 3,
        rss as f64 / 1024.0
    );
    let big_rate = (seeds * 3) as f64 / inside / threads as f64;
    // the same campaign kept as sums: no per-seed values held or written
    let (s_wall, s_inside, s_rss) = timed(&bin, &[&campaign[..], &["--sums-only"]].concat());
    println!(
        "the same as sums (--sums-only): {s_inside:.1} s inside the run, {s_wall:.1} s wall, peak RSS {:.1} MiB",
        s_rss as f64 / 1024.0
    );

    // merges of one 10 000-seed campaign cut in 1000 shards and in 10: the
    // cost per file and per flight
    let merge_of = |n: u64, extra: &[&str]| -> (f64, u64, f64) {
        let dir = std::env::temp_dir().join(format!(
            "hoverguard-scale-bench-{}-{n}{}",
            std::process::id(),
            extra.join("")
        ));
        let _ = std::fs::remove_dir_all(&dir);
        let t0 = Instant::now();
        for i in 0..n {
            let shard = format!("{i}/{n}");
            let mut args = vec![
                "sim",
                "--scenario",
                "paper-sim",
                "--seeds",
                "0..10000",
                "--controller",
                "all",
                "--shard",
                &shard,
                "--out",
                dir.to_str().unwrap(),
                "--json",
            ];
            args.extend_from_slice(extra);
            timed(&bin, &args);
        }
        let fly_s = t0.elapsed().as_secs_f64();
        let files: Vec<String> = (0..n)
            .map(|i| {
                dir.join(format!("shard-{i}-of-{n}.json"))
                    .display()
                    .to_string()
            })
            .collect();
        let mut args = vec!["merge"];
        args.extend(files.iter().map(String::as_str));
        args.push("--json");
        let m = median(&(0..3).map(|_| timed(&bin, &args).0).collect::<Vec<_>>());
        let bytes: u64 = files
            .iter()
            .map(|f| std::fs::metadata(f).map_or(0, |m| m.len()))
            .sum();
        let _ = std::fs::remove_dir_all(&dir);
        (m, bytes, fly_s)
    };
    let (m1000, bytes, fly1000) = merge_of(1000, &[]);
    let (m10, _, _) = merge_of(10, &[]);
    println!(
        "10 000 seeds × 3 laws in 1000 shards (flown one process each in {fly1000:.1} s, {:.1} MB of JSON): merged in {m1000:.2} s; in 10 shards: {m10:.2} s (medians of 3)",
        bytes as f64 / 1e6
    );
    let per_file = ((m1000 - m10) / 990.0).max(0.0);
    let per_flight = (m10 - 10.0 * per_file).max(0.0) / 30_000.0;
    let (s1000, s_bytes, _) = merge_of(1000, &["--sums-only"]);
    let (s10, _, _) = merge_of(10, &["--sums-only"]);
    println!(
        "the same as sums ({:.1} MB of JSON): merged in {s1000:.2} s; in 10 shards: {s10:.2} s (medians of 3)",
        s_bytes as f64 / 1e6
    );
    let s_per_file = ((s1000 - s10) / 990.0).max(0.0);

    // projection: F flights on N nodes of c cores at the measured rate, one
    // shard a node, then one merge of N files and F flights' records
    let rate = big_rate;
    println!(
        "\nprojected wall time at {:.0} flights/s/core (the big campaign's rate), {threads} cores a node, one shard a node, merge {:.2} ms a file + {:.2} µs a flight:",
        rate,
        per_file * 1e3,
        per_flight * 1e6
    );
    let mut proj = Vec::new();
    let s_rate = (seeds * 3) as f64 / s_inside / threads as f64;
    for (mode, rate, per_file, per_flight) in [
        ("per-seed", rate, per_file, per_flight),
        ("sums", s_rate, s_per_file, 0.0),
    ] {
        if mode == "sums" {
            println!(
                "as sums, at {s_rate:.0} flights/s/core, merge {:.2} ms a file (a file's size does not grow with its flights):",
                per_file * 1e3
            );
        }
        for f in [1e6f64, 1e7, 1e8] {
            let mut line = format!("  {f:.0e} flights:");
            for nodes in [1u64, 10, 100, 1000] {
                let fly = f / (rate * threads as f64 * nodes as f64);
                let merge = per_file * nodes as f64 + per_flight * f;
                let t = fly + merge;
                line.push_str(&format!("  {nodes} nodes {}", human(t)));
                proj.push(serde_json::json!({"mode": mode, "flights": f, "nodes": nodes, "fly_s": fly, "merge_s": merge, "total_s": t}));
            }
            println!("{line}");
        }
    }
    let report = serde_json::json!({
        "levels": levels.iter().map(|l| l.name()).collect::<Vec<_>>(),
        "threads": threads,
        "plant_ns_per_plant_tick": plant,
        "campaign_1000_seeds": camp,
        "big": {"flights": seeds * 3, "inside_s": inside, "wall_s": wall, "peak_rss_kib": rss},
        "big_sums": {"inside_s": s_inside, "wall_s": s_wall, "peak_rss_kib": s_rss},
        "merge": {"shards_1000_s": m1000, "shards_10_s": m10, "bytes_1000": bytes, "per_file_s": per_file, "per_flight_s": per_flight},
        "merge_sums": {"shards_1000_s": s1000, "shards_10_s": s10, "bytes_1000": s_bytes, "per_file_s": s_per_file},
        "projection": proj,
    });
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../target/bench-scale.json");
    std::fs::write(&path, serde_json::to_string_pretty(&report).unwrap())
        .expect("write the report");
    println!("\nwrote {}", path.display());
}

fn human(s: f64) -> String {
    if s < 120.0 {
        format!("{s:.1} s")
    } else if s < 7200.0 {
        format!("{:.1} min", s / 60.0)
    } else {
        format!("{:.1} h", s / 3600.0)
    }
}
