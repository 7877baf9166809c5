//! `runtime`: the one place where the hoverguard runtime and services meet.

mod args;
mod bench;
mod campaign;
mod depth;
mod doctor;
mod dump;
mod exact;
mod flight_mcap;
mod harness;
mod launch;
mod plots;
mod replay;
mod report;
mod schemas;
mod shard;
mod stats;
mod summary;
mod sums;
mod sweep;
mod top;
mod trajectory;

use anyhow::{Context, Result};
use args::{parse_lanes, parse_laws, parse_seeds, refuse_outside, Laws, Usage};
use clap::{Parser, Subcommand};
use hoverguard_runtime::lanes::Lanes;
use hoverguard_services::check::ScenarioError;
use hoverguard_services::ftc_control::Law;
use hoverguard_services::rng::RngKind;
use hoverguard_services::scenario::{builtin_text, Scenario, BUILTIN_NAMES};
use std::path::PathBuf;
use std::process::ExitCode;

#[derive(Parser)]
#[command(
    name = "runtime",
    version,
    about = "hoverguard: fault-tolerant altitude control runtime"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Fly a scenario in the deterministic lockstep simulation.
    Sim(SimArgs),
    /// Fly a scenario as five OS processes over iceoryx2, on periodic real-time threads.
    Launch(LaunchArgs),
    /// Merge the shards of a campaign (`sim --seeds … --shard`) or of a sweep
    /// into exactly the unsharded run's result. Refuses (exit 2) a missing,
    /// overlapping or mismatched shard, naming the seeds or the files.
    Merge {
        /// The shards' JSON files (`--json` output, or the files `--out` wrote).
        #[arg(required = true)]
        files: Vec<PathBuf>,
        /// Write the merged summary.json (or sweep.json, .csv and figures) here.
        #[arg(long)]
        out: Option<PathBuf>,
        /// Print the merged result as JSON on stdout.
        #[arg(long)]
        json: bool,
    },
    /// Sweep scenario fields over a grid: every point flies the same seeds
    /// (common random numbers). Writes sweep.csv, sweep.json and a figure
    /// (lines for one axis, heat maps for two).
    Sweep(sweep::SweepArgs),
    /// Check what real time needs on this machine, with a fix per line; exit 0
    /// when `runtime launch --rt` would get every setting, 1 otherwise.
    Doctor {
        /// The scenario whose priorities and CPU to check.
        #[arg(long, default_value = "bebop-hover")]
        scenario: String,
        /// Override a scenario field (repeatable), as `launch --set` does.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        sets: Vec<String>,
        /// Print the checks as JSON on stdout.
        #[arg(long)]
        json: bool,
    },
    /// Run a fault-injection campaign: each case flies with its faults and
    /// is checked against its expectations, and so is its twin with the
    /// case's mitigation off, which must break at least one. Exit 0 when
    /// every case passes, 1 when one fails, 2 on a bad campaign file.
    Inject {
        /// The campaign file (see tests/campaigns/).
        #[arg(long)]
        campaign: PathBuf,
        /// Output folder: report.json, report.md, a folder per flight.
        #[arg(long, default_value = "out/inject")]
        out: PathBuf,
        /// Flights at a time. Launched flights pin real-time threads to the
        /// control CPU, so more than one at a time changes their timing; a
        /// case with a CPU fault (and its twin) flies alone, after the others.
        #[arg(long, default_value_t = 1)]
        jobs: usize,
        /// Print the report as JSON on stdout.
        #[arg(long)]
        json: bool,
        /// Fly the launched cases N times faster than real time (see
        /// `launch --time-scale`); refused for a case whose result depends
        /// on real time.
        #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=64))]
        time_scale: u64,
    },
    /// Fly one long chaos flight: faults of every kind and level drawn from
    /// the seed (a new one every 0.4–1.6 s at rate 1). A failing flight is
    /// shrunk to a small case that `runtime inject` replays. Exit 0 when it
    /// passes, 1 when it fails.
    Chaos {
        #[arg(long)]
        seed: u64,
        /// Flight length [s].
        #[arg(long, default_value_t = 120.0)]
        duration: f64,
        /// Mean faults per second.
        #[arg(long, default_value_t = 1.0)]
        rate: f64,
        #[arg(long, default_value = "out/chaos")]
        out: PathBuf,
        #[arg(long)]
        json: bool,
        /// Test only: switch off the checks that reject bad data.
        #[arg(long, hide = true)]
        break_mitigation: bool,
    },
    /// Latency benchmarks, side by side in one run: the transport against raw
    /// iceoryx2, a Unix socket, UDP and crossbeam; a lone periodic thread
    /// against cyclictest; the five services' loops in a real flight, traced,
    /// with each tail's cause; the control loop end to end; what each step
    /// costs. Writes bench.json, bench.md, .hgrm files and a figure.
    Bench(bench::BenchArgs),
    /// The sending process of one transport benchmark row.
    #[command(hide = true)]
    BenchPeer(bench::transport::PeerArgs),
    /// Write one synthetic depth image (eq. 12) for a camera --height metres
    /// above a flat ground: PFM in metres (NaN: no ground), or a 16-bit PNG
    /// at 5000 = 1 m (0: no ground), as TUM and ORB-SLAM read it.
    Depth(depth::DepthArgs),
    /// The absolute trajectory error (ATE) and relative pose error (RPE) of
    /// an estimated TUM trajectory against a reference, as evo computes
    /// them on the translation part.
    Trajectory(trajectory::TrajectoryArgs),
    /// Write the samples' C header and Python module (`hoverguard_schemas.h`,
    /// `hoverguard_schemas.py`), for nodes in other languages.
    Schemas {
        /// Folder to write them into.
        #[arg(long, default_value = ".")]
        out: PathBuf,
    },
    /// Fly one lockstep flight and write it as a TUM RGB-D folder (rgb/,
    /// depth/ at 5000 = 1 m, rgb.txt, depth.txt, associations.txt,
    /// groundtruth.txt, ORB-SLAM2 settings), the depth eq. 12 at the height
    /// --depth-height names.
    DumpRgbd(dump::DumpArgs),
    #[command(flatten)]
    Flights(launch::flights::FlightCmd),
    /// Fly a launched flight again in lockstep from its record, and compare
    /// every sample its services published with the lockstep run's: exit 0
    /// when identical, 1 at the first divergence (tick, stream, field, both
    /// values), 2 when the folder cannot be replayed (a missing or cut
    /// record, another version), naming why.
    Replay(replay::ReplayArgs),
    /// A live view of a running flight: each loop's period, lateness p50
    /// and p99, exec p99, misses and restarts; each stream's age; the mode,
    /// the law and the alarms; the last events; z against z_ref. q quits.
    Top(top::TopArgs),
    /// List or print built-in scenarios.
    Scenario {
        #[command(subcommand)]
        cmd: ScenarioCmd,
    },
}

