//! Corners and their tracks from frame to frame: FAST-9 corners ranked by
//! the Shi–Tomasi score (as ORB ranks FAST corners by Harris's), spread
//! over a grid, and pyramidal Lucas–Kanade tracking (Bouguet's form).
//! Pure: images in, points out.

/// A grayscale image as f32, row-major.
#[derive(Clone, Debug, Default)]
pub struct Plane {
    pub width: usize,
    pub height: usize,
    pub px: Vec<f32>,
}

impl Plane {
    pub fn of_u8(width: usize, height: usize, px: &[u8]) -> Self {
        Self {
            width,
            height,
            px: px[..width * height].iter().map(|&p| p as f32).collect(),
        }
    }

    #[inline]
    fn at(&self, x: usize, y: usize) -> f32 {
        self.px[y * self.width + x]
    }

    /// Bilinear sample at (x, y); the caller keeps it inside the image.
    #[inline]
    fn sample(&self, x: f64, y: f64) -> f32 {
        // x, y ≥ 0: truncation is the floor, without libm's call
        let (x0, y0) = (x as usize, y as usize);
        let (fx, fy) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
        let i = y0 * self.width + x0;
        let p = &self.px;
        let top = p[i] + (p[i + 1] - p[i]) * fx;
        let bottom = p[i + self.width] + (p[i + self.width + 1] - p[i + self.width]) * fx;
        top + (bottom - top) * fy
    }

    /// Half the size: each pixel the mean of a 2×2 block.
    fn half(&self) -> Self {
        let (w, h) = (self.width / 2, self.height / 2);
        let mut px = Vec::with_capacity(w * h);
        for y in 0..h {
            for x in 0..w {
                let s = self.at(2 * x, 2 * y)
                    + self.at(2 * x + 1, 2 * y)
                    + self.at(2 * x, 2 * y + 1)
                    + self.at(2 * x + 1, 2 * y + 1);
                px.push(0.25 * s);
            }
        }
        Self {
            width: w,
            height: h,
            px,
        }
    }
}

/// An image and its halvings, finest first.
#[derive(Clone, Debug, Default)]
pub struct Pyramid {
    pub levels: Vec<Plane>,
}

impl Pyramid {
    pub fn new(base: Plane, levels: usize) -> Self {
        let mut v = vec![base];
        while v.len() < levels.max(1) {
            let next = v.last().expect("one level at least").half();
            if next.width < 16 || next.height < 16 {
                break;
            }
            v.push(next);
        }
        Self { levels: v }
    }
}

/// A detected corner at a pixel centre, with its Shi–Tomasi score.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Corner {
    pub x: f64,
    pub y: f64,
    pub score: f64,
}

/// The Bresenham circle of radius 3 of FAST, clockwise from the top.
const CIRCLE: [(i32, i32); 16] = [
    (0, -3),
    (1, -3),
    (2, -2),
    (3, -1),
    (3, 0),
    (3, 1),
    (2, 2),
    (1, 3),
    (0, 3),
    (-1, 3),
    (-2, 2),
    (-3, 1),
    (-3, 0),
    (-3, -1),
    (-2, -2),
    (-1, -3),
];

/// FAST-9: nine contiguous circle pixels all brighter than p + t, or all darker than p − t.
fn is_fast9(img: &[u8], w: usize, x: usize, y: usize, t: i16) -> bool {
    let p = img[y * w + x] as i16;
    let at =
        |(dx, dy): (i32, i32)| img[(y as i32 + dy) as usize * w + (x as i32 + dx) as usize] as i16;
    // 9 contiguous of the 16 hold at least 2 of the 4 compass points
    // (0, 4, 8, 12): with fewer than 2 brighter and 2 darker there, the
    // pixel is no corner. An exact test, and most pixels end here.
    let compass = [CIRCLE[0], CIRCLE[4], CIRCLE[8], CIRCLE[12]].map(at);
    let bright = compass.iter().filter(|&&q| q > p + t).count();
    let dark = compass.iter().filter(|&&q| q < p - t).count();
    if bright < 2 && dark < 2 {
        return false;
    }
    let mut ring = [0i8; 16];
    for (k, &d) in CIRCLE.iter().enumerate() {
        let q = at(d);
        ring[k] = if q > p + t {
            1
        } else if q < p - t {
            -1
        } else {
            0
        };
    }
    for sign in [1i8, -1] {
        let mut run = 0;
        // twice round, so that an arc across the start counts whole
        for k in 0..32 {
            if ring[k % 16] == sign {
                run += 1;
                if run >= 9 {
                    return true;
                }
            } else {
                run = 0;
            }
        }
    }
    false
}

