//! Grayscale frames of a textured ground plane, ray cast from the camera
//! model of [`super::camera`]: the same rays as the synthetic depth.
//!
//! The texture is procedural and seeded: two layers of square tiles of
//! random gray (a coarse grid, and a finer one turned 30° so that corners
//! do not line up), whose edges are blended over at least the pixel's
//! footprint on the ground. That is the anti-aliasing: the texture is
//! filtered to what one pixel sees, so that a sub-pixel motion changes the
//! image smoothly and feature tracking stays stable.

use super::camera::{CameraConfig, CameraPose};
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TextureKind {
    /// Tiles of random gray: corners everywhere.
    Tiles,
    /// A uniform gray: nothing to track.
    Flat,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TextureConfig {
    pub kind: TextureKind,
    /// The coarse tiles' side [m].
    pub tile_m: f64,
    /// The narrowest edge blend [m]; a pixel's footprint widens it.
    pub edge_m: f64,
    pub seed: u64,
}

impl Default for TextureConfig {
    fn default() -> Self {
        Self {
            kind: TextureKind::Tiles,
            tile_m: 0.12,
            edge_m: 0.002,
            seed: 1,
        }
    }
}

/// The gray of a flat ground, and of the sky above the horizon.
pub const FLAT_GRAY: f64 = 0.5;
pub const SKY_GRAY: f64 = 0.85;

#[inline]
fn splitmix(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// A tile's gray in [0.1, 0.9].
#[inline]
fn tile(seed: u64, i: i64, j: i64) -> f64 {
    let h = splitmix(seed ^ splitmix((i as u64) ^ splitmix(j as u64).rotate_left(17)));
    0.1 + 0.8 * ((h >> 11) as f64 / (1u64 << 53) as f64)
}

/// A smooth step from 0 to 1 over t in [−½, ½].
#[inline]
fn step(t: f64) -> f64 {
    let s = (t + 0.5).clamp(0.0, 1.0);
    s * s * (3.0 - 2.0 * s)
}

/// One layer of tiles of side `side` at (x, y), edges blended over `blur`.
#[inline]
fn tiles(seed: u64, side: f64, x: f64, y: f64, blur: f64) -> f64 {
    // between the centres of four tiles: where (x, y) is among them
    let gx = x / side - 0.5;
    let gy = y / side - 0.5;
    let (i, j) = (gx.floor(), gy.floor());
    let w = side / blur;
    let sx = step((gx - i - 0.5) * w);
    let sy = step((gy - j - 0.5) * w);
    let (i, j) = (i as i64, j as i64);
    let (a, b) = (tile(seed, i, j), tile(seed, i + 1, j));
    let (c, d) = (tile(seed, i, j + 1), tile(seed, i + 1, j + 1));
    let top = a + (b - a) * sx;
    let bottom = c + (d - c) * sx;
    top + (bottom - top) * sy
}

impl TextureConfig {
    /// The ground's gray in [0, 1] at (x, y) [m], filtered over `blur` [m].
    pub fn gray(&self, x: f64, y: f64, blur: f64) -> f64 {
        match self.kind {
            TextureKind::Flat => FLAT_GRAY,
            TextureKind::Tiles => {
                let blur = blur.max(self.edge_m);
                let coarse = tiles(self.seed, self.tile_m, x, y, blur);
                // the fine layer, turned 30°
                let (s, c) = (0.5, 0.75f64.sqrt());
                let (xr, yr) = (c * x - s * y, s * x + c * y);
                let fine = tiles(self.seed ^ 0xF1, self.tile_m * 0.37, xr, yr, blur);
                0.7 * coarse + 0.3 * fine
            }
        }
    }
}

/// Renders the frame a camera at `pose` sees into `out` (row-major u8,
/// width × height), in place: the loan of a frame sample.
pub fn render(cfg: &CameraConfig, pose: &CameraPose, tex: &TextureConfig, out: &mut [u8]) {
    let (w, rows) = (cfg.width as usize, cfg.height as usize);
    let down = pose.down_in_camera();
    let h = pose.height();
    let r = &pose.r_wc;
    // l = l0 + u·du + v·dv; its world direction and lᵀ(down) are affine too
    let l0 = Vector3::new(-cfg.cx / cfg.fx, -cfg.cy / cfg.fy, 1.0);
    let (du, dv) = (
        Vector3::new(1.0 / cfg.fx, 0.0, 0.0),
        Vector3::new(0.0, 1.0 / cfg.fy, 0.0),
    );
    let (w0, wu, wv) = (r * l0, r * du, r * dv);
    let (n0, nu, nv) = (l0.dot(&down), du.dot(&down), dv.dot(&down));
    let f = cfg.fx.min(cfg.fy);
    for j in 0..rows {
        let (row_w, row_n) = (w0 + wv * j as f64, n0 + nv * j as f64);
        for i in 0..w {
            let ln = row_n + nu * i as f64;
            let g = if h > 0.0 && ln > 0.0 {
                let dir = row_w + wu * i as f64;
                let d = h / ln;
                let p = pose.centre + dir * d;
                // a pixel's footprint on the ground, at most: d/f across
                // the ray, stretched by the incidence |l|/lᵀ(down)
                let footprint = d * dir.norm() / (f * ln);
                tex.gray(p.x, p.y, footprint)
            } else {
                SKY_GRAY
            };
            out[j * w + i] = (g * 255.0).round().clamp(0.0, 255.0) as u8;
        }
    }
}
