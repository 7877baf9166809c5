//! TUM trajectories (`timestamp tx ty tz qx qy qz qw`, `#` comments), as the
//! TUM RGB-D benchmark, ORB-SLAM's `CameraTrajectory.txt` and `evo` write
//! them, and the evaluation of one against another: the absolute
//! trajectory error (ATE) and the relative pose error (RPE), as `evo_ape`
//! and `evo_rpe` compute them on the translation part.

use nalgebra::{Isometry3, Matrix3, Quaternion, Translation3, UnitQuaternion, Vector3};
use serde::Serialize;
use std::fmt::Write;

/// One pose of a trajectory: the camera's pose in the trajectory's frame at
/// time `t` [s].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StampedPose {
    pub t: f64,
    pub pose: Isometry3<f64>,
}

/// What is wrong with a TUM file, and where.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum TumError {
    #[error("line {line}: expected 8 numbers (timestamp tx ty tz qx qy qz qw), got {got}")]
    Fields { line: usize, got: usize },
    #[error("line {line}: field `{field}` is `{text}`, not a finite number")]
    Number {
        line: usize,
        field: &'static str,
        text: String,
    },
    #[error("line {line}: the quaternion (qx qy qz qw) has norm {norm}, not 1")]
    Quaternion { line: usize, norm: f64 },
    #[error("line {line}: timestamp {t} is not after the previous one, {prev}")]
    Order { line: usize, t: f64, prev: f64 },
    #[error("line {line}: tracking state `{state}` is not ok, lost or uninitialised")]
    Tracking { line: usize, state: String },
    #[error("line {line}: expected timestamp tx ty tz qx qy qz qw [state], got {got} words")]
    Words { line: usize, got: usize },
    #[error("line {line}: timestamp {t} is before the flight")]
    BeforeFlight { line: usize, t: f64 },
}

const FIELDS: [&str; 8] = ["timestamp", "tx", "ty", "tz", "qx", "qy", "qz", "qw"];

/// Parses a TUM trajectory. Blank lines and `#` comments are skipped; a
/// quaternion must have unit norm within 1e-3 (it is then normalised), and
/// timestamps must increase.
pub fn parse(text: &str) -> Result<Vec<StampedPose>, TumError> {
    let mut out: Vec<StampedPose> = Vec::new();
    for (i, raw) in text.lines().enumerate() {
        let line = i + 1;
        let l = raw.split('#').next().unwrap_or("").trim();
        if l.is_empty() {
            continue;
        }
        let words: Vec<&str> = l.split_whitespace().collect();
        if words.len() != 8 {
            return Err(TumError::Fields {
                line,
                got: words.len(),
            });
        }
        let p = pose_of_words(line, &words)?;
        if let Some(prev) = out.last() {
            if p.t <= prev.t {
                return Err(TumError::Order {
                    line,
                    t: p.t,
                    prev: prev.t,
                });
            }
        }
        out.push(p);
    }
    Ok(out)
}

/// The pose of one line's eight words (`timestamp tx ty tz qx qy qz qw`):
/// finite numbers, and a quaternion of unit norm within 1e-3, normalised.
pub fn pose_of_words(line: usize, words: &[&str]) -> Result<StampedPose, TumError> {
    if words.len() != 8 {
        return Err(TumError::Fields {
            line,
            got: words.len(),
        });
    }
    let mut v = [0f64; 8];
    for (k, w) in words.iter().enumerate() {
        v[k] = w
            .parse::<f64>()
            .ok()
            .filter(|x| x.is_finite())
            .ok_or_else(|| TumError::Number {
                line,
                field: FIELDS[k],
                text: w.to_string(),
            })?;
    }
    let q = Quaternion::new(v[7], v[4], v[5], v[6]);
    let norm = q.norm();
    if (norm - 1.0).abs() > 1e-3 {
        return Err(TumError::Quaternion { line, norm });
    }
    Ok(StampedPose {
        t: v[0],
        pose: Isometry3::from_parts(
            Translation3::new(v[1], v[2], v[3]),
            UnitQuaternion::from_quaternion(q),
        ),
    })
}

