//! `runtime trajectory`: the ATE and RPE of an estimated TUM trajectory
//! against a reference one, as `evo_ape` / `evo_rpe` compute them on the
//! translation part; printed, and written to JSON with `--out`.

use crate::args::Usage;
use anyhow::{Context, Result};
use hoverguard_services::vision::tum::{self, Align, StampedPose};
use serde_json::json;
use std::path::{Path, PathBuf};

#[derive(Clone, Copy, Debug, clap::ValueEnum)]
pub enum AlignArg {
    None,
    Se3,
    Sim3,
}

#[derive(clap::Args, Debug)]
pub struct TrajectoryArgs {
    /// The reference (ground truth), TUM format.
    #[arg(long)]
    pub reference: PathBuf,
    /// The estimate, TUM format (ORB-SLAM's CameraTrajectory.txt, a
    /// hoverguard dump).
    #[arg(long)]
    pub estimate: PathBuf,
    /// Alignment before the ATE: none, se3 (evo's -a) or sim3 (-as).
    #[arg(long, value_enum, default_value = "none")]
    pub align: AlignArg,
    /// The RPE's step, in associated poses.
    #[arg(long, default_value_t = 1)]
    pub delta: usize,
    /// The largest time difference of an associated pair [s].
    #[arg(long, default_value_t = 0.01)]
    pub max_diff: f64,
    /// Write the result here as JSON.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print the result as JSON.
    #[arg(long)]
    pub json: bool,
}

fn load(flag: &str, p: &Path) -> Result<Vec<StampedPose>> {
    let text = std::fs::read_to_string(p)
        .map_err(|e| Usage(format!("{flag} {}: cannot read it: {e}", p.display())))?;
    let v = tum::parse(&text).map_err(|e| Usage(format!("{flag} {}: {e}", p.display())))?;
    if v.is_empty() {
        return Err(Usage(format!("{flag} {}: no pose in it", p.display())).into());
    }
    Ok(v)
}

pub fn run(a: &TrajectoryArgs) -> Result<()> {
    if !(a.max_diff.is_finite() && a.max_diff >= 0.0) {
        return Err(Usage(format!(
            "--max-diff: must be a finite number of seconds, 0 or more, got {}",
            a.max_diff
        ))
        .into());
    }
    if a.delta == 0 {
        return Err(Usage("--delta: must be at least 1".into()).into());
    }
    let r = load("--reference", &a.reference)?;
    let e = load("--estimate", &a.estimate)?;
    let align = match a.align {
        AlignArg::None => Align::None,
        AlignArg::Se3 => Align::Se3,
        AlignArg::Sim3 => Align::Sim3,
    };
    let ate = tum::ate(&r, &e, a.max_diff, align).map_err(|d| {
        Usage(format!(
            "--align {}: {d} (the associated positions' covariance has rank {}, below 2: a trajectory along one line, as every height-only one, has no rotation to find; use --align none)",
            format!("{:?}", a.align).to_lowercase(),
            d.rank
        ))
    })?;
    let rpe = tum::rpe(&r, &e, a.max_diff, a.delta);
    if ate.pairs == 0 {
        return Err(Usage(format!(
            "--estimate {}: no pose within --max-diff {} s of a reference pose",
            a.estimate.display(),
            a.max_diff
        ))
        .into());
    }
    let v = json!({
        "reference": a.reference,
        "estimate": a.estimate,
        "reference_poses": r.len(),
        "estimate_poses": e.len(),
        "max_diff_s": a.max_diff,
        "ate_m": ate,
        "rpe_m": rpe,
    });
    if let Some(out) = &a.out {
        hoverguard_runtime::files::write_atomic(out, serde_json::to_string_pretty(&v)?.as_bytes())
            .with_context(|| format!("--out {}: cannot write it", out.display()))?;
    }
    if a.json {
        println!("{}", serde_json::to_string_pretty(&v)?);
    } else {
        let line = |name: &str, s: &Option<tum::Stats>| {
            match s {
            Some(s) => println!(
                "{name}: {} pairs, rmse {:.4} m, mean {:.4}, median {:.4}, std {:.4}, min {:.4}, max {:.4}",
                s.count, s.rmse, s.mean, s.median, s.std, s.min, s.max
            ),
            None => println!("{name}: no pairs"),
        }
        };
        line(
            &format!("ATE (align {:?}, scale {:.4})", ate.align, ate.scale),
            &ate.stats,
        );
        line(&format!("RPE (delta {})", rpe.delta), &rpe.stats);
    }
    Ok(())
}
