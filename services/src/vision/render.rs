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
    /// edges blended over the blur 1/`inv_blur`. Products, not quotients: a
    /// frame is 300 000 of these.
    #[inline]
    fn gray(&mut self, x: f64, y: f64, inv_blur: f64) -> f64 {
        let gx = x * self.inv_side - 0.5;
        let gy = y * self.inv_side - 0.5;
        let f = self.tiles_at(gx, gy, floor(gx) as f64, floor(gy) as f64);
        blend(self.gray, (gx, gy), f, self.side * inv_blur)
    }

    /// The four tiles around (gx, gy) in tiles into `self.gray`, looked up
    /// only when they change. `fi`, `fj` are the caller's floors of gx, gy,
    /// mended where they may differ from [`floor`]'s (|x| ≥ 2⁶², NaN):
    /// returns the floors in use.
    #[inline(always)]
    fn tiles_at(&mut self, gx: f64, gy: f64, fi: f64, fj: f64) -> (f64, f64) {
        const EXACT: f64 = 4.6e18;
        let (i, j) = if fi.abs() < EXACT && fj.abs() < EXACT {
            (fi as i64, fj as i64)
        } else {
            (floor(gx), floor(gy))
        };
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
        (i as f64, j as f64)
    }
}

/// Four tiles' grays [a, b; c, d] at (gx, gy) in tiles, floors (fi, fj):
/// each edge a smooth step `w` tiles⁻¹ wide.
#[inline(always)]
fn blend([a, b, c, d]: [f64; 4], (gx, gy): (f64, f64), (fi, fj): (f64, f64), w: f64) -> f64 {
    let sx = step((gx - fi - 0.5) * w);
    let sy = step((gy - fj - 0.5) * w);
    let top = a + (b - a) * sx;
    let bottom = c + (d - c) * sx;
    top + (bottom - top) * sy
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
/// width × height), in place: the loan of a frame sample. Row by row, one
/// array per variable ([`Rows`]): LLVM vectorises the arithmetic, compiled
/// for AVX2 where the CPU has it; each pixel is the same IEEE operations in
/// the same order at every level, so the frame is bit for bit the same.
pub fn render(cfg: &CameraConfig, pose: &CameraPose, tex: &TextureConfig, out: &mut [u8]) {
    #[cfg(target_arch = "x86_64")]
    if hoverguard_runtime::lanes::Lanes::Avx2.supported() {
        // SAFETY: the CPU has AVX2, checked on the line above
        return unsafe { render_avx2(cfg, pose, tex, out) };
    }
    Rows::new(cfg, pose, tex).render::<false>(out)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn render_avx2(cfg: &CameraConfig, pose: &CameraPose, tex: &TextureConfig, out: &mut [u8]) {
    Rows::new(cfg, pose, tex).render::<true>(out)
}

/// One frame's rays and one row's pixels, one array per variable.
struct Rows<'a> {
    pose: &'a CameraPose,
    tex: &'a TextureConfig,
    h: f64,
    /// A ray's world direction and lᵀ(down), affine in the pixel (u, v).
    w0: Vector3<f64>,
    wu: Vector3<f64>,
    wv: Vector3<f64>,
    n: [f64; 3],
    inv_f: f64,
    /// The row's pixels as f64 (u).
    us: Vec<f64>,
    /// Where each ray meets the ground, and the inverse of its blur.
    px: Vec<f64>,
    py: Vec<f64>,
    inv_blur: Vec<f64>,
    /// Whether the ray meets the ground (else the sky).
    ground: Vec<bool>,
    /// One layer's coordinates in tiles, their floors, and the four tiles.
    gx: Vec<f64>,
    gy: Vec<f64>,
    fi: Vec<f64>,
    fj: Vec<f64>,
    tiles: Vec<[f64; 4]>,
    /// The coarse layer's gray, then the fine one's.
    gray: [Vec<f64>; 2],
    coarse: Layer,
    fine: Layer,
}

/// The heap a frame's render holds: [`Rows`]' ten f64 columns, four tiles
/// and a flag per pixel column.
pub fn scratch_bytes(cfg: &CameraConfig) -> usize {
    cfg.width as usize * (10 * size_of::<f64>() + size_of::<[f64; 4]>() + size_of::<bool>())
}

impl<'a> Rows<'a> {
    fn new(cfg: &CameraConfig, pose: &'a CameraPose, tex: &'a TextureConfig) -> Self {
        let w = cfg.width as usize;
        let ([w0, wu, wv], n) = ray_terms(cfg, pose);
        let z = || vec![0.0; w];
        Self {
            pose,
            tex,
            h: pose.height(),
            w0,
            wu,
            wv,
            n,
            inv_f: 1.0 / cfg.fx.min(cfg.fy),
            us: (0..w).map(|i| i as f64).collect(),
            px: z(),
            py: z(),
            inv_blur: z(),
            ground: vec![false; w],
            gx: z(),
            gy: z(),
            fi: z(),
            fj: z(),
            tiles: vec![[0.0; 4]; w],
            gray: [z(), z()],
            coarse: Layer::new(tex.seed, tex.tile_m),
            fine: Layer::new(tex.seed ^ FINE_SEED, tex.tile_m * FINE_SIDE),
        }
    }

    #[inline(always)]
    fn render<const ROUND: bool>(mut self, out: &mut [u8]) {
        let w = self.us.len();
        for (j, row) in out.chunks_exact_mut(w).enumerate() {
            self.rays(j as f64);
            if self.tex.kind == TextureKind::Flat {
                for (o, &g) in row.iter_mut().zip(&self.ground) {
                    *o = to_u8(if g { FLAT_GRAY } else { SKY_GRAY });
                }
                continue;
            }
            self.layer::<ROUND>(0);
            self.layer::<ROUND>(1);
            let [coarse, fine] = &self.gray;
            for i in 0..w {
                let g = 0.7 * coarse[i] + 0.3 * fine[i];
                row[i] = to_u8(if self.ground[i] { g } else { SKY_GRAY });
            }
        }
    }

    /// Row `v`'s rays: where each meets the ground, and its blur.
    #[inline(always)]
    fn rays(&mut self, v: f64) {
        let ray = Ray {
            row_w: self.w0 + self.wv * v,
            wu: self.wu,
            row_n: self.n[0] + self.n[2] * v,
            nu: self.n[1],
            h: self.h,
            centre: (self.pose.centre.x, self.pose.centre.y),
            inv_f: self.inv_f,
            edge_m: self.tex.edge_m,
        };
        let n = self.us.len();
        let (px, py) = (&mut self.px[..n], &mut self.py[..n]);
        let (inv_blur, ground) = (&mut self.inv_blur[..n], &mut self.ground[..n]);
        for (i, &u) in self.us.iter().enumerate() {
            (ground[i], px[i], py[i], inv_blur[i]) = ray.at(u);
        }
    }

    /// Layer `k`'s gray (0 the coarse one, 1 the fine one turned 30°) of
    /// the row's ground pixels, as [`Layer::gray`] makes it.
    #[inline(always)]
    fn layer<const ROUND: bool>(&mut self, k: usize) {
        let n = self.us.len();
        let layer = if k == 0 {
            &mut self.coarse
        } else {
            &mut self.fine
        };
        let (px, py) = (&self.px[..n], &self.py[..n]);
        let (gx, gy) = (&mut self.gx[..n], &mut self.gy[..n]);
        let (fi, fj) = (&mut self.fi[..n], &mut self.fj[..n]);
        let inv_side = layer.inv_side;
        let (s, c) = TURN;
        for i in 0..n {
            let (x, y) = (px[i], py[i]);
            let (x, y) = if k == 0 {
                (x, y)
            } else {
                (c * x - s * y, s * x + c * y)
            };
            gx[i] = x * inv_side - 0.5;
            gy[i] = y * inv_side - 0.5;
            fi[i] = floor_of::<ROUND>(gx[i]);
            fj[i] = floor_of::<ROUND>(gy[i]);
        }
        let (ground, tiles) = (&self.ground[..n], &mut self.tiles[..n]);
        for i in 0..n {
            if ground[i] {
                (fi[i], fj[i]) = layer.tiles_at(gx[i], gy[i], fi[i], fj[i]);
                tiles[i] = layer.gray;
            }
        }
        let (inv_blur, out) = (&self.inv_blur[..n], &mut self.gray[k][..n]);
        for i in 0..n {
            let w = layer.side * inv_blur[i];
            out[i] = blend(tiles[i], (gx[i], gy[i]), (fi[i], fj[i]), w);
        }
    }
}

/// A ray through pixel (u, v) is l = l0 + u·du + v·dv: its world direction
/// ([w0, wu, wv]) and lᵀ(down) ([n0, nu, nv]) are affine in (u, v) too.
fn ray_terms(cfg: &CameraConfig, pose: &CameraPose) -> ([Vector3<f64>; 3], [f64; 3]) {
    let down = pose.down_in_camera();
    let r = &pose.r_wc;
    let l0 = Vector3::new(-cfg.cx / cfg.fx, -cfg.cy / cfg.fy, 1.0);
    let du = Vector3::new(1.0 / cfg.fx, 0.0, 0.0);
    let dv = Vector3::new(0.0, 1.0 / cfg.fy, 0.0);
    (
        [r * l0, r * du, r * dv],
        [l0.dot(&down), du.dot(&down), dv.dot(&down)],
    )
}

/// One row's rays: pixel u's direction `row_w + wu·u`, lᵀ(down)
/// `row_n + nu·u`.
struct Ray {
    row_w: Vector3<f64>,
    wu: Vector3<f64>,
    row_n: f64,
    nu: f64,
    h: f64,
    centre: (f64, f64),
    inv_f: f64,
    edge_m: f64,
}

impl Ray {
    /// Pixel u's ray: whether it meets the ground, where, and the inverse
    /// of the blur there.
    #[inline(always)]
    fn at(&self, u: f64) -> (bool, f64, f64, f64) {
        let ln = self.row_n + self.nu * u;
        let dir = self.row_w + self.wu * u;
        let inv_ln = 1.0 / ln;
        let d = self.h * inv_ln;
        // a pixel's footprint on the ground, at most: d/f across the ray,
        // stretched by the incidence |l|/lᵀ(down)
        let footprint = d * dir.norm() * inv_ln * self.inv_f;
        (
            self.h > 0.0 && ln > 0.0,
            self.centre.0 + dir.x * d,
            self.centre.1 + dir.y * d,
            1.0 / footprint.max(self.edge_m),
        )
    }
}

/// ⌊x⌋ as f64: by `roundpd` where the caller was compiled for it (`ROUND`),
/// else by truncation ([`floor`]); the two differ only where |x| ≥ 2⁶²
/// or x is NaN, which [`Layer::tiles_at`] mends.
#[inline(always)]
fn floor_of<const ROUND: bool>(x: f64) -> f64 {
    if ROUND {
        x.floor()
    } else {
        floor(x) as f64
    }
}

/// A gray in [0, 1] as a pixel: rounds half up; `as` saturates to [0, 255].
#[inline(always)]
fn to_u8(g: f64) -> u8 {
    (g * 255.0 + 0.5) as u8
}

#[cfg(test)]
/// The frame pixel by pixel, as before [`Rows`]: the reference it must equal.
fn render_by_pixel(cfg: &CameraConfig, pose: &CameraPose, tex: &TextureConfig, out: &mut [u8]) {
    let (w, rows) = (cfg.width as usize, cfg.height as usize);
    let h = pose.height();
    let ([w0, wu, wv], [n0, nu, nv]) = ray_terms(cfg, pose);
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
                let footprint = d * dir.norm() * inv_ln * inv_f;
                tx.gray(px, py, footprint)
            } else {
                SKY_GRAY
            };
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

    /// Frames of tilted cameras at heights from 2 cm to 40 m (the horizon
    /// and the sky in some, a camera below the ground in one), over both
    /// textures: every pixel as the pixel-by-pixel reference makes it, at
    /// every level this CPU has.
    #[test]
    fn frames_row_by_row_are_the_pixel_by_pixel_reference_bit_for_bit() {
        use nalgebra::{Rotation3, Vector3};
        let cfg = CameraConfig {
            width: 96,
            height: 64,
            ..CameraConfig::default()
        };
        let mut gen = crate::rng::splitmix64(7);
        let mut draw = |lo: f64, hi: f64| {
            gen = crate::rng::splitmix64(gen);
            lo + (hi - lo) * crate::rng::unit_f64(gen)
        };
        let tiles = TextureConfig::default();
        let flat = TextureConfig {
            kind: TextureKind::Flat,
            ..TextureConfig::default()
        };
        let n = (cfg.width * cfg.height) as usize;
        for k in 0..60 {
            let z = if k == 0 { -0.3 } else { draw(0.02, 40.0) };
            let body = Vector3::new(draw(-50.0, 50.0), draw(-50.0, 50.0), z);
            let tilt = if k % 3 == 0 { 1.6 } else { 0.4 };
            let r =
                Rotation3::from_euler_angles(draw(-tilt, tilt), draw(-tilt, tilt), draw(-3.2, 3.2));
            let pose = CameraPose::of_body(&cfg, body, r.matrix());
            for tex in [&tiles, &flat] {
                let (mut want, mut rows) = (vec![0u8; n], vec![0u8; n]);
                render_by_pixel(&cfg, &pose, tex, &mut want);
                Rows::new(&cfg, &pose, tex).render::<false>(&mut rows);
                assert_eq!(rows, want, "pose {k}, by truncation");
                #[cfg(target_arch = "x86_64")]
                if hoverguard_runtime::lanes::Lanes::Avx2.supported() {
                    let mut avx2 = vec![0u8; n];
                    // SAFETY: the CPU has AVX2
                    unsafe { render_avx2(&cfg, &pose, tex, &mut avx2) };
                    assert_eq!(avx2, want, "pose {k}, AVX2");
                }
            }
        }
    }
}