#[derive(Subcommand)]
enum ScenarioCmd {
    /// Names of the built-in scenarios.
    List,
    /// Print a built-in scenario (or a file, resolved) as TOML.
    Show { name: String },
    /// Print the flight graph as the scenario resolves it: each node's
    /// service, period, phase, FIFO priority, CPU and streams.
    Graph {
        name: String,
        /// Overrides, as for `sim` and `launch`.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        sets: Vec<String>,
    },
}

#[derive(clap::Args)]
struct SimArgs {
    /// Built-in scenario name or TOML file.
    #[arg(long, default_value = "paper-sim")]
    scenario: String,
    /// pd, ftc1, ftc2 or all.
    #[arg(long, default_value = "all", value_parser = parse_laws)]
    controller: Laws,
    /// One seed (default: the scenario's).
    #[arg(long, conflicts_with = "seeds")]
    seed: Option<u64>,
    /// A Monte-Carlo campaign over seeds A..B (B excluded).
    #[arg(long, value_parser = parse_seeds)]
    seeds: Option<std::ops::Range<u64>>,
    /// Random generator of the faults (default: the scenario's).
    #[arg(long, value_enum)]
    rng: Option<RngKind>,
    /// Override a scenario field, e.g. --set outer.kp1=0.8 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
    /// Flight length in seconds (default: the scenario's).
    #[arg(long)]
    duration: Option<f64>,
    /// Repeat the campaign for each value of one field, e.g.
    /// --sweep faults.3.probability=0,0.1,0.3,0.5 (needs --seeds).
    #[arg(long, value_name = "KEY=V1,V2,...", requires = "seeds")]
    sweep: Option<String>,
    /// Fly shard I of N of --seeds A..B (0 ≤ I < N): seeds A + ⌊I·L/N⌋ ..
    /// A + ⌊(I+1)·L/N⌋ of the L seeds. `auto` takes I and N from a job
    /// array (Slurm); `auto/N` gives N where the environment has none
    /// (a Kubernetes indexed Job, AWS Batch). With --out, the shard is
    /// written to DIR/shard-I-of-N.json, and not flown again if it is there.
    #[arg(long, value_parser = shard::parse_spec, requires = "seeds", conflicts_with = "sweep")]
    shard: Option<shard::ShardSpec>,
    /// Keep the campaign as sums, no per-seed values: exact sums of RMSE
    /// and its square, counts, and the detection latencies by value. Memory
    /// and file size do not grow with the seeds, and `runtime merge` of any
    /// sharding gives the unsharded run's JSON bit for bit (10⁶–10⁸ flights).
    #[arg(long, requires = "seeds", conflicts_with = "sweep")]
    sums_only: bool,
    /// The SIMD level a campaign's batches fly at: auto (the widest this
    /// CPU has), scalar, sse2, avx2 or avx512. Every level flies the same
    /// flights, bit for bit.
    #[arg(long, default_value = "auto", value_parser = parse_lanes)]
    lanes: Lanes,
    /// Fly one seed with the outside inputs a launch recorded (DIR is its
    /// `--out`): each datagram of an `external` source before the release
    /// its process took it at.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["seeds", "sweep", "shard", "sums_only"])]
    inputs: Option<PathBuf>,
    /// Write trace.csv, flight.mcap, summary.json and figures here.
    #[arg(long)]
    out: Option<PathBuf>,
    /// With --out: write no flight.mcap.
    #[arg(long, requires = "out")]
    no_mcap: bool,
    /// Print the summary as JSON on stdout.
    #[arg(long)]
    json: bool,
}

