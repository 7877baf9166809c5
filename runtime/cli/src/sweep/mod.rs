//! `runtime sweep`: scenario fields over a grid, every point on the same
//! seeds (common random numbers), so that the differences between points
//! are the fields' and not the noise's.

pub mod figure;
pub mod grid;

use crate::args::{parse_lanes, parse_laws, parse_seeds, refuse_outside, Laws, Usage};
use crate::campaign;
use crate::shard::{self, ShardSpec};
use crate::summary::{Provenance, Summary};
use anyhow::{Context, Result};
use clap::ValueEnum;
use grid::{decimal, Axis, Row, SweepResult};
use hoverguard_runtime::lanes::Lanes;
use hoverguard_services::ftc_control::Law;
use hoverguard_services::rng::RngKind;
use hoverguard_services::scenario::Scenario;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

/// `kind` of a sweep's file: what `runtime merge` tells it by.
pub const KIND: &str = "sweep";

#[derive(clap::Args)]
pub struct SweepArgs {
    /// Built-in scenario name or TOML file.
    #[arg(long, default_value = "paper-sim")]
    scenario: String,
    /// One axis: KEY=A:B:N (N values from A to B, both included) or
    /// KEY=V1,V2,… (a list). KEY is any --set path. Repeatable: the grid is
    /// every combination, the first axis varying slowest.
    #[arg(long = "grid", value_name = "KEY=A:B:N|KEY=V1,V2,...", required = true)]
    grid: Vec<String>,
    /// The seeds every point flies, A..B (B excluded).
    #[arg(long, value_parser = parse_seeds)]
    seeds: std::ops::Range<u64>,
    /// pd, ftc1, ftc2, a list such as pd,ftc1, or all.
    #[arg(long, default_value = "all", value_parser = parse_laws)]
    controller: Laws,
    #[arg(long, value_enum)]
    rng: Option<RngKind>,
    /// The SIMD level, as for `sim`.
    #[arg(long, default_value = "auto", value_parser = parse_lanes)]
    lanes: Lanes,
    /// Override a scenario field at every point (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
    /// Fly shard I of N of the grid's points (the split of `sim --shard`);
    /// `auto` or `auto/N` from a job array. Writes
    /// DIR/sweep-shard-I-of-N.json, not flown again if it is there.
    #[arg(long, value_parser = shard::parse_spec)]
    shard: Option<ShardSpec>,
    /// Output folder: sweep.csv, sweep.json and the figures.
    #[arg(long, default_value = "out/sweep")]
    out: PathBuf,
    /// Print the result as JSON on stdout.
    #[arg(long)]
    json: bool,
}

fn fin(x: f64) -> Option<f64> {
    x.is_finite().then_some(x)
}

/// `KEY=A:B:N` or `KEY=V1,V2,…`.
pub fn parse_axis(spec: &str) -> Result<Axis, Usage> {
    let bad = |why: String| Usage(format!("--grid {spec}: {why}"));
    let (key, v) = spec
        .split_once('=')
        .ok_or_else(|| bad("expected KEY=A:B:N or KEY=V1,V2,...".into()))?;
    let key = key.trim();
    if key.is_empty() {
        return Err(bad("the key is empty".into()));
    }
    let values: Vec<String> = if v.contains(':') {
        let parts: Vec<&str> = v.split(':').map(str::trim).collect();
        let [a, b, n] = parts[..] else {
            return Err(bad("a range is A:B:N, three fields".into()));
        };
        let num = |x: &str| -> Result<f64, Usage> {
            x.parse::<f64>()
                .ok()
                .filter(|f| f.is_finite())
                .ok_or_else(|| bad(format!("`{x}` is not a finite number")))
        };
        let (a, b) = (num(a)?, num(b)?);
        let n: usize = n
            .parse()
            .ok()
            .filter(|&n| n >= 2)
            .ok_or_else(|| bad(format!("N = `{n}` must be a whole number ≥ 2")))?;
        // a + (b − a)·k/(N − 1): both ends exact, no running sum
        (0..n)
            .map(|k| {
                let x = if k == n - 1 {
                    b
                } else {
                    a + (b - a) * k as f64 / (n - 1) as f64
                };
                decimal(x)
            })
            .collect()
    } else {
        v.split(',').map(|x| x.trim().to_string()).collect()
    };
    if values.iter().any(String::is_empty) {
        return Err(bad("an empty value".into()));
    }
    for (i, x) in values.iter().enumerate() {
        if values[..i].contains(x) {
            return Err(bad(format!("`{x}` twice")));
        }
    }
    Ok(Axis {
        key: key.to_string(),
        values,
    })
}

