//! A sweep's grid and result as data: its axes, one row per point and law.

use crate::summary::Provenance;
use crate::summary::ShardInfo;
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Axis {
    pub key: String,
    /// As given to --set.
    pub values: Vec<String>,
}

/// One grid point and one law. Values that may be NaN are null when they are.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Row {
    pub point: u64,
    pub values: Vec<String>,
    pub law: String,
    pub seeds: usize,
    pub rmse_mean: Option<f64>,
    pub rmse_std: Option<f64>,
    pub rmse_ci95: [Option<f64>; 2],
    /// Share of seeds whose RMSE is below PD's at this point.
    pub beats_pd: Option<f64>,
    pub improvement_over_pd: Option<f64>,
    pub detection_rate: Option<f64>,
    pub detection_latency_mean_s: Option<f64>,
    pub detection_latency_p50_s: Option<f64>,
    pub detection_latency_p95_s: Option<f64>,
    pub false_alarms_per_flight: Option<f64>,
    pub startup_false_alarms_per_flight: Option<f64>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct SweepResult {
    /// [`KIND`].
    pub kind: String,
    pub scenario: String,
    pub axes: Vec<Axis>,
    pub points_total: u64,
    /// The grid points in this file (all of them, but in a shard).
    pub points: Vec<u64>,
    /// Of the scenario before the grid (after --set), the laws, the seeds.
    pub provenance: Provenance,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub shard: Option<ShardInfo>,
    pub rows: Vec<Row>,
    pub threads: usize,
    pub elapsed_s: f64,
}

/// `x` to 12 significant digits, trailing zeros dropped: a range's steps
/// print as they were meant (0.15, not 0.15000000000000002).
pub(crate) fn decimal(x: f64) -> String {
    if x == 0.0 {
        return "0".into();
    }
    let prec = (11 - x.abs().log10().floor() as i32).clamp(0, 300) as usize;
    let s = format!("{x:.prec$}");
    let s = if s.contains('.') {
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        s
    };
    if s == "-0" {
        "0".into()
    } else {
        s
    }
}