#[derive(clap::Args)]
struct LaunchArgs {
    /// Built-in scenario name or TOML file.
    #[arg(long, default_value = "bebop-hover")]
    scenario: String,
    /// Outer law (default: the scenario's).
    #[arg(long, value_enum)]
    controller: Option<Law>,
    /// Seed (default: the scenario's).
    #[arg(long)]
    seed: Option<u64>,
    #[arg(long, value_enum)]
    rng: Option<RngKind>,
    /// Flight length in seconds (default: the scenario's).
    #[arg(long)]
    duration: Option<f64>,
    /// Override a scenario field (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    sets: Vec<String>,
    /// Output folder: trace.csv, summary.json, figures, timing/*.hgrm, logs/.
    #[arg(long, default_value = "out/launch")]
    out: PathBuf,
    /// Require every real-time setting; fail if the system refuses one.
    #[arg(long, conflicts_with = "no_rt")]
    rt: bool,
    /// Run without real-time settings.
    #[arg(long)]
    no_rt: bool,
    /// Print the summary as JSON on stdout.
    #[arg(long)]
    json: bool,
    /// Fly the schedule N times faster than real time (1 to 64), for a
    /// flight whose result is data: only under `timing.on_timeout = "wait"`,
    /// where every consumer waits for its inputs, so the trace is the same
    /// at any scale; the timing is then not the vehicle's.
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..=64))]
    time_scale: u64,
    /// Return once the flight is up; its keeper flies it on (`runtime ps`).
    #[arg(long)]
    detach: bool,
    /// Trace the flight with the kernel's tracepoints (root, tracefs) and
    /// give each deadline miss its cause by the bench's rule, in
    /// summary.json's `misses`. Without it, a miss is the host's only when
    /// its CPU's steal time rose.
    #[arg(long)]
    trace: bool,
    /// Write no flight.mcap (trace.csv and events.jsonl are written still).
    #[arg(long)]
    no_mcap: bool,
}