/// The values of point `p`, first axis slowest.
fn point_values(axes: &[Axis], mut p: u64) -> Vec<String> {
    let mut v = vec![String::new(); axes.len()];
    for (i, a) in axes.iter().enumerate().rev() {
        let n = a.values.len() as u64;
        v[i] = a.values[(p % n) as usize].clone();
        p /= n;
    }
    v
}

fn point_scenario(base: &Scenario, axes: &[Axis], values: &[String]) -> Result<Scenario, Usage> {
    let sets: Vec<String> = axes
        .iter()
        .zip(values)
        .map(|(a, v)| format!("{}={v}", a.key))
        .collect();
    base.clone()
        .with_sets(&sets)
        .map_err(|e| Usage(format!("--grid at {}: {e}", sets.join(", "))))
}

pub fn rows_of(point: u64, values: &[String], sm: &Summary) -> Vec<Row> {
    sm.controllers
        .iter()
        .map(|(law, c)| {
            let d = &c.detection;
            Row {
                point,
                values: values.to_vec(),
                law: law.name().to_string(),
                seeds: sm.seeds.len(),
                rmse_mean: fin(c.rmse.mean),
                rmse_std: fin(c.rmse.std),
                rmse_ci95: [fin(c.rmse.ci95[0]), fin(c.rmse.ci95[1])],
                beats_pd: c.beats_pd.and_then(fin),
                improvement_over_pd: c.improvement_over_pd.and_then(fin),
                detection_rate: fin(d.detection_rate),
                detection_latency_mean_s: fin(d.latency_s.mean),
                detection_latency_p50_s: fin(d.latency_s.p50),
                detection_latency_p95_s: fin(d.latency_s.p95),
                false_alarms_per_flight: fin(d.false_alarm_episodes_per_flight),
                startup_false_alarms_per_flight: fin(d.false_alarm_episodes_startup_per_flight),
            }
        })
        .collect()
}

