//! Running flights: one seed, or a Monte-Carlo campaign on all cores.

use crate::stats::{mean, quantile, rmse_stats, RmseStats};
use crossbeam::channel;
use hoverguard_services::faults::RngKind;
use hoverguard_services::ftc_control::Law;
use hoverguard_services::scenario::{PaperRmse, Scenario};
use hoverguard_services::sim::{fly_batch, FlightResult};
use indicatif::{ProgressBar, ProgressStyle};
use serde::Serialize;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

#[derive(Clone, Debug, Serialize)]
pub struct LatencyStats {
    pub mean: f64,
    pub p50: f64,
    pub p95: f64,
    pub max: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct DetectionSummary {
    /// Fault bursts over all seeds, and how many raised an alarm.
    pub bursts: usize,
    pub detected: usize,
    pub detection_rate: f64,
    /// Onset-to-alarm latency of detected bursts [s].
    pub latency_s: LatencyStats,
    /// Mean share of faulty ticks with the alarm on.
    pub coverage_mean: f64,
    pub false_alarm_episodes_total: usize,
    pub false_alarm_episodes_per_flight: f64,
    /// False alarms of the start-up transient (before `metric.startup_s`), apart.
    pub false_alarm_episodes_startup_per_flight: f64,
    pub alarm_episodes_per_flight: f64,
    /// Non-finite sensor samples rejected by their consumers, over all
    /// seeds: range readings (ticks), shared samples (ticks in force).
    pub rejected_readings_total: u64,
    pub rejected_shared_ticks_total: u64,
}

#[derive(Clone, Debug, Serialize)]
pub struct ControllerSummary {
    pub rmse: RmseStats,
    pub detection: DetectionSummary,
    /// PD/FTC − 1 on mean RMSE (the paper's convention); absent for PD.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub improvement_over_pd: Option<f64>,
    /// Share of seeds in which this law's RMSE is below PD's.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub beats_pd: Option<f64>,
}

#[derive(Clone, Debug, Serialize)]
pub struct Summary {
    pub scenario: String,
    pub rng: RngKind,
    pub seeds: Vec<u64>,
    pub rmse_window_s: [f64; 2],
    /// In the order pd, ftc1, ftc2 (a JSON object keyed by law).
    #[serde(serialize_with = "ordered_map")]
    pub controllers: Vec<(Law, ControllerSummary)>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub paper: Option<PaperRmse>,
    pub flights: usize,
    pub threads: usize,
    pub elapsed_s: f64,
}

pub struct Outcome {
    pub summary: Summary,
    /// Flights of the first seed, per law, with traces when recorded.
    pub first_seed: Vec<FlightResult>,
}

/// Seeds flown together in one lockstep run by a worker.
const SEEDS_PER_JOB: usize = 2;

/// Flies every (seed, law) pair, on all cores when there is more than one job.
pub fn run(
    s: &Scenario,
    laws: &[Law],
    seeds: &[u64],
    rng: RngKind,
    record_first: bool,
    progress: bool,
) -> Outcome {
    let t0 = Instant::now();
    // one job per seed: its laws fly side by side (see sim::fly_laws)
    let threads = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(seeds.len().div_ceil(SEEDS_PER_JOB))
        .max(1);
    let flights = seeds.len() * laws.len();
    let bar = if progress && seeds.len() > 1 {
        let b = ProgressBar::new(flights as u64);
        b.set_style(
            ProgressStyle::with_template(
                "{prefix} [{bar:40}] {pos}/{len} flights, {per_sec}, eta {eta}",
            )
            .expect("valid template")
            .progress_chars("=> "),
        );
        b.set_prefix(format!("{} × {} seeds", s.name, seeds.len()));
        b
    } else {
        ProgressBar::hidden()
    };
    let mut results: Vec<Option<Vec<FlightResult>>> = vec![None; seeds.len()];
    let next = AtomicUsize::new(0);
    let (tx, rx) = channel::bounded::<(usize, Vec<FlightResult>)>(1024);
    std::thread::scope(|scope| {
        for _ in 0..threads {
            let tx = tx.clone();
            let next = &next;
            scope.spawn(move || loop {
                // SEEDS_PER_JOB seeds × all laws fly side by side in one job
                let i = next.fetch_add(SEEDS_PER_JOB, Ordering::Relaxed);
                if i >= seeds.len() {
                    break;
                }
                let chunk = &seeds[i..(i + SEEDS_PER_JOB).min(seeds.len())];
                let batch: Vec<(Law, u64)> = chunk
                    .iter()
                    .flat_map(|&seed| laws.iter().map(move |&l| (l, seed)))
                    .collect();
                let mut r = fly_batch(s, &batch, rng, record_first && i == 0).into_iter();
                for (j, _) in chunk.iter().enumerate() {
                    let row: Vec<FlightResult> = r.by_ref().take(laws.len()).collect();
                    if tx.send((i + j, row)).is_err() {
                        return;
                    }
                }
            });
        }
        drop(tx);
        for (i, r) in rx.iter() {
            results[i] = Some(r);
            bar.inc(laws.len() as u64);
        }
    });
    bar.finish_and_clear();
    let results: Vec<Vec<FlightResult>> = results
        .into_iter()
        .map(|r| r.expect("every seed flew"))
        .collect();
    let first_seed = results.first().cloned().unwrap_or_default();
    let mut summary = summarise(s, laws, seeds, rng, results);
    summary.threads = threads;
    summary.elapsed_s = t0.elapsed().as_secs_f64();
    Outcome {
        summary,
        first_seed,
    }
}

/// The summary of flights `results[seed][law]`.
pub fn summarise(
    s: &Scenario,
    laws: &[Law],
    seeds: &[u64],
    rng: RngKind,
    results: Vec<Vec<FlightResult>>,
) -> Summary {
    let pd_index = laws.iter().position(|l| *l == Law::Pd);
    let mut controllers = Vec::new();
    for (l, law) in laws.iter().enumerate() {
        let per_seed: Vec<f64> = results.iter().map(|row| row[l].rmse).collect();
        let rmse = rmse_stats(per_seed);
        let (improvement_over_pd, beats_pd) = match pd_index {
            Some(p) if p != l => {
                let pd: Vec<f64> = results.iter().map(|row| row[p].rmse).collect();
                let wins = results
                    .iter()
                    .filter(|row| row[l].rmse < row[p].rmse)
                    .count();
                (
                    Some(mean(&pd) / rmse.mean - 1.0),
                    Some(wins as f64 / seeds.len() as f64),
                )
            }
            _ => (None, None),
        };
        let detection = summarise_detection(results.iter().map(|row| &row[l]));
        controllers.push((
            *law,
            ControllerSummary {
                rmse,
                detection,
                improvement_over_pd,
                beats_pd,
            },
        ));
    }
    Summary {
        scenario: s.name.clone(),
        rng,
        seeds: seeds.to_vec(),
        rmse_window_s: [s.metric.rmse_from_s, s.metric.rmse_to_s],
        controllers,
        paper: s.paper_rmse.clone(),
        flights: seeds.len() * laws.len(),
        threads: 1,
        elapsed_s: 0.0,
    }
}

fn summarise_detection<'a>(flights: impl Iterator<Item = &'a FlightResult>) -> DetectionSummary {
    let (mut bursts, mut lat, mut cov, mut fa, mut eps, mut n) =
        (0, Vec::new(), Vec::new(), 0, 0, 0usize);
    let (mut rej_r, mut rej_s, mut fa0) = (0, 0, 0);
    for f in flights {
        n += 1;
        rej_r += f.detection.rejected_readings;
        fa0 += f.detection.false_alarm_episodes_startup;
        rej_s += f.detection.rejected_shared_ticks;
        bursts += f.detection.bursts;
        lat.extend(f.detection.latency_s.iter().flatten().copied());
        if f.detection.coverage.is_finite() {
            cov.push(f.detection.coverage);
        }
        fa += f.detection.false_alarm_episodes;
        eps += f.detection.alarm_episodes;
    }
    lat.sort_by(f64::total_cmp);
    DetectionSummary {
        bursts,
        detected: lat.len(),
        detection_rate: if bursts > 0 {
            lat.len() as f64 / bursts as f64
        } else {
            f64::NAN
        },
        latency_s: LatencyStats {
            mean: mean(&lat),
            p50: quantile(&lat, 0.5),
            p95: quantile(&lat, 0.95),
            max: lat.last().copied().unwrap_or(f64::NAN),
        },
        coverage_mean: mean(&cov),
        false_alarm_episodes_total: fa,
        false_alarm_episodes_per_flight: fa as f64 / n.max(1) as f64,
        false_alarm_episodes_startup_per_flight: fa0 as f64 / n.max(1) as f64,
        alarm_episodes_per_flight: eps as f64 / n.max(1) as f64,
        rejected_readings_total: rej_r,
        rejected_shared_ticks_total: rej_s,
    }
}

fn ordered_map<S: serde::Serializer>(
    v: &[(Law, ControllerSummary)],
    ser: S,
) -> Result<S::Ok, S::Error> {
    use serde::ser::SerializeMap;
    let mut m = ser.serialize_map(Some(v.len()))?;
    for (k, c) in v {
        m.serialize_entry(k.name(), c)?;
    }
    m.end()
}