fn launch_cmd(a: LaunchArgs) -> Result<ExitCode> {
    let s = load_scenario(&a.scenario, &a.sets, a.duration)?;
    launch::check_out_dir(&a.out)?;
    let law = a.controller.unwrap_or(s.controller);
    let rng = a.rng.unwrap_or(s.rng);
    let rt = if a.rt {
        hoverguard_services::process::host::RtMode::Require
    } else if a.no_rt {
        hoverguard_services::process::host::RtMode::Off
    } else {
        hoverguard_services::process::host::RtMode::Auto
    };
    let code = launch::launch(&launch::LaunchArgs {
        seed: a.seed.unwrap_or(s.seed),
        scenario: s,
        law,
        rng,
        out: a.out,
        rt,
        json: a.json,
        time_scale: a.time_scale,
        detach: a.detach,
        trace: a.trace,
        mcap: !a.no_mcap,
    })?;
    Ok(ExitCode::from(code.clamp(0, 255) as u8))
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let r = match cli.cmd {
        Cmd::Sim(a) => sim(a).map(|()| ExitCode::SUCCESS),
        Cmd::Launch(a) => launch_cmd(a),
        Cmd::Flights(c) => launch::flights::run(c),
        Cmd::Top(a) => top::run(&a),
        Cmd::Replay(a) => replay::run(&a),
        Cmd::Merge { files, out, json } => merge_cmd(&files, out.as_deref(), json),
        Cmd::Sweep(a) => sweep::run(&a).map(|()| ExitCode::SUCCESS),
        Cmd::Scenario { cmd } => scenario(cmd).map(|()| ExitCode::SUCCESS),
        Cmd::Doctor {
            scenario,
            sets,
            json,
        } => doctor_cmd(&scenario, &sets, json),
        Cmd::Bench(a) => bench_cmd(&a),
        Cmd::Depth(a) => depth::run(&a).map(|()| ExitCode::SUCCESS),
        Cmd::Trajectory(a) => trajectory::run(&a).map(|()| ExitCode::SUCCESS),
        Cmd::Schemas { out } => schemas::write(&out).map(|()| ExitCode::SUCCESS),
        Cmd::DumpRgbd(a) => dump::run(&a).map(|()| ExitCode::SUCCESS),
        Cmd::BenchPeer(a) => bench::transport::peer(a).map(|()| ExitCode::SUCCESS),
        Cmd::Inject {
            campaign,
            out,
            jobs,
            json,
            time_scale,
        } => inject_cmd(&campaign, &out, harness::Pace { jobs, time_scale }, json),
        Cmd::Chaos {
            seed,
            duration,
            rate,
            out,
            json,
            break_mitigation,
        } => chaos_cmd(harness::chaos::ChaosArgs {
            seed,
            duration_s: duration,
            rate,
            out,
            break_mitigation,
            json,
        }),
    };
    match r {
        Ok(c) => c,
        Err(e) => {
            eprintln!("error: {e:#}");
            if e.downcast_ref::<ScenarioError>().is_some()
                || e.downcast_ref::<Usage>().is_some()
                || e.chain().any(|c| c.downcast_ref::<Usage>().is_some())
            {
                ExitCode::from(2)
            } else {
                ExitCode::from(1)
            }
        }
    }
}

/// How a campaign's flights fly: which laws, the generator, the SIMD level.
struct Flying<'a> {
    laws: &'a [Law],
    rng: RngKind,
    lanes: Lanes,
}

