//! Fault detection unit (Section 3.4): residual r (eq. 14), its weighted norm
//! J_eval = ‖r‖_W (eq. 15) and the threshold decision (eq. 16).

use nalgebra::Matrix2;
use serde::{Deserialize, Serialize};
use thiserror::Error;

/// How r2 is formed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum R2Form {
    /// r2 = d/dt(y_r) − y_i, as in the authors' model and flight code.
    Derivative,
    /// r2 = y_r − y_i, as eq. 14 prints it (keeps the alarm on).
    AsPrinted,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DetectorConfig {
    /// Weighting matrix W of eq. 15, row-major; symmetric positive-definite.
    pub w: [[f64; 2]; 2],
    /// Threshold J_th of eq. 16.
    pub j_th: f64,
    pub r2_form: R2Form,
}

impl Default for DetectorConfig {
    fn default() -> Self {
        Self {
            w: [[2.0, 0.0], [0.0, 0.5]],
            j_th: 0.2,
            r2_form: R2Form::Derivative,
        }
    }
}

#[derive(Debug, Error, PartialEq)]
pub enum DetectorError {
    #[error("W = {0:?} is not symmetric")]
    NotSymmetric([[f64; 2]; 2]),
    #[error("W = {0:?} is not positive-definite")]
    NotPositiveDefinite([[f64; 2]; 2]),
    #[error("j_th = {0} must be a finite, non-negative number")]
    BadThreshold(f64),
}

#[derive(Clone, Copy, Debug)]
pub struct DetectorInput {
    pub tick: u64,
    /// Shared altimeter sample y_r and its derivative.
    pub y_r: f64,
    pub dy_r: f64,
    /// IMU velocity y_i.
    pub y_i: f64,
    /// SLAM height y_v.
    pub y_v: f64,
    /// The altimeter's sample was non-finite and rejected; y_r, dy_r and y_i
    /// are the last good ones. The alarm goes up.
    pub rejected: bool,
}

/// Output of eq. 14–16 for one evaluation.
#[derive(Clone, Copy, Debug, PartialEq, Default, Serialize, Deserialize)]
pub struct FaultStatus {
    pub r1: f64,
    pub r2: f64,
    pub j_eval: f64,
    /// d_tp of eq. 16: J_eval > J_th.
    pub fault: bool,
}

/// A contiguous run of evaluations with the alarm on: ticks [first, last].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct AlarmEpisode {
    pub first: u64,
    pub last: u64,
}

/// Groups successive alarm decisions into episodes.
#[derive(Clone, Debug, Default)]
pub struct EpisodeTracker {
    done: Vec<AlarmEpisode>,
    pub(crate) open: Option<AlarmEpisode>,
}

impl EpisodeTracker {
    pub fn update(&mut self, tick: u64, fault: bool) {
        match (&mut self.open, fault) {
            (Some(ep), true) => ep.last = tick,
            (None, true) => {
                self.open = Some(AlarmEpisode {
                    first: tick,
                    last: tick,
                })
            }
            (Some(_), false) => self.done.push(self.open.take().expect("open")),
            (None, false) => {}
        }
    }

    /// Episodes so far, the open one included.
    pub fn episodes(&self) -> Vec<AlarmEpisode> {
        let mut v = self.done.clone();
        v.extend(self.open);
        v
    }
}

impl DetectorConfig {
    /// W symmetric positive-definite, J_th finite and non-negative.
    pub fn validate(&self, c: &crate::check::Check) -> Result<(), crate::check::ScenarioError> {
        FaultDetector::new(self.clone())
            .map(|_| ())
            .map_err(|e| c.bad("", e.to_string()))
    }
}

pub struct FaultDetector {
    consts: DetectorConsts,
    pub(crate) episodes: EpisodeTracker,
}

/// Eqs. 14–16's constants as their one text reads them.
#[derive(Clone, Copy, Debug, PartialEq)]
struct DetectorConsts {
    /// W row-major: w00, w01, w10, w11.
    w: [f64; 4],
    j_th: f64,
    /// 1: r2 = dy_r − y_i; 0: r2 = y_r − y_i.
    derivative: u64,
}