/// The smaller eigenvalue of the structure tensor over a (2r+1)² window:
/// how well a window is tracked by Lucas–Kanade (Shi and Tomasi).
fn min_eigen(img: &[u8], w: usize, x: usize, y: usize, r: usize) -> f64 {
    let (mut xx, mut xy, mut yy) = (0.0, 0.0, 0.0);
    for j in y - r..=y + r {
        for i in x - r..=x + r {
            let gx = (img[j * w + i + 1] as f64 - img[j * w + i - 1] as f64) * 0.5;
            let gy = (img[(j + 1) * w + i] as f64 - img[(j - 1) * w + i] as f64) * 0.5;
            xx += gx * gx;
            xy += gx * gy;
            yy += gy * gy;
        }
    }
    let n = ((2 * r + 1) * (2 * r + 1)) as f64;
    let (a, b, c) = (xx / n, xy / n, yy / n);
    0.5 * (a + c - ((a - c) * (a - c) + 4.0 * b * b).sqrt())
}

/// How corners are detected and spread.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DetectConfig {
    /// FAST's brightness threshold [gray levels].
    pub fast_threshold: u8,
    /// The least Shi–Tomasi score [gray levels²].
    pub min_score: f64,
    /// One corner at most per cell of this side [px].
    pub cell_px: usize,
    /// Pixels kept clear at the border (the tracker's window needs room).
    pub border_px: usize,
}

impl Default for DetectConfig {
    fn default() -> Self {
        Self {
            fast_threshold: 10,
            min_score: 20.0,
            cell_px: 24,
            border_px: 16,
        }
    }
}

/// FAST-9 corners, the best-scored one per grid cell, skipping cells where
/// `occupied` says a tracked point already is. Best first.
pub fn detect(
    img: &[u8],
    width: usize,
    height: usize,
    cfg: &DetectConfig,
    occupied: &dyn Fn(usize, usize) -> bool,
) -> Vec<Corner> {
    let b = cfg.border_px.max(4);
    if width <= 2 * b || height <= 2 * b {
        return Vec::new();
    }
    let cell = cfg.cell_px.max(1);
    let (cw, ch) = (width.div_ceil(cell), height.div_ceil(cell));
    let mut best: Vec<Option<Corner>> = vec![None; cw * ch];
    let t = cfg.fast_threshold as i16;
    for y in b..height - b {
        for x in b..width - b {
            let (ci, cj) = (x / cell, y / cell);
            if occupied(ci, cj) || !is_fast9(img, width, x, y, t) {
                continue;
            }
            let score = min_eigen(img, width, x, y, 2);
            if score < cfg.min_score {
                continue;
            }
            let slot = &mut best[cj * cw + ci];
            if slot.is_none_or(|c| score > c.score) {
                *slot = Some(Corner {
                    x: x as f64,
                    y: y as f64,
                    score,
                });
            }
        }
    }
    let mut v: Vec<Corner> = best.into_iter().flatten().collect();
    v.sort_by(|a, b| b.score.total_cmp(&a.score));
    v
}

/// How points are tracked.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KltConfig {
    /// The window is (2·half + 1)² pixels at each level.
    pub half_window: usize,
    pub max_iterations: usize,
    /// Stop when an update is under this [px].
    pub epsilon_px: f64,
    /// A track whose mean absolute residual exceeds this is lost [gray levels].
    pub max_residual: f32,
}

impl Default for KltConfig {
    fn default() -> Self {
        Self {
            half_window: 7,
            max_iterations: 20,
            epsilon_px: 0.005,
            max_residual: 12.0,
        }
    }
}