/// Writes a TUM trajectory, with a comment line first.
pub fn write(poses: &[StampedPose], comment: &str) -> String {
    let mut s = String::new();
    for c in comment.lines() {
        let _ = writeln!(s, "# {c}");
    }
    let _ = writeln!(s, "# timestamp tx ty tz qx qy qz qw");
    for p in poses {
        let t = p.pose.translation.vector;
        let q = p.pose.rotation.quaternion();
        let _ = writeln!(
            s,
            "{:.6} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9} {:.9}",
            p.t, t.x, t.y, t.z, q.i, q.j, q.k, q.w
        );
    }
    s
}

/// Pairs each estimated pose with the reference pose nearest in time, at
/// most `max_diff` [s] apart, each reference pose used once (evo's
/// `associate_trajectories`, offset 0). Returns index pairs (reference,
/// estimate) in time order.
pub fn associate(
    reference: &[StampedPose],
    estimate: &[StampedPose],
    max_diff: f64,
) -> Vec<(usize, usize)> {
    let mut pairs = Vec::new();
    let mut used = vec![false; reference.len()];
    for (j, e) in estimate.iter().enumerate() {
        // reference is sorted: the nearest is at the insertion point or before it
        let k = reference.partition_point(|r| r.t < e.t);
        let best = [k.checked_sub(1), Some(k)]
            .into_iter()
            .flatten()
            .filter(|&i| i < reference.len() && !used[i])
            .min_by(|&a, &b| {
                (reference[a].t - e.t)
                    .abs()
                    .total_cmp(&(reference[b].t - e.t).abs())
            });
        if let Some(i) = best.filter(|&i| (reference[i].t - e.t).abs() <= max_diff) {
            used[i] = true;
            pairs.push((i, j));
        }
    }
    pairs
}

/// How an estimate is aligned to the reference before the ATE.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Align {
    /// None: both are in one frame already (evo_ape without `-a`).
    None,
    /// A rigid motion, by Umeyama's method (`-a`).
    Se3,
    /// A rigid motion and a scale (`-as`): monocular, up to scale.
    Sim3,
}

/// The statistics evo prints for an error series.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Stats {
    pub count: usize,
    pub rmse: f64,
    pub mean: f64,
    pub median: f64,
    pub std: f64,
    pub min: f64,
    pub max: f64,
    pub sse: f64,
}

impl Stats {
    pub fn of(e: &[f64]) -> Option<Self> {
        if e.is_empty() {
            return None;
        }
        let n = e.len() as f64;
        let sse: f64 = e.iter().map(|x| x * x).sum();
        let mean = e.iter().sum::<f64>() / n;
        // evo's std is numpy's: the population standard deviation
        let var = e.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n;
        let mut s = e.to_vec();
        s.sort_by(f64::total_cmp);
        let median = hoverguard_runtime::hist::quantile(&s, 0.5);
        Some(Self {
            count: e.len(),
            rmse: (sse / n).sqrt(),
            mean,
            median,
            std: var.sqrt(),
            min: s[0],
            max: s[s.len() - 1],
            sse,
        })
    }
}

/// The means of two point sets, their cross-covariance and the variance
/// of `from` (Umeyama 1991, eqs. 34–38).
struct Moments {
    mx: Vector3<f64>,
    my: Vector3<f64>,
    cov: Matrix3<f64>,
    var: f64,
}

fn moments(from: &[Vector3<f64>], to: &[Vector3<f64>]) -> Moments {
    let n = from.len().max(1) as f64;
    let mx = from.iter().sum::<Vector3<f64>>() / n;
    let my = to.iter().sum::<Vector3<f64>>() / n;
    let mut cov = Matrix3::zeros();
    let mut var = 0.0;
    for (x, y) in from.iter().zip(to) {
        cov += (y - my) * (x - mx).transpose();
        var += (x - mx).norm_squared();
    }
    Moments {
        mx,
        my,
        cov: cov / n,
        var: var / n,
    }
}