/// One evaluation for one flight: r (eq. 14), J_eval = √(rᵀ W r) (eq. 15)
/// and d_tp (eq. 16, or a rejected sample), without branches, its
/// operations in nalgebra's order for
/// `r.dot(&(W * r))` (W·r row by row, then r₀·(Wr)₀ + r₁·(Wr)₁); returns
/// (r1, r2, J_eval, fault).
#[inline(always)]
fn detector_text(
    k: &DetectorConsts,
    [y_r, dy_r, y_i, y_v]: [f64; 4],
    rejected: u64,
) -> ([f64; 3], u64) {
    use crate::lanes::select;
    let r1 = y_r - y_v;
    let r2 = select(k.derivative, dy_r - y_i, y_r - y_i);
    let [w00, w01, w10, w11] = k.w;
    let (wr0, wr1) = (w00 * r1 + w01 * r2, w10 * r1 + w11 * r2);
    let j_eval = (r1 * wr0 + r2 * wr1).sqrt();
    let fault = ((j_eval > k.j_th) as u64) | rejected;
    ([r1, r2, j_eval], fault)
}

impl FaultDetector {
    pub fn new(cfg: DetectorConfig) -> Result<Self, DetectorError> {
        let [[a, b], [c, d]] = cfg.w;
        let w = Matrix2::new(a, b, c, d);
        if (b - c).abs() > 1e-12 * (1.0 + b.abs().max(c.abs())) {
            return Err(DetectorError::NotSymmetric(cfg.w));
        }
        if w.cholesky().is_none() || !w.iter().all(|x| x.is_finite()) {
            return Err(DetectorError::NotPositiveDefinite(cfg.w));
        }
        if !(cfg.j_th.is_finite() && cfg.j_th >= 0.0) {
            return Err(DetectorError::BadThreshold(cfg.j_th));
        }
        let consts = DetectorConsts {
            w: [a, b, c, d],
            j_th: cfg.j_th,
            derivative: (cfg.r2_form == R2Form::Derivative) as u64,
        };
        Ok(Self {
            consts,
            episodes: EpisodeTracker::default(),
        })
    }

    pub fn j_th(&self) -> f64 {
        self.consts.j_th
    }

    /// A new threshold J_th of eq. 16 (a ground station's parameter).
    pub fn set_j_th(&mut self, j_th: f64) {
        self.consts.j_th = j_th;
    }

    pub fn step(&mut self, inp: DetectorInput) -> FaultStatus {
        let ([r1, r2, j_eval], fault) = detector_text(
            &self.consts,
            [inp.y_r, inp.dy_r, inp.y_i, inp.y_v],
            inp.rejected as u64,
        );
        // the alarm counted into the episodes
        let fault = fault != 0;
        self.episodes.update(inp.tick, fault);
        FaultStatus {
            r1,
            r2,
            j_eval,
            fault,
        }
    }

