//! `runtime depth`: one synthetic depth image (eq. 12) to a file, for a
//! camera `--height` above a flat ground looking `--angle` to the horizon.
//!
//! - `.pfm`: Netpbm's `Pf` (one channel), scale −1 (little-endian), rows
//!   bottom to top, metres, NaN where the ray misses the ground;
//! - `.png`: 16-bit gray at 5000 = 1 m (TUM, ORB-SLAM), 0 where invalid.

use crate::args::Usage;
use anyhow::{Context, Result};
use hoverguard_services::check::{Check, ScenarioError};
use hoverguard_services::vision::{
    camera::{CameraConfig, CameraPose},
    depth,
};
use nalgebra::Vector3;
use std::io::Write;
use std::path::{Path, PathBuf};

#[derive(clap::Args, Debug)]
pub struct DepthArgs {
    /// The optical centre's height above the ground [m].
    #[arg(long)]
    pub height: f64,
    /// The optical axis' angle to the horizon [deg], negative below it.
    #[arg(long, default_value_t = CameraConfig::default().angle_deg, allow_negative_numbers = true)]
    pub angle: f64,
    #[arg(long, default_value_t = CameraConfig::default().width)]
    pub width: u32,
    /// The image's height [px] (`--height` is the camera's, in metres).
    #[arg(long = "height-px", default_value_t = CameraConfig::default().height)]
    pub height_px: u32,
    #[arg(long, default_value_t = CameraConfig::default().fx)]
    pub fx: f64,
    #[arg(long, default_value_t = CameraConfig::default().fy)]
    pub fy: f64,
    #[arg(long, default_value_t = CameraConfig::default().cx, allow_negative_numbers = true)]
    pub cx: f64,
    #[arg(long, default_value_t = CameraConfig::default().cy, allow_negative_numbers = true)]
    pub cy: f64,
    /// FILE.pfm or FILE.png.
    #[arg(long)]
    pub out: PathBuf,
}

enum Format {
    Pfm,
    Png,
}

/// The camera the flags describe, or which flag is wrong and why.
fn camera(a: &DepthArgs) -> Result<CameraConfig, Usage> {
    if !(a.height.is_finite() && a.height > 0.0) {
        return Err(Usage(format!(
            "--height: the camera's height must be a finite number of metres above 0, got {}",
            a.height
        )));
    }
    let cfg = CameraConfig {
        width: a.width,
        height: a.height_px,
        fx: a.fx,
        fy: a.fy,
        cx: a.cx,
        cy: a.cy,
        angle_deg: a.angle,
        mount_m: [0.0; 3],
    };
    cfg.validate(&Check::new("runtime depth"))
        .map_err(|e| match e {
            // name the flag, not the camera's field
            ScenarioError::Invalid { field, problem, .. } => {
                let flag = match field.as_str() {
                    "angle_deg" => "--angle".to_string(),
                    "width" => "--width/--height-px".to_string(),
                    f => format!("--{f}"),
                };
                Usage(format!("{flag}: {problem}"))
            }
            other => Usage(other.to_string()),
        })?;
    Ok(cfg)
}

fn format_of(p: &Path) -> Result<Format, Usage> {
    match p
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase)
    {
        Some(e) if e == "pfm" => Ok(Format::Pfm),
        Some(e) if e == "png" => Ok(Format::Png),
        _ => Err(Usage(format!(
            "--out {}: the file must end in .pfm or .png",
            p.display()
        ))),
    }
}

pub fn run(a: &DepthArgs) -> Result<()> {
    let cfg = camera(a)?;
    let fmt = format_of(&a.out)?;
    let pose = CameraPose::of_vehicle(&cfg, Vector3::new(0.0, 0.0, a.height));
    let (w, h) = (cfg.width as usize, cfg.height as usize);
    let bytes = match fmt {
        Format::Pfm => {
            let mut d = vec![0f32; w * h];
            depth::fill_f32(&cfg, &pose, a.height, &mut d);
            let mut b = format!("Pf\n{w} {h}\n-1.0\n").into_bytes();
            for row in d.chunks_exact(w).rev() {
                for x in row {
                    b.extend_from_slice(&x.to_le_bytes());
                }
            }
            b
        }
        Format::Png => {
            let mut d = vec![0u16; w * h];
            depth::fill_u16(&cfg, &pose, a.height, &mut d);
            png16(cfg.width, cfg.height, &d)?
        }
    };
    if let Some(dir) = a.out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("--out {}: cannot create its folder", a.out.display()))?;
    }
    hoverguard_runtime::files::write_atomic(&a.out, &bytes)
        .with_context(|| format!("--out {}: cannot write it", a.out.display()))?;
    let centre = depth::at_pixel(&cfg, &pose, a.height, cfg.cx, cfg.cy);
    eprintln!(
        "wrote {} ({w}×{h}; the principal point's depth {})",
        a.out.display(),
        centre.map_or("invalid".into(), |d| format!("{d:.4} m"))
    );
    Ok(())
}

/// A 16-bit grayscale PNG (PNG stores samples big-endian).
pub fn png16(width: u32, height: u32, px: &[u16]) -> Result<Vec<u8>> {
    let mut out = Vec::new();
    {
        let mut e = png::Encoder::new(&mut out, width, height);
        e.set_color(png::ColorType::Grayscale);
        e.set_depth(png::BitDepth::Sixteen);
        let mut w = e.write_header()?;
        let data: Vec<u8> = px.iter().flat_map(|v| v.to_be_bytes()).collect();
        w.write_image_data(&data)?;
        w.finish()?;
    }
    let _ = out.flush();
    Ok(out)
}