/// Tracks the point at `from` in `prev` into `next`, starting at `guess`
/// (level-0 pixels). None when it leaves the image, the window has no
/// texture, or the match is poor.
pub fn track(
    prev: &Pyramid,
    next: &Pyramid,
    from: (f64, f64),
    guess: (f64, f64),
    cfg: &KltConfig,
) -> Option<(f64, f64)> {
    let levels = prev.levels.len().min(next.levels.len());
    let r = cfg.half_window as i64;
    let side = (2 * r + 1) as usize;
    let mut tmpl = vec![0f32; side * side];
    let mut gx = vec![0f32; side * side];
    let mut gy = vec![0f32; side * side];
    // the guess's offset, carried down the pyramid (Bouguet's g)
    let mut g = (0.0, 0.0);
    let mut last_residual = f32::INFINITY;
    let inside = |im: &Plane, x: f64, y: f64| {
        let m = (r + 2) as f64;
        x >= m && y >= m && x < im.width as f64 - m && y < im.height as f64 - m
    };
    // start at the coarsest level whose window fits round both ends: a
    // point near the border skips the levels where it would not
    let fits = |level: usize| {
        let s = (1u64 << level) as f64;
        inside(&prev.levels[level], from.0 / s, from.1 / s)
            && inside(&next.levels[level], guess.0 / s, guess.1 / s)
    };
    let top = (0..levels).rev().find(|&l| fits(l))?;
    for level in (0..=top).rev() {
        let s = (1u64 << level) as f64;
        let (a, b) = (&prev.levels[level], &next.levels[level]);
        let p = (from.0 / s, from.1 / s);
        if !inside(a, p.0, p.1) {
            return None;
        }
        if level == top {
            g = ((guess.0 - from.0) / s, (guess.1 - from.1) / s);
        }
        // the template and its gradients, by central differences
        let (mut xx, mut xy, mut yy) = (0.0f64, 0.0f64, 0.0f64);
        for j in -r..=r {
            for i in -r..=r {
                let (x, y) = (p.0 + i as f64, p.1 + j as f64);
                let k = (j + r) as usize * side + (i + r) as usize;
                tmpl[k] = a.sample(x, y);
                gx[k] = 0.5 * (a.sample(x + 1.0, y) - a.sample(x - 1.0, y));
                gy[k] = 0.5 * (a.sample(x, y + 1.0) - a.sample(x, y - 1.0));
                xx += (gx[k] * gx[k]) as f64;
                xy += (gx[k] * gy[k]) as f64;
                yy += (gy[k] * gy[k]) as f64;
            }
        }
        let det = xx * yy - xy * xy;
        let n = (side * side) as f64;
        let min_eig = 0.5 * (xx + yy - ((xx - yy) * (xx - yy) + 4.0 * xy * xy).sqrt()) / n;
        if det <= 0.0 || min_eig < 1e-3 {
            return None;
        }
        let mut d = (0.0, 0.0);
        for _ in 0..cfg.max_iterations {
            let q = (p.0 + g.0 + d.0, p.1 + g.1 + d.1);
            if !inside(b, q.0, q.1) {
                return None;
            }
            let (mut bx, mut by) = (0.0f64, 0.0f64);
            let mut res = 0.0f32;
            for j in -r..=r {
                for i in -r..=r {
                    let k = (j + r) as usize * side + (i + r) as usize;
                    let e = tmpl[k] - b.sample(q.0 + i as f64, q.1 + j as f64);
                    res += e.abs();
                    bx += (e * gx[k]) as f64;
                    by += (e * gy[k]) as f64;
                }
            }
            last_residual = res / (side * side) as f32;
            let step = ((yy * bx - xy * by) / det, (xx * by - xy * bx) / det);
            d = (d.0 + step.0, d.1 + step.1);
            if step.0 * step.0 + step.1 * step.1 < cfg.epsilon_px * cfg.epsilon_px {
                break;
            }
        }
        if level > 0 {
            g = (2.0 * (g.0 + d.0), 2.0 * (g.1 + d.1));
        } else {
            g = (g.0 + d.0, g.1 + d.1);
        }
    }
    let end = (from.0 + g.0, from.1 + g.1);
    (last_residual <= cfg.max_residual && end.0.is_finite() && end.1.is_finite()).then_some(end)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A smooth blob pattern with corners: squares of two grays, blurred.
    fn squares(w: usize, h: usize, dx: f64, dy: f64) -> Vec<u8> {
        let mut v = vec![0u8; w * h];
        for y in 0..h {
            for x in 0..w {
                let (fx, fy) = ((x as f64 - dx) / 20.0, (y as f64 - dy) / 20.0);
                let s = |t: f64| (((t * std::f64::consts::PI).sin()) * 3.0).tanh();
                v[y * w + x] = (128.0 + 90.0 * s(fx) * s(fy)) as u8;
            }
        }
        v
    }

    #[test]
    fn corners_are_found_where_squares_meet_and_tracked_by_a_known_shift() {
        let (w, h) = (200, 160);
        let a = squares(w, h, 0.0, 0.0);
        let corners = detect(&a, w, h, &DetectConfig::default(), &|_, _| false);
        assert!(corners.len() >= 10, "{} corners", corners.len());
        // every corner sits near a grid crossing (multiples of 20 px); at
        // an X-junction FAST fires a few pixels off its centre, where the
        // circle's arc of one sign is longest
        for c in &corners {
            let off = |t: f64| (t / 20.0 - (t / 20.0).round()).abs() * 20.0;
            assert!(off(c.x) <= 3.0 && off(c.y) <= 3.0, "{c:?}");
        }
        let (sx, sy) = (3.3, -2.6);
        let b = squares(w, h, sx, sy);
        let pa = Pyramid::new(Plane::of_u8(w, h, &a), 3);
        let pb = Pyramid::new(Plane::of_u8(w, h, &b), 3);
        let mut tracked = 0;
        for c in &corners {
            if let Some((x, y)) = track(&pa, &pb, (c.x, c.y), (c.x, c.y), &KltConfig::default()) {
                tracked += 1;
                assert!(
                    (x - c.x - sx).abs() < 0.1 && (y - c.y - sy).abs() < 0.1,
                    "{c:?} → ({x}, {y})"
                );
            }
        }
        assert!(
            tracked * 10 >= corners.len() * 8,
            "{tracked} of {}",
            corners.len()
        );
    }

    #[test]
    fn a_flat_image_has_no_corners_and_nothing_to_track() {
        let (w, h) = (120, 100);
        let a = vec![128u8; w * h];
        assert!(detect(&a, w, h, &DetectConfig::default(), &|_, _| false).is_empty());
        let p = Pyramid::new(Plane::of_u8(w, h, &a), 3);
        assert_eq!(
            track(&p, &p, (60.0, 50.0), (60.0, 50.0), &KltConfig::default()),
            None
        );
    }
}
