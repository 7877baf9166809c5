//! `flight.mcap`: a flight as the field's viewers open it (Foxglove, the
//! `mcap` tools), beside `trace.csv`, never instead of it. One channel per
//! control stream, every sample as it was published, in JSON with a JSON
//! schema; the events as `foxglove.Log`; the scenario as metadata; the
//! `.hgrm` files as attachments; chunk indexes and a summary at the end.
//! Chunks are flushed as the flight goes, so a file cut by a crash keeps
//! every chunk before the cut (`mcap recover`).

mod events;
mod json;
#[cfg(test)]
mod layout_tests;
mod sink;
#[cfg(test)]
mod tests;
mod writer;

use hoverguard_schemas::Sample;
pub use sink::Sink;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
pub use writer::{FlightMcap, McapFileError};

/// A flight's metadata records: `scenario` (its name and whole TOML, as
/// `scenario.toml` holds it) and `flight` (`fields`, with the schema version
/// and this build).
pub fn metadata(
    s: &hoverguard_services::scenario::Scenario,
    fields: &[(&str, String)],
) -> Vec<(&'static str, BTreeMap<String, String>)> {
    let scenario = BTreeMap::from([
        ("name".to_string(), s.name.clone()),
        ("toml".to_string(), s.to_toml()),
    ]);
    let mut flight: BTreeMap<String, String> = fields
        .iter()
        .map(|(k, v)| (k.to_string(), v.clone()))
        .collect();
    flight.insert(
        "schema_version".into(),
        hoverguard_schemas::SCHEMA_VERSION.to_string(),
    );
    flight.insert("hoverguard".into(), env!("CARGO_PKG_VERSION").into());
    vec![("scenario", scenario), ("flight", flight)]
}

/// A lockstep flight's MCAP at `path`: every sample its recorder saw
/// published, logged at its tick's logical time (k × the base period), and
/// `files` attached. Its size in bytes.
pub fn write_sim(
    path: &Path,
    s: &hoverguard_services::scenario::Scenario,
    f: &hoverguard_services::sim::FlightResult,
    files: &[PathBuf],
) -> Result<u64, McapFileError> {
    let flight = [
        ("source", "sim".to_string()),
        ("controller", f.law.name().to_string()),
        ("seed", f.seed.to_string()),
        ("rng", format!("{:?}", s.rng).to_lowercase()),
        (
            "log_time",
            "the tick's logical time, k × the base period".to_string(),
        ),
    ];
    let mut m = FlightMcap::create(path, &metadata(s, &flight))?;
    let tick_ns = (s.tick_s() * 1e9).round() as u64;
    if let Some(p) = &f.published {
        fn all<T: Sample + serde::Serialize + Default>(
            m: &mut FlightMcap,
            vs: &[T],
            tick_ns: u64,
        ) -> Result<(), McapFileError> {
            vs.iter()
                .try_for_each(|v| m.sample(v, v.header().tick * tick_ns))
        }
        all(&mut m, &p.truth, tick_ns)?;
        all(&mut m, &p.altimeter, tick_ns)?;
        all(&mut m, &p.imu, tick_ns)?;
        all(&mut m, &p.pose, tick_ns)?;
        all(&mut m, &p.fault_status, tick_ns)?;
        all(&mut m, &p.v_ref, tick_ns)?;
        all(&mut m, &p.thrust, tick_ns)?;
    }
    let base = path.parent().unwrap_or(Path::new("."));
    m.finish(base, files, 0)
}

/// `flight.mcap` of each flight of a single seed (`flight-LAW.mcap` for
/// several laws), with `summary.json` attached.
pub fn write_sims(
    dir: &std::path::Path,
    s: &hoverguard_services::scenario::Scenario,
    flights: &[hoverguard_services::sim::FlightResult],
) -> Result<(), McapFileError> {
    for f in flights {
        let name = match flights.len() {
            1 => "flight.mcap".to_string(),
            _ => format!("flight-{}.mcap", f.law.name()),
        };
        write_sim(&dir.join(name), s, f, &[dir.join("summary.json")])?;
    }
    Ok(())
}