type Similarity = (f64, Matrix3<f64>, Vector3<f64>);

fn solve(
    m: &Moments,
    svd: &nalgebra::SVD<f64, nalgebra::U3, nalgebra::U3>,
    scale: bool,
) -> Similarity {
    let (u, vt) = (svd.u.expect("asked for U"), svd.v_t.expect("asked for Vᵀ"));
    let mut s_mat = Matrix3::identity();
    if (u.determinant() * vt.determinant()) < 0.0 {
        s_mat[(2, 2)] = -1.0;
    }
    let r = u * s_mat * vt;
    let c = if scale && m.var > 0.0 {
        (svd.singular_values.component_mul(&s_mat.diagonal())).sum() / m.var
    } else {
        1.0
    };
    let t = m.my - c * r * m.mx;
    (c, r, t)
}

/// The similarity (s, R, t) that takes `from` onto `to` in the least-squares
/// sense (Umeyama 1991, eqs. 40–42), with s = 1 unless `scale`.
pub fn umeyama(from: &[Vector3<f64>], to: &[Vector3<f64>], scale: bool) -> Similarity {
    let m = moments(from, to);
    let svd = m.cov.svd(true, true);
    solve(&m, &svd, scale)
}

/// An alignment asked of positions that span fewer than two dimensions
/// (every height-only trajectory): its rotation about their line is any.
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
#[error("Degenerate covariance rank, Umeyama alignment is not possible")]
pub struct DegenerateAlignment {
    /// The cross-covariance's singular values above machine epsilon.
    pub rank: usize,
}

/// [`umeyama`], refused as evo refuses it: when fewer than two singular
/// values of the cross-covariance exceed machine epsilon.
pub fn umeyama_checked(
    from: &[Vector3<f64>],
    to: &[Vector3<f64>],
    scale: bool,
) -> Result<Similarity, DegenerateAlignment> {
    let m = moments(from, to);
    let svd = m.cov.svd(true, true);
    let rank = svd
        .singular_values
        .iter()
        .filter(|&&d| d > f64::EPSILON)
        .count();
    if rank < 2 {
        return Err(DegenerateAlignment { rank });
    }
    Ok(solve(&m, &svd, scale))
}

/// The ATE: after association and alignment, the distance between each
/// reference position and its estimated one [m].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Ate {
    pub align: Align,
    pub scale: f64,
    pub pairs: usize,
    pub stats: Option<Stats>,
}

/// The ATE after `align`; an alignment of positions that span fewer than
/// two dimensions is refused, as evo refuses it.
pub fn ate(
    reference: &[StampedPose],
    estimate: &[StampedPose],
    max_diff: f64,
    align: Align,
) -> Result<Ate, DegenerateAlignment> {
    let pairs = associate(reference, estimate, max_diff);
    let r: Vec<Vector3<f64>> = pairs
        .iter()
        .map(|&(i, _)| reference[i].pose.translation.vector)
        .collect();
    let e: Vec<Vector3<f64>> = pairs
        .iter()
        .map(|&(_, j)| estimate[j].pose.translation.vector)
        .collect();
    let (s, rot, t) = match align {
        Align::None => (1.0, Matrix3::identity(), Vector3::zeros()),
        Align::Se3 => umeyama_checked(&e, &r, false)?,
        Align::Sim3 => umeyama_checked(&e, &r, true)?,
    };
    let err: Vec<f64> = r
        .iter()
        .zip(&e)
        .map(|(r, e)| (r - (s * rot * e + t)).norm())
        .collect();
    Ok(Ate {
        align,
        scale: s,
        pairs: pairs.len(),
        stats: Stats::of(&err),
    })
}

/// The RPE over `delta` associated poses: for each pair (i, i + delta), the
/// translation of (Q_iᵀQ_{i+Δ})⁻¹(P_iᵀP_{i+Δ}), reference Q, estimate P, the
/// relative motions compared (evo_rpe, `--delta` in frames) [m].
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Rpe {
    pub delta: usize,
    pub pairs: usize,
    pub stats: Option<Stats>,
}