    /// Alarm episodes so far, the open one included.
    pub fn episodes(&self) -> Vec<AlarmEpisode> {
        self.episodes.episodes()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn inp(y_r: f64, dy_r: f64, y_i: f64, y_v: f64, tick: u64) -> DetectorInput {
        DetectorInput {
            tick,
            y_r,
            dy_r,
            y_i,
            y_v,
            rejected: false,
        }
    }

    #[test]
    fn residual_and_weighted_norm_by_hand() {
        let mut d = FaultDetector::new(DetectorConfig::default()).unwrap();
        // r1 = 0.6 − 0.5 = 0.1, r2 = 0.3 − 0.1 = 0.2; J = sqrt(2·0.01 + 0.5·0.04) = sqrt(0.04) = 0.2
        let s = d.step(inp(0.6, 0.3, 0.1, 0.5, 0));
        assert!((s.r1 - 0.1).abs() < 1e-15 && (s.r2 - 0.2).abs() < 1e-15);
        assert!((s.j_eval - 0.2).abs() < 1e-12);
        // a full W: [[2, 0.5],[0.5, 1]], r = (1, −1): J² = 2 − 1 + 1 = 2
        let mut d2 = FaultDetector::new(DetectorConfig {
            w: [[2.0, 0.5], [0.5, 1.0]],
            ..Default::default()
        })
        .unwrap();
        let s2 = d2.step(inp(1.5, -1.0, 0.0, 0.5, 0));
        assert!((s2.j_eval - 2f64.sqrt()).abs() < 1e-12);
        assert!(s2.fault);
        // the printed eq. 14 uses y_r − y_i
        let mut d3 = FaultDetector::new(DetectorConfig {
            r2_form: R2Form::AsPrinted,
            ..Default::default()
        })
        .unwrap();
        assert!((d3.step(inp(0.5, 0.0, 0.0, 0.5, 0)).r2 - 0.5).abs() < 1e-15);
    }

    #[test]
    fn threshold_is_strict_and_episodes_are_recorded() {
        let mut d = FaultDetector::new(DetectorConfig {
            w: [[1.0, 0.0], [0.0, 1.0]],
            j_th: 0.2,
            ..Default::default()
        })
        .unwrap();
        let seq = [0.0, 0.2, 0.3, 0.25, 0.1, 0.5, 0.0];
        let flags: Vec<bool> = seq
            .iter()
            .enumerate()
            .map(|(k, r1)| d.step(inp(*r1, 0.0, 0.0, 0.0, k as u64)).fault)
            .collect();
        assert_eq!(flags, vec![false, false, true, true, false, true, false]);
        assert_eq!(
            d.episodes(),
            vec![
                AlarmEpisode { first: 2, last: 3 },
                AlarmEpisode { first: 5, last: 5 }
            ]
        );
    }

    #[test]
    fn w_must_be_spd() {
        assert!(matches!(
            FaultDetector::new(DetectorConfig {
                w: [[1.0, 2.0], [2.0, 1.0]],
                ..Default::default()
            }),
            Err(DetectorError::NotPositiveDefinite(_))
        ));
        assert!(matches!(
            FaultDetector::new(DetectorConfig {
                w: [[1.0, 0.1], [0.0, 1.0]],
                ..Default::default()
            }),
            Err(DetectorError::NotSymmetric(_))
        ));
    }

    /// Eqs. 14–16 as they were written before the one text: nalgebra's
    /// `r.dot(&(W * r))` and branches; the reference of the step.
    fn by_nalgebra(cfg: &DetectorConfig, inp: &DetectorInput) -> ([u64; 3], bool) {
        use nalgebra::Vector2;
        let [[a, b], [c, d]] = cfg.w;
        let w = Matrix2::new(a, b, c, d);
        let r1 = inp.y_r - inp.y_v;
        let r2 = match cfg.r2_form {
            R2Form::Derivative => inp.dy_r - inp.y_i,
            R2Form::AsPrinted => inp.y_r - inp.y_i,
        };
        let r = Vector2::new(r1, r2);
        let j = (r.dot(&(w * r))).sqrt();
        ([r1, r2, j].map(f64::to_bits), j > cfg.j_th || inp.rejected)
    }

    #[test]
    fn the_detector_equals_nalgebra_s_eq15_bit_for_bit() {
        const WIDTH: usize = 8;
        let mut g = crate::rng::XorShift64(0x5851_f42d_4c95_7f2d);
        let mut draw = move || g.next_f64();
        let mut alarms = [0usize; 2];
        {
            for (w, r2_form) in [
                ([[2.0, 0.0], [0.0, 0.5]], R2Form::Derivative),
                ([[2.0, 0.5], [0.5, 1.0]], R2Form::AsPrinted),
                ([[1.3, -0.4], [-0.4, 0.7]], R2Form::Derivative),
            ] {
                let cfg = DetectorConfig {
                    w,
                    j_th: 0.2,
                    r2_form,
                };
                let mut alone: Vec<FaultDetector> = (0..WIDTH)
                    .map(|_| FaultDetector::new(cfg.clone()).unwrap())
                    .collect();
                for k in 0..300u64 {
                    let inps: Vec<DetectorInput> = (0..WIDTH as u64)
                        .map(|i| {
                            let odd = (k + 3 * i) % 23;
                            let y_r = 0.5 + 0.3 * (draw() - 0.5);
                            DetectorInput {
                                tick: 7 * k,
                                y_r: if odd == 0 { f64::NAN } else { y_r },
                                dy_r: if odd == 1 {
                                    f64::INFINITY
                                } else {
                                    draw() - 0.5
                                },
                                y_i: draw() - 0.5,
                                // r1 = 0 exactly, now and then
                                y_v: if odd == 2 {
                                    y_r
                                } else {
                                    0.5 + 0.3 * (draw() - 0.5)
                                },
                                rejected: odd == 3,
                            }
                        })
                        .collect();
                    for (i, inp) in inps.iter().enumerate() {
                        let (want, fault) = by_nalgebra(&cfg, inp);
                        let lone = alone[i].step(*inp);
                        let bits = |s: &FaultStatus| [s.r1, s.r2, s.j_eval].map(f64::to_bits);
                        assert_eq!((bits(&lone), lone.fault), (want, fault), "{k} {i}: {inp:?}");
                        alarms[fault as usize] += 1;
                    }
                }
            }
        }
        assert!(alarms.iter().all(|&n| n > 100), "{alarms:?}");
    }
}
