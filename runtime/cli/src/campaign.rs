//! Running flights: one seed, or a Monte-Carlo campaign on all cores.

use crate::args::Usage;
use crate::summary::{summarise_meta, Meta, Summary};
use anyhow::Context;
use crossbeam::channel;
use hoverguard_runtime::lanes::Lanes;
use hoverguard_services::ftc_control::Law;
use hoverguard_services::plant::Plant;
use hoverguard_services::rng::RngKind;
use hoverguard_services::scenario::Scenario;
use hoverguard_services::sim::replay::Replay;
use hoverguard_services::sim::{fly_batch_at, Flight, FlightResult};
use indicatif::{ProgressBar, ProgressStyle};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

pub struct Outcome {
    pub summary: Summary,
    /// Flights of the first seed, per law, with traces when recorded.
    pub first_seed: Vec<FlightResult>,
}

/// Flies every (seed, law) pair, on all cores when there is more than one job.
pub fn run(
    s: &Scenario,
    laws: &[Law],
    seeds: &[u64],
    rng: RngKind,
    record_first: bool,
    progress: bool,
    lanes: Lanes,
) -> Outcome {
    let bar = campaign_bar(s, laws, seeds.len() as u64, progress);
    let o = run_with(s, laws, seeds, rng, record_first, &bar, lanes);
    bar.finish_and_clear();
    o
}

/// A campaign's bar over its seeds × laws flights; hidden for one seed.
fn campaign_bar(s: &Scenario, laws: &[Law], seeds: u64, progress: bool) -> ProgressBar {
    if !progress || seeds <= 1 {
        return ProgressBar::hidden();
    }
    let b = flights_bar(seeds as usize * laws.len());
    b.set_prefix(format!("{} × {seeds} seeds", s.name));
    b
}

/// A bar over `n` flights.
pub fn flights_bar(n: usize) -> ProgressBar {
    let b = ProgressBar::new(n as u64);
    b.set_style(
        ProgressStyle::with_template(
            "{prefix} [{bar:40}] {pos}/{len} flights, {per_sec}, eta {eta}",
        )
        .expect("valid template")
        .progress_chars("=> "),
    );
    b
}

/// As [`run`], counting the flights on `bar`.
pub fn run_with(
    s: &Scenario,
    laws: &[Law],
    seeds: &[u64],
    rng: RngKind,
    record_first: bool,
    bar: &ProgressBar,
    lanes: Lanes,
) -> Outcome {
    let t0 = Instant::now();
    let n = seeds.len() * laws.len();
    let mut flights: Vec<Option<FlightResult>> = vec![None; n];
    let pair = |i: usize| (laws[i % laws.len()], seeds[i / laws.len()]);
    let threads = fly_all(
        s,
        n,
        &pair,
        rng,
        record_first.then_some(laws.len()),
        bar,
        lanes,
        |i, r| {
            for (j, f) in r.into_iter().enumerate() {
                flights[i + j] = Some(f);
            }
        },
    );
    let mut flights = flights.into_iter().map(|f| f.expect("every flight flew"));
    let results: Vec<Vec<FlightResult>> = seeds
        .iter()
        .map(|_| flights.by_ref().take(laws.len()).collect())
        .collect();
    let first_seed = results.first().cloned().unwrap_or_default();
    let mut summary = summarise(s, laws, seeds, rng, results);
    summary.threads = threads;
    summary.lanes = Some(lanes);
    summary.elapsed_s = t0.elapsed().as_secs_f64();
    Outcome {
        summary,
        first_seed,
    }
}

/// One seed's flights, one a law, fed the outside inputs of the launch
/// whose `--out` is `dir` (`runtime sim --inputs`): each datagram its
/// record holds, before the release its process took it at.
pub fn run_fed(
    s: &Scenario,
    laws: &[Law],
    seed: u64,
    rng: RngKind,
    dir: &std::path::Path,
) -> anyhow::Result<Outcome> {
    let t0 = Instant::now();
    let bad = |e: &dyn std::fmt::Display| Usage(format!("--inputs {}: {e}", dir.display()));
    let records = crate::replay::records(dir).map_err(|e| bad(&e))?;
    let graph = hoverguard_services::flight::graph_of(s);
    let inputs = Replay::inputs_of(&records, &graph).map_err(|e| bad(&e))?;
    if inputs.datagrams() == 0 {
        eprintln!(
            "warning: --inputs {}: no outside datagrams recorded",
            dir.display()
        );
    }
    let jobs: Vec<(Law, u64)> = laws.iter().map(|&l| (l, seed)).collect();
    let mut f = Flight::fed(&graph, s, &jobs, rng, true, (inputs, true))
        .context("cannot build the lockstep flight")?;
    f.run(0, f.last_tick());
    let first_seed = f.finish();
    let mut summary = summarise(s, laws, &[seed], rng, vec![first_seed.clone()]);
    summary.threads = 1;
    summary.elapsed_s = t0.elapsed().as_secs_f64();
    Ok(Outcome {
        summary,
        first_seed,
    })
}

