//! `runtime dump-rgbd`: one lockstep flight as a TUM RGB-D folder, for a
//! real RGB-D SLAM (ORB-SLAM2/3) run by hand, whose `CameraTrajectory.txt`
//! then comes back through `slam.source = "replay"`.
//!
//! Each frame of the vision source's timing is rendered at its capture, and
//! its depth is eq. 12 at the height `--depth-height` names: `init` (the
//! paper's method: the height judged fault-free by `slam.init`, fixed from
//! the first frame after the judgement; no depth before it), `altimeter`
//! (the range reading at the capture, faults and all), or `truth`.

use crate::args::Usage;
use anyhow::{Context, Result};
use hoverguard_schemas::{
    AltimeterSample, PlantTruth, VisionPose, SENSOR_RANGE_REJECT, SENSOR_SHARED_REJECT,
};
use hoverguard_services::flight::graph_of;
use hoverguard_services::ftc_control::Law;
use hoverguard_services::scenario::Scenario;
use hoverguard_services::sim::Flight;
use hoverguard_services::slam::InitJudge;
use hoverguard_services::vision::tum::{write, StampedPose};
use hoverguard_services::vision::{camera::CameraPose, depth, render};
use indicatif::{ProgressBar, ProgressStyle};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum DepthHeight {
    Init,
    Altimeter,
    Truth,
}

#[derive(clap::Args, Debug)]
pub struct DumpArgs {
    /// Built-in scenario name or TOML file.
    #[arg(long, default_value = "bebop-hover")]
    pub scenario: String,
    /// Outer law (default: the scenario's).
    #[arg(long, value_enum)]
    pub controller: Option<Law>,
    /// Seed (default: the scenario's).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Override a scenario field (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub sets: Vec<String>,
    /// The height of each frame's synthetic depth.
    #[arg(long, value_enum, default_value = "init")]
    pub depth_height: DepthHeight,
    /// The folder to write (created; must not hold a dump already).
    #[arg(long)]
    pub out: PathBuf,
}

fn png(path: &Path, w: u32, h: u32, depth16: bool, data: &[u8]) -> Result<()> {
    let f =
        std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    let mut e = png::Encoder::new(std::io::BufWriter::new(f), w, h);
    e.set_color(png::ColorType::Grayscale);
    e.set_depth(if depth16 {
        png::BitDepth::Sixteen
    } else {
        png::BitDepth::Eight
    });
    let mut wr = e.write_header()?;
    wr.write_image_data(data)
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}

/// The camera's world pose as a TUM pose.
fn stamped(t: f64, c: &CameraPose) -> StampedPose {
    let r = nalgebra::Rotation3::from_matrix_unchecked(c.r_wc);
    StampedPose {
        t,
        pose: Isometry3::from_parts(
            Translation3::from(c.centre),
            UnitQuaternion::from_rotation_matrix(&r),
        ),
    }
}

/// ORB-SLAM2's RGB-D settings for the camera (no distortion; the TUM
/// examples' `bf` and `ThDepth`; `DepthMapFactor` 5000 as the PNGs).
fn settings(s: &Scenario) -> String {
    let c = &s.slam.camera;
    format!(
        "%YAML:1.0\n# hoverguard dump-rgbd: the synthetic camera of `{}`\n\
         Camera.fx: {:?}\nCamera.fy: {:?}\nCamera.cx: {:?}\nCamera.cy: {:?}\n\
         Camera.k1: 0.0\nCamera.k2: 0.0\nCamera.p1: 0.0\nCamera.p2: 0.0\nCamera.k3: 0.0\n\
         Camera.width: {}\nCamera.height: {}\nCamera.fps: {:?}\nCamera.bf: 40.0\nCamera.RGB: 1\n\
         ThDepth: 40.0\nDepthMapFactor: {:?}\n\
         ORBextractor.nFeatures: 1000\nORBextractor.scaleFactor: 1.2\nORBextractor.nLevels: 8\n\
         ORBextractor.iniThFAST: 20\nORBextractor.minThFAST: 7\n\
         Viewer.KeyFrameSize: 0.05\nViewer.KeyFrameLineWidth: 1\nViewer.GraphLineWidth: 0.9\n\
         Viewer.PointSize: 2\nViewer.CameraSize: 0.08\nViewer.CameraLineWidth: 3\n\
         Viewer.ViewpointX: 0\nViewer.ViewpointY: -0.7\nViewer.ViewpointZ: -1.8\nViewer.ViewpointF: 500\n",
        s.name,
        c.fx,
        c.fy,
        c.cx,
        c.cy,
        c.width,
        c.height,
        s.slam.rate_hz,
        depth::DEPTH_SCALE
    )
}

/// `--out` holds no dump yet, and its `rgb/` and `depth/` exist.
fn prepare_out(out: &Path) -> Result<()> {
    if out.join("associations.txt").exists() {
        return Err(Usage(format!("--out {}: it holds a dump already", out.display())).into());
    }
    for sub in ["rgb", "depth"] {
        std::fs::create_dir_all(out.join(sub))
            .map_err(|e| Usage(format!("--out {}: cannot create it: {e}", out.display())))?;
    }
    Ok(())
}

