//! What the pure steps cost: each node's step in a real lockstep flight,
//! lockstep throughput, and a campaign against its floor (the plant's 20
//! divisions per flight-tick at the CPU's division throughput).

use anyhow::{Context, Result};
use hoverguard_runtime::lockstep::clock_pair_ns;
use hoverguard_services::flight::{flight_graph, graph_of};
use hoverguard_services::ftc_control::Law;
use hoverguard_services::rng::RngKind;
use hoverguard_services::scenario::Scenario;
use hoverguard_services::sim::{fly, Flight};
use serde::Serialize;
use serde_json::{json, Value};
use std::hint::black_box;
use std::time::Instant;

/// Divisions the plant does per tick: RK4 with 5 sub-steps, eq. 32 at each
/// of the four stages.
pub const PLANT_DIVISIONS_PER_TICK: u64 = 20;

#[derive(Serialize)]
pub struct StepCost {
    pub node: String,
    pub ns_per_step: f64,
    pub steps: u64,
}

/// ns per f64 division with eight independent chains in flight: the
/// throughput bound, not the latency of one.
pub fn division_ns() -> f64 {
    let mut best = f64::INFINITY;
    for _ in 0..5 {
        let mut x = [1.0f64, 1.1, 1.2, 1.3, 1.4, 1.5, 1.6, 1.7];
        let d = black_box(1.000_000_1f64);
        let n = 2_000_000u64;
        let t0 = Instant::now();
        for _ in 0..n {
            for v in x.iter_mut() {
                *v /= d;
            }
        }
        black_box(x);
        best = best.min(t0.elapsed().as_secs_f64() * 1e9 / (n * 8) as f64);
    }
    best
}

/// Each node's step cost in flights of `scenario`, the clock's own cost taken off.
pub fn step_costs(scenario: &str, flights: u64) -> Result<Vec<StepCost>> {
    let s = Scenario::load(scenario).context("the benchmark's scenario")?;
    let graph = flight_graph();
    let clock = clock_pair_ns() as f64;
    let mut total: Vec<(String, u64, u64)> = Vec::new();
    for seed in 0..flights {
        let law = Law::ALL[(seed % 3) as usize];
        let mut f = Flight::new(&graph, &s, &[(law, seed)], RngKind::Pcg, false)
            .map_err(|e| anyhow::anyhow!("{e}"))?;
        let last = f.last_tick();
        let c = f.run_timed(0, last);
        if total.is_empty() {
            total = c;
        } else {
            for (t, x) in total.iter_mut().zip(c) {
                t.1 += x.1;
                t.2 += x.2;
            }
        }
    }
    Ok(total
        .into_iter()
        .map(|(node, ns, runs)| StepCost {
            node,
            ns_per_step: (ns as f64 / runs.max(1) as f64 - clock).max(0.0),
            steps: runs,
        })
        .collect())
}

/// Flights per second on one core, and ns per flight-tick.
pub fn lockstep_throughput(scenario: &str, flights: u64) -> Result<(f64, f64)> {
    let s = Scenario::load(scenario).context("the benchmark's scenario")?;
    let ticks = (s.last_tick() + 1) as f64;
    for seed in 0..flights.min(20) {
        black_box(fly(&s, Law::Ftc1, seed, RngKind::Pcg, false));
    }
    let t0 = Instant::now();
    for seed in 0..flights {
        black_box(fly(
            &s,
            Law::ALL[(seed % 3) as usize],
            seed,
            RngKind::Pcg,
            false,
        ));
    }
    let per = t0.elapsed().as_secs_f64() / flights as f64;
    Ok((1.0 / per, per * 1e9 / ticks))
}