pub fn run(a: &SweepArgs) -> Result<()> {
    let t0 = std::time::Instant::now();
    let base = Scenario::load(&a.scenario)?.with_sets(&a.sets)?;
    refuse_outside(&base, &a.scenario, "runtime sweep")?;
    let axes: Vec<Axis> = a
        .grid
        .iter()
        .map(|g| parse_axis(g))
        .collect::<Result<_, _>>()?;
    for (i, x) in axes.iter().enumerate() {
        if axes[..i].iter().any(|y| y.key == x.key) {
            return Err(Usage(format!("--grid {}: the key is on two axes", x.key)).into());
        }
    }
    let total = axes
        .iter()
        .try_fold(1u64, |n, x| n.checked_mul(x.values.len() as u64))
        .ok_or_else(|| Usage("--grid: too many points".into()))?;
    let laws = a.controller.list();
    let rng = a.rng.unwrap_or(base.rng);
    let seeds: Vec<u64> = a.seeds.clone().collect();
    // every point is checked before any flies: a bad value costs no flights
    let mut scenarios = Vec::new();
    let info = a
        .shard
        .as_ref()
        .map(|s| shard::resolve(s, &|k| std::env::var(k).ok()))
        .transpose()?;
    let mine = match &info {
        Some(s) => shard::split(0..total, s.index, s.count),
        None => 0..total,
    };
    for p in 0..total {
        let v = point_values(&axes, p);
        let sv = point_scenario(&base, &axes, &v)?;
        if mine.contains(&p) {
            scenarios.push((p, v, sv));
        }
    }
    let provenance = Provenance::of(&base, &laws, a.seeds.clone(), rng);
    let file = match &info {
        Some(s) => a
            .out
            .join(format!("sweep-shard-{}-of-{}.json", s.index, s.count)),
        None => a.out.join("sweep.json"),
    };
    if info.is_some() && file.exists() {
        let old = read(&file)?;
        if old.provenance == provenance
            && old.axes == axes
            && old.points == mine.clone().collect::<Vec<_>>()
        {
            eprintln!(
                "{} is there from an earlier run; not flown again",
                file.display()
            );
            if a.json {
                print!("{}", std::fs::read_to_string(&file)?);
            }
            return Ok(());
        }
        return Err(Usage(format!(
            "{}: a shard of another sweep; remove it or choose another --out",
            file.display()
        ))
        .into());
    }
    let bar = campaign::flights_bar(scenarios.len() * seeds.len() * laws.len());
    if a.json {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    let mut rows = Vec::new();
    let mut threads = 1;
    for (k, (p, v, sv)) in scenarios.iter().enumerate() {
        bar.set_prefix(format!("point {}/{}", k + 1, scenarios.len()));
        let o = campaign::run_with(sv, &laws, &seeds, rng, false, &bar, a.lanes);
        threads = threads.max(o.summary.threads);
        rows.extend(rows_of(*p, v, &o.summary));
    }
    bar.finish_and_clear();
    let r = SweepResult {
        kind: KIND.into(),
        scenario: base.name.clone(),
        axes,
        points_total: total,
        points: mine.collect(),
        provenance,
        shard: info.clone(),
        rows,
        threads,
        elapsed_s: t0.elapsed().as_secs_f64(),
    };
    if info.is_some() {
        std::fs::create_dir_all(&a.out)
            .with_context(|| format!("cannot create --out {}", a.out.display()))?;
        crate::report::write_json(&file, &r)?;
        if a.json {
            println!("{}", serde_json::to_string_pretty(&r)?);
        } else {
            eprintln!("wrote {} ({} points)", file.display(), r.points.len());
        }
        return Ok(());
    }
    report(&r, Some(&a.out), a.json)
}

/// `sim --sweep`'s campaigns, one per value of `key`, as a one-axis sweep
/// (for its figures).
pub fn of_campaigns(key: &str, points: &[(String, Summary)]) -> Option<SweepResult> {
    let first = &points.first()?.1;
    Some(SweepResult {
        kind: KIND.into(),
        scenario: first.scenario.clone(),
        axes: vec![Axis {
            key: key.to_string(),
            values: points.iter().map(|p| p.0.clone()).collect(),
        }],
        points_total: points.len() as u64,
        points: (0..points.len() as u64).collect(),
        provenance: first.provenance.clone(),
        shard: None,
        rows: points
            .iter()
            .enumerate()
            .flat_map(|(i, (v, sm))| rows_of(i as u64, std::slice::from_ref(v), sm))
            .collect(),
        threads: first.threads,
        elapsed_s: points.iter().map(|p| p.1.elapsed_s).sum(),
    })
}

/// The table on stdout (or the JSON), and with `out` the files and figures.
pub fn report(r: &SweepResult, out: Option<&Path>, json: bool) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string_pretty(r)?);
    } else {
        print!("{}", table(r));
    }
    if let Some(dir) = out {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("cannot create --out {}", dir.display()))?;
        crate::report::write_json(&dir.join("sweep.json"), r)?;
        let csv = dir.join("sweep.csv");
        hoverguard_runtime::files::write_atomic(&csv, self::csv(r).as_bytes())
            .with_context(|| format!("cannot write {}", csv.display()))?;
        figure::write_grid_figures(dir, r)?;
        if !json {
            eprintln!("wrote {}", dir.display());
        }
    }
    Ok(())
}

fn cell(x: Option<f64>, digits: usize) -> String {
    x.map_or("—".into(), |v| format!("{v:.digits$}"))
}

