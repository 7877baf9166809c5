//! The camera model that the renderer, the synthetic depth (eq. 12) and the
//! tracker share, so that all three agree by construction.
//!
//! Frames (all right-handed):
//! - world: x forward, y left, z up; the ground is the plane z = 0;
//! - body: the same axes, carried by the vehicle (level in this plant);
//! - camera: OpenCV's, x right, y down, z along the optical axis.
//!
//! A pixel (u, v) (its centre; (0, 0) is the top-left pixel's centre) looks
//! along l = [(u − c_x)/f_x, (v − c_y)/f_y, 1]ᵀ in the camera frame. That is
//! the usual pinhole convention; the paper's l = [(x₀ − x)/f, (y₀ − y)/f, 1]ᵀ
//! is this mirrored through the principal point.

use crate::check::{Check, ScenarioError};
use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    /// Image size [px].
    pub width: u32,
    pub height: u32,
    /// Intrinsics [px]. The default is the TUM RGB-D benchmark's ROS
    /// default camera, which ORB-SLAM2's TUM settings start from.
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    /// The optical axis' angle to the horizon [deg], negative below it:
    /// the paper's experiments set −83° (Section 4).
    pub angle_deg: f64,
    /// The optical centre in the body frame (x forward, y left, z up) [m].
    pub mount_m: [f64; 3],
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            width: 640,
            height: 480,
            fx: 525.0,
            fy: 525.0,
            cx: 319.5,
            cy: 239.5,
            angle_deg: -83.0,
            mount_m: [0.09, 0.0, 0.0],
        }
    }
}

/// The largest frame a sample can carry: 640×480 (a `#[repr(C)]` sample
/// has a fixed size).
pub const MAX_PIXELS: u64 = 640 * 480;

impl CameraConfig {
    pub fn validate(&self, c: &Check) -> Result<(), ScenarioError> {
        if self.width == 0 || self.height == 0 {
            return Err(c.bad(
                "width",
                format!("the image is {}×{} px", self.width, self.height),
            ));
        }
        if self.width as u64 * self.height as u64 > MAX_PIXELS {
            return Err(c.bad(
                "width",
                format!(
                    "{}×{} px is over the frame sample's {MAX_PIXELS} px",
                    self.width, self.height
                ),
            ));
        }
        c.pos("fx", self.fx)?;
        c.pos("fy", self.fy)?;
        c.finite("cx", self.cx)?;
        c.finite("cy", self.cy)?;
        c.finite("angle_deg", self.angle_deg)?;
        if !(-90.0..=90.0).contains(&self.angle_deg) {
            return Err(c.bad(
                "angle_deg",
                format!("must be in [−90, 90], got {}", self.angle_deg),
            ));
        }
        for (i, m) in self.mount_m.iter().enumerate() {
            c.finite(&format!("mount_m[{i}]"), *m)?;
        }
        Ok(())
    }

    /// The camera frame's axes in the body frame, as the columns of R_bc.
    pub fn r_body_camera(&self) -> Matrix3<f64> {
        let a = self.angle_deg.to_radians();
        // the optical axis, pitched by α in the x–z plane (α < 0: down)
        let z = Vector3::new(a.cos(), 0.0, a.sin());
        // image right is the vehicle's right
        let x = Vector3::new(0.0, -1.0, 0.0);
        // image down completes the right-handed frame
        let y = z.cross(&x);
        Matrix3::from_columns(&[x, y, z])
    }
}

/// The camera at one pose: where its optical centre is and how it is turned.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CameraPose {
    /// R_wc: camera axes in the world, as columns.
    pub r_wc: Matrix3<f64>,
    /// The optical centre in the world [m].
    pub centre: Vector3<f64>,
}

impl CameraPose {
    /// The camera of a level vehicle at `body` (world) [m].
    pub fn of_vehicle(cfg: &CameraConfig, body: Vector3<f64>) -> Self {
        Self::of_body(cfg, body, &Matrix3::identity())
    }

    /// The camera of a vehicle at `body` turned by R_wb.
    pub fn of_body(cfg: &CameraConfig, body: Vector3<f64>, r_wb: &Matrix3<f64>) -> Self {
        Self {
            r_wc: r_wb * cfg.r_body_camera(),
            centre: body + r_wb * Vector3::from(cfg.mount_m),
        }
    }

    /// h: the optical centre's height above the ground [m].
    pub fn height(&self) -> f64 {
        self.centre.z
    }

    /// The unit ground normal, pointing from the camera down to the ground,
    /// in the camera frame: R_wcᵀ·(0, 0, −1).
    pub fn down_in_camera(&self) -> Vector3<f64> {
        -self.r_wc.row(2).transpose()
    }

    /// The vehicle's altitude seen from this camera pose: the optical
    /// centre's height less the mount's vertical offset (a level vehicle).
    pub fn vehicle_altitude(cfg: &CameraConfig, camera_height: f64) -> f64 {
        camera_height - cfg.mount_m[2]
    }
}

/// l of eq. 12 for pixel (u, v) in the usual pinhole convention.
#[inline]
pub fn ray(cfg: &CameraConfig, u: f64, v: f64) -> Vector3<f64> {
    Vector3::new((u - cfg.cx) / cfg.fx, (v - cfg.cy) / cfg.fy, 1.0)
}

/// Projects a world point: Some((u, v)) when it lies in front of the camera.
pub fn project(cfg: &CameraConfig, pose: &CameraPose, p: &Vector3<f64>) -> Option<(f64, f64)> {
    let q = pose.r_wc.transpose() * (p - pose.centre);
    (q.z > 0.0).then(|| (cfg.fx * q.x / q.z + cfg.cx, cfg.fy * q.y / q.z + cfg.cy))
}