/// A campaign through the built binary: its own elapsed time and threads,
/// against the floor.
pub fn campaign(seeds: u64, div_ns: f64) -> Result<Value> {
    let exe = std::env::current_exe()?;
    let o = std::process::Command::new(exe)
        .args(["sim", "--scenario", "paper-sim", "--rng", "pcg", "--json"])
        .arg("--seeds")
        .arg(format!("0..{seeds}"))
        .output()
        .context("cannot run the campaign")?;
    anyhow::ensure!(
        o.status.success(),
        "campaign failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let v: Value = serde_json::from_slice(&o.stdout).context("the campaign's JSON")?;
    let elapsed = v["elapsed_s"].as_f64().unwrap_or(f64::NAN);
    let threads = v["threads"].as_u64().unwrap_or(1).max(1);
    let s = Scenario::load("paper-sim")?;
    let flights = seeds * 3;
    let ticks = s.last_tick() + 1;
    let floor =
        (flights * ticks * PLANT_DIVISIONS_PER_TICK) as f64 * div_ns * 1e-9 / threads as f64;
    Ok(json!({
        "scenario": "paper-sim",
        "flights": flights,
        "ticks_per_flight": ticks,
        "threads": threads,
        "elapsed_s": elapsed,
        "ns_per_flight_tick_per_core": elapsed * 1e9 * threads as f64 / (flights * ticks) as f64,
        "floor_s": floor,
        "floor_rule": format!("{PLANT_DIVISIONS_PER_TICK} divisions per flight-tick at {div_ns:.2} ns each (8 chains in flight), over {threads} threads"),
        "vs_floor": elapsed / floor,
    }))
}

/// The cost of one 640×480 frame of the vision pipeline's pure parts, on
/// this CPU: rendering the textured ground, and the synthetic depth of
/// eq. 12 in f32 and in u16 [ns per frame, the best of `frames`].
/// What a frame costs in a `tracked` flight of bebop-hover, in lockstep on
/// one core: the camera's step (rendering into the frame) and the tracked
/// node's (corners, Lucas–Kanade, P3P and RANSAC, keyframes; the first
/// map's depth of eq. 12 once), each a mean over the flight's frames.
pub fn tracked_frame_ns(duration_s: f64) -> Result<Value> {
    let s = Scenario::load("bebop-hover")
        .context("the benchmark's scenario")?
        .with_sets(&[
            "slam.source=tracked".into(),
            format!("duration_s={duration_s}"),
        ])
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let mut f = Flight::new(&graph_of(&s), &s, &[(Law::Ftc1, 0)], RngKind::Pcg, false)
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let last = f.last_tick();
    let c = f.run_timed(0, last);
    let of = |name: &str| c.iter().find(|x| x.0 == name).map(|x| (x.1, x.2));
    let per = |x: Option<(u64, u64)>| x.map(|(ns, n)| ns as f64 / n.max(1) as f64);
    Ok(json!({
        "duration_s": duration_s,
        "frames": of("camera").map(|x| x.1),
        "camera_ns_per_frame": per(of("camera")),
        "tracker_ns_per_frame": per(of("slam")),
    }))
}

pub fn vision_frame_ns(frames: u32) -> Value {
    use hoverguard_services::vision::{
        camera::{CameraConfig, CameraPose},
        depth,
        render::{self, TextureConfig},
    };
    let cfg = CameraConfig::default();
    let n = (cfg.width * cfg.height) as usize;
    let (mut px, mut f, mut q) = (vec![0u8; n], vec![0f32; n], vec![0u16; n]);
    let tex = TextureConfig::default();
    let best = |work: &mut dyn FnMut(u32)| {
        let mut b = f64::INFINITY;
        for i in 0..frames.max(1) {
            let t0 = Instant::now();
            work(i);
            b = b.min(t0.elapsed().as_nanos() as f64);
        }
        b
    };
    // a camera that climbs through the frames, as in a flight
    let pose = |i: u32| {
        CameraPose::of_vehicle(
            &cfg,
            nalgebra::Vector3::new(0.0, 0.0, 1.0 + 0.01 * i as f64),
        )
    };
    let render_ns = best(&mut |i| render::render(&cfg, &pose(i), &tex, black_box(&mut px)));
    let depth_f32_ns = best(&mut |i| {
        let p = pose(i);
        depth::fill_f32(&cfg, &p, p.height(), black_box(&mut f))
    });
    let depth_u16_ns = best(&mut |i| {
        let p = pose(i);
        depth::fill_u16(&cfg, &p, p.height(), black_box(&mut q))
    });
    json!({
        "width": cfg.width,
        "height": cfg.height,
        "frames": frames,
        "render_ns": render_ns,
        "depth_f32_ns": depth_f32_ns,
        "depth_u16_ns": depth_u16_ns,
    })
}