/// The TUM lists (rgb, depth, associations), the ground truth of heights
/// `z` by tick, and ORB-SLAM's settings.
fn write_lists(
    out: &Path,
    s: &Scenario,
    z: &[f64],
    [rgb_txt, depth_txt, assoc]: [String; 3],
) -> Result<()> {
    let tick_s = s.tick_s();
    let cam = &s.slam.camera;
    let truth: Vec<StampedPose> = (0..z.len())
        .map(|k| {
            stamped(
                k as f64 * tick_s,
                &CameraPose::of_vehicle(cam, Vector3::new(0.0, 0.0, z[k])),
            )
        })
        .collect();
    let files = [
        ("rgb.txt", rgb_txt),
        ("depth.txt", depth_txt),
        ("associations.txt", assoc),
        (
            "groundtruth.txt",
            write(
                &truth,
                "hoverguard dump-rgbd: the camera's pose in the world, every tick",
            ),
        ),
        ("orbslam_rgbd.yaml", settings(s)),
    ];
    for (name, text) in files {
        let p = out.join(name);
        hoverguard_runtime::files::write_atomic(&p, text.as_bytes())
            .with_context(|| format!("cannot write {}", p.display()))?;
    }
    Ok(())
}

pub fn run(a: &DumpArgs) -> Result<()> {
    let s = Scenario::load(&a.scenario)?.with_sets(&a.sets)?;
    crate::args::refuse_outside(&s, &a.scenario, "runtime dump-rgbd")?;
    prepare_out(&a.out)?;
    let law = a.controller.unwrap_or(s.controller);
    let seed = a.seed.unwrap_or(s.seed);
    let tick_s = s.tick_s();
    let latency = s.slam.latency_ticks(s.tick_ns) as u64;
    let cam = &s.slam.camera;
    let (w, h) = (cam.width, cam.height);
    let mut f = Flight::new(&graph_of(&s), &s, &[(law, seed)], s.rng, false)?;
    let last = f.last_tick();
    let mut judge = InitJudge::new(&s.slam, s.tick_ns);
    let sched = hoverguard_services::sim::flight_schedule(&s);
    let camera = sched.id("camera").ok();
    let mut h0: Option<f64> = None;
    let (mut z, mut y) = (
        vec![f64::NAN; last as usize + 2],
        vec![f64::NAN; last as usize + 1],
    );
    let mut frame_no = 0;
    let mut frame = vec![0u8; (w * h) as usize];
    let mut d16 = vec![0u16; (w * h) as usize];
    let (mut rgb_txt, mut depth_txt, mut assoc) = (String::new(), String::new(), String::new());
    for t in [&mut rgb_txt, &mut depth_txt] {
        let _ = writeln!(
            t,
            "# hoverguard dump-rgbd: {} seed {seed} {}\n# timestamp filename",
            s.name,
            law.name()
        );
    }
    // the plant leads by a tick: after tick k runs, its slot holds truth(k + 1)
    z[0] = s.plant.z0;
    let bar = ProgressBar::new(last + 1).with_style(
        ProgressStyle::with_template("dump-rgbd {bar:30} {pos}/{len} ticks, {msg}")
            .expect("a valid template"),
    );
    let mut frames = 0;
    for k in 0..=last {
        f.run(k, k);
        let x = f.sample::<PlantTruth>(0);
        z[x.header.tick as usize] = x.z;
        let al = f.sample::<AltimeterSample>(0);
        y[k as usize] = al.y_range;
        let valid = al.flags & (SENSOR_RANGE_REJECT | SENSOR_SHARED_REJECT) == 0;
        judge.step(al.y_range, al.shared[1], al.shared[2], valid, k);
        let c = match camera {
            // the camera's frames: captured at each of its releases
            Some(id) => {
                if !sched.is_due(id, k) {
                    continue;
                }
                k
            }
            None => {
                let p = f.sample::<VisionPose>(0);
                if p.frame == frame_no || k < latency {
                    continue;
                }
                frame_no = p.frame;
                // the frame's capture: `latency_s` before it is ready
                k - latency
            }
        };
        let at = c as f64 * tick_s;
        let name = format!("{at:.6}");
        let pose = CameraPose::of_vehicle(cam, Vector3::new(0.0, 0.0, z[c as usize]));
        render::render(cam, &pose, &s.slam.texture, &mut frame);
        png(&a.out.join(format!("rgb/{name}.png")), w, h, false, &frame)?;
        let _ = writeln!(rgb_txt, "{name} rgb/{name}.png");
        let height = match a.depth_height {
            DepthHeight::Truth => Some(z[c as usize]),
            DepthHeight::Altimeter => Some(y[c as usize]),
            DepthHeight::Init => {
                if h0.is_none() {
                    h0 = judge.height(k, k - c);
                }
                h0
            }
        };
        // no depth before the height is judged: the frame has none
        let Some(hv) = height.filter(|v| v.is_finite() && *v > 0.0) else {
            continue;
        };
        let at_h = CameraPose::of_vehicle(cam, Vector3::new(0.0, 0.0, hv));
        depth::fill_u16(cam, &at_h, at_h.height(), &mut d16);
        // PNG stores 16-bit samples big-endian
        let bytes: Vec<u8> = d16.iter().flat_map(|v| v.to_be_bytes()).collect();
        png(&a.out.join(format!("depth/{name}.png")), w, h, true, &bytes)?;
        let _ = writeln!(depth_txt, "{name} depth/{name}.png");
        let _ = writeln!(assoc, "{name} rgb/{name}.png {name} depth/{name}.png");
        frames += 1;
        if k % 50 == 0 {
            bar.set_position(k);
            bar.set_message(format!("{frames} frames"));
        }
    }
    bar.finish_and_clear();
    write_lists(
        &a.out,
        &s,
        &z[..=last as usize],
        [rgb_txt, depth_txt, assoc],
    )?;
    eprintln!(
        "wrote {} frames with depth at the {:?} height{} to {}",
        frames,
        a.depth_height,
        h0.map_or(String::new(), |v| format!(" ({v:.4} m)")),
        a.out.display()
    );
    Ok(())
}