/// Where a campaign's results go: `--out`'s folder, and `--json` on stdout.
#[derive(Clone, Copy)]
struct Out<'a> {
    out: Option<&'a std::path::Path>,
    json: bool,
}

impl<'a> Out<'a> {
    fn of(a: &'a SimArgs) -> Self {
        Self {
            out: a.out.as_deref(),
            json: a.json,
        }
    }
}

fn chaos_cmd(a: harness::chaos::ChaosArgs) -> Result<ExitCode> {
    let r = harness::chaos::run(&a)?;
    if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        print!("{}", harness::chaos::table(&r));
        eprintln!("wrote {}", a.out.display());
    }
    Ok(if r.passed {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

fn inject_cmd(
    campaign: &std::path::Path,
    out: &std::path::Path,
    how: harness::Pace,
    json: bool,
) -> Result<ExitCode> {
    if how.jobs == 0 {
        return Err(Usage("--jobs: must be at least 1".into()).into());
    }
    let c = harness::load_campaign(campaign)?;
    let r = harness::run(&c, out, how, !json)?;
    if json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        print!("{}", r.table());
        eprintln!("wrote {}", out.display());
    }
    Ok(if r.all_passed() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

fn doctor_cmd(scenario: &str, sets: &[String], json: bool) -> Result<ExitCode> {
    let s = Scenario::load(scenario)?.with_sets(sets)?;
    let r = doctor::run(&s);
    if json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        print!("{}", doctor::table(&r));
    }
    Ok(if r.rt_ready {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}

fn scenario(cmd: ScenarioCmd) -> Result<()> {
    match cmd {
        ScenarioCmd::List => {
            for n in BUILTIN_NAMES {
                let s = Scenario::load(n)?;
                println!("{n:<15} {}", s.description);
            }
        }
        ScenarioCmd::Show { name } => match builtin_text(&name) {
            Some(t) => print!("{t}"),
            None => print!("{}", Scenario::load(&name)?.to_toml()),
        },
        ScenarioCmd::Graph { name, sets } => {
            let s = Scenario::load(&name)?.with_sets(&sets)?;
            print!("{}", hoverguard_services::flight::graph_of(&s).table(&s));
        }
    }
    Ok(())
}

/// The scenario `--scenario`, `--set` and `--duration` name, as `sim` and
/// `launch` read them (`--duration S` is `--set duration_s=S`, applied last).
fn load_scenario(
    name: &str,
    sets: &[String],
    duration: Option<f64>,
) -> Result<Scenario, ScenarioError> {
    let mut sets = sets.to_vec();
    if let Some(d) = duration {
        sets.push(format!("duration_s={d}"));
    }
    Scenario::load(name)?.with_sets(&sets)
}

fn sim(a: SimArgs) -> Result<()> {
    let s = load_scenario(&a.scenario, &a.sets, a.duration)?;
    if a.inputs.is_none() {
        refuse_outside(&s, &a.scenario, "runtime sim")?;
    }
    // process and CPU faults need processes: `runtime launch` injects them
    let skipped: Vec<String> = s
        .faults
        .iter()
        .enumerate()
        .filter(|(_, f)| !f.target.is_sensor() && !f.spec.is_transport())
        .map(|(i, f)| format!("faults.{i} ({} of {})", f.spec.kind(), f.target.name()))
        .collect();
    if !skipped.is_empty() {
        eprintln!(
            "warning: the lockstep run has no processes; skipped {} (`runtime launch` injects them)",
            skipped.join(", ")
        );
    }
    let seeds: Vec<u64> = match (&a.seeds, a.seed) {
        (Some(r), _) => r.clone().collect(),
        (None, Some(n)) => vec![n],
        (None, None) => vec![s.seed],
    };
    let rng = a.rng.unwrap_or(s.rng);
    let laws = a.controller.list();
    let how = Flying {
        laws: &laws,
        rng,
        lanes: a.lanes,
    };
    if a.sums_only {
        let range = a.seeds.clone().expect("clap: --sums-only requires --seeds");
        return sim_sums(&s, a.shard.as_ref(), range, &how, Out::of(&a));
    }
    if let Some(spec) = &a.shard {
        let range = a.seeds.clone().expect("clap: --shard requires --seeds");
        return sim_shard(&s, spec, range, &how, Out::of(&a));
    }
    if let Some(sw) = &a.sweep {
        return sweep::of_values(
            &s,
            sw,
            &seeds,
            (how.laws, how.rng, how.lanes),
            a.out.as_deref(),
            a.json,
        );
    }
    let campaign = seeds.len() > 1;
    let out = match &a.inputs {
        Some(dir) => campaign::run_fed(&s, &laws, seeds[0], rng, dir)?,
        None => campaign::run(
            &s,
            &laws,
            &seeds,
            rng,
            a.out.is_some() && !campaign,
            !a.json,
            a.lanes,
        ),
    };
    if a.json {
        println!("{}", serde_json::to_string_pretty(&out.summary)?);
    } else if campaign {
        print!("{}", report::campaign_table(&out.summary));
    } else {
        print!("{}", report::single_seed_table(&out.summary));
    }
    if let Some(dir) = &a.out {
        report::write_sim_out(dir, &s, &out, campaign, !a.no_mcap)?;
        if !a.json {
            eprintln!("wrote {}", dir.display());
        }
    }
    Ok(())
}

/// `sim --seeds A..B --shard …`: one shard of the campaign, its JSON in the
/// shape of a whole run's with the shard's seeds and `shard` beside them.
fn sim_shard(
    s: &Scenario,
    spec: &shard::ShardSpec,
    range: std::ops::Range<u64>,
    how: &Flying<'_>,
    Out { out, json }: Out<'_>,
) -> Result<()> {
    let (laws, rng, lanes) = (how.laws, how.rng, how.lanes);
    let info = shard::resolve(spec, &|k| std::env::var(k).ok())?;
    let seeds: Vec<u64> = shard::split(range.clone(), info.index, info.count).collect();
    let provenance = summary::Provenance::of(s, laws, range.clone(), rng);
    let file = out.map(|d| shard::campaign_file(d, &info));
    if let Some(f) = &file {
        if let Some(text) = shard::existing(f, &provenance, &seeds)? {
            reuse(&text, &info, f, json);
            return Ok(());
        }
    }
    if !json {
        eprintln!(
            "shard {}/{} (from {}): seeds {} of {}..{}",
            info.index,
            info.count,
            info.from,
            if seeds.is_empty() {
                "none".to_string()
            } else {
                shard::ranges(&seeds)
            },
            range.start,
            range.end
        );
    }
    let mut summary = campaign::run(s, laws, &seeds, rng, false, !json, lanes).summary;
    summary.provenance = provenance;
    summary.shard = Some(info);
    if json || !seeds.is_empty() {
        show(&summary, || report::campaign_table(&summary), json)?;
    }
    if let Some(f) = &file {
        write_file(f, &summary, json)?;
    }
    Ok(())
}

/// `sim --seeds A..B --sums-only [--shard …]`: the campaign, or one shard
/// of it, kept as sums (`crate::sums`).
fn sim_sums(
    s: &Scenario,
    spec: Option<&shard::ShardSpec>,
    range: std::ops::Range<u64>,
    how: &Flying<'_>,
    Out { out, json }: Out<'_>,
) -> Result<()> {
    let (laws, rng, lanes) = (how.laws, how.rng, how.lanes);
    let info = spec
        .map(|sp| shard::resolve(sp, &|k| std::env::var(k).ok()))
        .transpose()?;
    let seeds = info.as_ref().map_or(range.clone(), |i| {
        shard::split(range.clone(), i.index, i.count)
    });
    let provenance = summary::Provenance::of(s, laws, range.clone(), rng);
    let file = match (out, &info) {
        (Some(d), Some(i)) => Some(shard::campaign_file(d, i)),
        (Some(d), None) => Some(d.join("summary.json")),
        _ => None,
    };
    let ranges = sums::coalesce(vec![[seeds.start, seeds.end]]);
    if let (Some(f), Some(i)) = (&file, &info) {
        if let Some(text) = sums::existing(f, &provenance, &ranges)? {
            reuse(&text, i, f, json);
            return Ok(());
        }
    }
    if let (Some(i), false) = (&info, json) {
        eprintln!(
            "shard {}/{} (from {}): seeds {}..{} of {}..{}, as sums",
            i.index, i.count, i.from, seeds.start, seeds.end, range.start, range.end
        );
    }
    let mut summary = campaign::run_sums(s, laws, seeds, rng, !json, lanes);
    summary.provenance = provenance;
    summary.shard = info;
    show(&summary, || report::sums_table(&summary), json)?;
    if let Some(f) = &file {
        write_file(f, &summary, json)?;
    }
    Ok(())
}

/// A shard's file found from an earlier run: said, and printed with --json.
fn reuse(text: &str, i: &summary::ShardInfo, f: &std::path::Path, json: bool) {
    eprintln!(
        "shard {}/{}: {} is there from an earlier run; not flown again",
        i.index,
        i.count,
        f.display()
    );
    if json {
        print!("{text}");
    }
}

/// A result's JSON written to `f`, its folder made first.
fn write_file(f: &std::path::Path, value: &impl serde::Serialize, json: bool) -> Result<()> {
    if let Some(d) = f.parent() {
        std::fs::create_dir_all(d)
            .with_context(|| format!("cannot create --out {}", d.display()))?;
    }
    report::write_json(f, value)?;
    if !json {
        eprintln!("wrote {}", f.display());
    }
    Ok(())
}

/// `runtime merge FILES…`: the shards of a campaign, or of a sweep.
fn merge_cmd(files: &[PathBuf], out: Option<&std::path::Path>, json: bool) -> Result<ExitCode> {
    let kind = shard::file_kind(files.first().expect("clap: at least one file"))?;
    if kind.as_deref() == Some(sums::KIND) {
        let merged = sums::merge(files)?;
        show(&merged, || report::sums_table(&merged), json)?;
        if let Some(dir) = out {
            write_file(&dir.join("summary.json"), &merged, json)?;
        }
        return Ok(ExitCode::SUCCESS);
    }
    if kind.as_deref() == Some(sweep::KIND) {
        let r = sweep::merge(files)?;
        sweep::report(&r, out, json)?;
        return Ok(ExitCode::SUCCESS);
    }
    let summary = shard::merge_campaign(files)?;
    show(&summary, || report::campaign_table(&summary), json)?;
    if let Some(dir) = out {
        write_file(&dir.join("summary.json"), &summary, json)?;
        let per: Vec<(&str, &[f64])> = summary
            .controllers
            .iter()
            .map(|(k, c)| (k.name(), c.rmse.per_seed.as_slice()))
            .collect();
        plots::write_campaign_figure(dir, &per)?;
    }
    Ok(ExitCode::SUCCESS)
}

/// A result on stdout: its JSON with --json, else its table.
fn show(value: &impl serde::Serialize, table: impl FnOnce() -> String, json: bool) -> Result<()> {
    if json {
        println!("{}", serde_json::to_string_pretty(value)?);
    } else {
        print!("{}", table());
    }
    Ok(())
}

fn bench_cmd(a: &bench::BenchArgs) -> Result<ExitCode> {
    let r = bench::run(a)?;
    if a.plot_from.is_some() {
        eprintln!(
            "wrote {}",
            a.out.join("latency_vs_payload.{png,svg}").display()
        );
    } else if a.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        let md = std::fs::read_to_string(a.out.join("bench.md")).unwrap_or_default();
        println!("{md}");
        println!("wrote {}", a.out.join("bench.json").display());
    }
    Ok(ExitCode::SUCCESS)
}
