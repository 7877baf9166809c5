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

/// A tile's gray in [0.1, 0.9]: one hash of the seed and both indices.
#[inline]
fn tile(seed: u64, i: i64, j: i64) -> f64 {
    let key = seed
        ^ (i as u64).wrapping_mul(0xD6E8_FEB8_6659_FD93)
        ^ (j as u64)
            .wrapping_mul(0xA076_1D64_78BD_642F)
            .rotate_left(29);
    0.1 + 0.8 * crate::rng::unit_f64(crate::rng::splitmix64(key))
}

/// One layer of tiles, with the four tiles around the last point kept:
/// neighbouring pixels fall among the same four (a 12 cm tile spans about
/// 60 pixels at 1 m), so most pixels hash nothing.
struct Layer {
    seed: u64,
    side: f64,
    inv_side: f64,
    at: (i64, i64),
    gray: [f64; 4],
}

impl Layer {
    fn new(seed: u64, side: f64) -> Self {
        Self {
            seed,
            side,
            inv_side: 1.0 / side,
            at: (i64::MIN, i64::MIN),
            gray: [0.0; 4],
        }
    }

    /// The layer's gray at (x, y): between the centres of four tiles,
    /// edges blended over the blur 1/`inv_blur`; the four are looked up only
    /// when they change. Products, not quotients: a frame is 300 000 of these.
    #[inline]
    fn gray(&mut self, x: f64, y: f64, inv_blur: f64) -> f64 {
        let gx = x * self.inv_side - 0.5;
        let gy = y * self.inv_side - 0.5;
        let (i, j) = (floor(gx), floor(gy));
        let (fi, fj) = (i as f64, j as f64);
        if (i, j) != self.at {
            let s = self.seed;
            self.gray = [
                tile(s, i, j),
                tile(s, i + 1, j),
                tile(s, i, j + 1),
                tile(s, i + 1, j + 1),
            ];
            self.at = (i, j);
        }
        let w = self.side * inv_blur;
        let sx = step((gx - fi - 0.5) * w);
        let sy = step((gy - fj - 0.5) * w);
        let [a, b, c, d] = self.gray;
        let top = a + (b - a) * sx;
        let bottom = c + (d - c) * sx;
        top + (bottom - top) * sy
    }
}

/// ⌊x⌋ by truncation: a default x86-64 build has no SSE4.1 `roundsd`, and
/// `f64::floor` is a libm call there (18 % of a tracked flight's time).
#[inline]
fn floor(x: f64) -> i64 {
    let t = x as i64;
    t - ((t as f64) > x) as i64
}

/// A smooth step from 0 to 1 over t in [−½, ½].
#[inline]
fn step(t: f64) -> f64 {
    let s = (t + 0.5).clamp(0.0, 1.0);
    s * s * (3.0 - 2.0 * s)
}

/// The fine layer's turn: 30°, as (sin, cos).
const TURN: (f64, f64) = (0.5, 0.866_025_403_784_438_6);
const FINE_SEED: u64 = 0xF1;
const FINE_SIDE: f64 = 0.37;

impl TextureConfig {
    /// The ground's gray in [0, 1] at (x, y) [m], filtered over `blur` [m].
    pub fn gray(&self, x: f64, y: f64, blur: f64) -> f64 {
        Sampler::new(self).gray(x, y, blur)
    }
}

/// The ground's texture for one frame, each layer's last four tiles kept.
struct Sampler<'a> {
    tex: &'a TextureConfig,
    coarse: Layer,
    fine: Layer,
}

impl<'a> Sampler<'a> {
    fn new(tex: &'a TextureConfig) -> Self {
        Self {
            tex,
            coarse: Layer::new(tex.seed, tex.tile_m),
            fine: Layer::new(tex.seed ^ FINE_SEED, tex.tile_m * FINE_SIDE),
        }
    }

    #[inline]
    fn gray(&mut self, x: f64, y: f64, blur: f64) -> f64 {
        match self.tex.kind {
            TextureKind::Flat => FLAT_GRAY,
            TextureKind::Tiles => {
                let inv_blur = 1.0 / blur.max(self.tex.edge_m);
                let coarse = self.coarse.gray(x, y, inv_blur);
                let (s, c) = TURN;
                let fine = self.fine.gray(c * x - s * y, s * x + c * y, inv_blur);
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
    let inv_f = 1.0 / cfg.fx.min(cfg.fy);
    let mut tx = Sampler::new(tex);
    for j in 0..rows {
        let (row_w, row_n) = (w0 + wv * j as f64, n0 + nv * j as f64);
        for i in 0..w {
            let ln = row_n + nu * i as f64;
            let g = if h > 0.0 && ln > 0.0 {
                let dir = row_w + wu * i as f64;
                let inv_ln = 1.0 / ln;
                let d = h * inv_ln;
                let (px, py) = (pose.centre.x + dir.x * d, pose.centre.y + dir.y * d);
                // a pixel's footprint on the ground, at most: d/f across
                // the ray, stretched by the incidence |l|/lᵀ(down)
                let footprint = d * dir.norm() * inv_ln * inv_f;
                tx.gray(px, py, footprint)
            } else {
                SKY_GRAY
            };
            // rounds half up; `as` saturates to [0, 255]
            out[j * w + i] = (g * 255.0 + 0.5) as u8;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_kept_tiles_give_what_a_fresh_lookup_gives_bit_for_bit() {
        let tex = TextureConfig::default();
        let mut s = Sampler::new(&tex);
        // a walk that stays among the same tiles, then jumps, and comes back
        let mut x = 0.0f64;
        for k in 0..5000 {
            x += if k % 700 == 0 { 3.1 } else { 0.0007 };
            let y = -0.4 + 0.0003 * k as f64 - (k % 1300 == 0) as u8 as f64 * 2.0;
            let blur = 0.001 + 0.00001 * (k % 97) as f64;
            assert_eq!(
                s.gray(x, y, blur).to_bits(),
                tex.gray(x, y, blur).to_bits(),
                "at {k}"
            );
        }
    }
}
