//! Lockstep simulation throughput: one 30 s flight on one core, and a
//! 1000-seed, 3-controller campaign through the built `runtime` binary.
//!
//! `cargo bench --bench lockstep` — prints figures; asserts nothing about time.

use hoverguard_services::ftc_control::Law;
use hoverguard_services::rng::RngKind;
use hoverguard_services::scenario::Scenario;
use hoverguard_services::sim::fly;
use std::hint::black_box;
use std::path::PathBuf;
use std::process::Command;
use std::time::Instant;

fn runtime_bin() -> PathBuf {
    PathBuf::from(env!("CARGO_BIN_EXE_runtime"))
}

fn plant_only() {
    use hoverguard_services::plant::{Plant, PlantConfig, PlantInput};
    let mut best = f64::INFINITY;
    for _ in 0..20 {
        let mut p = Plant::new(PlantConfig::default(), 0.01);
        let t0 = Instant::now();
        for k in 0..3001u64 {
            black_box(p.step(PlantInput {
                u_z: black_box(4.9 + 1e-4 * (k % 7) as f64),
                v_ref: 0.0,
            }));
        }
        best = best.min(t0.elapsed().as_secs_f64() / 3001.0);
    }
    println!(
        "plant step alone (RK4, 5 sub-steps): {:.1} ns/tick",
        best * 1e9
    );
}

fn main() {
    plant_only();
    for name in ["paper-sim", "bebop-hover"] {
        let s = Scenario::load(name).expect("built-in scenario");
        let ticks = s.last_tick() + 1;
        // warm up, then take the best of 5 batches of 200 flights
        for seed in 0..50 {
            black_box(fly(&s, Law::Ftc1, seed, RngKind::Pcg, false));
        }
        let mut best = f64::INFINITY;
        for batch in 0..5u64 {
            let t0 = Instant::now();
            for seed in 0..200 {
                black_box(fly(
                    &s,
                    Law::ALL[(seed % 3) as usize],
                    batch * 200 + seed,
                    RngKind::Pcg,
                    false,
                ));
            }
            best = best.min(t0.elapsed().as_secs_f64() / 200.0);
        }
        println!(
            "{name:<12} one 30 s flight: {:.1} µs ({:.1} ns/tick, {:.0} flights/s on one core)",
            best * 1e6,
            best * 1e9 / ticks as f64,
            1.0 / best
        );
    }
    let t0 = Instant::now();
    let out = Command::new(runtime_bin())
        .args([
            "sim",
            "--scenario",
            "paper-sim",
            "--seeds",
            "0..1000",
            "--rng",
            "pcg",
            "--json",
        ])
        .output()
        .expect("run the runtime binary");
    let wall = t0.elapsed().as_secs_f64();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("summary JSON");
    println!(
        "campaign paper-sim, 1000 seeds × 3 laws: {:.3} s inside the run on {} threads ({:.3} s wall with process start)",
        v["elapsed_s"].as_f64().unwrap_or(f64::NAN),
        v["threads"],
        wall
    );
}
