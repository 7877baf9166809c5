//! The synthetic depth image of Section 3.3, eq. 12: d = nᵀn / lᵀn.
//!
//! n is the ground normal from the optical centre to the ground, scaled by
//! the height h, in the camera frame: n = h·R_wcᵀ(0, 0, −1). For a level
//! vehicle whose camera looks α below the horizon, n = h·[0, cos α, −sin α]ᵀ
//! (with α < 0), not the paper's [0, −h sin α, h cos α]ᵀ, which would put
//! the principal point's depth at h / cos 83° ≈ 8.2 h; the camera sees
//! h / cos 7° there. Because l's third component is 1, d is the depth along
//! the optical axis (z-depth, as TUM and ORB-SLAM store it), not the length
//! of the ray. A pixel whose ray does not descend to the ground (lᵀn ≤ 0) is
//! invalid: NaN in f32, 0 in u16.

use super::camera::{ray, CameraConfig, CameraPose};
use nalgebra::Vector3;

/// TUM's and ORB-SLAM's u16 depth scale: 5000 = 1 m.
pub const DEPTH_SCALE: f64 = 5000.0;

/// Eq. 12 for one ray; None when it never meets the ground.
#[inline]
pub fn depth_eq12(l: &Vector3<f64>, n: &Vector3<f64>) -> Option<f64> {
    let ln = l.dot(n);
    // a ray at or above the horizon; also h ≤ 0 (n = 0 or flipped)
    (ln > 0.0 && n.z.is_finite()).then(|| n.dot(n) / ln)
}

/// n of eq. 12 for a camera at `pose`, judged `h` above the ground (the
/// height the depth is generated from; not necessarily the pose's own).
pub fn normal(pose: &CameraPose, h: f64) -> Vector3<f64> {
    pose.down_in_camera() * h
}

/// Calls `f(index, depth)` for every pixel, row-major, with the z-depth
/// [m] for a camera at `pose` judged `h` above the ground; NaN where the ray
/// misses it. lᵀn is affine in (u, v): a step per pixel, not a dot product.
fn each(cfg: &CameraConfig, pose: &CameraPose, h: f64, mut f: impl FnMut(usize, f64)) {
    let n = normal(pose, h);
    let (w, rows) = (cfg.width as usize, cfg.height as usize);
    let (a, b) = (n.x / cfg.fx, n.y / cfg.fy);
    let c = n.z - a * cfg.cx - b * cfg.cy;
    let nn = n.dot(&n);
    let ok = h > 0.0 && nn.is_finite();
    for j in 0..rows {
        let base = b * j as f64 + c;
        for i in 0..w {
            let ln = a * i as f64 + base;
            f(j * w + i, if ok && ln > 0.0 { nn / ln } else { f64::NAN });
        }
    }
}

/// Eq. 12 for the camera of a level vehicle at height `h` (the first map's,
/// the depth stream's): the pose it was made from, and `out` filled.
pub fn fill_level_f32(cfg: &CameraConfig, h: f64, out: &mut [f32]) -> CameraPose {
    let at = CameraPose::of_vehicle(cfg, Vector3::new(0.0, 0.0, h));
    fill_f32(cfg, &at, at.height(), out);
    at
}

/// Fills `out` (row-major, width × height) with the z-depth [m]; NaN where
/// the ray misses the ground.
pub fn fill_f32(cfg: &CameraConfig, pose: &CameraPose, h: f64, out: &mut [f32]) {
    each(cfg, pose, h, |k, d| out[k] = d as f32);
}

/// The u16 form at [`DEPTH_SCALE`]: 0 where invalid or beyond 13.1 m.
pub fn to_u16(depth_m: f64) -> u16 {
    let s = depth_m * DEPTH_SCALE;
    if s.is_finite() && s > 0.0 && s < 65535.5 {
        s.round() as u16
    } else {
        0
    }
}

/// Fills `out` with the u16 depth at [`DEPTH_SCALE`] (0: invalid).
pub fn fill_u16(cfg: &CameraConfig, pose: &CameraPose, h: f64, out: &mut [u16]) {
    each(cfg, pose, h, |k, d| out[k] = to_u16(d));
}

/// The depth of pixel (u, v) by eq. 12 directly, in f64.
pub fn at_pixel(cfg: &CameraConfig, pose: &CameraPose, h: f64, u: f64, v: f64) -> Option<f64> {
    if h.is_nan() || h <= 0.0 {
        return None;
    }
    depth_eq12(&ray(cfg, u, v), &normal(pose, h))
}