pub fn table(r: &SweepResult) -> String {
    let mut o = String::new();
    let n = r.rows.first().map_or(0, |x| x.seeds);
    let _ = writeln!(
        o,
        "{} · {} points × {} seeds ({}..{}) × {} · {:.2} s on {} threads",
        r.scenario,
        r.points_total,
        n,
        r.provenance.campaign_seeds[0],
        r.provenance.campaign_seeds[1],
        r.provenance.laws.join(","),
        r.elapsed_s,
        r.threads
    );
    for a in &r.axes {
        let _ = write!(o, "{:>14}", tail(&a.key, 14));
    }
    let _ = writeln!(
        o,
        "{:>6}{:>10}{:>22}{:>10}{:>10}{:>12}{:>9}",
        "law", "RMSE", "95 % CI", "beats PD", "detected", "latency p50", "FA/flt"
    );
    let pct = |x: Option<f64>| x.map_or("—".into(), |b| format!("{:.1} %", 100.0 * b));
    for x in &r.rows {
        let point: String = x.values.iter().map(|v| format!("{v:>14}")).collect();
        let _ = writeln!(
            o,
            "{point}{:>6}{:>10}{:>22}{:>10}{:>10}{:>12}{:>9}",
            x.law,
            cell(x.rmse_mean, 5),
            format!("[{}, {}]", cell(x.rmse_ci95[0], 5), cell(x.rmse_ci95[1], 5)),
            pct(x.beats_pd),
            pct(x.detection_rate),
            x.detection_latency_p50_s
                .map_or("—".into(), |v| format!("{v:.3} s")),
            cell(x.false_alarms_per_flight, 3),
        );
    }
    o
}

fn tail(s: &str, n: usize) -> String {
    let c: Vec<char> = s.chars().collect();
    c[c.len().saturating_sub(n)..].iter().collect()
}

pub fn csv(r: &SweepResult) -> String {
    let mut o = String::new();
    for a in &r.axes {
        let _ = write!(o, "{},", a.key);
    }
    o.push_str(
        "law,seeds,rmse_mean,rmse_std,rmse_ci95_lo,rmse_ci95_hi,beats_pd,improvement_over_pd,\
         detection_rate,detection_latency_mean_s,detection_latency_p50_s,detection_latency_p95_s,\
         false_alarms_per_flight,startup_false_alarms_per_flight\n",
    );
    let f = |x: Option<f64>| x.map_or(String::new(), |v| format!("{v}"));
    for x in &r.rows {
        let point: String = x.values.iter().map(|v| format!("{v},")).collect();
        let _ = writeln!(
            o,
            "{point}{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            x.law,
            x.seeds,
            f(x.rmse_mean),
            f(x.rmse_std),
            f(x.rmse_ci95[0]),
            f(x.rmse_ci95[1]),
            f(x.beats_pd),
            f(x.improvement_over_pd),
            f(x.detection_rate),
            f(x.detection_latency_mean_s),
            f(x.detection_latency_p50_s),
            f(x.detection_latency_p95_s),
            f(x.false_alarms_per_flight),
            f(x.startup_false_alarms_per_flight)
        );
    }
    o
}

fn read(path: &Path) -> Result<SweepResult> {
    let what = "a sweep's JSON (`runtime sweep`)";
    let r: SweepResult = shard::read_result(path, what)?;
    shard::check_kind(path, what, &r.kind, KIND)?;
    Ok(r)
}

/// The sweep that `paths` are shards of: exactly the unsharded sweep's
/// rows, in its order.
pub fn merge(paths: &[PathBuf]) -> Result<SweepResult> {
    let t0 = std::time::Instant::now();
    let files: Vec<SweepResult> = paths.iter().map(|p| read(p)).collect::<Result<_>>()?;
    let first = &files[0];
    for (k, f) in files.iter().enumerate().skip(1) {
        if f.axes != first.axes || f.points_total != first.points_total {
            return Err(Usage(format!(
                "merge: {} sweeps another grid than {}",
                paths[k].display(),
                paths[0].display()
            ))
            .into());
        }
    }
    let provs: Vec<&Provenance> = files.iter().map(|f| &f.provenance).collect();
    let items: Vec<&[u64]> = files.iter().map(|f| f.points.as_slice()).collect();
    shard::partition(
        paths,
        &provs,
        &items,
        0..first.points_total,
        "sweep's grid points",
    )?;
    let law_index = |name: &str| {
        Law::from_str(name, false).map_or(usize::MAX, |l| {
            first
                .provenance
                .laws
                .iter()
                .position(|n| n == l.name())
                .unwrap_or(usize::MAX)
        })
    };
    let mut rows: Vec<Row> = files.iter().flat_map(|f| f.rows.iter().cloned()).collect();
    rows.sort_by_key(|r| (r.point, law_index(&r.law)));
    Ok(SweepResult {
        kind: KIND.into(),
        scenario: first.scenario.clone(),
        axes: first.axes.clone(),
        points_total: first.points_total,
        points: (0..first.points_total).collect(),
        provenance: first.provenance.clone(),
        shard: None,
        rows,
        threads: files.iter().map(|f| f.threads).max().unwrap_or(1),
        elapsed_s: t0.elapsed().as_secs_f64(),
    })
}

