//! The camera pose from map points and their pixels: P3P (Grunert's
//! distances, the quartic built by polynomial elimination), RANSAC over it,
//! and a Gauss–Newton refinement of the reprojection error on the inliers
//! (the motion-only bundle adjustment of ORB-SLAM's tracking).
//!
//! A pose is (R, t) with x_c = R·x_w + t, the camera frame OpenCV's.

use crate::rng::Pcg64;
use nalgebra::{Matrix2x6, Matrix3, Matrix4, Matrix6, Rotation3, Vector2, Vector3, Vector6};
use rand_core::RngCore;

/// Intrinsics as the solver needs them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Intrinsics {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    /// The unit bearing of pixel (u, v).
    pub fn bearing(&self, u: f64, v: f64) -> Vector3<f64> {
        Vector3::new((u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0).normalize()
    }

    pub fn project(&self, q: &Vector3<f64>) -> Option<Vector2<f64>> {
        (q.z > 1e-9)
            .then(|| Vector2::new(self.fx * q.x / q.z + self.cx, self.fy * q.y / q.z + self.cy))
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    pub r: Matrix3<f64>,
    pub t: Vector3<f64>,
}

impl Pose {
    pub fn apply(&self, x: &Vector3<f64>) -> Vector3<f64> {
        self.r * x + self.t
    }
}

/// Real roots of c[0] + c[1]·x + … + c[4]·x⁴, by the companion matrix's
/// eigenvalues polished with Newton's method.
fn quartic_roots(c: [f64; 5]) -> Vec<f64> {
    if c[4].abs() < 1e-14 * c.iter().fold(0.0f64, |m, x| m.max(x.abs())) {
        return Vec::new();
    }
    let a: Vec<f64> = c.iter().map(|x| x / c[4]).collect();
    let mut m = Matrix4::zeros();
    for i in 1..4 {
        m[(i, i - 1)] = 1.0;
    }
    for i in 0..4 {
        m[(i, 3)] = -a[i];
    }
    let eval = |x: f64| {
        let p = (((a[4] * x + a[3]) * x + a[2]) * x + a[1]) * x + a[0];
        let dp = ((4.0 * a[4] * x + 3.0 * a[3]) * x + 2.0 * a[2]) * x + a[1];
        (p, dp)
    };
    m.complex_eigenvalues()
        .iter()
        .filter(|z| z.im.abs() <= 1e-6 * (1.0 + z.re.abs()))
        .map(|z| {
            let mut x = z.re;
            for _ in 0..5 {
                let (p, dp) = eval(x);
                if dp == 0.0 {
                    break;
                }
                x -= p / dp;
            }
            x
        })
        .filter(|x| x.is_finite())
        .collect()
}

fn mul(a: &[f64], b: &[f64]) -> Vec<f64> {
    let mut out = vec![0.0; a.len() + b.len() - 1];
    for (i, x) in a.iter().enumerate() {
        for (j, y) in b.iter().enumerate() {
            out[i + j] += x * y;
        }
    }
    out
}

fn add(a: &[f64], b: &[f64], k: f64) -> Vec<f64> {
    let mut out = vec![0.0; a.len().max(b.len())];
    for (i, x) in a.iter().enumerate() {
        out[i] += x;
    }
    for (i, y) in b.iter().enumerate() {
        out[i] += k * y;
    }
    out
}

/// Every pose that maps the three world points onto the three unit
/// bearings (up to four).
///
/// With s_i the distances along the bearings, s₂ = u·s₁ and s₃ = v·s₁, the
/// law of cosines gives three equations in (s₁, u, v). Subtracting two of
/// them makes u rational in v, u = N(v)/D(v), and the third becomes the
/// quartic c²(v² − 2v cos β + 1)D² − b²(D² + N² − 2 cos γ·N·D) = 0.
pub fn p3p(bearings: &[Vector3<f64>; 3], world: &[Vector3<f64>; 3]) -> Vec<Pose> {
    let [f1, f2, f3] = bearings;
    let [x1, x2, x3] = world;
    let (ca, cb, cg) = (f2.dot(f3), f1.dot(f3), f1.dot(f2));
    let a2 = (x2 - x3).norm_squared();
    let b2 = (x1 - x3).norm_squared();
    let c2 = (x1 - x2).norm_squared();
    if a2 < 1e-18 || b2 < 1e-18 || c2 < 1e-18 {
        return Vec::new();
    }
    let k = a2 - c2;
    // polynomials in v, lowest power first
    let n = [k + b2, -2.0 * k * cb, k - b2];
    let d = [2.0 * b2 * cg, -2.0 * b2 * ca];
    let q1 = [1.0, -2.0 * cb, 1.0];
    let d2 = mul(&d, &d);
    let lhs = mul(&mul(&q1, &d2), &[c2]);
    let nn = mul(&n, &n);
    let nd = mul(&n, &d);
    let rhs = add(&add(&d2, &nn, 1.0), &nd, -2.0 * cg);
    let poly = add(&lhs, &rhs, -b2);
    let c = [poly[0], poly[1], poly[2], poly[3], poly[4]];
    let mut out = Vec::new();
    for v in quartic_roots(c) {
        let den = d[0] + d[1] * v;
        if den.abs() < 1e-12 {
            continue;
        }
        let u = (n[0] + n[1] * v + n[2] * v * v) / den;
        let q = 1.0 + v * v - 2.0 * v * cb;
        if q <= 0.0 || u <= 0.0 || v <= 0.0 {
            continue;
        }
        let s1 = (b2 / q).sqrt();
        let cam = [f1 * s1, f2 * (u * s1), f3 * (v * s1)];
        let (_, r, t) = crate::vision::tum::umeyama(world, &cam, false);
        if r.iter().chain(t.iter()).all(|x| x.is_finite()) {
            out.push(Pose { r, t });
        }
    }
    out
}

/// One correspondence: a map point and the pixel where it is seen.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Match {
    pub world: Vector3<f64>,
    pub pixel: Vector2<f64>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RansacConfig {
    pub iterations: usize,
    /// An inlier reprojects within this [px].
    pub threshold_px: f64,
    /// The least inliers of a pose.
    pub min_inliers: usize,
}

impl Default for RansacConfig {
    fn default() -> Self {
        Self {
            iterations: 60,
            threshold_px: 2.0,
            min_inliers: 12,
        }
    }
}

fn reproj_sq(k: &Intrinsics, pose: &Pose, m: &Match) -> f64 {
    k.project(&pose.apply(&m.world))
        .map_or(f64::INFINITY, |p| (p - m.pixel).norm_squared())
}

fn inliers_of(k: &Intrinsics, pose: &Pose, ms: &[Match], thr2: f64) -> Vec<bool> {
    ms.iter().map(|m| reproj_sq(k, pose, m) <= thr2).collect()
}

/// RANSAC over P3P, with `prior` (the predicted pose) as one more
/// hypothesis, then refinement on the inliers. None when no pose has
/// `min_inliers`. Returns the pose and each match's inlier flag.
pub fn ransac(
    k: &Intrinsics,
    ms: &[Match],
    prior: Option<&Pose>,
    cfg: &RansacConfig,
    rng: &mut Pcg64,
) -> Option<(Pose, Vec<bool>)> {
    if ms.len() < cfg.min_inliers.max(4) {
        return None;
    }
    let thr2 = cfg.threshold_px * cfg.threshold_px;
    let bearings: Vec<Vector3<f64>> = ms.iter().map(|m| k.bearing(m.pixel.x, m.pixel.y)).collect();
    let mut best: Option<(usize, Pose)> = None;
    let consider = |pose: Pose, best: &mut Option<(usize, Pose)>| {
        let n = inliers_of(k, &pose, ms, thr2)
            .iter()
            .filter(|x| **x)
            .count();
        if best.as_ref().is_none_or(|(b, _)| n > *b) {
            *best = Some((n, pose));
        }
    };
    if let Some(p) = prior {
        consider(*p, &mut best);
    }
    let len = ms.len() as u64;
    for _ in 0..cfg.iterations {
        let mut idx = [0usize; 3];
        let mut i = 0;
        while i < 3 {
            let c = (rng.next_u64() % len) as usize;
            if !idx[..i].contains(&c) {
                idx[i] = c;
                i += 1;
            }
        }
        let b = [bearings[idx[0]], bearings[idx[1]], bearings[idx[2]]];
        let w = [ms[idx[0]].world, ms[idx[1]].world, ms[idx[2]].world];
        for pose in p3p(&b, &w) {
            consider(pose, &mut best);
        }
    }
    let (n, pose) = best?;
    if n < cfg.min_inliers {
        return None;
    }
    let mut inl = inliers_of(k, &pose, ms, thr2);
    let mut pose = refine(k, ms, &inl, &pose);
    // once more on the refined pose's inliers
    inl = inliers_of(k, &pose, ms, thr2);
    pose = refine(k, ms, &inl, &pose);
    inl = inliers_of(k, &pose, ms, thr2);
    (inl.iter().filter(|x| **x).count() >= cfg.min_inliers).then_some((pose, inl))
}

/// Gauss–Newton on the inliers' reprojection error, Huber-weighted, over a
/// left perturbation of the pose: x_c ← exp([δω]×)·x_c + δt.
pub fn refine(k: &Intrinsics, ms: &[Match], inlier: &[bool], start: &Pose) -> Pose {
    const HUBER_PX: f64 = 1.0;
    let mut pose = *start;
    for _ in 0..8 {
        let mut h = Matrix6::<f64>::zeros();
        let mut g = Vector6::<f64>::zeros();
        for (m, _) in ms.iter().zip(inlier).filter(|(_, i)| **i) {
            let q = pose.apply(&m.world);
            if q.z <= 1e-9 {
                continue;
            }
            let (iz, x, y) = (1.0 / q.z, q.x, q.y);
            let e = Vector2::new(k.fx * x * iz + k.cx, k.fy * y * iz + k.cy) - m.pixel;
            let jp = nalgebra::Matrix2x3::new(
                k.fx * iz,
                0.0,
                -k.fx * x * iz * iz,
                0.0,
                k.fy * iz,
                -k.fy * y * iz * iz,
            );
            let skew = Matrix3::new(0.0, -q.z, q.y, q.z, 0.0, -q.x, -q.y, q.x, 0.0);
            let mut j = Matrix2x6::<f64>::zeros();
            j.fixed_view_mut::<2, 3>(0, 0).copy_from(&(jp * (-skew)));
            j.fixed_view_mut::<2, 3>(0, 3).copy_from(&jp);
            let norm = e.norm();
            let w = if norm <= HUBER_PX {
                1.0
            } else {
                HUBER_PX / norm
            };
            h += j.transpose() * j * w;
            g += j.transpose() * e * w;
        }
        let Some(chol) = h.cholesky() else {
            break;
        };
        let dx = -chol.solve(&g);
        let rot = Rotation3::new(Vector3::new(dx[0], dx[1], dx[2]));
        pose = Pose {
            r: rot * pose.r,
            t: rot * pose.t + Vector3::new(dx[3], dx[4], dx[5]),
        };
        if dx.norm() < 1e-10 {
            break;
        }
    }
    // keep R a rotation despite rounding
    let svd = pose.r.svd(true, true);
    if let (Some(u), Some(vt)) = (svd.u, svd.v_t) {
        pose.r = u * vt;
    }
    pose
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::pcg;
    use nalgebra::Unit;

    fn uniform(rng: &mut Pcg64, a: f64, b: f64) -> f64 {
        a + (b - a) * ((rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64)
    }

    fn random_pose(rng: &mut Pcg64) -> Pose {
        let axis = Unit::new_normalize(Vector3::new(
            uniform(rng, -1.0, 1.0),
            uniform(rng, -1.0, 1.0),
            uniform(rng, -1.0, 1.0),
        ));
        let r = Rotation3::from_axis_angle(&axis, uniform(rng, -1.0, 1.0)).into_inner();
        let t = Vector3::new(
            uniform(rng, -0.5, 0.5),
            uniform(rng, -0.5, 0.5),
            uniform(rng, 1.0, 3.0),
        );
        Pose { r, t }
    }

    /// A world point in front of `pose`.
    fn point_seen(rng: &mut Pcg64, pose: &Pose) -> Vector3<f64> {
        let q = Vector3::new(
            uniform(rng, -1.0, 1.0),
            uniform(rng, -0.8, 0.8),
            uniform(rng, 1.0, 4.0),
        );
        pose.r.transpose() * (q - pose.t)
    }

    const K: Intrinsics = Intrinsics {
        fx: 525.0,
        fy: 525.0,
        cx: 319.5,
        cy: 239.5,
    };

    #[test]
    fn p3p_finds_the_true_pose_among_its_solutions() {
        let mut rng = pcg(7, 1);
        for _ in 0..200 {
            let pose = random_pose(&mut rng);
            let w = [(); 3].map(|_| point_seen(&mut rng, &pose));
            let b = w.map(|x| pose.apply(&x).normalize());
            let sols = p3p(&b, &w);
            assert!(!sols.is_empty() && sols.len() <= 4);
            let err = sols
                .iter()
                .map(|s| (s.r - pose.r).norm() + (s.t - pose.t).norm())
                .fold(f64::INFINITY, f64::min);
            assert!(
                err < 1e-6,
                "closest of {} solutions is {err} off",
                sols.len()
            );
            // every solution maps the three points onto their bearings
            for s in &sols {
                for (x, f) in w.iter().zip(&b) {
                    assert!((s.apply(x).normalize() - f).norm() < 1e-6);
                }
            }
        }
    }

    #[test]
    fn ransac_recovers_the_pose_through_outliers_and_pixel_noise() {
        let mut rng = pcg(11, 1);
        for _ in 0..20 {
            let pose = random_pose(&mut rng);
            let mut ms = Vec::new();
            let mut truth = Vec::new();
            for i in 0..80 {
                let x = point_seen(&mut rng, &pose);
                let mut p = K.project(&pose.apply(&x)).unwrap();
                let outlier = i % 10 < 3;
                if outlier {
                    p += Vector2::new(
                        uniform(&mut rng, 20.0, 80.0),
                        uniform(&mut rng, -80.0, -20.0),
                    );
                } else {
                    p += Vector2::new(uniform(&mut rng, -0.3, 0.3), uniform(&mut rng, -0.3, 0.3));
                }
                ms.push(Match { world: x, pixel: p });
                truth.push(!outlier);
            }
            let (got, inl) = ransac(&K, &ms, None, &RansacConfig::default(), &mut rng).unwrap();
            assert_eq!(inl, truth);
            let centre = |p: &Pose| -(p.r.transpose() * p.t);
            assert!(
                (centre(&got) - centre(&pose)).norm() < 5e-3,
                "{:?}",
                centre(&got) - centre(&pose)
            );
            assert!((got.r - pose.r).norm() < 2e-3);
        }
    }

    #[test]
    fn too_few_matches_give_no_pose() {
        let mut rng = pcg(3, 1);
        let pose = random_pose(&mut rng);
        let ms: Vec<Match> = (0..8)
            .map(|_| {
                let x = point_seen(&mut rng, &pose);
                Match {
                    world: x,
                    pixel: K.project(&pose.apply(&x)).unwrap(),
                }
            })
            .collect();
        assert!(ransac(&K, &ms, None, &RansacConfig::default(), &mut rng).is_none());
    }
}
