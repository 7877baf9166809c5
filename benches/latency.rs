//! A thin wrapper of `runtime bench`, kept for `cargo bench --bench latency`:
//! the transport, the periodic threads against cyclictest, the traced chain
//! and its tails' causes, end to end and compute, side by side in one run.
//!
//! `./scripts/setup.sh && cargo bench --bench latency` runs the full mode
//! (under 20 minutes; HOVERGUARD_BENCH_QUICK=1 for the quick one) and writes
//! target/bench/. It prints bench.md and asserts nothing.

use std::path::Path;
use std::process::{Command, ExitCode};

fn main() -> ExitCode {
    let out = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../target/bench");
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_runtime"));
    cmd.arg("bench").arg("--out").arg(&out);
    if std::env::var_os("HOVERGUARD_BENCH_QUICK").is_some_and(|v| v != "0") {
        cmd.arg("--quick");
    }
    match cmd.status() {
        Ok(s) if s.success() => ExitCode::SUCCESS,
        Ok(s) => {
            eprintln!("runtime bench failed: {s}");
            ExitCode::FAILURE
        }
        Err(e) => {
            eprintln!("cannot run runtime bench: {e}");
            ExitCode::FAILURE
        }
    }
}