pub fn rpe(
    reference: &[StampedPose],
    estimate: &[StampedPose],
    max_diff: f64,
    delta: usize,
) -> Rpe {
    let pairs = associate(reference, estimate, max_diff);
    let delta = delta.max(1);
    let mut err = Vec::new();
    for k in 0..pairs.len().saturating_sub(delta) {
        let (q0, p0) = (reference[pairs[k].0].pose, estimate[pairs[k].1].pose);
        let (q1, p1) = (
            reference[pairs[k + delta].0].pose,
            estimate[pairs[k + delta].1].pose,
        );
        let dq = q0.inverse() * q1;
        let dp = p0.inverse() * p1;
        err.push((dq.inverse() * dp).translation.vector.norm());
    }
    Rpe {
        delta,
        pairs: err.len(),
        stats: Stats::of(&err),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn traj(n: usize, f: impl Fn(f64) -> Isometry3<f64>) -> Vec<StampedPose> {
        (0..n)
            .map(|i| {
                let t = i as f64 / 15.0;
                StampedPose { t, pose: f(t) }
            })
            .collect()
    }

    /// `r` with every pose mapped by `f`, at the same times.
    fn mapped(
        r: &[StampedPose],
        f: impl Fn(&Isometry3<f64>) -> Isometry3<f64>,
    ) -> Vec<StampedPose> {
        r.iter()
            .map(|p| StampedPose {
                t: p.t,
                pose: f(&p.pose),
            })
            .collect()
    }

    /// A pose with its position mapped by `f`.
    fn moved_by(p: &Isometry3<f64>, f: impl Fn(Vector3<f64>) -> Vector3<f64>) -> Isometry3<f64> {
        Isometry3::from_parts(Translation3::from(f(p.translation.vector)), p.rotation)
    }

    fn wavy(t: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(0.3 * t.sin(), 0.1 * t, 1.0 + 0.5 * (0.7 * t).cos()),
            UnitQuaternion::from_euler_angles(0.1 * t.sin(), -1.45, 0.2 * t),
        )
    }

    #[test]
    fn a_trajectory_survives_writing_and_reading() {
        let a = traj(50, wavy);
        let b = parse(&write(&a, "a test\nof two lines")).unwrap();
        assert_eq!(a.len(), b.len());
        for (x, y) in a.iter().zip(&b) {
            assert!((x.t - y.t).abs() < 1e-6);
            assert!((x.pose.translation.vector - y.pose.translation.vector).norm() < 1e-8);
            assert!(x.pose.rotation.angle_to(&y.pose.rotation) < 1e-7);
        }
    }

    #[test]
    fn bad_lines_are_named() {
        let ok = "1.0 0 0 0 0 0 0 1";
        assert_eq!(parse(&format!("# c\n\n{ok}\n")).unwrap().len(), 1);
        assert_eq!(
            parse("# c\n1.0 0 0 0 0 0 1"),
            Err(TumError::Fields { line: 2, got: 7 })
        );
        assert!(matches!(
            parse("1.0 0 nan 0 0 0 0 1"),
            Err(TumError::Number {
                line: 1,
                field: "ty",
                ..
            })
        ));
        assert!(matches!(
            parse("1.0 0 0 0 0 0 0 2"),
            Err(TumError::Quaternion { line: 1, .. })
        ));
        assert!(matches!(
            parse(&format!("{ok}\n{ok}")),
            Err(TumError::Order { line: 2, .. })
        ));
    }

    #[test]
    fn association_takes_the_nearest_within_max_diff_once() {
        let r = traj(10, wavy);
        let mut e = traj(10, wavy);
        for p in &mut e {
            p.t += 0.004;
        }
        e[3].t += 0.1; // too far from any
        let pairs = associate(&r, &e, 0.01);
        assert_eq!(pairs.len(), 9);
        assert!(pairs.iter().all(|&(i, j)| i == j && j != 3));
    }

    #[test]
    fn the_ate_is_zero_after_alignment_and_the_offset_without() {
        let r = traj(120, wavy);
        let g = Isometry3::from_parts(
            Translation3::new(0.5, -0.2, 0.1),
            UnitQuaternion::from_euler_angles(0.2, -0.1, 0.7),
        );
        let moved = mapped(&r, |p| g * p);
        let a = ate(&r, &moved, 0.01, Align::Se3).unwrap();
        assert_eq!(a.pairs, 120);
        assert!(a.stats.unwrap().rmse < 1e-9);
        // a pure shift, unaligned: every error is the shift
        let shift = Vector3::new(0.0, 0.0, 0.03);
        let up = mapped(&r, |p| moved_by(p, |v| v + shift));
        let s = ate(&r, &up, 0.01, Align::None).unwrap().stats.unwrap();
        assert!((s.rmse - 0.03).abs() < 1e-12 && (s.max - s.min).abs() < 1e-12);
        // a scaled copy: Sim3 finds the scale, SE3 cannot
        let half = mapped(&r, |p| moved_by(p, |v| v * 0.5));
        let sim = ate(&r, &half, 0.01, Align::Sim3).unwrap();
        assert!((sim.scale - 2.0).abs() < 1e-9 && sim.stats.unwrap().rmse < 1e-9);
        assert!(
            ate(&r, &half, 0.01, Align::Se3)
                .unwrap()
                .stats
                .unwrap()
                .rmse
                > 0.01
        );
    }

    #[test]
    fn a_height_only_trajectory_refuses_alignment_as_evo_does() {
        let up = |t: f64| Isometry3::translation(0.0, 0.0, 0.4 + 0.1 * t.sin());
        let r = traj(80, up);
        let e = mapped(&r, |p| moved_by(p, |v| v + Vector3::new(0.0, 0.0, 0.02)));
        for align in [Align::Se3, Align::Sim3] {
            let err = ate(&r, &e, 0.01, align).unwrap_err();
            assert_eq!(err.rank, 1, "{align:?}");
            assert_eq!(
                err.to_string(),
                "Degenerate covariance rank, Umeyama alignment is not possible"
            );
        }
        // unaligned, the ATE is the offset; the RPE needs no alignment
        let a = ate(&r, &e, 0.01, Align::None).unwrap().stats.unwrap();
        assert!((a.rmse - 0.02).abs() < 1e-12);
        assert!(rpe(&r, &e, 0.01, 1).stats.unwrap().max < 1e-12);
        // a plane (rank 2) aligns
        let flat = |t: f64| Isometry3::translation(t.cos(), 0.0, 0.4 + 0.1 * t.sin());
        let r = traj(80, flat);
        assert!(ate(&r, &r, 0.01, Align::Se3).is_ok());
    }

    #[test]
    fn the_rpe_ignores_a_constant_offset_and_sees_a_jump() {
        let r = traj(60, wavy);
        let g = Isometry3::translation(1.0, 2.0, 3.0);
        let moved = mapped(&r, |p| g * p);
        assert!(rpe(&r, &moved, 0.01, 1).stats.unwrap().max < 1e-12);
        // one estimated pose 5 cm off: the two relative motions around it
        let mut jump = r.clone();
        jump[30].pose = moved_by(&jump[30].pose, |v| v + Vector3::new(0.0, 0.0, 0.05));
        let s = rpe(&r, &jump, 0.01, 1).stats.unwrap();
        assert_eq!(s.count, 59);
        assert!((s.max - 0.05).abs() < 1e-9, "{}", s.max);
        assert!((s.sse - 2.0 * 0.05f64.powi(2)).abs() < 1e-12);
    }

    #[test]
    fn stats_are_evo_s() {
        let s = Stats::of(&[1.0, 2.0, 3.0, 4.0]).unwrap();
        assert_eq!(
            (s.count, s.mean, s.median, s.min, s.max, s.sse),
            (4, 2.5, 2.5, 1.0, 4.0, 30.0)
        );
        assert!((s.rmse - 7.5f64.sqrt()).abs() < 1e-12);
        assert!((s.std - 1.25f64.sqrt()).abs() < 1e-12);
    }
}