/// `sim --seeds … --sweep KEY=V1,V2,…`: one campaign per value, side by side.
pub fn of_values(
    s: &Scenario,
    spec: &str,
    seeds: &[u64],
    (laws, rng, lanes): (&[Law], RngKind, Lanes),
    out: Option<&std::path::Path>,
    json: bool,
) -> Result<()> {
    let (key, values) = spec
        .split_once('=')
        .ok_or_else(|| Usage(format!("--sweep {spec}: expected KEY=V1,V2,...")))?;
    let values: Vec<&str> = values
        .split(',')
        .map(str::trim)
        .filter(|v| !v.is_empty())
        .collect();
    if values.len() < 2 {
        return Err(Usage(format!("--sweep {spec}: give at least two values")).into());
    }
    let mut points = Vec::new();
    for v in &values {
        let sv = s
            .clone()
            .with_sets(&[format!("{key}={v}")])
            .map_err(|e| Usage(format!("--sweep {key}={v}: {e}")))?;
        if !json {
            eprintln!("sweep: {key} = {v}");
        }
        let o = campaign::run(&sv, laws, seeds, rng, false, !json, lanes);
        points.push((v.to_string(), o.summary));
    }
    let table = crate::report::sweep_table(key, &points);
    if json {
        let j: Vec<serde_json::Value> = points
            .iter()
            .map(|(v, sm)| serde_json::json!({"value": v, "summary": sm}))
            .collect();
        println!(
            "{}",
            serde_json::to_string_pretty(&serde_json::json!({"key": key, "points": j}))?
        );
    } else {
        print!("{table}");
    }
    if let Some(dir) = out {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("cannot create --out {}", dir.display()))?;
        let j: Vec<serde_json::Value> = points
            .iter()
            .map(|(v, sm)| serde_json::json!({"value": v, "summary": sm}))
            .collect();
        crate::report::write_json(
            &dir.join("sweep.json"),
            &serde_json::json!({"key": key, "points": j}),
        )?;
        hoverguard_runtime::files::write_atomic(&dir.join("sweep.md"), table.as_bytes())
            .with_context(|| format!("cannot write {}", dir.join("sweep.md").display()))?;
        if let Some(r) = of_campaigns(key, &points) {
            figure::write_grid_figures(dir, &r)?;
        }
        if !json {
            eprintln!("wrote {}", dir.display());
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_include_both_ends_and_lists_keep_their_text() {
        let a = parse_axis("outer.kp1=0.2:1.2:11").unwrap();
        assert_eq!(a.values.len(), 11);
        assert_eq!(a.values[0], "0.2");
        assert_eq!(a.values[10], "1.2");
        assert_eq!(a.values[5], "0.7");
        let j = parse_axis("detector.j_th=0.05:0.5:10").unwrap();
        assert_eq!(j.values[2], "0.15");
        assert_eq!(j.values[7], "0.4");
        assert_eq!(parse_axis("k=-1:1:3").unwrap().values, ["-1", "0", "1"]);
        assert_eq!(
            parse_axis("k=1000:3000:3").unwrap().values,
            ["1000", "2000", "3000"]
        );
        let l = parse_axis("slam.source=emulated,tracked").unwrap();
        assert_eq!(l.values, ["emulated", "tracked"]);
        for bad in [
            "x",
            "=1,2",
            "k=1:2",
            "k=1:2:1",
            "k=a:2:3",
            "k=1,,2",
            "k=1,1",
            "k=1:inf:3",
        ] {
            assert!(parse_axis(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn points_run_the_first_axis_slowest() {
        let axes = [
            Axis {
                key: "a".into(),
                values: vec!["1".into(), "2".into()],
            },
            Axis {
                key: "b".into(),
                values: vec!["x".into(), "y".into(), "z".into()],
            },
        ];
        assert_eq!(point_values(&axes, 0), ["1", "x"]);
        assert_eq!(point_values(&axes, 2), ["1", "z"]);
        assert_eq!(point_values(&axes, 3), ["2", "x"]);
        assert_eq!(point_values(&axes, 5), ["2", "z"]);
    }
}