/// A campaign over the seeds `seeds` (a range: no list is kept) folded into
/// sums as its flights land (`crate::sums`): its memory is that of the
/// flights in the air, whatever the number of seeds.
pub fn run_sums(
    s: &Scenario,
    laws: &[Law],
    seeds: std::ops::Range<u64>,
    rng: RngKind,
    progress: bool,
    lanes: Lanes,
) -> crate::sums::SumsSummary {
    let t0 = Instant::now();
    let n = (seeds.end - seeds.start) as usize * laws.len();
    let bar = campaign_bar(s, laws, seeds.end - seeds.start, progress);
    let per = laws.len();
    let pair = |i: usize| (laws[i % per], seeds.start + (i / per) as u64);
    let mut sums = crate::sums::CampaignSums::new(laws);
    // a seed's laws may land in two jobs: held here until its row is whole
    let mut open: std::collections::HashMap<usize, Vec<Option<FlightResult>>> =
        std::collections::HashMap::new();
    let threads = fly_all(s, n, &pair, rng, None, &bar, lanes, |i, r| {
        for (j, f) in r.into_iter().enumerate() {
            let (seed, law) = ((i + j) / per, (i + j) % per);
            let row = open.entry(seed).or_insert_with(|| vec![None; per]);
            row[law] = Some(f);
            if row.iter().all(Option::is_some) {
                let row: Vec<FlightResult> = open
                    .remove(&seed)
                    .expect("held")
                    .into_iter()
                    .map(|f| f.expect("whole"))
                    .collect();
                sums.fold_seed(&row);
            }
        }
    });
    bar.finish_and_clear();
    let meta = Meta::of_range(s, laws, seeds.clone(), rng);
    let mut out = sums.summary(
        &meta,
        rng,
        crate::sums::coalesce(vec![[seeds.start, seeds.end]]),
    );
    out.threads = threads;
    out.elapsed_s = t0.elapsed().as_secs_f64();
    out
}

/// Flies the `n` (law, seed) pairs `pair(0..n)` on all cores, one lane
/// group a job, and hands each job's flights to `sink` (with the index of
/// its first pair) as they land, in no fixed order. The first `record`
/// pairs keep their traces. Returns the number of threads.
#[allow(clippy::too_many_arguments)]
fn fly_all(
    s: &Scenario,
    n: usize,
    pair: &(dyn Fn(usize) -> (Law, u64) + Sync),
    rng: RngKind,
    record: Option<usize>,
    bar: &ProgressBar,
    lanes: Lanes,
    mut sink: impl FnMut(usize, Vec<FlightResult>),
) -> usize {
    // a job is one group of the level's lanes: (seed, law) pairs in seed
    // order, so that a seed's laws may fall in two jobs. Each flight is bit
    // for bit what it is alone, so the grouping is free; the group's size
    // is what fits the L1 cache: 24 flights a job (whole seeds) missed it
    // 42 times a flight-tick, 8 flights 8 times (cachegrind, paper-sim).
    let per_job = Plant::group_size(lanes);
    let threads = std::thread::available_parallelism()
        .map_or(1, |n| n.get())
        .min(n.div_ceil(per_job))
        .max(1);
    let next = AtomicUsize::new(0);
    let (tx, rx) = channel::bounded::<(usize, Vec<FlightResult>)>(1024);
    std::thread::scope(|scope| {
        for _ in 0..threads {
            let tx = tx.clone();
            let next = &next;
            scope.spawn(move || loop {
                let i = next.fetch_add(per_job, Ordering::Relaxed);
                if i >= n {
                    break;
                }
                let batch: Vec<(Law, u64)> = (i..(i + per_job).min(n)).map(pair).collect();
                // the first seed's flights keep their traces
                let keep = record.is_some_and(|r| i < r);
                if tx
                    .send((i, fly_batch_at(s, &batch, rng, keep, lanes)))
                    .is_err()
                {
                    return;
                }
            });
        }
        drop(tx);
        for (i, r) in rx.iter() {
            bar.inc(r.len() as u64);
            sink(i, r);
        }
    });
    threads
}

/// The summary of flights `results[seed][law]`.
pub fn summarise(
    s: &Scenario,
    laws: &[Law],
    seeds: &[u64],
    rng: RngKind,
    results: Vec<Vec<FlightResult>>,
) -> Summary {
    summarise_meta(&Meta::of(s, laws, seeds, rng), laws, seeds, rng, results)
}

#[cfg(test)]
mod tests {
    use super::*;
    use hoverguard_services::sim::fly;

    /// A job is one lane group of (seed, law) pairs, so a seed's laws may
    /// fly in two jobs: every per-seed value must still be its own flight's,
    /// at every level, with seeds that fill no group evenly.
    #[test]
    fn per_seed_values_are_each_flights_own_whatever_the_grouping() {
        let s = Scenario::load("bebop-hover").unwrap();
        let laws = Law::ALL;
        let seeds: Vec<u64> = (3..10).collect();
        let alone: Vec<Vec<FlightResult>> = seeds
            .iter()
            .map(|&seed| {
                laws.iter()
                    .map(|&l| fly(&s, l, seed, RngKind::Pcg, false))
                    .collect()
            })
            .collect();
        for lanes in Lanes::ALL.into_iter().filter(|l| l.supported()) {
            let o = run(&s, &laws, &seeds, RngKind::Pcg, true, false, lanes);
            assert_eq!(o.summary.seeds, seeds);
            for (li, (law, c)) in o.summary.controllers.iter().enumerate() {
                assert_eq!(*law, laws[li]);
                for (i, a) in alone.iter().enumerate() {
                    assert_eq!(
                        c.rmse.per_seed[i].to_bits(),
                        a[li].rmse.to_bits(),
                        "{lanes:?} {law:?} seed {}",
                        seeds[i]
                    );
                    // as JSON: a NaN coverage (no faulty tick) is null on both sides
                    let json =
                        |d: &hoverguard_services::sim::Detection| serde_json::to_value(d).unwrap();
                    assert_eq!(json(&c.per_seed_detection[i]), json(&a[li].detection));
                }
            }
            // the first seed's flights keep their traces, in law order
            assert_eq!(o.first_seed.len(), laws.len());
            for (f, &l) in o.first_seed.iter().zip(&laws) {
                assert_eq!((f.law, f.seed), (l, seeds[0]));
                assert!(f.trace.as_ref().is_some_and(|t| !t.is_empty()));
            }
        }
    }
}
