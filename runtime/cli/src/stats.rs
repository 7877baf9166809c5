//! Campaign statistics: mean, standard deviation and Student-t intervals.

use serde::Serialize;

#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct RmseStats {
    pub mean: f64,
    pub std: f64,
    pub ci95: [f64; 2],
    pub per_seed: Vec<f64>,
}

pub fn mean(x: &[f64]) -> f64 {
    if x.is_empty() {
        return f64::NAN;
    }
    x.iter().sum::<f64>() / x.len() as f64
}

/// Sample standard deviation (n − 1); 0 for a single value.
pub fn std_dev(x: &[f64]) -> f64 {
    if x.len() < 2 {
        return 0.0;
    }
    let m = mean(x);
    (x.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / (x.len() - 1) as f64).sqrt()
}

/// Two-sided 97.5 % quantile of Student's t with `dof` degrees of freedom.
pub fn t975(dof: usize) -> f64 {
    const T: [f64; 30] = [
        12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160,
        2.145, 2.131, 2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056,
        2.052, 2.048, 2.045, 2.042,
    ];
    match dof {
        0 => f64::NAN,
        1..=30 => T[dof - 1],
        // Cornish–Fisher expansion about z = 1.959964
        d => {
            let z = 1.959_964f64;
            let d = d as f64;
            z + (z.powi(3) + z) / (4.0 * d)
                + (5.0 * z.powi(5) + 16.0 * z.powi(3) + 3.0 * z) / (96.0 * d * d)
        }
    }
}

pub fn rmse_stats(per_seed: Vec<f64>) -> RmseStats {
    let m = mean(&per_seed);
    let s = std_dev(&per_seed);
    let half = if per_seed.len() > 1 {
        t975(per_seed.len() - 1) * s / (per_seed.len() as f64).sqrt()
    } else {
        0.0
    };
    RmseStats {
        mean: m,
        std: s,
        ci95: [m - half, m + half],
        per_seed,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn by_hand() {
        let s = rmse_stats(vec![1.0, 2.0, 3.0, 4.0]);
        assert_eq!(s.mean, 2.5);
        assert!((s.std - (5.0f64 / 3.0).sqrt()).abs() < 1e-12);
        let half = 3.182 * s.std / 2.0;
        assert!(
            (s.ci95[0] - (2.5 - half)).abs() < 1e-12 && (s.ci95[1] - (2.5 + half)).abs() < 1e-12
        );
        // the expansion meets the table smoothly: t(31) just below t(30), above z
        assert!(t975(31) < t975(30) && t975(31) > 1.96 && (t975(1000) - 1.962).abs() < 1e-3);
        let one = rmse_stats(vec![0.5]);
        assert_eq!((one.std, one.ci95), (0.0, [0.5, 0.5]));
    }
}
